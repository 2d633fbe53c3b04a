"""Controller ids of the benchmark and how to build each one.

``make_controller(id, params=..., dt=..., overrides=...)`` returns a fresh policy (the policy protocol of
`pneumatic_gym.evaluation.protocol`). The hand-written controllers use their constructor defaults
(documented in docs/reproduction-controllers.md) unless ``overrides`` gives other keyword arguments, for
instance the tuned parameters of ``benchmarks.tune``. The learned agents (``ppo``, ``sac``, ``td3``) come
from `controllers.rl.load_agent`; where that module, its dependencies or a checkpoint are missing,
`available_controllers` leaves the id out and says why, rather than failing the benchmark.
``anfc-pretrained`` is the tuned ANFC with the rule weights it learned in `benchmarks.pretrain_anfc`
(192 s of random steps on a tuning seed) as its initial weights: each episode starts from them.
``anfc-leaky`` is the tuned ANFC with sigma-modification (``leakage``) chosen by
`benchmarks.tune_leakage` on tuning data (``benchmarks/anfc_leaky.json``).
"""

from __future__ import annotations

import importlib.util
import json
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym import DEFAULT_DT, NonlinearParams, PlantParams

__all__ = [
    "CONTROLLER_IDS",
    "LEAKY_ANFC",
    "PRETRAINED_ANFC",
    "HAND_WRITTEN",
    "LEARNED",
    "ZeroPolicy",
    "available_controllers",
    "load_overrides",
    "make_controller",
    "plant_params",
]


class ZeroPolicy:
    """The do-nothing floor: valve voltage zero, whatever the observation (batched)."""

    batched = True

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


_SPEC = importlib.util.find_spec("controllers")  # located without importing it
_CONTROLLERS_DIR = Path(_SPEC.origin).parent if _SPEC is not None and _SPEC.origin else Path("controllers")
PRETRAINED_ANFC = _CONTROLLERS_DIR / "checkpoints" / "anfc_pretrained.npz"
"""The ``anfc-pretrained`` controller (``ANFC.save``; written by `benchmarks.pretrain_anfc`)."""


def _pretrained_anfc(**kwargs: Any) -> Any:
    from controllers import ANFC

    if kwargs:
        raise ValueError(
            f"anfc-pretrained takes its parameters from {PRETRAINED_ANFC.name} (rerun "
            f"benchmarks.pretrain_anfc to change them), got overrides {sorted(kwargs)}"
        )
    if not PRETRAINED_ANFC.is_file():
        raise FileNotFoundError(f"{PRETRAINED_ANFC} is missing: run python -m benchmarks.pretrain_anfc")
    return ANFC.load(PRETRAINED_ANFC)


LEAKY_ANFC = Path(__file__).with_name("anfc_leaky.json")
"""The ``anfc-leaky`` constructor arguments (written by `benchmarks.tune_leakage`)."""


def _leaky_anfc(**kwargs: Any) -> Any:
    from controllers import ANFC

    if not LEAKY_ANFC.is_file():
        raise FileNotFoundError(f"{LEAKY_ANFC} is missing: run python -m benchmarks.tune_leakage")
    return ANFC(**{**json.loads(LEAKY_ANFC.read_text())["params"], **kwargs})


def _hand_written(params: PlantParams, dt: float) -> dict[str, Callable[..., Any]]:
    import controllers

    return {
        "zero": lambda **kw: ZeroPolicy(),
        "anfc": lambda **kw: controllers.ANFC(**kw),
        "anfc-pretrained": _pretrained_anfc,
        "anfc-leaky": _leaky_anfc,
        "afpdc": lambda **kw: controllers.AFPDC(**kw),
        "pid": lambda **kw: controllers.PID(**{"dt": dt, **kw}),
        "fuzzy-pd": lambda **kw: controllers.FuzzyPD(**kw),
        "oracle": lambda **kw: controllers.Oracle(**{"params": params, "dt": dt, **kw}),
    }


HAND_WRITTEN: tuple[str, ...] = (
    "zero", "anfc", "anfc-pretrained", "anfc-leaky", "afpdc", "pid", "fuzzy-pd", "oracle"
)
"""Ids of the hand-written controllers (and the floor), available unless their file (`FILE_BACKED`) is
missing."""

FILE_BACKED: dict[str, Path] = {"anfc-pretrained": PRETRAINED_ANFC, "anfc-leaky": LEAKY_ANFC}
"""Tuned variants whose parameters live in a file; a benchmark with the constructor defaults
(``--params defaults``) leaves them out, as they are tuned by construction."""

LEARNED: tuple[str, ...] = ("ppo", "sac", "td3")
"""Ids of the RL agents, available when `controllers.rl` and a checkpoint are."""

CONTROLLER_IDS: tuple[str, ...] = HAND_WRITTEN + LEARNED
"""Every id the benchmark knows, in leaderboard order."""


