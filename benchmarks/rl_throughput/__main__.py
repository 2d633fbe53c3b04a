"""``python -m benchmarks.rl_throughput``: the study `pneumatic_gym.studies.rl_throughput`,
as ``pneumatic-gym rl-throughput`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("rl_throughput", sys.argv[1:], "python -m benchmarks.rl_throughput"))
