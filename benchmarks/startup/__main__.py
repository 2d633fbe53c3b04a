"""``python -m benchmarks.startup``: the study `pneumatic_gym.studies.startup`,
as ``pneumatic-gym startup`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("startup", sys.argv[1:], "python -m benchmarks.startup"))
