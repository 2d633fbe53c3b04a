"""The hand-written controllers by id: their constructors, tuned parameter sets and the do-nothing floor.

Below both `controllers.registry` (every id the benchmark knows) and `controllers.rl` (a residual agent's
hand-written base), so that neither imports the other for it; `controllers.registry` re-exports every name.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym import DEFAULT_DT, PlantParams

_HERE = Path(__file__).resolve().parent

TUNED_FORMAT = (
    "pneumatic-gym tuned parameters: {plant: {controller id: {keyword: value}}}; "
    "provenance: how each was chosen"
)
"""The ``format`` entry of `TUNED_PARAMS`."""

TUNED_PARAMS = _HERE / "tuned_params.json"
"""The tuned parameters the leaderboard uses, per plant (package data; written by
`pneumatic_gym.studies.tune`)."""

PLANTS: tuple[str, ...] = ("linear", "nonlinear")
"""Plant keys of `TUNED_PARAMS`: ``PneumaticPosition-v0`` and ``PneumaticPositionNonlinear-v0``."""

LEAKY_DEFAULT = 0.2
"""``anfc-leaky``'s default sigma-modification gain (``ANFC(leakage=...)``): the centre of its search box.
0.2 is what the earlier one-parameter step (``benchmarks.tune_leakage``, now folded into
``pneumatic_gym.studies.tune``) chose for the linear plant."""

PRETRAINED_ANFC = _HERE / "checkpoints" / "anfc_pretrained.npz"
"""The ``anfc-pretrained`` controller (``ANFC.save``; written by `pneumatic_gym.studies.pretrain_anfc`)."""


class ZeroPolicy:
    """The do-nothing floor: valve voltage zero, whatever the observation (batched)."""

    batched = True
    batch_exact = True

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Zeros of shape ``(1,)`` or ``(N, 1)``."""
        obs = np.asarray(observation)
        return np.zeros(obs.shape[:-1] + (1,), dtype=np.float32), state


def _check_plant(plant: str) -> str:
    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {', '.join(map(repr, PLANTS))}, got {plant!r}")
    return plant


def tuned_params(
    plant: str = "linear", path: str | os.PathLike[str] | None = None
) -> dict[str, dict[str, Any]]:
    """``{id: {keyword: value}}``: the tuned constructor arguments for ``plant`` (a fresh copy).

    Raises ``FileNotFoundError`` if the file is missing and ``KeyError`` if it holds no parameters for
    ``plant`` (the message says which command writes them).
    """
    _check_plant(plant)
    path = TUNED_PARAMS if path is None else Path(path)
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} is missing: run pneumatic-gym tune") from None
    if plant not in doc:
        raise KeyError(f"{path} holds no tuned parameters for the {plant} plant (pneumatic-gym tune)")
    return {cid: dict(kw) for cid, kw in doc[plant].items()}


def _pretrained_anfc(**kwargs: Any) -> Any:
    from controllers.anfc import ANFC

    if kwargs:
        raise ValueError(
            f"anfc-pretrained takes its parameters from {PRETRAINED_ANFC.name} (rerun "
            f"pneumatic-gym pretrain-anfc --write-package to change them), got overrides {sorted(kwargs)}"
        )
    if not PRETRAINED_ANFC.is_file():
        raise FileNotFoundError(f"{PRETRAINED_ANFC} is missing: run pneumatic-gym pretrain-anfc "
                                "--write-package")
    return ANFC.load(PRETRAINED_ANFC)


def _hand_written(params: PlantParams, dt: float) -> dict[str, Callable[..., Any]]:
    # the controller modules, not the `controllers` package (whose __init__ imports this module)
    from controllers.afpdc import AFPDC
    from controllers.anfc import ANFC
    from controllers.fuzzy import FuzzyPD
    from controllers.mpc import MPC
    from controllers.oracle import Oracle
    from controllers.pid import PID

    return {
        "zero": lambda **kw: ZeroPolicy(**kw),
        "anfc": lambda **kw: ANFC(**kw),
        "anfc-pretrained": _pretrained_anfc,
        "anfc-leaky": lambda **kw: ANFC(**{"leakage": LEAKY_DEFAULT, **kw}),
        "afpdc": lambda **kw: AFPDC(**kw),
        "pid": lambda **kw: PID(**{"dt": dt, **kw}),
        "fuzzy-pd": lambda **kw: FuzzyPD(**kw),
        "oracle": lambda **kw: Oracle(**{"params": params, "dt": dt, **kw}),
        "mpc": lambda **kw: MPC(**{"params": params, "dt": dt, **kw}),
    }


HAND_WRITTEN: tuple[str, ...] = (
    "zero", "anfc", "anfc-pretrained", "anfc-leaky", "afpdc", "pid", "fuzzy-pd", "oracle", "mpc"
)
"""Ids of the hand-written controllers (and the floor), available unless their file (`FILE_BACKED`) is
missing."""

FILE_BACKED: dict[str, Path] = {"anfc-pretrained": PRETRAINED_ANFC}
"""Tuned variants whose parameters live in a file of their own; they are tuned by construction
(``tuned=False`` leaves them as they are), and a benchmark at the constructor defaults (``--params
defaults``) leaves them out."""

OPTIONAL_DEPENDENCY: dict[str, tuple[str, str]] = {"mpc": ("osqp", 'pip install "pneumatic-gym[mpc]"')}
"""Hand-written controllers that need an optional package: ``{id: (module, install command)}``."""


def make_hand_written(
    controller_id: str,
    *,
    params: PlantParams | None = None,
    dt: float = DEFAULT_DT,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    tuned: bool = True,
    plant: str = "linear",
) -> Any:
    """A fresh hand-written controller (one of `HAND_WRITTEN`), as `controllers.registry.make_controller`
    builds it: the tuned set of ``plant`` (``tuned=True``) or the constructor defaults, ``overrides`` on top.

    Raises
    ------
    KeyError
        For an id that is not one of `HAND_WRITTEN`.
    """
    if controller_id not in HAND_WRITTEN:
        raise KeyError(f"{controller_id!r} is not a hand-written controller ({', '.join(HAND_WRITTEN)})")
    _check_plant(plant)
    params = PlantParams() if params is None else params
    kwargs: dict[str, Any] = {}
    if tuned:
        kwargs.update(tuned_params(plant).get(controller_id, {}))
    kwargs.update((overrides or {}).get(controller_id, {}))
    return _hand_written(params, dt)[controller_id](**kwargs)
