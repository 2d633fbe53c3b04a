"""Reinforcement-learning baselines: an SB3 `VecEnv` over the native vector env, and loaded agents.

* `SB3VecEnvAdapter` puts `pneumatic_gym.PneumaticPositionVectorEnv` behind Stable-Baselines3's
  ``VecEnv`` interface, so SB3 trains on the batched env (one numpy step for all sub-envs) instead of a
  ``DummyVecEnv`` of single envs. Gymnasium's vector env resets with ``AutoresetMode.NEXT_STEP`` (the
  step after an episode ends returns the reset observation); SB3 expects the reset in the same step,
  with the last observation in ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
  set on time-limit ends. The adapter resets finished rows right away, so its trajectories equal a
  ``DummyVecEnv`` over single envs with the same seeds (``tests/test_rl.py`` checks it).
* `load_agent` turns a shipped checkpoint (``ppo``, ``sac``, ``td3``) or a checkpoint directory into a
  policy object with the harness protocol's ``predict``; it applies the saved observation normalisation
  itself. `LoadedAgent.from_model` makes the same policy from a live model and its ``VecNormalize``
  (``pneumatic_gym.studies.train_rl`` evaluates with it). Its deterministic actions run through
  `_TorchActor`: the torch modules SB3's ``predict`` runs, called directly (the same bits, at a fraction
  of the cost per call); a policy class it does not know goes through ``predict``.
* Residual agents (``meta.json``'s ``"residual": {"base": ID, "base_params": {...}, "scale": S}``): the
  action is ``clip(base(obs) + S * policy(obs), -1, 1)`` (`residual_action`), the base a hand-written
  controller of `controllers.registry` (`make_base`). In training `EpisodeBase` runs it batched inside
  the SB3 vector env, every sample, each episode from the controller's initial state; a loaded agent runs
  it on the observation the harness gives, with the harness's ``reset``/``forget``/``learning`` calls.
* Recurrent agents (``recurrent-ppo``, sb3-contrib's ``RecurrentPPO``): `LoadedAgent` keeps the LSTM
  state of every batch row and clears a row's state on its ``episode_start`` (through ``predict``).
* `rollout_iae` scores any policy on random steps (per-episode IAE, from `pneumatic_gym.evaluation.metrics`).

Stable-Baselines3 and PyTorch are optional: they are imported lazily, with an error naming the extra
``pip install "pneumatic-gym[rl]"``.
"""

from __future__ import annotations

import ast
import json
import pickle
import pickletools
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from controllers.handwritten import HAND_WRITTEN, make_hand_written, tuned_params
from pneumatic_gym.envs.core import DEFAULT_DT
from pneumatic_gym.envs.nonlinear import PneumaticPositionNonlinearVectorEnv
from pneumatic_gym.envs.vector import INFO_KEYS, PneumaticPositionVectorEnv
from pneumatic_gym.evaluation.metrics import iae
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.scenarios import Scenario
from pneumatic_gym.loads import LoadContext

__all__ = [
    "AGENT_IDS",
    "ALGOS",
    "EpisodeBase",
    "CHECKPOINT_DIR",
    "SB3_ALGOS",
    "ActionRepeater",
    "FrameStacker",
    "LoadedAgent",
    "PLANT_ENV_IDS",
    "SB3VecEnvAdapter",
    "check_checkpoint",
    "checkpoint_file",
    "algo_class",
    "algo_id",
    "import_sb3",
    "load_agent",
    "make_base",
    "make_sb3_vec_env",
    "meta_norm_obs",
    "residual_action",
    "residual_spec",
    "rollout_iae",
    "vecnormalize_stats",
]

ALGOS = ("ppo", "sac", "td3", "recurrent-ppo")
"""Algorithms ``pneumatic_gym.studies.train_rl`` trains (lowercase, as in the benchmark's results);
``recurrent-ppo`` is sb3-contrib's ``RecurrentPPO`` (an LSTM policy)."""

AGENT_IDS = ("ppo", "sac", "td3", "ppo-nl", "sac-nl", "td3-nl", "ppo-res", "ppo-res-nl",
             "recurrent-ppo-res", "recurrent-ppo-res-nl", "ppo-spring-res", "ppo-spring-res-nl")  # fmt: skip
"""Ids of the shipped checkpoints: ``<algo>`` trained on the linear plant (``PneumaticPosition-v0``),
``<algo>-nl`` on the nonlinear one (``PneumaticPositionNonlinear-v0``); ``ppo-res[-nl]`` residual PPO
on the tuned ``fuzzy-pd``; ``recurrent-ppo-res[-nl]`` the same with an LSTM policy (memory);
``ppo-spring-res[-nl]`` residual PPO observing the load's spring constant (a reference that knows the
load, beside the oracle and the MPC)."""

PLANT_ENV_IDS = {"linear": "PneumaticPosition-v0", "nonlinear": "PneumaticPositionNonlinear-v0"}
"""The registered env of each plant (training runs record theirs in meta.json's ``env_id``)."""

_VECTOR_ENVS = {"linear": PneumaticPositionVectorEnv, "nonlinear": PneumaticPositionNonlinearVectorEnv}

SB3_ALGOS = ("ppo", "sac", "td3", "a2c", "ddpg", "recurrent-ppo")
"""Stable-Baselines3 (and sb3-contrib's ``recurrent-ppo``) algorithms whose checkpoints `load_agent`
loads (a user's own models)."""

_CONTRIB_ALGOS = {"recurrent-ppo": "RecurrentPPO"}
"""sb3-contrib algorithms: id -> class name."""

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
"""Where the shipped agents live: ``CHECKPOINT_DIR / <algo> / {model.zip, vecnormalize.pkl, meta.json}``."""

MODEL_FILE = "model.zip"
VECNORM_FILE = "vecnormalize.pkl"
META_FILE = "meta.json"

_INSTALL_HINT = 'pip install "pneumatic-gym[rl]"'


def import_sb3() -> Any:
    """Import and return the ``stable_baselines3`` module, or fail with the extra to install."""
    try:
        import stable_baselines3
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            f"the RL baselines need Stable-Baselines3 and PyTorch: {_INSTALL_HINT} ({exc})"
        ) from exc
    return stable_baselines3


def algo_class(algo: str) -> Any:
    sb3 = import_sb3()
    name = algo.lower()
    if name not in SB3_ALGOS:
        raise ValueError(f"algo must be one of {', '.join(SB3_ALGOS)}, got {algo!r}")
    if name in _CONTRIB_ALGOS:
        try:
            import sb3_contrib
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise ImportError(f"{name} needs sb3-contrib: {_INSTALL_HINT} ({exc})") from exc
        return getattr(sb3_contrib, _CONTRIB_ALGOS[name])
    return getattr(sb3, name.upper())


def algo_id(model: Any) -> str:
    """The algorithm id (one of `SB3_ALGOS`) of a live model: ``"ppo"``, ``"recurrent-ppo"``, ..."""
    name = type(model).__name__
    for algo, cls_name in _CONTRIB_ALGOS.items():
        if name == cls_name:
            return algo
    return name.lower()


