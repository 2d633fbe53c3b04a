"""``python -m benchmarks.pretrain_anfc``: the study
`pneumatic_gym.studies.pretrain_anfc` (``pneumatic-gym pretrain-anfc``)."""
