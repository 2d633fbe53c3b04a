"""``python -m benchmarks.nonlinear_figures``: the study `pneumatic_gym.studies.nonlinear_figures`,
as ``pneumatic-gym nonlinear-figures`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("nonlinear_figures", sys.argv[1:], "python -m benchmarks.nonlinear_figures"))