# ------------------------------------------------------------------------------------------------
# residual agents: a hand-written base plus a learned correction
# ------------------------------------------------------------------------------------------------
def residual_action(base: np.ndarray, correction: np.ndarray, scale: float) -> np.ndarray:
    """The action of a residual agent: ``clip(base + scale * correction, -1, 1)``, float32.

    Parameters
    ----------
    base : numpy.ndarray
        The hand-written controller's action, shape ``(N, 1)`` (or any shape ``correction`` has).
    correction : numpy.ndarray
        The policy's action in ``[-1, 1]``, the same shape.
    scale : float
        ``S``: the largest correction, in units of full valve voltage.

    Returns
    -------
    numpy.ndarray
        float32, in ``[-1, 1]``; with ``scale`` 0 exactly ``base`` (clipped).

    Examples
    --------
    >>> import numpy as np
    >>> residual_action(np.array([[0.5], [0.9]]), np.array([[1.0], [1.0]]), 0.2)
    array([[0.7],
           [1. ]], dtype=float32)
    """
    base32 = np.asarray(base, dtype=np.float32)
    corr32 = np.asarray(correction, dtype=np.float32).reshape(base32.shape)
    return np.clip(base32 + np.float32(scale) * corr32, -1.0, 1.0).astype(np.float32)


def residual_spec(base_id: str, scale: float, plant: str = "linear") -> dict[str, Any]:
    """``{"base": ID, "base_params": {...}, "scale": S}``: a residual agent's base with ``plant``'s tuned
    parameters (`controllers.registry.tuned_params`), as ``meta.json`` records it.

    Raises
    ------
    ValueError
        ``base_id`` is not a hand-written controller id, or ``scale`` is negative or not finite.
    """
    if base_id not in HAND_WRITTEN:
        raise ValueError(f"residual base must be a hand-written controller ({', '.join(HAND_WRITTEN)}), "
                         f"got {base_id!r}")  # fmt: skip
    scale = float(scale)
    if not (np.isfinite(scale) and scale >= 0.0):
        raise ValueError(f"residual scale must be a finite number >= 0, got {scale!r}")
    params = {} if base_id == "anfc-pretrained" else tuned_params(plant).get(base_id, {})
    return {"base": base_id, "base_params": dict(params), "scale": scale}


def make_base(spec: dict[str, Any]) -> Any:
    """A fresh hand-written controller from a residual spec (`residual_spec`): its constructor defaults
    with ``base_params`` on top (the tuned set the spec recorded), as `controllers.registry.make_controller`
    builds it.

    Raises
    ------
    ValueError
        A spec without ``base``/``scale``, or a ``base`` that is not a hand-written id.
    """
    if not isinstance(spec, dict) or "base" not in spec or "scale" not in spec:
        raise ValueError(f"a residual spec needs 'base', 'base_params' and 'scale', got {spec!r}")
    base_id = spec["base"]
    if base_id not in HAND_WRITTEN:
        raise ValueError(f"residual base must be one of {', '.join(HAND_WRITTEN)}, got {base_id!r}")
    params = dict(spec.get("base_params") or {})
    return make_hand_written(base_id, tuned=False, overrides={base_id: params} if params else None)


class EpisodeBase:
    """A hand-written controller run batched over ``num_envs`` training rows, each episode from its start.

    ``__call__(obs, episode_start)`` gives the controller's action ``(N, 1)`` for the rows' observations;
    rows marked in ``episode_start`` first get back the state and parameters of a fresh controller (what
    an adaptive controller learned in the row's last episode is forgotten, as the harness's
    learn-from-scratch scenarios start it) and then the controller's own ``episode_start`` (its episode
    memory cleared). The per-row state is found as the array attributes whose first dimension follows
    the number of rows (a fresh controller reset to ``num_envs`` and to ``num_envs + 1`` rows).

    Parameters
    ----------
    spec : dict
        A residual spec (`residual_spec`): the base id and its parameters.
    num_envs : int
        Number of rows (sub-envs).
    """

    def __init__(self, spec: dict[str, Any], num_envs: int) -> None:
        from pneumatic_gym.evaluation.protocol import reset_policy

        self.spec = dict(spec)
        self.num_envs = int(num_envs)
        self.controller = make_base(spec)
        reset_policy(self.controller, self.num_envs)
        probe = make_base(spec)
        reset_policy(probe, self.num_envs + 1)
        self._initial: dict[str, np.ndarray] = {}
        for name, value in vars(self.controller).items():
            other = getattr(probe, name, None)
            per_row = isinstance(value, np.ndarray) and value.shape[:1] == (self.num_envs,)
            if per_row and isinstance(other, np.ndarray) and other.shape[:1] == (self.num_envs + 1,):
                self._initial[name] = value.copy()

    def __call__(self, obs: np.ndarray, episode_start: np.ndarray | None) -> np.ndarray:
        """The base action ``(num_envs, 1)`` float32 for ``obs`` ``(num_envs, d)``."""
        start = np.zeros(self.num_envs, dtype=bool) if episode_start is None else (
            np.asarray(episode_start, dtype=bool).reshape(-1))  # fmt: skip
        if start.any():
            for name, initial in self._initial.items():
                getattr(self.controller, name)[start] = initial[start]
        action, _ = self.controller.predict(obs, episode_start=start, deterministic=True)
        return np.asarray(action, dtype=np.float32).reshape(self.num_envs, 1)


# ------------------------------------------------------------------------------------------------
# the VecEnv adapter
# ------------------------------------------------------------------------------------------------
def _vec_env_base() -> type:
    import_sb3()
    from stable_baselines3.common.vec_env import VecEnv

    return VecEnv


