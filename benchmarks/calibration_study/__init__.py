"""``python -m benchmarks.calibration_study``: the study
`pneumatic_gym.studies.calibration_study` (``pneumatic-gym calibration-study``)."""
