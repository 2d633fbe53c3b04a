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
  when observed and trustworthy, the pressure difference (which gives ``acc`` directly). The env clips
  the pressure readings to ``[p_atm, p_supply]`` while the linear plant goes on beyond that range (a stiff
  spring far from mid-stroke needs a pressure difference no real chamber pair holds), so a row whose
  reading sits at either limit is corrected from the position alone for that step.

Design cost: the gains depend on the spring constant only through one entry of the model, and are
solved for every new spring of a batch at once (exact ZOH by a vectorised matrix exponential, the
three discrete algebraic Riccati equations by the structure-preserving doubling algorithm, also
vectorised), then cached by spring value; a new spring costs tens of microseconds.

Without pressures it still works from the position alone; without the spring it assumes
``params.spring`` (the integral action absorbs the mismatch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from controllers.fuzzy import _positive
from pneumatic_gym.evaluation.protocol import observation_batch
from pneumatic_gym.plants.linear import motion_coefficients

__all__ = [
    "Oracle",
    "SpringDesigned",
    "kalman_gains",
    "kalman_predict",
    "motion_model",
    "observation_columns",
    "process_noise",
    "solve_dare_batch",
]

#: Measurement noise variances of the Kalman filter: position (m^2) and acc from the pressures
#: ((m/s^2)^2).
_MEAS_VAR = (1e-10, 1e-4)
#: A pressure reading within this of ``p_atm`` or ``p_supply`` (Pa) is taken as clipped by the sensor.
_CLIP_TOL = 1.0


def motion_model(params: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH model of eq. 22 in the oracle's coordinates ``z = [x, xdot, acc]`` (m, m/s, m/s^2).

    ``x' = xdot``, ``xdot' = acc - (C/M) xdot - (k/M) x`` (eq. 19, ``acc = (A/M)(dPp - dPn)``) and
    ``acc' = -(k2 - k/M) xdot + k1 v`` (eqs. 17-18), with ``k1``, ``k2`` of eq. 22 and ``v`` in volts.
    Returns ``(Ad, Bd)`` of shapes (3, 3) and (3,).
    """
    ad, bd = _motion_models(params, dt, np.array([params.spring]))
    return ad[0], bd[0]


def _motion_models(params: Any, dt: float, springs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`motion_model` for many spring constants at once: ``(m, 3, 3)`` and ``(m, 3)``.

    The plant's exact ZOH (`pneumatic_gym.plant.motion_coefficients`, in the env's coordinates
    ``[x, xdot, q]`` with ``q = acc - (k/M) x``), taken to ``[x, xdot, acc]`` by the similarity transform
    ``S = [[1, 0, 0], [0, 1, 0], [k/M, 0, 1]]``: ``Ad = S Ad_env S^-1``, ``Bd = S Bd_env``.
    """
    springs = np.asarray(springs, dtype=float)
    m = springs.size
    c = motion_coefficients(params, dt, springs)
    ad = np.zeros((m, 3, 3))
    ad[:, 0, 0] = 1.0
    ad[:, 0, 1], ad[:, 0, 2], ad[:, 1, 1], ad[:, 1, 2], ad[:, 2, 1], ad[:, 2, 2] = c[:6]
    s = np.broadcast_to(np.eye(3), (m, 3, 3)).copy()
    s[:, 2, 0] = springs / params.mass
    s_inv = s.copy()
    s_inv[:, 2, 0] *= -1.0
    return s @ ad @ s_inv, (s @ c[6:].T[:, :, None])[:, :, 0]


def solve_dare_batch(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, *, max_iter: int = 100
) -> np.ndarray:
    """Stabilising solutions of a stack of discrete algebraic Riccati equations.

    ``X = A' X A - A' X B (R + B' X B)^-1 B' X A + Q`` for every member of ``a`` ``(m, n, n)``,
    ``b`` ``(m, n, p)``; ``q`` ``(n, n)`` or ``(m, n, n)``, ``r`` ``(p, p)`` or ``(m, p, p)``. The
    structure-preserving doubling algorithm (Chu, Fan, Lin and Wang, 2004), vectorised over the stack:
    quadratic convergence, a few dozen small batched solves in all (what ``scipy.linalg.
    solve_discrete_are`` gives, one member at a time and far slower).
    """
    a = np.array(a, dtype=float)
    m, n = a.shape[0], a.shape[-1]
    b = np.asarray(b, dtype=float)
    r = np.broadcast_to(np.asarray(r, dtype=float), (m,) + b.shape[-1:] * 2)
    g = b @ np.linalg.solve(r, np.swapaxes(b, -1, -2))
    h = np.array(np.broadcast_to(np.asarray(q, dtype=float), (m, n, n)))
    eye = np.eye(n)
    for _ in range(max_iter):
        w = eye + g @ h
        v1 = np.linalg.solve(w, a)
        v2 = np.linalg.solve(w, g)
        at = np.swapaxes(a, -1, -2)
        h_new = h + np.swapaxes(v1, -1, -2) @ h @ a
        g = g + a @ v2 @ at
        g = 0.5 * (g + np.swapaxes(g, -1, -2))
        h_new = 0.5 * (h_new + np.swapaxes(h_new, -1, -2))
        a = a @ v1
        step = np.abs(h_new - h).max(axis=(-2, -1))
        h = h_new
        if np.all(step <= 1e-13 * np.abs(h).max(axis=(-2, -1))):
            break
    else:  # pragma: no cover - only for a non-stabilisable / non-detectable model
        raise np.linalg.LinAlgError("doubling iteration for the Riccati equation did not converge")
    return h


def process_noise(bd: np.ndarray) -> np.ndarray:
    """The Kalman filters' process noise on ``[x, xdot, acc]``: mostly through the valve, a little on every
    state. ``bd`` ``(m, 3)`` per unit of normalised action; returns ``(m, 3, 3)``."""
    return 1e-2 * bd[:, :, None] * bd[:, None, :] + np.diag([1e-12, 1e-8, 1e-2])


def kalman_gains(a: np.ndarray, c: np.ndarray, w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Steady-state Kalman gains (current-estimator form) for a stack of models.

    ``x[k+1] = A x[k] + B u[k] + w``, ``y = C x + v``: ``a`` ``(m, n, n)``, ``c`` ``(m, p, n)``, process
    noise ``w`` ``(m, n, n)``, measurement noise ``v`` ``(m, p, p)``. The gain ``L = P C' (C P C' + V)^-1``
    (``(m, n, p)``) corrects the prediction with the new measurement, ``x = x_pred + L (y - C x_pred)``,
    with ``P`` the a-priori covariance from the filter's Riccati equation (`solve_dare_batch`).
    """
    pk = solve_dare_batch(np.swapaxes(a, -1, -2), np.swapaxes(c, -1, -2), w, v)
    ct = np.swapaxes(c, -1, -2)
    return np.swapaxes(np.linalg.solve(c @ pk @ ct + v, c @ pk), -1, -2)  # P C' S^-1


def kalman_predict(
    ad: np.ndarray, bd: np.ndarray, z: np.ndarray, u: np.ndarray, fresh: np.ndarray
) -> np.ndarray:
    """The filters' prediction ``Ad z + Bd u`` row by row (``(n, s, s)``, ``(n, s)``, ``(n, s)``, ``(n,)``);
    rows whose episode starts (``fresh``) predict zero: the piston starts at rest at the linearisation
    point."""
    pred = np.einsum("nij,nj->ni", ad, z) + bd * u[:, None]
    pred[fresh] = 0.0
    return pred


def observation_columns(d: int, fields: Sequence[str] | None = None) -> tuple[int, int, int, int]:
    """``(d, pressure_p, pressure_n, spring_constant)`` column indices of an observation (-1: absent).

    From the env's ``observation_fields`` if given, else inferred from the width ``d``: 4 position only;
    5 adds ``spring_constant``; 6 adds ``pressure_p``, ``pressure_n``; 7 both.
    """
    if fields is not None:
        idx = {name: i for i, name in enumerate(fields)}
        return d, idx.get("pressure_p", -1), idx.get("pressure_n", -1), idx.get("spring_constant", -1)
    layouts = {4: (-1, -1, -1), 5: (-1, -1, 4), 6: (4, 5, -1), 7: (4, 5, 6)}
    if d not in layouts:
        raise ValueError(f"cannot infer the observation layout of width {d}; pass observation_fields")
    return (d, *layouts[d])



class SpringDesigned:
    """What the oracle and the MPC share: rows of a batch, each with the design for its spring.

    A subclass designs for a stack of new springs at once in ``_solve`` (caching each design under
    ``_key(spring)`` in ``_designs``), says in ``_design_rows`` which per-row arrays take which item of
    a design, allocates its rows in ``_allocate`` (``_spring`` NaN, ``_row_key`` NaN) and clears
    episode memory in ``_clear``. `_begin` then reads an observation batch: rows, layout, episode
    starts and the spring of each row, with every row's design in place.
    """

    params: Any
    observation_fields: tuple[str, ...] | None
    _designs: dict[float, tuple[np.ndarray, ...]]
    _n: int
    _layout: tuple[int, int, int, int] | None
    _spring: np.ndarray
    _row_key: list[float]

    @staticmethod
    def _key(spring: float) -> float:
        return round(float(spring), 9)

    def _solve(self, springs: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _allocate(self, n: int) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _clear(self, rows: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _design_rows(self) -> tuple[tuple[np.ndarray, int], ...]:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self, num_envs: int | None = None) -> None:
        """New episode on every row (``num_envs``: that many rows)."""
        if num_envs is not None:
            self._allocate(int(num_envs))
        elif self._n:
            self._clear(np.ones(self._n, dtype=bool))

    def forget(self) -> None:
        """Same as `reset` (nothing is learned)."""
        self.reset()

    def _update_designs(self, springs: np.ndarray) -> None:
        changed = springs != self._spring
        if not changed.any():
            return
        rows = np.flatnonzero(changed)
        unique, inverse = np.unique(springs[rows], return_inverse=True)
        keys = [self._key(s) for s in unique]
        missing = [s for s, key in zip(unique, keys, strict=True) if key not in self._designs]
        if missing:
            self._solve(np.array(missing))
        designs = [self._designs[key] for key in keys]
        for target, j in self._design_rows():
            target[rows] = np.stack([d[j] for d in designs])[inverse]
        for r, j in zip(rows.tolist(), inverse.tolist(), strict=True):
            self._row_key[r] = keys[j]
        self._spring[rows] = springs[rows]

    def _begin(self, observation: Any, episode_start: Any) -> tuple[np.ndarray, bool, np.ndarray]:
        """``(obs (N, d), single, springs (N,))`` with every row's design for its spring in place."""
        obs, single = observation_batch(observation)
        n, d = obs.shape
        if n != self._n:
            self._allocate(n)
        if self._layout is None or self._layout[0] != d:
            self._layout = observation_columns(d, self.observation_fields)
        if episode_start is not None:
            self._clear(np.asarray(episode_start, dtype=bool).reshape(-1))
        isp = self._layout[3]
        springs = obs[:, isp] if isp >= 0 else np.full(n, float(self.params.spring))
        self._update_designs(springs)
        return obs, single, springs

class Oracle(SpringDesigned):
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
        # spring (rounded) -> (ad, bd, k, kalman gain from the position (3,), from both (3, 2))
        self._designs: dict[float, tuple[np.ndarray, ...]] = {}
        self._n = 0
        self._layout: tuple[int, int, int, int] | None = None

    # -- design ----------------------------------------------------------------------------------
    def _solve(self, springs: np.ndarray) -> None:
        """Design for every spring of ``springs`` (N/m, distinct, not cached yet) at once, and cache."""
        springs = np.asarray(springs, dtype=float)
        m = len(springs)
        ad, bd = _motion_models(self.params, self.dt, springs)
        bd = bd * self.params.max_voltage  # per unit of normalised action
        dt = self.dt
        # LQR on [x - r, xdot, acc - (k/M) r, integral of x - r]
        a4 = np.zeros((m, 4, 4))
        a4[:, :3, :3] = ad
        a4[:, 3, 0] = dt
        a4[:, 3, 3] = 1.0
        b4 = np.zeros((m, 4, 1))
        b4[:, :3, 0] = bd
        q = np.diag([self.position_weight, self.velocity_weight, 0.0, self.integral_weight])
        p = solve_dare_batch(a4, b4, q, np.ones((1, 1)))
        bt = np.swapaxes(b4, -1, -2)
        k = np.linalg.solve(1.0 + bt @ p @ b4, bt @ p @ a4)[:, 0, :]
        # Kalman filters (from the position; from position and acc), both solved in one stack
        w = process_noise(bd)
        c2 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        v2 = np.diag(_MEAS_VAR)
        cs = np.zeros((2 * m, 2, 3))
        vs = np.broadcast_to(np.eye(2), (2 * m, 2, 2)).copy()
        cs[:m, 0, 0] = 1.0  # position only: a zero second row with unit variance adds nothing
        vs[:m, 0, 0] = _MEAS_VAR[0]
        cs[m:] = c2
        vs[m:] = v2
        gain = kalman_gains(np.concatenate([ad, ad]), cs, np.concatenate([w, w]), vs)
        gain_pos, gain_full = gain[:m, :, 0], gain[m:]
        for i, s in enumerate(springs):
            self._designs[self._key(s)] = (ad[i], bd[i], k[i], gain_pos[i], gain_full[i])

    def design(self, spring: float, with_pressures: bool) -> tuple[np.ndarray, ...]:
        """LQR and Kalman gains for one spring constant (N/m), cached.

        Returns ``(ad, bd, k, l, c)``: the ZOH model of ``[x, xdot, acc]`` (3x3, (3,)), the state
        feedback gain (4,) on ``[x - r, xdot, acc - (k/M) r, q]``, the Kalman gain (3, m) and the
        measurement matrix (m, 3), ``m = 2`` with the pressures (position, acc), else 1.
        """
        key = self._key(spring)
        if key not in self._designs:
            self._solve(np.array([float(spring)]))
        ad, bd, k, gain_pos, gain_full = self._designs[key]
        if with_pressures:
            return ad, bd, k, gain_full, np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        return ad, bd, k, gain_pos[:, None], np.array([[1.0, 0.0, 0.0]])

    # -- protocol --------------------------------------------------------------------------------
    def _allocate(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"number of rows must be positive, got {n}")
        self._n = n
        self._z = np.zeros((n, 3))
        self._q = np.zeros(n)
        self._u = np.zeros(n)
        self._fresh = np.ones(n, dtype=bool)
        self._spring = np.full(n, np.nan)
        self._row_key = [math.nan] * n
        self._ad = np.zeros((n, 3, 3))
        self._bd = np.zeros((n, 3))
        self._k = np.zeros((n, 4))
        self._l_pos = np.zeros((n, 3))
        self._l_full = np.zeros((n, 3, 2))

    def _clear(self, rows: np.ndarray) -> None:
        self._z[rows] = 0.0
        self._q[rows] = 0.0
        self._u[rows] = 0.0
        self._fresh[rows] = True

    def _design_rows(self) -> tuple[tuple[np.ndarray, int], ...]:
        return ((self._ad, 0), (self._bd, 1), (self._k, 2), (self._l_pos, 3), (self._l_full, 4))

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for ``(d,)`` -> ``(1,)`` or ``(N, d)`` -> ``(N, 1)`` (see the policy protocol)."""
        obs, single, springs = self._begin(observation, episode_start)
        _, ipp, ipn, _ = self._layout
        p = self.params
        x, r = obs[:, 0], obs[:, 1]
        # Kalman filter, current-estimator form: predict with the last action, correct with y_k
        pred = kalman_predict(self._ad, self._bd, self._z, self._u, self._fresh)
        self._fresh[:] = False
        innov_x = (x - pred[:, 0])[:, None]
        if ipp >= 0 and ipn >= 0:
            pp, pn = obs[:, ipp], obs[:, ipn]
            lo, hi = p.p_atm + _CLIP_TOL, p.p_supply - _CLIP_TOL
            # a reading at a limit is the sensor's clip, not the (linear) plant's pressure
            valid = (pp > lo) & (pp < hi) & (pn > lo) & (pn < hi)
            acc = (p.area / p.mass) * ((pp - p.p_p0) - (pn - p.p_n0))
            innov_a = np.where(valid, acc - pred[:, 2], 0.0)[:, None]
            l_x = np.where(valid[:, None], self._l_full[:, :, 0], self._l_pos)
            self._z = pred + l_x * innov_x + self._l_full[:, :, 1] * innov_a
        else:
            self._z = pred + self._l_pos * innov_x
        err = self._z[:, 0] - r
        # deviation from the equilibrium at the setpoint: at rest at x = r the pressure difference
        # holds the spring, acc = (k/M) r (eq. 19)
        acc_ss = (springs / p.mass) * r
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