def make_sb3_vec_env(
    num_envs: int = 1,
    max_episode_steps: int | None = 2000,
    seed: int | None = None,
    info_keys: Sequence[str] | None = None,
    action_repeat: int = 1,
    plant: str = "linear",
    residual: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> Any:
    """An `SB3VecEnvAdapter` over a new `PneumaticPositionVectorEnv` (env kwargs as the single env's).

    ``plant`` ``"nonlinear"`` makes it over `PneumaticPositionNonlinearVectorEnv` instead.
    ``residual`` (a `residual_spec`) makes the actions corrections of that hand-written base: the env
    applies ``residual_action(base(obs), action, scale)`` at every native step (`EpisodeBase`).

    ``seed`` (optional) seeds sub-env ``i`` with ``seed + i`` at the first reset, as SB3 does.
    ``info_keys`` selects the native ``info`` keys copied into SB3's per-env info dicts (default all;
    ``()`` for training, where SB3 needs only ``terminal_observation`` and ``TimeLimit.truncated``).
    ``action_repeat`` k holds each action for k native steps (decisions at 200 / k Hz).
    """
    if plant not in _VECTOR_ENVS:
        raise ValueError(f"plant must be one of {', '.join(map(repr, _VECTOR_ENVS))}, got {plant!r}")
    venv = _VECTOR_ENVS[plant](num_envs=num_envs, max_episode_steps=max_episode_steps,
                               autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)  # fmt: skip
    adapter = SB3VecEnvAdapter(venv, info_keys=info_keys, action_repeat=action_repeat)
    if residual is not None:
        adapter.set_residual(EpisodeBase(residual, num_envs), float(residual["scale"]))
    if seed is not None:
        adapter.seed(seed)
    return adapter


class _AdapterMixin:
    """The adapter's methods; mixed with SB3's ``VecEnv`` at first use (SB3 is imported lazily)."""

    venv: PneumaticPositionVectorEnv
    num_envs: int
    _seeds: list[int | None]
    _options: list[dict[str, Any]]

    def _adapter_init(
        self, venv: PneumaticPositionVectorEnv, info_keys: Sequence[str] | None, action_repeat: int = 1
    ) -> None:
        self.venv = venv
        if venv.metadata["autoreset_mode"] is not AutoresetMode.SAME_STEP:
            raise ValueError(
                "SB3VecEnvAdapter needs a PneumaticPositionVectorEnv made with "
                "autoreset_mode=AutoresetMode.SAME_STEP (SB3 resets in the step that ends an episode)"
            )
        if isinstance(action_repeat, bool) or int(action_repeat) != action_repeat or action_repeat < 1:
            raise ValueError(f"action_repeat must be a positive integer, got {action_repeat!r}")
        self.action_repeat = int(action_repeat)
        self._actions: np.ndarray | None = None
        keys = INFO_KEYS
        if info_keys is not None:
            unknown = sorted(set(info_keys) - set(keys))
            if unknown:
                raise ValueError(f"unknown info keys {unknown}; the native env gives {list(keys)}")
            keys = tuple(info_keys)
        self._keys = keys
        self._base: EpisodeBase | None = None
        self._scale = 0.0
        self._base_action: np.ndarray | None = None

    def set_residual(self, base: EpisodeBase, scale: float) -> None:
        """Make the actions corrections of ``base``: each native step applies
        ``residual_action(base(obs), action, scale)``, the base run on every step's observation (also
        inside an ``action_repeat``), each row's episode starting it afresh. Takes effect at ``reset``."""
        if base.num_envs != self.num_envs:
            raise ValueError(f"residual base has {base.num_envs} rows, the env {self.num_envs}")
        self._base, self._scale, self._base_action = base, float(scale), None

    # -- VecEnv API ------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every sub-env (seeds and options set by ``seed``/``set_options`` apply once)."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options and self._options[0] else None
        obs, info = self.venv.reset(seed=seeds, options=options)
        if self._base is not None:
            self._base_action = self._base(obs, np.ones(self.num_envs, dtype=bool))
        self.reset_infos = self._split_info(info)
        self._reset_seeds()  # type: ignore[attr-defined]
        self._reset_options()  # type: ignore[attr-defined]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions (shape ``(N, 1)`` or ``(N,)``)."""
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step all sub-envs; finished rows are reset in the same step (SB3's convention).

        With ``action_repeat`` k > 1 the action is held for k native steps and the rewards are summed;
        a row whose episode ends inside the k steps reports that end (its reward sum stops there) and
        starts its new episode at once, which then runs the remaining sub-steps on the held action.
        """
        venv = self.venv
        n = self.num_envs
        total = np.zeros(n)
        dones = np.zeros(n, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        base = self._base
        if base is not None and self._base_action is None:
            raise RuntimeError("a residual env must be reset before its first step")
        for _ in range(self.action_repeat):
            applied = self._actions if base is None else residual_action(
                self._base_action, self._actions, self._scale)  # fmt: skip
            obs, rewards, terminated, truncated, info = venv.step(applied)
            total += np.where(dones, 0.0, rewards)
            ended = terminated | truncated
            if base is not None:  # the rows that ended have started their next episode (SAME_STEP)
                self._base_action = base(obs, ended)
            fresh = ended & ~dones
            if self._keys:
                split = self._split_info(info)
                for i in np.flatnonzero(~dones):
                    infos[i] = split[i]
            if ended.any():  # the native env (SAME_STEP) has already started these rows' next episode
                final_obs = info["final_obs"]
                if self._keys:  # SB3 reports the last step's info, as DummyVecEnv does
                    final = self._split_info(info["final_info"])
                    for i in np.flatnonzero(fresh):
                        infos[i] = final[i]
                for i in np.flatnonzero(fresh):
                    infos[i]["terminal_observation"] = final_obs[i]
                    infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            dones |= ended
        for i in range(n):
            infos[i].setdefault("TimeLimit.truncated", False)
        return obs, total.astype(np.float32), dones, infos

    def close(self) -> None:
        """Close the native env."""
        self.venv.close()

    def _split_info(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        if not self._keys:
            return [{} for _ in range(self.num_envs)]
        columns = {k: np.asarray(info[k]).tolist() for k in self._keys if k in info}
        return [{k: v[i] for k, v in columns.items()} for i in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """An attribute of the native env, once per selected index."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]  # type: ignore[attr-defined]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of the native env (shared by every sub-env)."""
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **kwargs: Any
    ) -> list[Any]:
        """Call a method of the native env once, reported for each selected index."""
        result = getattr(self.venv, method_name)(*method_args, **kwargs)
        return [result for _ in self._get_indices(indices)]  # type: ignore[attr-defined]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """The native env has no Gymnasium wrappers."""
        return [False for _ in self._get_indices(indices)]  # type: ignore[attr-defined]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """The native vector env does not render."""
        return [None] * self.num_envs


_ADAPTER_CLASS: type | None = None


def _adapter_class() -> type:
    global _ADAPTER_CLASS
    if _ADAPTER_CLASS is None:
        base = _vec_env_base()

        class SB3VecEnvAdapterImpl(_AdapterMixin, base):  # type: ignore[misc, valid-type]
            __doc__ = SB3VecEnvAdapter.__doc__

            def __init__(
                self,
                venv: PneumaticPositionVectorEnv,
                info_keys: Sequence[str] | None = None,
                action_repeat: int = 1,
            ) -> None:
                if not isinstance(venv, PneumaticPositionVectorEnv):
                    raise TypeError(f"venv must be a PneumaticPositionVectorEnv, got {type(venv).__name__}")
                self.venv = venv  # before VecEnv.__init__, which reads render_mode through get_attr
                base.__init__(self, venv.num_envs, venv.single_observation_space, venv.single_action_space)
                self._adapter_init(venv, info_keys, action_repeat)

        SB3VecEnvAdapterImpl.__name__ = SB3VecEnvAdapterImpl.__qualname__ = "SB3VecEnvAdapter"
        _ADAPTER_CLASS = SB3VecEnvAdapterImpl
    return _ADAPTER_CLASS


class SB3VecEnvAdapter:
    """SB3 ``VecEnv`` over a `PneumaticPositionVectorEnv` (an instance is an SB3 ``VecEnv`` subclass).

    ``SB3VecEnvAdapter(venv)`` returns an object of a class built at first use from SB3's ``VecEnv``
    (so this module imports without SB3). Rows whose episode ends are reset in the same ``step_wait``:
    ``infos[i]["terminal_observation"]`` holds the last observation, ``infos[i]["TimeLimit.truncated"]``
    marks time-limit ends, and the returned observation is the new episode's first. ``info`` keys of the
    native env (``time``, ``position``, ``setpoint``, ...) are split per sub-env (``info_keys`` selects
    them; ``()`` skips the copy, which is a third of the adapter's cost at 16 envs).
    """

    def __new__(
        cls, venv: PneumaticPositionVectorEnv, info_keys: Sequence[str] | None = None, action_repeat: int = 1
    ) -> Any:
        return _adapter_class()(venv, info_keys, action_repeat)


# ------------------------------------------------------------------------------------------------
# loaded agents
# ------------------------------------------------------------------------------------------------
def _resolve_checkpoint(algo_id_or_path: str | Path) -> tuple[Path, Path]:
    """(directory, model file) of an algo id, a checkpoint directory or a model zip."""
    key = str(algo_id_or_path)
    if key.lower() in AGENT_IDS and not Path(key).exists():
        directory = CHECKPOINT_DIR / key.lower()
        model = directory / MODEL_FILE
    else:
        path = Path(key)
        if path.is_dir():
            directory, model = path, path / MODEL_FILE
        else:
            directory, model = path.parent, path
    if not model.is_file():
        raise FileNotFoundError(
            f"no RL checkpoint at {model} (train one with `pneumatic-gym train`)"
        )
    return directory, model


def _read_meta(directory: Path) -> dict[str, Any]:
    path = directory / META_FILE
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"corrupt checkpoint metadata {path}: {exc}") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"corrupt checkpoint metadata {path}: expected a JSON object")
    return meta


