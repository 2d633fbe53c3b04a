"""``python -m benchmarks.pretrain_anfc``: the study `pneumatic_gym.studies.pretrain_anfc`,
as ``pneumatic-gym pretrain-anfc`` runs it."""

import sys

from pneumatic_gym.studies.cli import run_study

if __name__ == "__main__":
    sys.exit(run_study("pretrain_anfc", sys.argv[1:], "python -m benchmarks.pretrain_anfc"))
