"""``python -m benchmarks.train_rl``: the study `pneumatic_gym.studies.train_rl`,
as ``pneumatic-gym train`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("train_rl", sys.argv[1:], "python -m benchmarks.train_rl"))
