"""The benchmark's controller registry: `controllers.registry`, re-exported (one registry, not two).

``make_controller(id, params=..., dt=..., overrides=..., tuned=True, plant="linear")`` builds any
leaderboard controller by its id; `ZeroPolicy`, `load_overrides`, `policy_from_spec`, the id lists and
`TUNED_PARAMS` are here too. See `controllers.registry`.
"""

from controllers import registry as _registry
from controllers.registry import *  # noqa: F403 - the whole public surface, by its own __all__

__all__ = list(_registry.__all__)
