"""``python -m benchmarks.startup``: the study
`pneumatic_gym.studies.startup` (``pneumatic-gym startup``)."""
