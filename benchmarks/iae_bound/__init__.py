"""``python -m benchmarks.iae_bound``: the study
`pneumatic_gym.studies.iae_bound` (``pneumatic-gym iae-bound``)."""
