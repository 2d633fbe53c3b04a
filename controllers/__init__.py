"""Hand-written controllers for pneumatic-gym.

All speak the policy protocol of ``pneumatic_gym.evaluation.protocol`` (SB3's ``predict``; single
observations ``(d,)`` and batches ``(N, d)``, one independent controller per row):

* `ANFC`: the paper's adaptive neuro-fuzzy controller (eqs. 1-8);
* `AFPDC`: Xiang et al.'s adaptive fuzzy-PD controller as the paper describes it (Table II);
* `FuzzyPD`: Table I with fixed singletons, the non-adaptive ablation;
* `PID`: discrete PID with anti-windup and a filtered derivative, tuned from eq. 22;
* `Oracle`: LQG with integral action on the exact model, knowing the load (the bound);
* `MPC`: constrained linear MPC on the same model, the valve limit a hard bound (needs ``osqp``).

`make_controller` builds any controller of the benchmark by its id (``"anfc"``, ``"fuzzy-pd"``, ``"ppo"``,
...) with the tuned parameters the leaderboard uses (``tuned=False``: the constructor defaults);
`ZeroPolicy` is the do-nothing floor.

Choices the paper leaves open are recorded in docs/reproduction-controllers.md.
"""

from controllers.afpdc import AFPDC, META_RULES
from controllers.anfc import ANFC
from controllers.fuzzy import RULES, RULES_CORRECTED, FuzzyPD
from controllers.mpc import MPC
from controllers.oracle import Oracle
from controllers.pid import PID
from controllers.registry import ZeroPolicy, make_controller

__all__ = [
    "ANFC", "AFPDC", "FuzzyPD", "PID", "Oracle", "MPC", "RULES", "RULES_CORRECTED", "META_RULES",
    "ZeroPolicy", "make_controller",
]
