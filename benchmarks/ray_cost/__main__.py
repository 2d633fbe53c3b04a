"""``python -m benchmarks.ray_cost``: the study `pneumatic_gym.studies.ray_cost`,
as ``pneumatic-gym ray-cost`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("ray_cost", sys.argv[1:], "python -m benchmarks.ray_cost"))
