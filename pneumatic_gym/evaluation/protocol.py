"""The policy protocol every controller speaks, hand-written or learned.

It is Stable-Baselines3's ``predict`` signature, so a trained SB3 model plugs into the harness unchanged:

    predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)

* ``observation`` has shape ``(d,)`` (one env) or ``(N, d)`` (a batch of N independent episodes);
  the action returned has shape ``(1,)`` or ``(N, 1)``: the valve voltage over ``max_voltage``.
* ``episode_start`` (shape ``(N,)`` bool, or ``None``) marks rows whose episode starts at this call;
  a stateful controller clears that row's episode memory there.
* ``reset()`` (optional) starts a new episode for every row: it clears episode memory (previous error,
  integrator, filter states) and keeps what was learned. Forgetting what was learned is a separate,
  explicit call (``forget()`` on the adaptive controllers).

A controller that needs more than the default observation declares it in ``env_requirements``
(a dict of environment keyword arguments, e.g. ``{"observe_pressures": True}``); the harness configures
the environment accordingly. This module does not import ``controllers``: the harness knows policies only
through this protocol.
"""

from __future__ import annotations

import inspect
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    """Anything with SB3's ``predict`` signature."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


def observation_batch(observation: Any, min_width: int = 4) -> tuple[np.ndarray, bool]:
    """An observation as a float ``(N, d)`` array, and whether it came as one ``(d,)`` observation.

    Raises ``ValueError`` for any other shape, or fewer than ``min_width`` columns (the env's default
    observation has four: position, setpoint, error, error change).
    """
    obs = np.asarray(observation, dtype=float)
    single = obs.ndim == 1
    if single:
        obs = obs[None, :]
    if obs.ndim != 2 or obs.shape[1] < min_width:
        raise ValueError(
            f"observation must have shape (d,) or (N, d) with d >= {min_width}, got {np.shape(observation)}"
        )
    return obs, single


def reset_policy(policy: Any, num_envs: int | None = None) -> None:
    """Call ``policy.reset()`` where it exists (a new episode; learned parameters are kept).

    ``num_envs`` is passed on as ``reset(num_envs=...)`` when the policy's ``reset`` takes it (our
    batched controllers allocate that many rows); other policies get a plain ``reset()``.
    """
    reset = getattr(policy, "reset", None)
    if not callable(reset):
        return
    if num_envs is not None and reset_takes_num_envs(reset):
        reset(num_envs=num_envs)
    else:
        reset()


def reset_takes_num_envs(reset: Any) -> bool:
    """Whether a ``reset`` callable accepts ``num_envs`` (False for None or an uninspectable one)."""
    if not callable(reset):
        return False
    try:
        return "num_envs" in inspect.signature(reset).parameters
    except (TypeError, ValueError):
        return False


def env_requirements(policy: Any) -> dict[str, Any]:
    """Environment keyword arguments a policy declares it needs (empty for most)."""
    return dict(getattr(policy, "env_requirements", {}) or {})
