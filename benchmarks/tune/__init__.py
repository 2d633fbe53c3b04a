"""``python -m benchmarks.tune``: the study
`pneumatic_gym.studies.tune` (``pneumatic-gym tune``)."""
