"""``python -m benchmarks.score``: the study
`pneumatic_gym.studies.score` (``pneumatic-gym score``)."""
