"""The runner: roll a policy out over a scenario, record the trajectories, score them.

Two functions carry the harness:

* `rollout(policy, scenario, seeds=None, mode="auto") -> Trajectories`: one episode per seed, batched
  through the native `PneumaticPositionVectorEnv` (one row per seed) when the policy takes ``(N, d)``
  observations, else one `PneumaticPositionEnv` at a time (their nonlinear twins for a scenario whose
  ``plant`` is ``"nonlinear"``). Both paths give the same numbers for a policy whose batch rows are
  computed as alone (``batch_exact``: the hand-written controllers), which ``"auto"`` batches from two
  seeds on; others (a float32 network, whose matrix product rounds by batch size) from `BATCH_THRESHOLD`.
* `score(trajectories, scenario) -> list[dict]`: `compute_metrics` per episode, over the whole run and
  over each of the scenario's windows.

`evaluate` does both. A policy is anything with SB3's ``predict`` (`pneumatic_gym.evaluation.protocol`);
the runner never imports ``controllers``.

Recording convention (that of `compute_metrics`): sample ``i`` is at ``time[i] = i dt``, ``i = 0..T``;
``position[i]``, ``setpoint[i]`` and ``spring[i]`` are the values at that sample (the spring in force
over ``[t_i, t_i+1)``), ``voltage[i]`` the valve voltage the policy chose at sample ``i`` and applied over
``[t_i, t_i+1)`` (after clipping; read from the next step's ``info["voltage"]``). The last sample has no
action of its own: ``voltage[T]`` repeats ``voltage[T-1]`` (zero weight in every integral, no variation).

At each episode start the runner clears the policy's episode memory (``reset()``, with ``num_envs``
where the policy's ``reset`` takes it) and passes ``episode_start``; if the scenario says so it calls
``forget()`` first (adaptive controllers start from scratch), and it sets the policy's ``learning`` flag
for the run (restored afterwards). If a piston reaches an end stop the episode terminates: the rest
of that row records the piston at the stop, the last setpoint and zero voltage, and
``Trajectories.terminated`` flags it.
"""

from __future__ import annotations

import copy
import math
import time as _time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pneumatic_gym.envs.nonlinear import PneumaticPositionNonlinearEnv, PneumaticPositionNonlinearVectorEnv
from pneumatic_gym.envs.pneumatic_position import PneumaticPositionEnv
from pneumatic_gym.envs.vector import PneumaticPositionVectorEnv
from pneumatic_gym.evaluation.metrics import compute_metrics
from pneumatic_gym.evaluation.protocol import env_requirements, reset_policy, reset_takes_num_envs
from pneumatic_gym.evaluation.scenarios import Scenario

__all__ = [
    "BATCH_THRESHOLD",
    "METRIC_KEYS",
    "Trajectories",
    "prefix",
    "rollout",
    "score",
    "evaluate",
    "is_batched",
    "is_batch_exact",
    "make_env_kwargs",
]

METRIC_KEYS: tuple[str, ...] = (
    "iae",
    "ise",
    "itae",
    "rmse",
    "overshoot",
    "rise_time",
    "settling_time",
    "steady_state_error",
    "control_effort",
    "control_variation",
    "recovery_time",
)
"""The scalar metric keys of `compute_metrics`, in report order."""


BATCH_THRESHOLD = 16
"""Fewest seeds for which ``mode="auto"`` runs a batched policy through the vector env (a `is_batch_exact`
one from two seeds on)."""


@dataclass(frozen=True)
class Trajectories:
    """Recorded episodes: one row per seed.

    Attributes
    ----------
    time : numpy.ndarray, shape (T + 1,)
        Sample times (s), ``i dt``.
    position, setpoint, voltage, spring : numpy.ndarray, shape (N, T + 1)
        True piston position (m), setpoint (m), valve voltage applied over ``[t_i, t_i+1)`` (V), spring
        constant in force (N/m).
    seeds : tuple of int
        The seed of each row.
    terminated : numpy.ndarray, shape (N,)
        Whether the row's piston hit an end stop (the record is then held from that sample on).
    wall_time : float
        Seconds the rollout took.
    """

    time: np.ndarray
    position: np.ndarray
    setpoint: np.ndarray
    voltage: np.ndarray
    spring: np.ndarray
    seeds: tuple[int, ...]
    terminated: np.ndarray
    wall_time: float = 0.0

    @property
    def num_episodes(self) -> int:
        """Number of rows."""
        return int(self.position.shape[0])

    def window(self, start: float, stop: float) -> Trajectories:
        """The samples with ``start <= t < stop`` (a small tolerance absorbs rounding).

        Half-open, so that a window ending where the setpoint jumps does not take the first sample
        of the next step.
        """
        eps = 1e-9 * max(1.0, abs(stop))
        keep = (self.time >= start - eps) & (self.time < stop - eps)
        return Trajectories(
            self.time[keep], self.position[:, keep], self.setpoint[:, keep], self.voltage[:, keep],
            self.spring[:, keep], self.seeds, self.terminated, self.wall_time,
        )  # fmt: skip


