"""``python -m benchmarks.throughput``: the study
`pneumatic_gym.studies.throughput` (``pneumatic-gym throughput``)."""
