"""``python -m benchmarks.rl_throughput``: the study
`pneumatic_gym.studies.rl_throughput` (``pneumatic-gym rl-throughput``)."""
