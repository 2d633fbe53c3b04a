"""Every controller of the benchmark by its id, built with the parameters the leaderboard uses.

``make_controller(id)`` returns a fresh policy (the policy protocol of
`pneumatic_gym.evaluation.protocol`) with the tuned parameters of the shipped ``tuned_params.json``
(package data, chosen by ``pneumatic_gym.studies.tune``; docs/tuning.md) for the plant asked for
(``plant="linear"`` or
``"nonlinear"``); ``make_controller(id, tuned=False)`` with the constructor defaults
(docs/reproduction-controllers.md).
``overrides`` replaces keyword arguments on top of either. The learned agents (``ppo``, ``sac``, ``td3``)
come from `controllers.rl.load_agent`; where that module, its dependencies or a checkpoint are missing,
`available_controllers` leaves the id out and says why. ``anfc-pretrained`` is the tuned ANFC with the
rule weights it learned in `pneumatic_gym.studies.pretrain_anfc` (192 s of random steps on a tuning seed)
as its
initial weights, tuned by construction (``tuned=False`` does not change it). ``anfc-leaky`` is the ANFC
with sigma-modification: its defaults are the ANFC's with ``leakage = LEAKY_DEFAULT`` (0.2), and its tuned
entry (``k_de``, ``eta``, ``leakage`` searched) comes from `pneumatic_gym.studies.tune` like every other.
``mpc`` (constrained MPC, `controllers.mpc`) needs ``osqp`` (`OPTIONAL_DEPENDENCY`); without it
`available_controllers` skips the id with the install command.

``tuned_params.json`` is ``{"format": ..., "<plant>": {id: {keyword: value}}, "provenance": {"<plant>":
{...}}}``: the parameters per plant (``"linear"``, the plant of ``PneumaticPosition-v0``; ``"nonlinear"``,
that of ``PneumaticPositionNonlinear-v0``), and how each set was chosen (protocol, candidates, guard,
sensitivity runs).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers.handwritten import (  # the hand-written controllers, re-exported
    _HERE,
    FILE_BACKED,
    HAND_WRITTEN,
    LEAKY_DEFAULT,
    OPTIONAL_DEPENDENCY,
    PLANTS,
    PRETRAINED_ANFC,
    TUNED_FORMAT,
    TUNED_PARAMS,
    ZeroPolicy,
    _check_plant,
    make_hand_written,
    tuned_params,
)
from pneumatic_gym import DEFAULT_DT, PlantParams

__all__ = [
    "BASELINES",
    "CONTROLLER_IDS",
    "FILE_BACKED",
    "HAND_WRITTEN",
    "LEAKY_DEFAULT",
    "LEARNED",
    "OPTIONAL_DEPENDENCY",
    "PLANTS",
    "PRETRAINED_ANFC",
    "TUNED_FORMAT",
    "TUNED_PARAMS",
    "UserPolicy",
    "ZeroPolicy",
    "available_controllers",
    "load_overrides",
    "make_controller",
    "overrides_plant",
    "policy_from_spec",
    "seed_ids",
    "shipped_seed",
    "split_seed_id",
    "trained_plant",
    "training_seeds",
    "tuned_params",
]

LEARNED: tuple[str, ...] = ("ppo", "sac", "td3", "ppo-nl", "sac-nl", "td3-nl", "ppo-res", "ppo-res-nl",
                            "recurrent-ppo-res", "recurrent-ppo-res-nl", "ppo-spring-res",
                            "ppo-spring-res-nl")  # fmt: skip
"""Ids of the RL agents, available when `controllers.rl` and a checkpoint are: ``<algo>`` trained on the
linear plant, ``<algo>-nl`` on the nonlinear one (`controllers.rl.AGENT_IDS`); ids ending in ``-res``
are residual agents (a learned correction on the tuned ``fuzzy-pd``, restored with it from the
checkpoint's meta.json), ``recurrent-ppo-res`` with an LSTM, ``ppo-spring-res`` observing the load's
spring constant (a reference that knows the load). Each is scored on the plant of the scenario,
whichever it was trained on."""

CONTROLLER_IDS: tuple[str, ...] = HAND_WRITTEN + LEARNED
"""Every id the benchmark knows, in leaderboard order."""

BASELINES: tuple[str, ...] = ("anfc", "anfc-leaky", "anfc-pretrained", "afpdc", "fuzzy-pd", "pid")
"""The hand-written contenders: every controller of `HAND_WRITTEN` but the do-nothing floor (``zero``) and
the model-based references (``oracle`` and ``mpc``, which are given the plant's model and the load). The
"best hand-written controller" of a scenario, the reference of every ratio in the tables, is the one of
these with the lowest median IAE there."""

SEEDS_DIR = "seeds"
"""Every training seed of a learned setting: ``checkpoints/<id>/seeds/<seed>/`` (model, normalisation,
meta.json); ``checkpoints/<id>/`` itself is the shipped seed (its meta.json's ``seed``)."""


def trained_plant(controller_id: str) -> str | None:
    """The plant a learned setting (or one of its seeds, ``"ppo-nl@2"``) was trained on, by the naming
    convention of `LEARNED`: ``"nonlinear"`` for ``<algo>-nl``, else ``"linear"``; None for a hand-written
    id."""
    setting = split_seed_id(controller_id)[0]
    if setting not in LEARNED:
        return None
    return "nonlinear" if setting.endswith("-nl") else "linear"


def split_seed_id(controller_id: str) -> tuple[str, int | None]:
    """``"ppo@2"`` -> ``("ppo", 2)`` (a learned setting's training seed); any other id -> ``(id, None)``."""
    base, sep, seed = controller_id.partition("@")
    if sep and base in LEARNED and seed.isdigit():
        return base, int(seed)
    return controller_id, None


def training_seeds(setting: str) -> dict[int, Path]:
    """``{seed: checkpoint directory}`` of every training seed of a learned setting (``checkpoints/<id>/
    seeds/<seed>/`` holding a ``model.zip``), sorted; empty if none is shipped."""
    root = _HERE / "checkpoints" / setting / SEEDS_DIR
    if not root.is_dir():
        return {}
    found = {int(d.name): d for d in root.iterdir() if d.name.isdigit() and (d / "model.zip").is_file()}
    return dict(sorted(found.items()))


def shipped_seed(setting: str) -> int | None:
    """The training seed of the shipped (default) agent of a learned setting (its meta.json's ``seed``)."""
    meta = _HERE / "checkpoints" / setting / "meta.json"
    try:
        seed = json.loads(meta.read_text()).get("seed")
    except (OSError, ValueError):
        return None
    return None if seed is None else int(seed)


def seed_ids(setting: str) -> list[str]:
    """The ids of a learned setting's training seeds besides the shipped one: ``<id>@<seed>``."""
    shipped = shipped_seed(setting)
    return [f"{setting}@{k}" for k in training_seeds(setting) if k != shipped]


def _learned_status(controller_id: str) -> str | None:
    """None if the learned agent (or one of its training seeds, ``<id>@<seed>``) can be loaded, else the
    reason it cannot."""
    import importlib.util

    for package in ("stable_baselines3", "torch"):  # the core install has neither (the rl extra)
        if importlib.util.find_spec(package) is None:
            return f'{package} is not installed (the RL baselines: pip install "pneumatic-gym[rl]")'
    try:
        from controllers import rl
    except Exception as exc:  # the module or its dependencies are missing
        return f"controllers.rl is not importable ({exc.__class__.__name__}: {exc})"
    setting, seed = split_seed_id(controller_id)
    try:
        if seed is None:
            rl.checkpoint_file(controller_id)
        else:
            rl.checkpoint_file(_HERE / "checkpoints" / setting / SEEDS_DIR / str(seed))
    except Exception as exc:
        return str(exc)
    return None


def _file_backed_status(controller_id: str) -> str | None:
    """None if a tuned variant's file exists, else the reason."""
    path = FILE_BACKED[controller_id]
    if not path.is_file():
        return f"{path} is missing"
    return None


def _dependency_status(controller_id: str) -> str | None:
    """None unless a hand-written controller's optional package (`OPTIONAL_DEPENDENCY`) is missing."""
    if controller_id not in OPTIONAL_DEPENDENCY:
        return None
    module, install = OPTIONAL_DEPENDENCY[controller_id]
    if importlib.util.find_spec(module) is None:
        return f"{module} is not installed ({install})"
    return None


def _unknown(controller_id: str) -> KeyError:
    valid = ", ".join(CONTROLLER_IDS)
    return KeyError(f"unknown controller {controller_id!r}; valid controllers are {valid}")


def available_controllers(ids: Iterable[str] = CONTROLLER_IDS) -> tuple[list[str], dict[str, str]]:
    """Split ``ids`` into those that can be built and those that cannot (with the reason).

    Returns
    -------
    (list of str, dict of str to str)
        The available ids in the given order, and ``{id: reason}`` for the skipped ones.

    Raises
    ------
    KeyError
        For an unknown id (the message lists the valid ones).
    """
    ok: list[str] = []
    skipped: dict[str, str] = {}
    for cid in ids:
        if split_seed_id(cid)[0] not in CONTROLLER_IDS:
            raise _unknown(cid)
        learned = split_seed_id(cid)[0] in LEARNED
        reason = _file_backed_status(cid) if cid in FILE_BACKED else (
            _learned_status(cid) if learned else _dependency_status(cid))  # fmt: skip
        if reason is None:
            ok.append(cid)
        else:
            skipped[cid] = reason
    return ok, skipped


def make_controller(
    controller_id: str,
    *,
    params: PlantParams | None = None,
    dt: float = DEFAULT_DT,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    tuned: bool = True,
    plant: str = "linear",
) -> Any:
    """A fresh policy for a controller id, as the benchmark's leaderboard builds it.

    Parameters
    ----------
    controller_id : str
        One of `CONTROLLER_IDS`, or ``<learned id>@<seed>`` for a training seed of a learned setting
        (`training_seeds`).
    params : PlantParams, optional
        The plant (for the model-based oracle and MPC); default plant if omitted.
    dt : float
        Sampling time (s), for the controllers that need it (PID, oracle, MPC).
    overrides : mapping, optional
        ``{id: {keyword: value}}``: constructor arguments replacing those of the tuned set (or of the
        constructor defaults with ``tuned=False``); ignored for the learned agents.
    tuned : bool
        True (default): the tuned parameters of `TUNED_PARAMS` for ``plant``, those the leaderboard uses;
        False: the constructor defaults. The tuned variant ``anfc-pretrained`` and the learned agents
        are the same either way.
    plant : str
        Whose tuned parameters: ``"linear"`` (``PneumaticPosition-v0``) or ``"nonlinear"``
        (``PneumaticPositionNonlinear-v0``). It picks the parameter set only; the model-based
        controllers' model is ``params``.

    Returns
    -------
    Policy

    Raises
    ------
    KeyError
        For an unknown id (the message lists the valid ones).
    RuntimeError
        For a learned agent that cannot be loaded.

    Examples
    --------
    >>> from controllers import make_controller
    >>> make_controller("fuzzy-pd").config()["k_o"] > make_controller("fuzzy-pd", tuned=False).config()["k_o"]
    True
    """
    setting, seed = split_seed_id(controller_id)
    if setting not in CONTROLLER_IDS:
        raise _unknown(controller_id)
    _check_plant(plant)
    if controller_id in HAND_WRITTEN:
        return make_hand_written(controller_id, params=params, dt=dt, overrides=overrides, tuned=tuned,
                                 plant=plant)  # fmt: skip
    reason = _learned_status(controller_id)
    if reason is not None:
        raise RuntimeError(f"learned agent {controller_id!r} unavailable: {reason}")
    from controllers import rl

    if seed is not None:
        return rl.load_agent(_HERE / "checkpoints" / setting / SEEDS_DIR / str(seed))
    return rl.load_agent(controller_id)


def load_overrides(path: str | os.PathLike[str] | None, plant: str = "linear") -> dict[str, dict[str, Any]]:
    """Read ``{id: {keyword: value}}`` controller overrides (the ``--params`` of the benchmarks).

    ``"tuned"`` means the shipped `TUNED_PARAMS` (for ``plant``); ``None`` or ``"defaults"`` means no
    overrides (every controller at its constructor defaults). A file may be flat ``{id: {kw: value}}``,
    keyed by plant as `TUNED_PARAMS` is, or nest each entry as ``{"params": {...}}`` (also under
    ``"controllers"``, the layout older ``pneumatic_gym.studies.tune`` runs wrote).

    Raises
    ------
    ValueError
        For a file that is not such a JSON object, or that names an unknown controller id (the message
        names it and lists the valid ones).
    """
    if path is None or str(path) == "defaults":
        return {}
    if str(path) == "tuned":
        return tuned_params(plant)
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"controller parameter file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a JSON file of controller parameters ({exc})") from None
    if isinstance(data, dict) and isinstance(data.get(plant), dict):
        data = data[plant]
    elif isinstance(data, dict) and any(isinstance(data.get(p), dict) for p in PLANTS):
        sets = [p for p in PLANTS if isinstance(data.get(p), dict)]
        have = ", ".join(map(repr, sets))
        raise ValueError(f"{path} is keyed by plant and has no {plant!r} set (it has {have})")
    elif isinstance(data, dict) and isinstance(data.get("controllers"), dict):
        data = data["controllers"]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object of controller overrides {{id: {{keyword: value}}}}")
    unknown = [cid for cid in data if cid not in CONTROLLER_IDS]
    if unknown:
        raise ValueError(
            f"{path}: unknown controller id(s) {', '.join(map(repr, unknown))}; valid controllers are "
            f"{', '.join(CONTROLLER_IDS)}"
        )
    out: dict[str, dict[str, Any]] = {}
    for cid, value in data.items():
        if isinstance(value, dict) and isinstance(value.get("params"), dict):
            value = value["params"]
        if not isinstance(value, dict):
            raise ValueError(f"{path}: overrides of {cid!r} must be an object of keyword arguments")
        out[cid] = dict(value)
    return out


def overrides_plant(path: str | os.PathLike[str] | None, plant: str = "linear") -> str | None:
    """The plant whose tuned set `load_overrides` (same arguments) reads: ``plant`` for ``"tuned"`` and for
    a file keyed by plant that has a ``plant`` set; None for the defaults and for a flat file."""
    if path is None or str(path) == "defaults":
        return None
    if str(path) == "tuned":
        return _check_plant(plant)
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None  # load_overrides raises the error that says what is wrong
    return plant if isinstance(data, dict) and isinstance(data.get(plant), dict) else None


@dataclass(frozen=True)
class UserPolicy:
    """A user's own policy for the benchmark (`policy_from_spec`): its id and how to get it per scenario."""

    name: str
    """Its id in the results (``controller`` of its records)."""
    spec: str
    """What was given: a checkpoint path or ``module:callable``."""
    kind: str
    """``"sb3"`` (a loaded checkpoint, `controllers.rl.LoadedAgent`) or ``"python"`` (object or factory)."""
    make: Callable[[], Any]
    """Returns the policy for the next scenario (the same loaded agent, or a fresh object of a factory)."""

    def policy(self) -> Any:
        """The policy for the next scenario."""
        return self.make()


def _import_attr(spec: str) -> Any:
    """``module:attr`` (``attr`` may be dotted; ``module`` may be a ``.py`` file path)."""
    import importlib
    import importlib.util

    module_name, _, attr = spec.rpartition(":")
    if not module_name or not attr:
        raise ValueError(f"expected a model file or folder, or module:callable, got {spec!r}")
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise FileNotFoundError(f"no Python file {path}")
        mod_spec = importlib.util.spec_from_file_location(path.stem, path)
        assert mod_spec is not None and mod_spec.loader is not None
        module = importlib.util.module_from_spec(mod_spec)
        mod_spec.loader.exec_module(module)
    else:
        # a module of the working directory is found as `python -m` finds it: the pneumatic-gym console
        # script's sys.path starts at its own folder, not the working one (kept: pool workers inherit it)
        if "" not in sys.path and os.getcwd() not in sys.path:
            sys.path.insert(0, os.getcwd())
        module = importlib.import_module(module_name)
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise AttributeError(f"{module_name} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def _check_protocol(obj: Any, spec: str) -> Any:
    if not callable(getattr(obj, "predict", None)):
        raise TypeError(f"{spec} gave {type(obj).__name__}, which has no predict(observation, ...) method")
    return obj


def policy_from_spec(
    spec: str, *, name: str | None = None, algo: str | None = None, vecnormalize: str | None = None
) -> UserPolicy:
    """A user's policy for the benchmark (``pneumatic_gym.studies.score --policy``).

    Parameters
    ----------
    spec : str
        An SB3 checkpoint (a model zip, or a folder with ``model.zip``; PPO, SAC, TD3, A2C or DDPG), loaded
        by `controllers.rl.load_agent` with its ``VecNormalize`` statistics (a ``vecnormalize.pkl`` beside
        it, or ``vecnormalize``); or ``module:name`` (``module`` importable, or a ``.py`` file): an
        object with the policy protocol's ``predict``, used for every scenario, or a callable (a class, a
        factory) returning one, called with no arguments for each scenario.
    name : str, optional
        Its id in the results; default the file's stem (the folder's name) or ``name`` in lowercase.
    algo, vecnormalize : str, optional
        For a checkpoint: the algorithm (default inferred) and the statistics file (default beside it).
    """
    path = Path(spec)
    if path.exists() or spec.endswith(".zip"):
        from controllers import rl

        agent = rl.load_agent(path, algo=algo, vecnormalize=vecnormalize)
        default = path.name if path.is_dir() else path.stem
        return UserPolicy(name or default, spec, "sb3", lambda: agent)
    if algo is not None or vecnormalize is not None:
        raise ValueError(f"algo and vecnormalize apply to an SB3 checkpoint file, not to {spec!r}")
    obj = _import_attr(spec)
    default = spec.rpartition(":")[2].split(".")[-1].lower()
    if callable(getattr(obj, "predict", None)) and not isinstance(obj, type):
        return UserPolicy(name or default, spec, "python", lambda: obj)
    if not callable(obj):
        raise TypeError(f"{spec} is neither an object with predict() nor a callable returning one")
    first = [_check_protocol(obj(), spec)]  # built now: a broken factory fails before the run starts

    def make() -> Any:
        return first.pop() if first else _check_protocol(obj(), spec)

    return UserPolicy(name or default, spec, "python", make)
