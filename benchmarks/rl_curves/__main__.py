"""``python -m benchmarks.rl_curves``: the study `pneumatic_gym.studies.rl_curves`,
as ``pneumatic-gym rl-curves`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("rl_curves", sys.argv[1:], "python -m benchmarks.rl_curves"))
