"""``python -m benchmarks.info_read_out``: the study
`pneumatic_gym.studies.info_read_out` (``pneumatic-gym info-read-out``)."""
