"""``python -m benchmarks.train_rl``: the study
`pneumatic_gym.studies.train_rl` (``pneumatic-gym train``)."""
