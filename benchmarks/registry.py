"""The benchmark's controller registry: `controllers.registry`, re-exported (one registry, not two).

``make_controller(id, params=..., dt=..., overrides=..., tuned=True, plant="linear")`` builds any
leaderboard controller by its id; see `controllers.registry`.
"""

from controllers.registry import (
    CONTROLLER_IDS,
    FILE_BACKED,
    HAND_WRITTEN,
    LEARNED,
    PLANTS,
    PRETRAINED_ANFC,
    TUNED_FORMAT,
    TUNED_PARAMS,
    ZeroPolicy,
    available_controllers,
    load_overrides,
    make_controller,
    policy_from_spec,
    tuned_params,
)

__all__ = [
    "CONTROLLER_IDS",
    "FILE_BACKED",
    "HAND_WRITTEN",
    "LEARNED",
    "PLANTS",
    "PRETRAINED_ANFC",
    "TUNED_FORMAT",
    "TUNED_PARAMS",
    "ZeroPolicy",
    "available_controllers",
    "load_overrides",
    "make_controller",
    "policy_from_spec",
    "tuned_params",
]
