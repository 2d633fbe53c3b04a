"""``python -m benchmarks.<name>`` from a checkout: thin entry points over `pneumatic_gym.studies`.

Each ``benchmarks/<name>/__main__.py`` runs ``pneumatic_gym.studies.<name>.main`` with the rest of the
command line, exactly as the installed console script ``pneumatic-gym`` does (`pneumatic_gym.studies.cli`).
Import the studies from `pneumatic_gym.studies`, not from here.
"""
