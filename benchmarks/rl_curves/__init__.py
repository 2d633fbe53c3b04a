"""``python -m benchmarks.rl_curves``: the study
`pneumatic_gym.studies.rl_curves` (``pneumatic-gym rl-curves``)."""
