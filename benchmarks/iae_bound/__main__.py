"""``python -m benchmarks.iae_bound``: the study `pneumatic_gym.studies.iae_bound`,
as ``pneumatic-gym iae-bound`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("iae_bound", sys.argv[1:], "python -m benchmarks.iae_bound"))