def is_batched(policy: Any) -> bool:
    """Whether a policy takes ``(N, d)`` observations.

    True if the policy says so (attribute ``batched``), for our controllers (``reset(num_envs=...)``
    or ``num_rows``) and for Stable-Baselines3 models (their ``predict`` takes batches); else False.
    """
    flag = getattr(policy, "batched", None)
    if flag is not None:
        return bool(flag)
    if hasattr(policy, "num_rows") or reset_takes_num_envs(getattr(policy, "reset", None)):
        return True
    return (
        type(policy).__module__.startswith("stable_baselines3")
        or hasattr(policy, "policy")
        and hasattr(policy, "observation_space")
    )


def is_batch_exact(policy: Any) -> bool:
    """Whether a batched policy computes each row of a batch as it would the row alone, bit for bit.

    Says the policy (attribute ``batch_exact``, default False). For such a policy a batch of episodes
    through the vector env gives the numbers of the episodes run one at a time, so ``mode="auto"`` runs
    any number of seeds as one batch (a vector env step for all rows costs less than a single env step
    per row from two rows on).
    """
    return bool(getattr(policy, "batch_exact", False)) and is_batched(policy)


def make_env_kwargs(scenario: Scenario, policy: Any = None) -> dict[str, Any]:
    """Environment keyword arguments for a scenario and a policy's ``env_requirements``.

    ``episode_duration`` is set to cover the scenario (random draws span the whole run).
    """
    kwargs = dict(scenario.env_kwargs)
    kwargs["episode_duration"] = scenario.duration + scenario.dt
    if policy is not None:
        kwargs.update(env_requirements(policy))
    return kwargs


def _start_episodes(policy: Any, scenario: Scenario, num_envs: int | None) -> None:
    if scenario.learn_from_scratch:
        forget = getattr(policy, "forget", None)
        if callable(forget):
            forget()
    reset_policy(policy, num_envs)


def rollout(
    policy: Any,
    scenario: Scenario,
    seeds: Iterable[int] | None = None,
    *,
    mode: str = "auto",
    progress: Callable[[int], None] | None = None,
    on_step: Callable[[Any], None] | None = None,
) -> Trajectories:
    """Run ``policy`` on ``scenario``, one episode per seed, and record the trajectories.

    Parameters
    ----------
    policy : Policy
        Anything with ``predict(observation, state, episode_start, deterministic)``.
    scenario : Scenario
        What to run (env kwargs, reset options, duration, learning flags).
    seeds : iterable of int, optional
        Seeds to run (default ``scenario.seeds``).
    mode : {"auto", "batched", "single"}
        ``"batched"``: all seeds at once through `PneumaticPositionVectorEnv` (needs a batched
        policy); ``"single"``: one `PneumaticPositionEnv` per seed, in turn; ``"auto"``: batched if
        `is_batch_exact` and there are two seeds or more (the same numbers as one at a time, in less
        time), or if `is_batched` and there are at least `BATCH_THRESHOLD` seeds; else single.
    progress : callable, optional
        Called with the number of env steps done (per chunk), for progress bars.
    on_step : callable, optional
        Called with the env after every reset and every step (sample ``i`` of the trajectory, until an
        end stop ends the episode), to read what `Trajectories` does not record, e.g. the chamber
        pressures ``env.chamber_pressures``. Single-env episodes only: ``mode`` "auto" then runs
        them, "batched" is an error.

    Returns
    -------
    Trajectories

    Examples
    --------
    >>> import numpy as np
    >>> from pneumatic_gym.evaluation.scenarios import get_scenario
    >>> class Zero:
    ...     def predict(self, obs, state=None, episode_start=None, deterministic=True):
    ...         return np.zeros(obs.shape[:-1] + (1,), dtype=np.float32), state
    >>> traj = rollout(Zero(), get_scenario("random-steps", quick=True))
    >>> traj.position.shape, float(np.abs(traj.voltage).max())
    ((1, 2001), 0.0)
    """
    seeds = tuple(int(s) for s in (scenario.seeds if seeds is None else seeds))
    if not seeds:
        raise ValueError("rollout needs at least one seed")
    if mode not in ("auto", "batched", "single"):
        raise ValueError(f"mode must be 'auto', 'batched' or 'single', got {mode!r}")
    if on_step is not None and mode == "batched":
        raise ValueError("on_step reads a single env: it needs mode 'single' or 'auto', not 'batched'")
    if mode == "auto":
        many = len(seeds) >= BATCH_THRESHOLD or (len(seeds) > 1 and is_batch_exact(policy))
        batched = on_step is None and many and is_batched(policy)
        mode = "batched" if batched else "single"
    has_flag = scenario.learning is not None and hasattr(policy, "learning")
    saved_flag = getattr(policy, "learning", None)
    if has_flag:
        policy.learning = scenario.learning
    start = _time.perf_counter()
    try:
        if mode == "batched":
            data = _rollout_batched(policy, scenario, seeds, progress)
        else:
            data = _rollout_single(policy, scenario, seeds, progress, on_step)
    finally:
        if has_flag:
            policy.learning = saved_flag
    time, position, setpoint, voltage, spring, done = data
    return Trajectories(
        time, position, setpoint, voltage, spring, seeds, done, wall_time=_time.perf_counter() - start
    )


