"""``python -m benchmarks.info_read_out``: the study `pneumatic_gym.studies.info_read_out`,
as ``pneumatic-gym info-read-out`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("info_read_out", sys.argv[1:], "python -m benchmarks.info_read_out"))
