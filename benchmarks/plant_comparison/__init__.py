"""``python -m benchmarks.plant_comparison``: the study
`pneumatic_gym.studies.plant_comparison` (``pneumatic-gym plant-comparison``)."""