def prefix(trajectories: Trajectories, scenario: Scenario) -> Trajectories | None:
    """``scenario``'s trajectories cut from a longer run's (`is_prefix_of`), as `rollout` records them.

    The first ``scenario.num_steps + 1`` samples, the last one's voltage repeated (`rollout`'s recording
    convention: the last sample has no action of its own). None when a row hit an end stop: where its
    episode ended is not recorded, so ``rollout(policy, scenario)`` must run instead.
    """
    t, n = trajectories, scenario.num_steps + 1
    if t.time.shape[0] < n or not math.isclose(float(t.time[1] - t.time[0]), scenario.dt, rel_tol=1e-12):
        raise ValueError(f"trajectories of {t.time.shape[0]} samples do not cover {scenario.name} "
                         f"({n} samples at dt = {scenario.dt})")  # fmt: skip
    if bool(np.any(t.terminated)):
        return None
    voltage = t.voltage[:, :n].copy()
    voltage[:, -1] = voltage[:, -2]
    return Trajectories(
        t.time[:n].copy(), t.position[:, :n].copy(), t.setpoint[:, :n].copy(), voltage,
        t.spring[:, :n].copy(), t.seeds, t.terminated.copy(),
    )  # fmt: skip


def _rollout_batched(
    policy: Any, scenario: Scenario, seeds: tuple[int, ...], progress: Callable[[int], None] | None
) -> tuple[np.ndarray, ...]:
    n, steps = len(seeds), scenario.num_steps
    nonlinear = scenario.plant == "nonlinear"
    vector_env = PneumaticPositionNonlinearVectorEnv if nonlinear else PneumaticPositionVectorEnv
    env = vector_env(num_envs=n, max_episode_steps=None, **make_env_kwargs(scenario, policy))
    position = np.empty((steps + 1, n))
    setpoint = np.empty((steps + 1, n))
    voltage = np.empty((steps + 1, n))
    spring = np.empty((steps + 1, n))
    obs, info = env.reset(seed=list(seeds), options=scenario.reset_options or None)
    position[0], setpoint[0], spring[0] = info["position"], info["setpoint"], info["spring_constant"]
    _start_episodes(policy, scenario, n)
    done = np.zeros(n, dtype=bool)
    state: Any = None
    episode_start = np.ones(n, dtype=bool)
    chunk = max(1, steps // 100)
    for k in range(steps):
        action, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        episode_start = np.zeros(n, dtype=bool)
        obs, _, terminated, _, info = env.step(np.asarray(action, dtype=np.float32).reshape(n, 1))
        voltage[k] = info["voltage"]
        position[k + 1], setpoint[k + 1], spring[k + 1] = (
            info["position"], info["setpoint"], info["spring_constant"],
        )  # fmt: skip
        if done.any():  # terminated rows hold their end-stop record (their env has auto-reset)
            position[k + 1, done] = position[k, done]
            setpoint[k + 1, done] = setpoint[k, done]
            spring[k + 1, done] = spring[k, done]
            voltage[k, done] = 0.0
        done |= np.asarray(terminated, dtype=bool)
        if progress is not None and (k + 1) % chunk == 0:
            progress(chunk * n)
    voltage[steps] = voltage[steps - 1]
    env.close()
    time = np.arange(steps + 1) * scenario.dt
    return time, position.T.copy(), setpoint.T.copy(), voltage.T.copy(), spring.T.copy(), done


def _rollout_single(
    policy: Any,
    scenario: Scenario,
    seeds: tuple[int, ...],
    progress: Callable[[int], None] | None,
    on_step: Callable[[Any], None] | None = None,
) -> tuple[np.ndarray, ...]:
    steps = scenario.num_steps
    single_env = PneumaticPositionNonlinearEnv if scenario.plant == "nonlinear" else PneumaticPositionEnv
    env = single_env(**make_env_kwargs(scenario, policy))
    rows: list[tuple[np.ndarray, ...]] = []
    done = np.zeros(len(seeds), dtype=bool)
    # without forgetting, every episode must start from the same learned state, as the batch rows do
    keep_start = not scenario.learn_from_scratch and bool(getattr(policy, "learning", False))
    template = copy.deepcopy(policy) if keep_start else None
    chunk = max(1, steps // 100)
    options = scenario.reset_options or None
    for row, seed in enumerate(seeds):
        pol = copy.deepcopy(template) if template is not None else policy
        obs, info = env.reset(seed=seed, options=options)
        x, r, v, k_spring = [info["position"]], [info["setpoint"]], [], [info["spring_constant"]]
        if on_step is not None:
            on_step(env)
        _start_episodes(pol, scenario, None)
        state: Any = None
        predict, step = pol.predict, env.step
        episode_start = np.ones(1, dtype=bool)
        not_start = np.zeros(1, dtype=bool)
        for k in range(steps):
            action, state = predict(obs, state=state, episode_start=episode_start, deterministic=True)
            episode_start = not_start
            obs, _, terminated, _, info = step(np.asarray(action, dtype=np.float32).reshape(1))
            v.append(info["voltage"])
            x.append(info["position"])
            r.append(info["setpoint"])
            k_spring.append(info["spring_constant"])
            if on_step is not None:
                on_step(env)
            if terminated:
                done[row] = True
                rest = steps - k - 1
                x += [x[-1]] * rest
                r += [r[-1]] * rest
                k_spring += [k_spring[-1]] * rest
                v += [0.0] * rest
                if progress is not None:
                    progress(rest)
                break
            if progress is not None and (k + 1) % chunk == 0:
                progress(chunk)
        v.append(v[-1])
        rows.append((np.array(x), np.array(r), np.array(v), np.array(k_spring)))
    env.close()
    time = np.arange(steps + 1) * scenario.dt
    position, setpoint, voltage, spring = (np.stack([row[i] for row in rows]) for i in range(4))
    return time, position, setpoint, voltage, spring, done


def _scalar_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    return {key: metrics[key] for key in METRIC_KEYS}


def score(trajectories: Trajectories, scenario: Scenario, *, segments: bool = False) -> list[dict[str, Any]]:
    """Score every episode of a rollout with `compute_metrics`.

    Parameters
    ----------
    trajectories : Trajectories
        From `rollout` on ``scenario``.
    scenario : Scenario
        Supplies the load-change time and the scoring windows.
    segments : bool, optional
        Also give the per-step metrics (`compute_metrics`'s ``segments``) of the whole run and of
        each window, under ``segments`` (default False).

    Returns
    -------
    list of dict
        One dict per episode: ``plant`` (the scenario's), ``seed``, ``terminated``, every key of
        `METRIC_KEYS` over the whole run (``recovery_time`` where the scenario scripts a load change,
        else None), ``num_steps`` (the number of step segments scored), ``windows``: ``{window name:
        {metric: value}}``, and with ``segments=True`` a ``segments`` list in the record and in each
        window.
        Values are floats or None, never NaN.
    """
    t = trajectories.time
    out: list[dict[str, Any]] = []
    parts = [(w, trajectories.window(w.start, w.stop)) for w in scenario.windows]
    for i, seed in enumerate(trajectories.seeds):
        full = compute_metrics(
            t, trajectories.position[i], trajectories.setpoint[i], trajectories.voltage[i],
            load_change_time=scenario.load_change_time,
        )  # fmt: skip
        record: dict[str, Any] = {"plant": scenario.plant, "seed": int(seed),
                                  "terminated": bool(trajectories.terminated[i])}  # fmt: skip
        record.update(_scalar_metrics(full))
        record["num_steps"] = len(full["segments"])
        if segments:
            record["segments"] = full["segments"]
        windows: dict[str, dict[str, Any]] = {}
        for w, part in parts:
            m = compute_metrics(
                part.time, part.position[i], part.setpoint[i], part.voltage[i],
                load_change_time=w.load_change_time,
            )  # fmt: skip
            windows[w.name] = _scalar_metrics(m)
            if segments:
                windows[w.name]["segments"] = m["segments"]
        record["windows"] = windows
        out.append(record)
    return out


def evaluate(
    policy: Any,
    scenario: Scenario,
    seeds: Sequence[int] | None = None,
    *,
    mode: str = "auto",
    progress: Callable[[int], None] | None = None,
) -> tuple[Trajectories, list[dict[str, Any]]]:
    """`rollout` then `score`: the trajectories and one metrics dict per episode."""
    trajectories = rollout(policy, scenario, seeds, mode=mode, progress=progress)
    return trajectories, score(trajectories, scenario)
