"""The benchmark's controller registry: `controllers.registry`, re-exported (one registry, not two).

``make_controller(id, params=..., dt=..., overrides=..., tuned=True, plant="linear")`` builds any
leaderboard controller by its id; `ZeroPolicy`, `load_overrides`, `policy_from_spec`, the id lists and
`TUNED_PARAMS` are here too. See `controllers.registry`. `plant_params` gives the parameters of a
benchmark plant and the linear model its model-based controllers are given.
"""

from __future__ import annotations

from controllers import registry as _registry
from controllers.registry import *  # noqa: F403 - the whole public surface, by its own __all__
from pneumatic_gym import NonlinearParams, PlantParams

__all__ = [*_registry.__all__, "plant_params"]


def plant_params(
    plant: str, params: PlantParams | NonlinearParams | None = None
) -> tuple[PlantParams | NonlinearParams, PlantParams]:
    """The plant's parameters, and the linear model the model-based controllers are given.

    ``params``: a user's cylinder (``--plant-params``, `pneumatic_gym.studies.plant_file`), of the
    plant's class; None for the package's defaults. On the nonlinear plant the model is
    ``params.linear_equivalent()``: what a designer would identify at mid-stroke rest
    (docs/nonlinear.md); on the linear plant the parameters themselves.

    Raises
    ------
    ValueError
        If ``params`` is not of the plant's class (a `PlantParams` for the nonlinear plant).
    """
    cls = NonlinearParams if plant == "nonlinear" else PlantParams
    if params is None:
        params = cls()
    elif not isinstance(params, cls):
        raise ValueError(f"the {plant} plant takes {cls.__name__}, got {type(params).__name__}")
    if isinstance(params, NonlinearParams):
        return params, params.linear_equivalent()
    return params, params
