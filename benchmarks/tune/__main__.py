"""``python -m benchmarks.tune``: the study `pneumatic_gym.studies.tune`,
as ``pneumatic-gym tune`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("tune", sys.argv[1:], "python -m benchmarks.tune"))
