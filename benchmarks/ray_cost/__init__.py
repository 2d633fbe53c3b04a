"""``python -m benchmarks.ray_cost``: the study
`pneumatic_gym.studies.ray_cost` (``pneumatic-gym ray-cost``)."""
