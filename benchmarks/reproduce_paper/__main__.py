"""``python -m benchmarks.reproduce_paper``: the study `pneumatic_gym.studies.reproduce_paper`,
as ``pneumatic-gym reproduce`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("reproduce_paper", sys.argv[1:], "python -m benchmarks.reproduce_paper"))
