"""The evaluation harness: the policy protocol, metrics, scenarios, the runner, paired statistics, reports.

It knows controllers only through the protocol (`pneumatic_gym.evaluation.protocol`); it never imports
the ``controllers`` package.
"""

from pneumatic_gym.evaluation.metrics import compute_metrics
from pneumatic_gym.evaluation.protocol import Policy, env_requirements, reset_policy
from pneumatic_gym.evaluation.runner import METRIC_KEYS, Trajectories, evaluate, is_batched, rollout, score
from pneumatic_gym.evaluation.scenarios import (
    SCENARIO_NAMES,
    SCENARIOS,
    TUNING_SEEDS,
    Scenario,
    ScoringWindow,
    get_scenario,
)
from pneumatic_gym.evaluation.statistics import (
    Comparison,
    compare,
    compare_to_best,
    holm,
    iqm_interval,
    paired_comparison,
    share_interval,
)

__all__ = [
    "compute_metrics",
    "Policy",
    "env_requirements",
    "reset_policy",
    "METRIC_KEYS",
    "Trajectories",
    "evaluate",
    "is_batched",
    "rollout",
    "score",
    "SCENARIO_NAMES",
    "SCENARIOS",
    "TUNING_SEEDS",
    "Scenario",
    "ScoringWindow",
    "get_scenario",
    "Comparison",
    "compare",
    "compare_to_best",
    "holm",
    "iqm_interval",
    "paired_comparison",
    "share_interval",
]
