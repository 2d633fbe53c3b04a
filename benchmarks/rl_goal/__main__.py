"""``python -m benchmarks.rl_goal``: the study `pneumatic_gym.studies.rl_goal`,
as ``pneumatic-gym goal`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("rl_goal", sys.argv[1:], "python -m benchmarks.rl_goal"))
