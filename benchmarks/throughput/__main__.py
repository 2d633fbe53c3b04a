"""``python -m benchmarks.throughput``: the study `pneumatic_gym.studies.throughput`,
as ``pneumatic-gym throughput`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("throughput", sys.argv[1:], "python -m benchmarks.throughput"))
