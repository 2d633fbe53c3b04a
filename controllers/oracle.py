"""Model-based reference controller with full plant knowledge: discrete LQG with integral action.

The bound the other controllers are measured against. It knows the plant (`pneumatic_gym.PlantParams`,
the exact zero-order-hold model of eq. 22 in motion coordinates ``z = [x, xdot, acc]``, with
``acc = (A/M)(dPp - dPn)``) and the load: it declares ``env_requirements = {"observe_pressures": True,
"observe_spring": True}``, so the harness hands it the chamber pressures and the spring constant.

* State feedback: infinite-horizon discrete LQR on ``[x - r, xdot, acc - (k/M) r, q]`` (the deviation
  from the equilibrium at the setpoint) and the integral of the
  position error ``q`` (anti-windup: ``q`` is frozen while the valve saturates in the direction of
  the error). Recomputed whenever the observed spring constant changes.
* Estimation: a steady-state Kalman filter (current-estimator form) from the measured position and,
  when observed, the pressure difference (which gives ``acc`` directly).

Without pressures it still works from the position alone; without the spring it assumes
``params.spring`` (the integral action absorbs the mismatch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from controllers.fuzzy import _positive

__all__ = ["Oracle", "motion_model"]


def motion_model(params: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH model of eq. 22 in motion coordinates ``z = [x, xdot, acc]`` (m, m/s, m/s^2).

    ``x' = xdot``, ``xdot' = acc - (C/M) xdot - (k/M) x`` (eq. 19, ``acc = (A/M)(dPp - dPn)``) and
    ``acc' = -(k2 - k/M) xdot + k1 v`` (eqs. 17-18), with ``k1``, ``k2`` of eq. 22 and ``v`` in volts.
    Returns ``(Ad, Bd)`` of shapes (3, 3) and (3,).
    """
    m = params.mass
    a = np.array([
        [0.0, 1.0, 0.0],
        [-params.spring / m, -params.damping / m, 1.0],
        [0.0, -(params.k2 - params.spring / m), 0.0],
    ])  # fmt: skip
    aug = np.zeros((4, 4))
    aug[:3, :3] = a * dt
    aug[2, 3] = params.k1 * dt
    e = expm(aug)
    return e[:3, :3], e[:3, 3].copy()


