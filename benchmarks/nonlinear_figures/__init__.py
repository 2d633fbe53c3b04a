"""``python -m benchmarks.nonlinear_figures``: the study
`pneumatic_gym.studies.nonlinear_figures` (``pneumatic-gym nonlinear-figures``)."""
