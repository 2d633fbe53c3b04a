"""``python -m benchmarks.score``: the study `pneumatic_gym.studies.score`,
as ``pneumatic-gym score`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("score", sys.argv[1:], "python -m benchmarks.score"))