class Oracle:
    """Discrete LQG (LQR with integral action + steady-state Kalman filter) on the exact model.

    Parameters
    ----------
    params : pneumatic_gym.PlantParams, optional
        The plant (the default plant if omitted). ``params.spring`` is used until the observation says
        otherwise.
    dt : float
        Sampling time (s).
    position_weight : float
        LQR weight on the position error, per m^2 (the action is in units of full valve voltage).
    integral_weight : float
        LQR weight on the integrated position error, per (m s)^2.
    velocity_weight : float
        LQR weight on the velocity, per (m/s)^2.
    observation_fields : sequence of str, optional
        Column names (``env.unwrapped.observation_fields``). If omitted, inferred from the width ``d``:
        4 position only; 5 adds ``spring_constant``; 6 adds ``pressure_p``, ``pressure_n``; 7 both.
    """

    #: What the oracle asks of the environment: pressures (for the observer) and the load.
    env_requirements: dict[str, Any] = {"observe_pressures": True, "observe_spring": True}

    def __init__(
        self,
        params: Any = None,
        dt: float = 0.005,
        position_weight: float = 1.0e5,
        integral_weight: float = 1.0e3,
        velocity_weight: float = 0.0,
        observation_fields: Sequence[str] | None = None,
    ) -> None:
        if params is None:
            from pneumatic_gym import PlantParams

            params = PlantParams()
        self.params = params
        self.dt = _positive("dt", dt)
        self.position_weight = _positive("position_weight", position_weight)
        self.integral_weight = _positive("integral_weight", integral_weight)
        vw = float(velocity_weight)
        if not (math.isfinite(vw) and vw >= 0.0):
            raise ValueError(f"velocity_weight must be non-negative, got {velocity_weight!r}")
        self.velocity_weight = vw
        self.observation_fields = None if observation_fields is None else tuple(observation_fields)
        self._designs: dict[tuple[float, bool], tuple[np.ndarray, ...]] = {}
        self._n = 0
        self._layout: tuple[int, int, int, int] | None = None

    # -- design ----------------------------------------------------------------------------------
    def design(self, spring: float, with_pressures: bool) -> tuple[np.ndarray, ...]:
        """LQR and Kalman gains for one spring constant (N/m), cached.

        Returns ``(ad, bd, k, l, c)``: the ZOH model of ``[x, xdot, acc]`` (3x3, (3,)), the state
        feedback gain (4,) on ``[x - r, xdot, acc - (k/M) r, q]``, the Kalman gain (3, m) and the
        measurement matrix.
        """
        key = (round(float(spring), 9), bool(with_pressures))
        if key in self._designs:
            return self._designs[key]
        ad, bd = motion_model(self.params.replace(spring=float(spring)), self.dt)
        bd = bd * self.params.max_voltage  # per unit of normalised action
        dt = self.dt
        a4 = np.zeros((4, 4))
        a4[:3, :3] = ad
        a4[3, 0] = dt
        a4[3, 3] = 1.0
        b4 = np.concatenate([bd, [0.0]])[:, None]
        q = np.diag([self.position_weight, self.velocity_weight, 0.0, self.integral_weight])
        r = np.array([[1.0]])
        p = solve_discrete_are(a4, b4, q, r)
        k = np.linalg.solve(r + b4.T @ p @ b4, b4.T @ p @ a4)[0]
        # Kalman filter: process noise enters with the valve (and a little on every state)
        c = np.array([[1.0, 0.0, 0.0]])
        meas_var = [1e-10]
        if with_pressures:
            c = np.vstack([c, [0.0, 0.0, 1.0]])
            meas_var.append(1e-4)
        w = 1e-2 * np.outer(bd, bd) + np.diag([1e-12, 1e-8, 1e-2])
        pk = solve_discrete_are(ad.T, c.T, w, np.diag(meas_var))
        s = c @ pk @ c.T + np.diag(meas_var)
        gain = pk @ c.T @ np.linalg.inv(s)
        out = (ad, bd, k, gain, c)
        self._designs[key] = out
        return out

    # -- protocol --------------------------------------------------------------------------------
    def _columns(self, d: int) -> tuple[int, int, int, int]:
        if self.observation_fields is not None:
            f = self.observation_fields
            idx = {name: i for i, name in enumerate(f)}
            pp, pn = idx.get("pressure_p", -1), idx.get("pressure_n", -1)
            return d, pp, pn, idx.get("spring_constant", -1)
        if d == 4:
            return d, -1, -1, -1
        if d == 5:
            return d, -1, -1, 4
        if d == 6:
            return d, 4, 5, -1
        if d == 7:
            return d, 4, 5, 6
        raise ValueError(f"cannot infer the observation layout of width {d}; pass observation_fields")

    def reset(self, num_envs: int | None = None) -> None:
        """New episode on every row: estimator, integrator and last action cleared."""
        if num_envs is not None:
            self._allocate(int(num_envs))
        elif self._n:
            self._clear(np.ones(self._n, dtype=bool))

    def forget(self) -> None:
        """Same as `reset` (the oracle learns nothing)."""
        self.reset()

    def _allocate(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"number of rows must be positive, got {n}")
        self._n = n
        self._z = np.zeros((n, 3))
        self._q = np.zeros(n)
        self._u = np.zeros(n)
        self._fresh = np.ones(n, dtype=bool)
        self._spring = np.full(n, np.nan)
        self._ad = np.zeros((n, 3, 3))
        self._bd = np.zeros((n, 3))
        self._k = np.zeros((n, 4))
        self._l = np.zeros((n, 3, 2))
        self._c = np.zeros((n, 2, 3))

    def _clear(self, rows: np.ndarray) -> None:
        self._z[rows] = 0.0
        self._q[rows] = 0.0
        self._u[rows] = 0.0
        self._fresh[rows] = True

    def _update_designs(self, springs: np.ndarray, with_pressures: bool) -> None:
        changed = springs != self._spring
        for i in np.flatnonzero(changed):
            ad, bd, k, gain, c = self.design(float(springs[i]), with_pressures)
            m = gain.shape[1]
            self._ad[i], self._bd[i], self._k[i] = ad, bd, k
            self._l[i] = 0.0
            self._c[i] = 0.0
            self._l[i, :, :m] = gain
            self._c[i, :m] = c
        self._spring = springs.copy()

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for ``(d,)`` -> ``(1,)`` or ``(N, d)`` -> ``(N, 1)`` (see the policy protocol)."""
        obs = np.asarray(observation, dtype=float)
        single = obs.ndim == 1
        if single:
            obs = obs[None, :]
        if obs.ndim != 2 or obs.shape[1] < 4:
            raise ValueError(f"observation must have shape (d,) or (N, d) with d >= 4, got {obs.shape}")
        n, d = obs.shape
        if n != self._n:
            self._allocate(n)
        if self._layout is None or self._layout[0] != d:
            self._layout = self._columns(d)
        _, ipp, ipn, isp = self._layout
        if episode_start is not None:
            self._clear(np.asarray(episode_start, dtype=bool).reshape(-1))
        with_p = ipp >= 0 and ipn >= 0
        springs = obs[:, isp] if isp >= 0 else np.full(n, float(self.params.spring))
        self._update_designs(springs, with_p)
        x, r = obs[:, 0], obs[:, 1]
        meas = np.zeros((n, 2))
        meas[:, 0] = x
        if with_p:
            p = self.params
            dp = (obs[:, ipp] - p.p_p0) - (obs[:, ipn] - p.p_n0)
            meas[:, 1] = (p.area / p.mass) * dp
        # Kalman filter, current-estimator form: predict with the last action, correct with y_k
        pred = np.einsum("nij,nj->ni", self._ad, self._z) + self._bd * self._u[:, None]
        pred[self._fresh] = 0.0  # the episode starts at rest at the linearisation point
        self._fresh[:] = False
        innov = meas - np.einsum("nij,nj->ni", self._c, pred)
        self._z = pred + np.einsum("nij,nj->ni", self._l, innov)
        err = self._z[:, 0] - r
        # deviation from the equilibrium at the setpoint: at rest at x = r the pressure difference
        # holds the spring, acc = (k/M) r (eq. 19)
        acc_ss = (springs / self.params.mass) * r
        full = np.stack([err, self._z[:, 1], self._z[:, 2] - acc_ss, self._q], axis=1)
        raw = -np.einsum("ni,ni->n", self._k, full)
        u = np.clip(raw, -1.0, 1.0)
        # integral of the position error, frozen while saturated in the error's direction
        windup = ((raw >= 1.0) & (err < 0.0)) | ((raw <= -1.0) & (err > 0.0))
        self._q = np.where(windup, self._q, self._q + self.dt * err)
        self._u = u
        out = u.astype(np.float32)[:, None]
        return (out[0] if single else out), state

    __call__ = predict