def _learned_status(controller_id: str) -> str | None:
    """None if the learned agent can be loaded, else the reason it cannot."""
    try:
        from controllers import rl
    except Exception as exc:  # the module or its dependencies are missing
        return f"controllers.rl is not importable ({exc.__class__.__name__}: {exc})"
    resolve = getattr(rl, "_resolve_checkpoint", None)
    if resolve is not None:
        try:
            resolve(controller_id)
        except Exception as exc:
            return str(exc)
    if not hasattr(rl, "load_agent"):
        return "controllers.rl has no load_agent"
    return None


def available_controllers(ids: Iterable[str] = CONTROLLER_IDS) -> tuple[list[str], dict[str, str]]:
    """Split ``ids`` into those that can be built and those that cannot (with the reason).

    Returns
    -------
    (list of str, dict of str to str)
        The available ids in the given order, and ``{id: reason}`` for the skipped ones.
    """
    ok: list[str] = []
    skipped: dict[str, str] = {}
    for cid in ids:
        if cid in FILE_BACKED and not FILE_BACKED[cid].is_file():
            skipped[cid] = f"{FILE_BACKED[cid]} is missing"
        elif cid in HAND_WRITTEN:
            ok.append(cid)
        elif cid in LEARNED:
            reason = _learned_status(cid)
            if reason is None:
                ok.append(cid)
            else:
                skipped[cid] = reason
        else:
            raise KeyError(f"unknown controller {cid!r}; valid controllers are {', '.join(CONTROLLER_IDS)}")
    return ok, skipped


def make_controller(
    controller_id: str,
    *,
    params: PlantParams | None = None,
    dt: float = DEFAULT_DT,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> Any:
    """A fresh policy for a controller id.

    Parameters
    ----------
    controller_id : str
        One of `CONTROLLER_IDS`.
    params : PlantParams, optional
        The plant (for the model-based oracle); default plant if omitted.
    dt : float
        Sampling time (s), for the controllers that need it (PID, oracle).
    overrides : mapping, optional
        ``{id: {keyword: value}}``: constructor arguments replacing the defaults (ignored for the learned
        agents and ``zero``).

    Returns
    -------
    Policy

    Raises
    ------
    KeyError
        For an unknown id (the message lists the valid ones).
    RuntimeError
        For a learned agent that cannot be loaded.
    """
    params = PlantParams() if params is None else params
    kwargs = dict((overrides or {}).get(controller_id, {}))
    if controller_id in HAND_WRITTEN:
        return _hand_written(params, dt)[controller_id](**kwargs)
    if controller_id in LEARNED:
        reason = _learned_status(controller_id)
        if reason is not None:
            raise RuntimeError(f"learned agent {controller_id!r} unavailable: {reason}")
        from controllers import rl

        return rl.load_agent(controller_id)
    raise KeyError(f"unknown controller {controller_id!r}; valid controllers are {', '.join(CONTROLLER_IDS)}")


TUNED_PARAMS = Path(__file__).with_name("tuned_params.json")
"""The parameters `benchmarks.tune` chose by the written fair protocol (docs/tuning.md)."""


def load_overrides(path: str | os.PathLike[str] | None) -> dict[str, dict[str, Any]]:
    """Read ``{id: {keyword: value}}`` controller overrides from a JSON file.

    ``"tuned"`` means the shipped `TUNED_PARAMS`; ``None`` or ``"defaults"`` means no overrides (every
    controller at its constructor defaults). A file written by the tuning script may nest them as
    ``{"params": {...}}`` or ``{"controllers": {id: {"params": {...}}}}``; both are accepted.
    """
    if path is None or str(path) == "defaults":
        return {}
    if str(path) == "tuned":
        path = TUNED_PARAMS
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"controller parameter file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a JSON file of controller parameters ({exc})") from None
    if isinstance(data, dict) and isinstance(data.get("controllers"), dict):
        data = data["controllers"]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object of controller overrides")
    out: dict[str, dict[str, Any]] = {}
    for cid, value in data.items():
        if cid not in CONTROLLER_IDS:
            continue
        if isinstance(value, dict) and isinstance(value.get("params"), dict):
            value = value["params"]
        if not isinstance(value, dict):
            raise ValueError(f"{path}: overrides of {cid!r} must be an object of keyword arguments")
        out[cid] = dict(value)
    return out


def plant_params(plant: str) -> tuple[PlantParams | NonlinearParams, PlantParams]:
    """The plant's parameters, and the linear model the model-based controllers are given.

    On the nonlinear plant that model is ``NonlinearParams().linear_equivalent()``: what a designer
    would identify at mid-stroke rest (docs/nonlinear.md).
    """
    if plant == "nonlinear":
        params = NonlinearParams()
        return params, params.linear_equivalent()
    return PlantParams(), PlantParams()