def _algo_of_zip(model: Path, meta: dict[str, Any], directory: Path) -> str:
    """The algorithm of a model zip: from ``meta.json``, the shipped folder's name, else the zip itself.

    In the zip, SAC and TD3 are told by their policy classes; DDPG saves TD3's policy (and predicts as
    TD3 does: one deterministic actor), PPO and A2C share ``ActorCriticPolicy`` (PPO's data holds a
    ``clip_range``, A2C's does not); where two algorithms share a policy class their deterministic
    predictions are the same.
    """
    algo = str(meta.get("algo", "")).lower()
    if algo in SB3_ALGOS:
        return algo
    if directory.resolve().parent == CHECKPOINT_DIR.resolve() and directory.name.lower() in AGENT_IDS:
        name = directory.name.lower().removesuffix("-nl")
        if name in SB3_ALGOS:
            return name
    try:
        with zipfile.ZipFile(model) as zf:
            data = zf.read("data").decode("utf-8", "replace")
    except (zipfile.BadZipFile, KeyError, OSError) as exc:
        raise ValueError(f"corrupt RL checkpoint {model}: not an SB3 model zip ({exc})") from exc
    if "sb3_contrib.common.recurrent" in data:
        return "recurrent-ppo"
    for name in ("sac", "td3"):
        if f"stable_baselines3.{name}." in data:
            return name
    if "ActorCriticPolicy" in data:  # PPO's and A2C's policy lives in stable_baselines3.common.policies
        try:
            keys = json.loads(data)
        except ValueError:
            keys = {}
        return "ppo" if "clip_range" in keys or not keys else "a2c"
    raise ValueError(
        f"cannot tell the algorithm of {model}: pass it (--policy-algo, algo=) or give meta.json an 'algo'"
    )


def meta_norm_obs(meta: dict[str, Any]) -> bool | None:
    """Whether a checkpoint was trained on normalised observations, by its ``meta.json``; None if unknown.

    The top-level ``norm_obs`` entry where present; else (folders written before it) the string
    ``hyperparams.normalize`` (``"{'norm_obs': True, 'norm_reward': True}"``, ``"True"``, ...), read with
    `ast.literal_eval` (``VecNormalize`` normalises observations unless ``norm_obs`` is False).
    """
    if isinstance(meta.get("norm_obs"), bool):
        return meta["norm_obs"]
    hp = meta.get("hyperparams")
    if not isinstance(hp, dict) or "normalize" not in hp:
        return None
    value = hp["normalize"]
    if isinstance(value, str):
        try:
            value = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            value = value.strip().lower() == "true"
    if isinstance(value, dict):
        return bool(value.get("norm_obs", True))
    return bool(value)


def _norm_file(
    directory: Path, model: Path, meta: dict[str, Any], vecnormalize: str | Path | None = None
) -> Path:
    """The observation-normalisation file of a checkpoint (it need not exist): ``vecnormalize`` where
    given (it must exist), else ``<model stem>_vecnormalize.pkl`` beside the zip, else the folder's
    ``meta.json`` ``vecnormalize`` entry or ``vecnormalize.pkl``; raises ``FileNotFoundError`` where
    that is missing and ``meta.json`` says the agent was trained on normalised observations."""
    if vecnormalize is not None:
        norm_path = Path(vecnormalize)
        if not norm_path.is_file():
            raise FileNotFoundError(f"observation-normalisation file {norm_path} does not exist")
        return norm_path
    stem_norm = model.with_name(model.stem + "_" + VECNORM_FILE)
    norm_path = stem_norm if stem_norm.is_file() else directory / meta.get("vecnormalize", VECNORM_FILE)
    if not norm_path.is_file() and meta_norm_obs(meta):
        raise FileNotFoundError(
            f"{norm_path} is missing: {directory / META_FILE} says the agent was trained on normalised "
            f"observations (norm_obs), and without its statistics it would see raw ones"
        )
    return norm_path


def load_vecnormalize_stats(path: Path) -> dict[str, Any]:
    """Observation normalisation saved by SB3's ``VecNormalize.save`` (a pickle): mean, var, clip, eps.

    Only load pickles you trust (pickle can run code); the shipped ones are produced by
    ``pneumatic_gym.studies.train_rl``.
    """
    import_sb3()  # the pickle references SB3 classes
    try:
        with open(path, "rb") as fh:
            vn = pickle.load(fh)  # noqa: S301 - trusted checkpoint files
        stats = vecnormalize_stats(vn)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a corrupt file
        raise ValueError(f"corrupt observation-normalisation file {path}: {exc!r}") from exc
    return stats


def vecnormalize_stats(vecnorm: Any) -> dict[str, Any]:
    """Observation normalisation of an SB3 ``VecNormalize`` (live or unpickled): mean, var, clip, eps.

    The arrays are copies: later updates of ``vecnorm``'s running statistics do not reach them.
    """
    return {
        "norm_obs": bool(vecnorm.norm_obs),
        "mean": np.array(vecnorm.obs_rms.mean, dtype=np.float64),
        "var": np.array(vecnorm.obs_rms.var, dtype=np.float64),
        "clip_obs": float(vecnorm.clip_obs),
        "epsilon": float(vecnorm.epsilon),
    }


class FrameStacker:
    """The last ``n_stack`` observations of each row side by side, oldest first (SB3's ``VecFrameStack``).

    At an episode start the row's history is zeros with the new observation in the last slot, as
    ``VecFrameStack`` does at reset. ``reset()`` clears every row.
    """

    def __init__(self, n_stack: int) -> None:
        if int(n_stack) < 1:
            raise ValueError(f"n_stack must be a positive integer, got {n_stack!r}")
        self.n_stack = int(n_stack)
        self._buf: np.ndarray | None = None

    def reset(self) -> None:
        """Forget every row's history."""
        self._buf = None

    def __call__(self, obs: np.ndarray, episode_start: np.ndarray | None = None) -> np.ndarray:
        """Stack ``obs`` of shape ``(N, d)`` onto each row's history; returns ``(N, n_stack d)``."""
        n, d = obs.shape
        if self.n_stack == 1:
            return obs
        if self._buf is None or self._buf.shape != (n, self.n_stack * d):
            self._buf = np.zeros((n, self.n_stack * d), dtype=obs.dtype)
        elif episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(-1)
            if start.any():
                self._buf[start] = 0.0
        buf = self._buf
        buf[:, :-d] = buf[:, d:].copy()
        buf[:, -d:] = obs
        return buf.copy()


class ActionRepeater:
    """Hold each row's action for ``k`` calls (an agent trained with ``action_repeat`` k decides every
    k-th sample of its episode); ``episode_start`` or ``reset()`` makes a row decide at once."""

    def __init__(self, k: int) -> None:
        if int(k) < 1:
            raise ValueError(f"action_repeat must be a positive integer, got {k!r}")
        self.k = int(k)
        self._held: np.ndarray | None = None
        self._count = np.zeros(0, dtype=np.int64)

    def reset(self) -> None:
        """Every row decides at its next call."""
        self._held = None

    def __call__(self, n: int, episode_start: np.ndarray | None, decide: Any) -> np.ndarray:
        """Actions ``(n, 1)``; ``decide()`` gives fresh actions for all rows when some row needs one."""
        if self.k == 1:
            return decide()
        if self._held is None or self._held.shape[0] != n:
            self._held = np.zeros((n, 1), dtype=np.float32)
            self._count = np.zeros(n, dtype=np.int64)
        elif episode_start is not None:
            self._count[np.asarray(episode_start, dtype=bool).reshape(-1)] = 0
        rows = self._count % self.k == 0
        if rows.any():
            self._held[rows] = decide()[rows]
        self._count += 1
        return self._held.copy()


