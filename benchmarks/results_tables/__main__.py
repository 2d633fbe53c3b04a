"""``python -m benchmarks.results_tables``: the study `pneumatic_gym.studies.results_tables`,
as ``pneumatic-gym tables`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("results_tables", sys.argv[1:], "python -m benchmarks.results_tables"))
