"""``python -m benchmarks.plant_comparison``: the study `pneumatic_gym.studies.plant_comparison`,
as ``pneumatic-gym plant-comparison`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("plant_comparison", sys.argv[1:], "python -m benchmarks.plant_comparison"))