class _TorchActor:
    """The deterministic action of an SB3 policy, from the torch modules its ``predict`` runs.

    ``model.predict(obs, deterministic=True)`` converts the observation to a tensor, runs the policy's
    modules under ``torch.no_grad()`` and post-processes the action in numpy, at about 0.25 ms a call of
    which the network is a small part. This calls the same modules, in the same order, on a float32
    input tensor reused from call to call (feed-forward networks of known layers on their detached
    parameters, which builds no graph; anything else under ``torch.inference_mode()``), then does the same
    post-processing (``unscale_action`` for squashed policies, else clipping to the action space): the
    same bits as ``predict`` for the same batch (``tests/test_rl.py`` checks 10,000 observations of each
    shipped agent). The modules per policy class (exact classes: a subclass may run other modules):

    * ``ActorCriticPolicy`` (PPO, A2C) with a diagonal Gaussian, or with gSDE unsquashed (its
      deterministic action is the same mean): ``pi_features_extractor``, ``mlp_extractor.forward_actor``,
      ``action_net`` (the Gaussian's mean is the deterministic action);
    * SAC's ``SACPolicy`` without gSDE: the actor's ``features_extractor``, ``latent_pi``, ``mu``, then
      ``tanh`` (the squashed Gaussian's mode);
    * TD3's ``TD3Policy`` (TD3, DDPG): the actor's ``features_extractor`` and ``mu``.

    Each with a ``FlattenExtractor`` on a ``Box`` observation and a ``Box`` action space.
    `from_model` gives None for anything else (another policy class, a custom features extractor,
    SAC with gSDE, a squashed gSDE; RecurrentPPO has its own, `_TorchRecurrentActor`), which
    `LoadedAgent` then runs through ``predict``. To support another class, add a branch to `_stages`
    returning its modules in ``predict``'s order.

    Parameters
    ----------
    policy : stable_baselines3.common.policies.BasePolicy
        The model's policy (``model.policy``); its modules are used, not copied, so a live model that
        keeps training acts with its current weights.
    stages : sequence of callable
        Tensor to tensor, applied in order to the float32 input.
    """

    def __init__(self, policy: Any, stages: Sequence[Any]) -> None:
        import torch

        self._torch = torch
        self.policy = policy
        self.stages = tuple(stages)
        self._ops = tuple(op for stage in self.stages for op in _ops(stage, torch))
        # every op a function of its input and detached tensors: no graph is built without a context
        self._graph_free = bool(self._ops) and all(
            op is torch.tanh or op is torch.relu or getattr(op, "graph_free", False) for op in self._ops)
        self.squash = bool(policy.squash_output)
        self.low, self.high = policy.action_space.low, policy.action_space.high
        self._zero_bound = bool(np.any(self.low == 0) or np.any(self.high == 0))
        self.action_shape = tuple(policy.action_space.shape)
        self.obs_shape = tuple(policy.observation_space.shape)
        self._inputs: dict[int, tuple[Any, np.ndarray]] = {}  # batch size -> (tensor, its numpy view)

    @classmethod
    def from_model(cls, model: Any) -> _TorchActor | None:
        """The fast path of an SB3 model, or None where its policy class is not one it knows."""
        policy = getattr(model, "policy", None)
        try:
            stages = _stages(policy)
        except ImportError:  # pragma: no cover - SB3 without torch cannot have loaded a model
            return None
        return None if stages is None else cls(policy, stages)

    def _slot(self, shape: tuple[int, ...]) -> tuple[Any, np.ndarray]:
        """The float32 input tensor kept for ``shape`` and its numpy view (the same memory)."""
        slot = self._inputs.get(shape)
        if slot is None:
            tensor = self._torch.zeros(shape, dtype=self._torch.float32)
            slot = self._inputs[shape] = (tensor, tensor.numpy())
        return slot

    def _tensor(self, net_in: np.ndarray, shape: tuple[int, ...] | None = None) -> Any:
        """``net_in`` copied into the float32 tensor kept for its batch size (and shape)."""
        shape = (int(net_in.shape[0]), *self.obs_shape) if shape is None else shape
        tensor, view = self._slot(shape)
        np.copyto(view, np.reshape(net_in, view.shape))
        if self.policy.training:  # predict puts the policy in eval mode at every call
            self.policy.set_training_mode(False)
        return tensor

    def input_view(self, n: int) -> np.ndarray:
        """The float32 array ``(n, *obs_shape)`` that `run` reads: write a batch of network inputs into it
        (``LoadedAgent.normalize(obs, out=view)``) to skip `__call__`'s copy."""
        return self._slot((int(n), *self.obs_shape))[1]

    def _actions(self, out: Any, in_place: bool = False) -> np.ndarray:
        """``predict``'s post-processing of the network's output tensor (unscale or clip); ``in_place``
        clips the output's own memory (a tensor the ops just made, used by nothing else)."""
        actions = out.numpy().reshape((-1, *self.action_shape))
        if self.squash:
            return self.policy.unscale_action(actions)
        dest = actions if in_place else None
        if self._zero_bound:
            return np.clip(actions, self.low, self.high, out=dest)
        return _clip(actions, self.low, self.high, out=dest)

    def run(self, n: int) -> np.ndarray:
        """Actions ``(n, *action_shape)`` for the inputs written into ``input_view(n)``, as ``predict``."""
        out = self._slot((int(n), *self.obs_shape))[0]
        if self.policy.training:  # predict puts the policy in eval mode at every call
            self.policy.set_training_mode(False)
        if self._graph_free:
            for op in self._ops:
                out = op(out)
            return self._actions(out, in_place=True)
        with self._torch.inference_mode():
            for op in self._ops:
                out = op(out)
            return self._actions(out)

    def __call__(self, net_in: np.ndarray) -> np.ndarray:
        """Actions ``(N, *action_shape)`` for float32 network inputs ``(N, *obs_shape)``, as ``predict``."""
        n = int(net_in.shape[0])
        np.copyto(self.input_view(n), np.reshape(net_in, (n, *self.obs_shape)))
        return self.run(n)


class _TorchRecurrentActor(_TorchActor):
    """The deterministic action of sb3-contrib's ``RecurrentActorCriticPolicy``, as `_TorchActor` does
    for the feed-forward policies.

    ``RecurrentPPO.predict`` converts the observation, the LSTM state (numpy, both float32 values) and
    the episode starts to tensors, runs the policy's ``_process_sequence`` over ``lstm_actor``, then
    ``mlp_extractor.forward_actor`` and ``action_net`` (the mode of the Gaussian, or of an unsquashed
    gSDE), and converts the state back to numpy. This runs the same ``_process_sequence`` (so the same
    reset of a row's state at its episode start) and modules on reused input tensors, and keeps the state
    as the tensors ``_process_sequence`` returns (the same float32 values): the same bits as ``predict``
    (``tests/test_rl.py``). The state of a new batch is zeros, as ``predict`` starts it. A call where no
    row starts runs the branch ``_process_sequence`` takes then (one ``lstm_actor`` call on the
    ``(1, N, d)`` sequence) without its checks on tensors (about 40 us of a 350 us call here).
    """

    def __init__(self, policy: Any, stages: Sequence[Any]) -> None:
        super().__init__(policy, stages)
        self._hidden_shape = tuple(policy.lstm_hidden_state_shape)
        self._features = tuple(_ops(policy.pi_features_extractor, self._torch))  # () for a flat Box

    @classmethod
    def from_model(cls, model: Any) -> _TorchRecurrentActor | None:
        """The fast path of a ``RecurrentPPO`` model, or None where its policy is not one it knows."""
        policy = getattr(model, "policy", None)
        try:
            stages = _recurrent_stages(policy)
        except ImportError:  # pragma: no cover - sb3-contrib missing: no recurrent model was loaded
            return None
        return None if stages is None else cls(policy, stages)

    def __call__(self, net_in: np.ndarray, state: Any, episode_start: np.ndarray) -> tuple[np.ndarray, Any]:  # type: ignore[override]
        """Actions ``(N, *action_shape)`` and the new LSTM state for inputs ``(N, *obs_shape)``, the
        previous state (None: zeros) and each row's episode start, as ``predict``."""
        torch = self._torch
        n = int(net_in.shape[0])
        tensor = self._tensor(net_in)
        starts = self._tensor(np.asarray(episode_start, dtype=np.float32), (n,))
        if state is None:
            layers, _, size = self._hidden_shape
            zeros = torch.zeros((layers, n, size), dtype=torch.float32)
            state = (zeros, zeros)
        lstm = self.policy.lstm_actor
        with torch.inference_mode():
            features = tensor
            for op in self._features:
                features = op(features)
            if np.any(episode_start):
                out, state = self.policy._process_sequence(features, state, starts, lstm)
            else:  # what _process_sequence runs when no row starts: one LSTM step of every row
                out, state = lstm(features.reshape((n, 1, lstm.input_size)).swapaxes(0, 1), state)
                out = torch.flatten(out.transpose(0, 1), start_dim=0, end_dim=1)
            for op in self._ops:
                out = op(out)
            return self._actions(out), state


