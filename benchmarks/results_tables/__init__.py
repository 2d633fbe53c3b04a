"""``python -m benchmarks.results_tables``: the study
`pneumatic_gym.studies.results_tables` (``pneumatic-gym tables``)."""
