"""``python -m benchmarks.calibrate``: the study `pneumatic_gym.studies.calibrate`,
as ``pneumatic-gym calibrate`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("calibrate", sys.argv[1:], "python -m benchmarks.calibrate"))
