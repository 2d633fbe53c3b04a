"""``python -m benchmarks.calibrate``: the study
`pneumatic_gym.studies.calibrate` (``pneumatic-gym calibrate``)."""
