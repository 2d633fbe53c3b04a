"""``python -m benchmarks.rl_study``: the study `pneumatic_gym.studies.rl_study`,
as ``pneumatic-gym rl-study`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("rl_study", sys.argv[1:], "python -m benchmarks.rl_study"))