def _clip(x: np.ndarray, low: Any, high: Any, out: np.ndarray | None = None) -> np.ndarray:
    """``np.clip(x, low, high)``, without its per-call overhead on the tiny arrays of one step.

    ``np.maximum`` then ``np.minimum``: the same values as ``np.clip`` (NaN stays NaN in both) for
    nonzero bounds (a bound of 0 could give -0.0 where ``np.clip`` gives 0.0: callers with such bounds
    use ``np.clip``).
    """
    out = np.maximum(x, low, out=out)
    return np.minimum(out, high, out=out)


def _ops(stage: Any, torch: Any) -> list[Any]:
    """A module as the tensor functions its ``forward`` calls, to skip ``Module.__call__`` (a few
    microseconds a module, most of a small network's time).

    ``Sequential`` unrolls into its children; ``Linear`` is ``torch.nn.functional.linear`` with the
    module's own weight and bias (what ``Linear.forward`` calls; the live parameters, detached at each
    call so that no graph is built, and a model that keeps training is seen as it is); ``Tanh`` and
    ``ReLU`` are ``torch.tanh`` and ``torch.relu``
    (what their ``forward`` calls); SB3's ``FlattenExtractor`` over a flat observation is the identity
    (``flatten(1, -1)`` of an ``(N, d)`` tensor). Any other module, and any other callable, is called
    as it is.
    """
    from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor

    nn = torch.nn
    kind = type(stage)
    if kind is nn.Sequential:
        return [op for child in stage for op in _ops(child, torch)]
    if kind is nn.Linear:
        # the parameters detached at each call (the live tensors, whatever training or
        # ``load_from_vector``'s ``param.data = ...`` did to them): no autograd graph is built, so the
        # call needs no ``inference_mode`` context (about 10 us a call; a detach costs well under 1 us)
        weight, bias = stage.weight, stage.bias

        if bias is None:
            def linear(x: Any) -> Any:
                return torch.nn.functional.linear(x, weight.detach())
        else:
            def linear(x: Any) -> Any:
                return torch.nn.functional.linear(x, weight.detach(), bias.detach())

        linear.graph_free = True  # type: ignore[attr-defined]
        return [linear]
    if kind is nn.Tanh:
        return [torch.tanh]
    if kind is nn.ReLU and not stage.inplace:
        return [torch.relu]
    if kind is FlattenExtractor and type(stage.flatten) is nn.Flatten and (
        stage.flatten.start_dim, stage.flatten.end_dim, len(stage._observation_space.shape)
    ) == (1, -1, 1):
        return []
    owner = getattr(stage, "__self__", None)
    if type(owner) is MlpExtractor and getattr(stage, "__func__", None) is MlpExtractor.forward_actor:
        return _ops(owner.policy_net, torch)  # forward_actor is policy_net(features)
    return [stage]


def _stages(policy: Any) -> list[Any] | None:
    """The modules ``policy.predict(obs, deterministic=True)`` runs, in order; None for a class not known."""
    from gymnasium import spaces
    from stable_baselines3.common import distributions
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor
    from stable_baselines3.sac.policies import Actor as SACActor
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import Actor as TD3Actor
    from stable_baselines3.td3.policies import TD3Policy

    if policy is None or not isinstance(getattr(policy, "observation_space", None), spaces.Box):
        return None
    if not isinstance(getattr(policy, "action_space", None), spaces.Box):
        return None
    kind = type(policy)
    if kind is ActorCriticPolicy:
        if (_gaussian_mode_is_mean(policy) and type(policy.mlp_extractor) is MlpExtractor
                and type(policy.pi_features_extractor) is FlattenExtractor):  # fmt: skip
            return [policy.pi_features_extractor, policy.mlp_extractor.forward_actor, policy.action_net]
        return None
    if kind is SACPolicy:
        actor = policy.actor
        if (type(actor) is SACActor and not actor.use_sde
                and type(actor.features_extractor) is FlattenExtractor
                and type(actor.action_dist) is distributions.SquashedDiagGaussianDistribution):  # fmt: skip
            import torch

            return [actor.features_extractor, actor.latent_pi, actor.mu, torch.tanh]
        return None
    if kind is TD3Policy:
        actor = policy.actor
        if type(actor) is TD3Actor and type(actor.features_extractor) is FlattenExtractor:
            return [actor.features_extractor, actor.mu]
        return None
    return None


def _gaussian_mode_is_mean(policy: Any) -> bool:
    """True when the deterministic action of an actor-critic policy is ``action_net``'s output: a
    diagonal Gaussian, or gSDE without squashing."""
    from stable_baselines3.common import distributions

    dist = policy.action_dist
    return type(dist) is distributions.DiagGaussianDistribution or (
        type(dist) is distributions.StateDependentNoiseDistribution and dist.bijector is None
        and not policy.squash_output)  # fmt: skip


def _recurrent_stages(policy: Any) -> list[Any] | None:
    """The modules after the actor's LSTM that ``RecurrentPPO.predict(obs, deterministic=True)`` runs;
    None for a policy it does not know (another class, a custom features extractor, a squashed output)."""
    from gymnasium import spaces
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor

    if type(policy) is not RecurrentActorCriticPolicy:
        return None
    if not (isinstance(policy.observation_space, spaces.Box) and isinstance(policy.action_space, spaces.Box)):
        return None
    if (_gaussian_mode_is_mean(policy) and type(policy.mlp_extractor) is MlpExtractor
            and type(policy.pi_features_extractor) is FlattenExtractor):  # fmt: skip
        return [policy.mlp_extractor.forward_actor, policy.action_net]
    return None


