"""``python -m benchmarks.reproduce_paper``: the study
`pneumatic_gym.studies.reproduce_paper` (``pneumatic-gym reproduce``)."""
