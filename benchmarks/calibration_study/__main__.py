"""``python -m benchmarks.calibration_study``: the study `pneumatic_gym.studies.calibration_study`,
as ``pneumatic-gym calibration-study`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("calibration_study", sys.argv[1:], "python -m benchmarks.calibration_study"))