class LoadedAgent:
    """A trained SB3 agent as a harness policy: ``predict`` normalises observations as in training.

    Attributes
    ----------
    algo : str
        One of `SB3_ALGOS` (``"ppo"``, ``"sac"``, ``"td3"`` for the shipped agents).
    model : stable_baselines3 model
        The loaded SB3 model (device CPU).
    env_requirements : dict
        Env kwargs the agent was trained with that change the observation (empty for the shipped ones).
    meta : dict
        The checkpoint's ``meta.json`` (command, seed, wall time, timesteps, eval IAE), if present.
    residual : dict or None
        A residual agent's ``{"base": ID, "base_params": {...}, "scale": S}`` (meta.json's
        ``residual``): ``predict`` returns ``residual_action(base(obs), policy(obs), S)``, the base (``base``)
        run on the observation as given, on every call.
    base : policy or None
        The residual agent's hand-written base (`make_base`); ``reset``, ``forget`` and ``learning`` reach it
        as the harness would call them on the base alone.
    """

    batched = True
    """``predict`` takes ``(N, d)`` batches (the harness runs it over the native vector env)."""

    batch_exact = False
    """A row of a batch does not get the bits of the same observation alone: the float32 matrix product
    rounds differently with the batch size (one ulp in some actions), so the harness runs a few seeds one
    at a time, as they were always scored, and batches only many (`BATCH_THRESHOLD`)."""

    def __init__(self, algo: str, model: Any, obs_stats: dict[str, Any] | None, meta: dict[str, Any]) -> None:
        self.algo = algo
        self.model = model
        self.obs_stats = obs_stats
        self.meta = meta
        self.env_requirements: dict[str, Any] = dict(meta.get("env_requirements", {}) or {})
        self.residual: dict[str, Any] | None = dict(meta["residual"]) if meta.get("residual") else None
        self.base: Any = None if self.residual is None else make_base(self.residual)
        if self.base is not None:
            from pneumatic_gym.evaluation.protocol import env_requirements

            self.env_requirements = {**env_requirements(self.base), **self.env_requirements}
        self.recurrent = algo == "recurrent-ppo"
        self._lstm_state: Any = None  # a recurrent agent's (h, c), one column per batch row (tensors
        # from the fast path, numpy arrays from predict)
        self.frame_stack = int(meta.get("frame_stack", 1) or 1)
        self._stacker = FrameStacker(self.frame_stack)
        # trained with decisions every `action_repeat` samples; deployed every `deploy_action_repeat`
        # samples if the checkpoint says so (deciding more often than in training: less hold delay)
        self.train_action_repeat = int(meta.get("action_repeat", 1) or 1)
        self.action_repeat = int(meta.get("deploy_action_repeat", self.train_action_repeat) or 1)
        self._repeater = ActionRepeater(self.action_repeat)
        total = int(np.prod(model.observation_space.shape))
        if total % self.frame_stack:
            raise ValueError(f"model input size {total} is not a multiple of frame_stack {self.frame_stack}")
        self._dim = total // self.frame_stack
        # the fast path of `predict` (None: a policy class it does not know, run through model.predict)
        self._actor: Any = (_TorchRecurrentActor if self.recurrent else _TorchActor).from_model(model)
        self._norm = None  # (mean, std, clip) of `normalize`, std = sqrt(var + eps) computed once
        if obs_stats is not None and obs_stats["norm_obs"]:
            self._norm = (np.asarray(obs_stats["mean"], dtype=np.float64),
                          np.sqrt(np.asarray(obs_stats["var"], dtype=np.float64) + obs_stats["epsilon"]),
                          float(obs_stats["clip_obs"]))  # fmt: skip

    @property
    def trained_on(self) -> dict[str, Any]:
        """The plant the agent was trained on, from its ``meta.json``: ``{"plant", "plant_params_file",
        "plant_params_sha256"}`` (``"linear"`` for a checkpoint that does not say; the file's name and
        content hash with ``train_rl --plant-params``, else None: the package's parameters)."""
        file = self.meta.get("plant_params_file")
        file = file if isinstance(file, dict) else {}
        return {"plant": str(self.meta.get("plant", "linear")), "plant_params_file": file.get("name"),
                "plant_params_sha256": file.get("sha256")}  # fmt: skip

    def __repr__(self) -> str:
        return f"LoadedAgent(algo={self.algo!r}, timesteps={self.meta.get('timesteps')})"

    @classmethod
    def from_model(
        cls,
        model: Any,
        vecnorm: Any = None,
        *,
        frame_stack: int = 1,
        action_repeat: int = 1,
        env_requirements: dict[str, Any] | None = None,
        residual: dict[str, Any] | None = None,
    ) -> LoadedAgent:
        """A live SB3 model and its ``VecNormalize`` (or None) as a policy, e.g. to evaluate during training.

        The agent acts as `load_agent` on the saved model and normalisation would: ``frame_stack`` and
        ``action_repeat`` are the training ones, ``env_requirements`` the observation options it was
        trained with, ``residual`` its residual spec (`residual_spec`; None for a plain agent). The
        normalisation statistics are copied now; the model is shared, not copied.
        """
        algo = algo_id(model)
        meta = {"algo": algo, "frame_stack": int(frame_stack), "action_repeat": int(action_repeat),
                "env_requirements": dict(env_requirements or {})}  # fmt: skip
        if residual is not None:
            meta["residual"] = dict(residual)
        stats = None if vecnorm is None else vecnormalize_stats(vecnorm)
        return cls(algo, model, stats, meta)

    def normalize(self, observation: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The (stacked) observation as the network saw it in training (clipped z-score), float32.

        In float64 as ``VecNormalize.normalize_obs`` computes it, then rounded to float32 (as ``predict``
        makes its input tensor); into ``out`` (a float32 array of the observation's size) if given."""
        if self._norm is None:
            obs = np.asarray(observation, dtype=np.float64)
        else:
            mean, std, clip = self._norm
            obs = np.subtract(observation, mean, dtype=np.float64)  # a new array, never the caller's
            np.divide(obs, std, out=obs)
            (_clip if clip != 0 else np.clip)(obs, -clip, clip, out=obs)
        if out is None:
            return obs.astype(np.float32)
        np.copyto(out, obs.reshape(out.shape))
        return out

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action(s) for observation(s) of shape ``(d,)`` or ``(N, d)``; returns ``(action, None)``.

        A frame-stacking agent keeps each row's last observations itself, a recurrent agent each row's
        LSTM state: ``episode_start`` (or ``reset()``) starts a row's history afresh. A residual agent
        calls its base with the observation and ``episode_start`` as given, at every call (also between
        the decisions of an ``action_repeat``).
        """
        obs = np.asarray(observation)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self._dim:
            raise ValueError(
                f"observation must have shape ({self._dim},) or (N, {self._dim}), got {obs.shape}"
            )
        flat = obs.reshape(-1, self._dim).astype(np.float32)

        base_action = None
        if self.base is not None:  # first: the base sees every sample, as the harness would give it
            base_action, _ = self.base.predict(observation, episode_start=episode_start, deterministic=True)

        def decide() -> np.ndarray:
            stacked = self._stacker(flat, episode_start)
            if self.recurrent:
                action = self._recurrent_actions(self.normalize(stacked), episode_start, deterministic)
            elif self._actor is not None and deterministic:  # the same bits as predict, without its overhead
                n = stacked.shape[0]
                self.normalize(stacked, out=self._actor.input_view(n))
                action = self._actor.run(n)
            else:
                action = self.model.predict(self.normalize(stacked), deterministic=deterministic)[0]
            action = np.asarray(action, dtype=np.float32)  # a new array each call (ours to clip in place)
            return _clip(action, -1.0, 1.0, out=action).reshape(-1, 1)

        action = self._repeater(flat.shape[0], episode_start, decide)
        if base_action is not None:
            action = residual_action(np.asarray(base_action).reshape(-1, 1), action, self.residual["scale"])
        return action.reshape(obs.shape[:-1] + (1,)), None

    def _recurrent_actions(self, net_in: np.ndarray, episode_start: np.ndarray | None,
                           deterministic: bool) -> np.ndarray:  # fmt: skip
        """sb3-contrib's ``RecurrentPPO.predict`` with each row's LSTM state (kept here between calls)."""
        n = net_in.shape[0]
        state = self._lstm_state
        if state is not None and state[0].shape[1] != n:
            state = None  # a new batch size: every row starts afresh
        starts = np.zeros(n, dtype=bool) if episode_start is None else (
            np.asarray(episode_start, dtype=bool).reshape(-1))  # fmt: skip
        if state is None:
            starts = np.ones(n, dtype=bool)
        if self._actor is not None and deterministic:  # the same bits as predict, without its overhead
            if state is not None and isinstance(state[0], np.ndarray):  # a state predict left
                state = tuple(self._actor._torch.from_numpy(x) for x in state)
            action, self._lstm_state = self._actor(net_in, state, starts)
            return action
        if state is not None and not isinstance(state[0], np.ndarray):  # the fast path's tensors
            state = tuple(x.numpy() for x in state)
        action, self._lstm_state = self.model.predict(net_in, state=state, episode_start=starts,
                                                      deterministic=deterministic)  # fmt: skip
        return action

    def reset(self, num_envs: int | None = None) -> None:
        """A new episode for every row: clears the frame-stack history, the held action and the LSTM
        state; a residual agent's base gets ``reset(num_envs)`` as the harness would call it."""
        self._stacker.reset()
        self._repeater.reset()
        self._lstm_state = None
        if self.base is not None:
            from pneumatic_gym.evaluation.protocol import reset_policy

            reset_policy(self.base, num_envs)

    def forget(self) -> None:
        """A residual agent's base forgets what it learned (``forget()``); the network is fixed."""
        forget = getattr(self.base, "forget", None)
        if callable(forget):
            forget()

    @property
    def learning(self) -> Any:
        """A residual agent's base's ``learning`` flag (None where there is none)."""
        return getattr(self.base, "learning", None)

    @learning.setter
    def learning(self, value: Any) -> None:
        if self.base is not None and hasattr(self.base, "learning") and value is not None:
            self.base.learning = value


def check_checkpoint(algo_id_or_path: str | Path) -> Path:
    """What `load_agent` can check without loading (and without torch): the model zip exists, is a zip
    whose members pass their CRC checks and whose ``data`` tells its algorithm, ``meta.json`` (if any)
    parses, and the observation-normalisation file `load_agent` would read is there where ``meta.json``
    requires it and is a whole pickle stream (read with `pickletools`, which runs nothing and imports
    nothing); returns the zip's path.

    Raises ``FileNotFoundError`` or ``ValueError`` naming the file, as `load_agent` would.
    """
    directory, model = _resolve_checkpoint(algo_id_or_path)
    meta = _read_meta(directory)
    try:
        with zipfile.ZipFile(model) as zf:
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"corrupt RL checkpoint {model}: not an SB3 model zip ({exc})") from exc
    if bad is not None:
        raise ValueError(f"corrupt RL checkpoint {model}: its member {bad} fails its CRC check")
    _algo_of_zip(model, meta, directory)
    norm_path = _norm_file(directory, model, meta)
    if norm_path.is_file():
        try:
            for _ in pickletools.genops(norm_path.read_bytes()):
                pass
        except Exception as exc:  # noqa: BLE001 - a truncated or garbled stream, whatever the opcode
            raise ValueError(f"corrupt observation-normalisation file {norm_path}: {exc!r}") from exc
    return model.resolve()


def checkpoint_file(algo_id_or_path: str | Path) -> Path:
    """The model zip an algo id, a checkpoint directory or a model zip stands for (absolute).

    Raises ``FileNotFoundError`` (naming the path looked for) where there is none.
    """
    return _resolve_checkpoint(algo_id_or_path)[1].resolve()


def load_agent(
    algo_id_or_path: str | Path,
    action_repeat: int | None = None,
    *,
    algo: str | None = None,
    vecnormalize: str | Path | None = None,
) -> LoadedAgent:
    """Load a trained agent as a policy object.

    Parameters
    ----------
    algo_id_or_path : str or Path
        ``"ppo"``, ``"sac"`` or ``"td3"`` for a shipped checkpoint (``controllers/checkpoints/<algo>/``),
        a checkpoint directory (with ``model.zip`` and optionally ``vecnormalize.pkl``, ``meta.json``)
        or a model zip of any of `SB3_ALGOS` (its sibling ``vecnormalize.pkl`` is used if present).
    action_repeat : int, optional
        Hold each action for this many samples, overriding the checkpoint's ``deploy_action_repeat``
        (or, without one, its training ``action_repeat``). The shipped SAC and TD3 were trained deciding
        every 4th sample and are deployed deciding every sample (``deploy_action_repeat: 1``), which
        scores better on the held evaluation seeds (docs/rl.md).
    algo : str, optional
        The algorithm (one of `SB3_ALGOS`); default: from ``meta.json``, else inferred from the zip.
    vecnormalize : str or Path, optional
        The ``VecNormalize`` statistics (``VecNormalize.save``) to apply; default: the checkpoint's own.

    Raises
    ------
    FileNotFoundError
        No model file, a ``vecnormalize`` path that does not exist, or a checkpoint whose ``meta.json``
        says it was trained on normalised observations (`meta_norm_obs`) without its
        ``vecnormalize.pkl``: the message names the missing file.
    ValueError
        A corrupt model, normalisation or metadata file; the message names it.
    ImportError
        Stable-Baselines3 is missing; the message names the extra to install.
    """
    directory, model_path = _resolve_checkpoint(algo_id_or_path)
    meta = _read_meta(directory)
    algo = _algo_of_zip(model_path, meta, directory) if algo is None else str(algo).lower()
    cls = algo_class(algo)
    try:
        model = cls.load(str(model_path), device="cpu")
    except Exception as exc:  # noqa: BLE001 - SB3 raises many kinds on a bad zip
        raise ValueError(f"corrupt RL checkpoint {model_path}: {exc!r}") from exc
    norm_path = _norm_file(directory, model_path, meta, vecnormalize)
    stats = load_vecnormalize_stats(norm_path) if norm_path.is_file() else None
    if stats is not None and stats["mean"].shape != model.observation_space.shape:
        raise ValueError(
            f"observation normalisation {norm_path} has shape {stats['mean'].shape}, "
            f"the model expects {model.observation_space.shape}"
        )
    meta = {**meta, "algo": algo}
    if action_repeat is not None:
        meta = {**meta, "deploy_action_repeat": int(action_repeat)}
    return LoadedAgent(algo, model, stats, meta)


# ------------------------------------------------------------------------------------------------
# scoring
# ------------------------------------------------------------------------------------------------
def rollout_iae(
    policy: Any,
    seeds: Iterable[int],
    n_steps: int = 2000,
    split: str = "train",
    plant: str = "linear",
    **env_kwargs: Any,
) -> np.ndarray:
    """Per-episode IAE (m s) of ``policy`` on random-step episodes, one per seed, run as one batch.

    Each episode lasts ``n_steps`` samples (the registered 10 s by default) with the load drawn from the
    ``split`` range of `LoadContext` (``"train"`` or the held-out ``"test"``), through the harness's
    `rollout` (batched over the native vector env; an episode that hits an end stop is held there, so
    a crash is not rewarded). The error is taken from the true position. ``plant`` is the
    `Scenario.plant` the episodes run on (``"linear"`` or ``"nonlinear"``).
    """
    seeds = tuple(int(s) for s in seeds)
    load = env_kwargs.pop("load", None) or LoadContext(split=split)  # type: ignore[arg-type]
    dt = float(env_kwargs.get("dt", DEFAULT_DT))
    scenario = Scenario(name="rl-eval", description=f"random steps, {split} loads (RL evaluation)",
                        duration=n_steps * dt, seeds=seeds, env_kwargs={"load": load, **env_kwargs},
                        learn_from_scratch=False, learning=None, plant=plant)  # fmt: skip
    traj = rollout(policy, scenario, mode="batched")
    errors = traj.setpoint - traj.position
    return np.array([iae(traj.time, errors[i]) for i in range(len(seeds))])
