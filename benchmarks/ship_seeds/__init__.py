"""``python -m benchmarks.ship_seeds``: the study
`pneumatic_gym.studies.ship_seeds` (``pneumatic-gym ship-seeds``)."""
