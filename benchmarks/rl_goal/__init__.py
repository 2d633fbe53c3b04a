"""``python -m benchmarks.rl_goal``: the study
`pneumatic_gym.studies.rl_goal` (``pneumatic-gym goal``)."""
