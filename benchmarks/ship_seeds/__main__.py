"""``python -m benchmarks.ship_seeds``: the study `pneumatic_gym.studies.ship_seeds`,
as ``pneumatic-gym ship-seeds`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("ship_seeds", sys.argv[1:], "python -m benchmarks.ship_seeds"))
