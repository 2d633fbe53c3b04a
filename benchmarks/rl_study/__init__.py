"""``python -m benchmarks.rl_study``: the study
`pneumatic_gym.studies.rl_study` (``pneumatic-gym rl-study``)."""
