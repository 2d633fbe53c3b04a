"""The evaluation harness: the policy protocol, metrics, scenarios, the runner, reports.

It knows controllers only through the protocol (`pneumatic_gym.evaluation.protocol`); it never imports
the ``controllers`` package.
"""

from pneumatic_gym.evaluation.metrics import compute_metrics
from pneumatic_gym.evaluation.protocol import Policy, env_requirements, reset_policy

__all__ = ["compute_metrics", "Policy", "env_requirements", "reset_policy"]
