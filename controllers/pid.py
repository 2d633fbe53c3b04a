"""Discrete PID baseline with a filtered derivative and anti-windup, tuned from eq. 22.

Tuning method (docs/reproduction-controllers.md): the plant ``k1 / (s (s^2 + (C/M) s + k2))`` has a
free integrator and a lightly damped pneumatic resonance at ``sqrt(k2)``. Under proportional control
the loop reaches -180 degrees at the resonance, so the ultimate gain is
``Ku = (C/M) k2 / k1`` (479 V/m continuous, 467 V/m with the 5 ms zero-order hold, at k = 1000 N/m;
higher for stiffer springs). The default ``kp`` is ``Ku / 2.5`` (a gain margin of 8 dB at the softest
spring); a derivative on the measurement can add little (it lifts the loop gain at the resonance);
a slow integral (``ti`` ten times the crossover period) removes offsets from unmodelled loads.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controllers.fuzzy import _positive
from pneumatic_gym.evaluation.protocol import observation_batch

__all__ = ["PID"]


class PID:
    """Discrete PID, ``u = kp (e + I + D)``, on observation columns 0 and 2 (position, error).

    * proportional on the error ``e = y_r - y`` (m);
    * integral ``I_k = I_{k-1} + (dt / ti) e_k``, frozen while the output is saturated and the error
      would drive it further (conditional integration, the anti-windup);
    * derivative on the measurement (no kick at setpoint steps), first-order filtered:
      ``D_k = a D_{k-1} - (td / (tf + dt)) (y_k - y_{k-1})`` with ``a = tf / (tf + dt)``
      (backward-Euler discretisation of ``-td s / (tf s + 1)`` acting on ``y``).

    Parameters
    ----------
    kp : float
        Proportional gain (full valve voltage per metre; 18.7 /m = 187 V/m).
    ti : float
        Integral time (s); ``math.inf`` switches the integral off.
    td : float
        Derivative time (s); 0 switches the derivative off.
    tf : float
        Derivative filter time constant (s).
    dt : float
        Sampling time (s), the environment's.
    output_limit : float
        Saturation of the normalised output (1 = full valve voltage).
    """

    env_requirements: dict[str, Any] = {}
    #: A row of a batch gets the numbers of the same episode run alone, bit for bit (elementwise per row).
    batch_exact = True

    def __init__(
        self,
        kp: float = 18.7,
        ti: float = 5.0,
        td: float = 0.0,
        tf: float = 0.005,
        dt: float = 0.005,
        output_limit: float = 1.0,
    ) -> None:
        self.kp = _positive("kp", kp)
        ti = float(ti)
        if not (ti > 0.0):  # math.inf allowed: no integral action
            raise ValueError(f"ti must be a positive number of seconds (or math.inf), got {ti!r}")
        self.ti = ti
        td = float(td)
        if not (math.isfinite(td) and td >= 0.0):
            raise ValueError(f"td must be a non-negative number of seconds, got {td!r}")
        self.td = td
        self.tf = _positive("tf", tf)
        self.dt = _positive("dt", dt)
        self.output_limit = _positive("output_limit", output_limit)
        self._n = 1
        self._integral = np.zeros(1)
        self._deriv = np.zeros(1)
        self._prev_y = np.zeros(1)
        self._fresh = np.ones(1, dtype=bool)

    def config(self) -> dict[str, Any]:
        """Constructor arguments."""
        return {"kp": self.kp, "ti": self.ti, "td": self.td, "tf": self.tf, "dt": self.dt,
                "output_limit": self.output_limit}  # fmt: skip

    def __repr__(self) -> str:
        return "PID(" + ", ".join(f"{k}={v!r}" for k, v in self.config().items()) + ")"

    def reset(self, num_envs: int | None = None) -> None:
        """New episode on every row: integrator, derivative filter and previous position cleared."""
        if num_envs is not None:
            self._resize(int(num_envs))
        self._clear(np.ones(self._n, dtype=bool))

    def forget(self) -> None:
        """Same as `reset` (a PID learns nothing)."""
        self.reset()

    def _resize(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"number of rows must be positive, got {n}")
        self._n = n
        self._integral = np.zeros(n)
        self._deriv = np.zeros(n)
        self._prev_y = np.zeros(n)
        self._fresh = np.ones(n, dtype=bool)

    def _clear(self, rows: np.ndarray) -> None:
        self._integral[rows] = 0.0
        self._deriv[rows] = 0.0
        self._fresh[rows] = True

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for ``(d,)`` -> ``(1,)`` or ``(N, d)`` -> ``(N, 1)`` (see the policy protocol)."""
        obs, single = observation_batch(observation)
        if obs.shape[0] != self._n:
            self._resize(obs.shape[0])
        if episode_start is not None:
            self._clear(np.asarray(episode_start, dtype=bool).reshape(-1))
        y, e = obs[:, 0], obs[:, 2]
        dy = np.where(self._fresh, 0.0, y - self._prev_y)  # no derivative on the first sample
        self._fresh[:] = False
        self._prev_y = y.copy()
        a = self.tf / (self.tf + self.dt)
        self._deriv = a * self._deriv - (self.td / (self.tf + self.dt)) * dy
        raw = self.kp * (e + self._integral + self._deriv)
        lim = self.output_limit
        u = np.clip(raw, -lim, lim)
        # conditional integration: integrate unless saturated with the error pushing further out
        windup = ((raw >= lim) & (e > 0.0)) | ((raw <= -lim) & (e < 0.0))
        self._integral = np.where(windup, self._integral, self._integral + (self.dt / self.ti) * e)
        u = np.clip(u, -1.0, 1.0).astype(np.float32)[:, None]
        return (u[0] if single else u), state

    __call__ = predict
