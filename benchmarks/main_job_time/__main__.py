"""``python -m benchmarks.main_job_time``: the study `pneumatic_gym.studies.main_job_time`,
as ``pneumatic-gym main-job-time`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("main_job_time", sys.argv[1:], "python -m benchmarks.main_job_time"))
