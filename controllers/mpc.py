"""Constrained linear MPC on the exact plant model, knowing the load: the valve limit as a hard bound.

The model-based bound of the benchmark beside `controllers.oracle.Oracle` (LQG with integral action),
which clips an unconstrained law at the valve: this controller plans with the limit instead.

* **Model.** The oracle's exact zero-order-hold model of eq. 22 in ``z = [x, xdot, acc]``
  (`controllers.oracle.motion_model`), at the spring constant the observation reports:
  ``env_requirements = {"observe_spring": True}``, as the oracle declares it (the harness configures
  the env). The position is the only other measurement it uses.
* **Offset-free formulation.** An input disturbance ``d`` (in units of the normalised action) is
  estimated with the state: ``z[k+1] = Ad z[k] + Bd (u[k] + d[k])``, ``d[k+1] = d[k]``. One disturbance
  for one measured output, so any constant disturbance or model error (a wrong spring, a valve offset)
  leaves no steady-state position error wherever the loop settles (Pannocchia and Rawlings, 2003).
  The steady state at the setpoint ``r`` is ``x = r``, ``xdot = 0``, ``acc = (k/M) r`` (the pressure
  difference holds the spring, eq. 19) and ``u = -d``.
* **Estimator.** The oracle's steady-state Kalman filter in current-estimator form
  (`controllers.oracle.kalman_gains`, `kalman_predict`, the same process and measurement noise) on the
  model augmented with ``d``, corrected from the measured position.
* **Controller.** Every step, the quadratic program over the next ``horizon`` steps in the deviations
  ``e = z - z_ss`` and ``du = u - u_ss``::

      min  sum_{i=1..N-1} e_i' Q e_i + e_N' P e_N + sum_{i=0..N-1} du_i' R du_i
      s.t. e_{i+1} = Ad e_i + Bd du_i,  -1 <= du_i - d <= 1

  with ``Q = diag(position_weight, velocity_weight, 0)``, ``R = 1`` (the action is in units of full
  valve voltage), and the terminal weight ``P`` the discrete Riccati solution of the same ``Q``, ``R``
  (the LQR's cost-to-go: without active bounds the first move is exactly the LQR's). Condensed in the
  input moves (optionally move-blocked, ``blocks``), it is ``min 1/2 U'HU + (F e_0)'U`` over a box. Its
  Hessian ``H`` depends on the spring only; ``H``, ``F`` and the unconstrained solution ``-H^-1 F e_0``
  are designed once per spring (batched over the springs of a step, cached). Where the unconstrained
  plan already lies inside the box, it is the QP's solution (a convex QP's unconstrained minimiser that
  is feasible is its constrained minimiser) and no solver runs; elsewhere OSQP solves the row's QP,
  warm-started from the row's previous plan shifted by one step, with only ``q`` and the bounds updated
  from step to step (``P`` when the spring changes).
* **Batched.** Observations ``(N, d)``: one small QP per row that needs it, each row with its own OSQP
  object (created at the row's first constrained step in an episode and dropped at its episode end),
  so a row's numbers do not depend on the other rows: batched equals single.

``osqp`` is an optional dependency: ``pip install "pneumatic-gym[mpc]"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from controllers.fuzzy import _positive
from controllers.oracle import (
    _MEAS_VAR,
    SpringDesigned,
    _motion_models,
    kalman_gains,
    kalman_predict,
    process_noise,
    solve_dare_batch,
)

__all__ = ["DEFAULT_BLOCKS", "MPC", "prediction_matrices"]

DEFAULT_BLOCKS: tuple[int, ...] = (1, 1, 2, 2, 4, 4, 8, 8)
"""Steps each planned move is held: 8 moves over a 30-step (150 ms) horizon."""
#: A plan outside the box by less than this (normalised action) counts as inside (no QP).
_FEASIBLE_TOL = 1e-6

_INSTALL = 'the MPC controller needs OSQP: pip install "pneumatic-gym[mpc]" (or pip install osqp)'


def _osqp() -> Any:
    try:
        import osqp
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(_INSTALL) from exc
    return osqp


class _QP:
    """One row's box-constrained QP in OSQP: set up through OSQP's public API (``OSQP.setup``); each step
    then updates and solves it through the extension calls that ``OSQP.update`` and ``OSQP.solve`` make
    (``update_data_vec``, ``update_data_mat``, ``warm_start``, ``solve``), without their per-call Python
    (``update`` looks the infinity bound up through a module import each call, ``solve`` builds a
    namespace of every info field): 1.6x less MPC time here, the same solutions bit for bit
    (``tests/test_mpc.py`` scores a scenario both ways). Where the installed OSQP has no such extension
    object (``OSQP._solver``), or with ``direct = False``, the public calls run.
    """

    direct = True
    """Use the extension object when there is one (False: always the public ``update``/``solve``)."""

    def __init__(self, osqp: Any, hess: Any, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 **settings: Any) -> None:  # fmt: skip
        import scipy.sparse as sp

        self.public = osqp.OSQP()
        self.public.setup(P=hess, q=q, A=sp.identity(hess.shape[0], format="csc"), l=lo, u=hi, **settings)
        ext = getattr(self.public, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self._ext = ext if self.direct and all(hasattr(ext, name) for name in needed) else None
        self._inf = float(self.public.constant("OSQP_INFTY")) if self._ext is not None else math.inf

    def update_hessian(self, upper: np.ndarray) -> None:
        """New values of the Hessian's upper-triangle entries (the sparsity of the setup)."""
        if self._ext is None:
            self.public.update(Px=upper)
        else:
            self._ext.update_data_mat(P_x=upper, P_i=None, A_x=None, A_i=None)

    def solve(self, warm: np.ndarray, q: np.ndarray | None = None, lo: np.ndarray | None = None,
              hi: np.ndarray | None = None) -> tuple[np.ndarray, int, str]:  # fmt: skip
        """The solution warm-started at ``warm``, after updating the linear term ``q`` and the bounds
        ``lo``/``hi`` if given (none: the problem as set up), with OSQP's status value and name."""
        if self._ext is None:
            if q is not None:
                self.public.update(q=q, l=lo, u=hi)
            self.public.warm_start(x=warm)
            result = self.public.solve(raise_error=False)
            return result.x, result.info.status_val, result.info.status
        ext = self._ext
        if q is not None:
            ext.update_data_vec(q=q, l=np.maximum(lo, -self._inf), u=np.minimum(hi, self._inf))
        ext.warm_start(warm, None)
        ext.solve()
        info = ext.info
        return ext.solution.x, info.status_val, info.status


def prediction_matrices(
    ad: np.ndarray, bd: np.ndarray, blocks: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Stacked predictions ``E = Phi e_0 + Gamma U`` of a stack of models over a blocked horizon.

    ``ad`` ``(m, n, n)``, ``bd`` ``(m, n)``; ``blocks`` the lengths of the input blocks (each block's
    move held for that many steps), horizon ``N = sum(blocks)``. Returns ``Phi`` ``(m, N, n, n)``
    (``Phi[:, i] = Ad^(i+1)``) and ``Gamma`` ``(m, N, n, len(blocks))``: the state ``i + 1`` steps
    ahead is ``Phi[:, i] e_0 + Gamma[:, i] U``.
    """
    m, n = bd.shape
    horizon = int(sum(blocks))
    block_of = np.repeat(np.arange(len(blocks)), blocks)  # the block each step's move belongs to
    phi = np.empty((m, horizon, n, n))
    gamma = np.zeros((m, horizon, n, len(blocks)))
    power = np.broadcast_to(np.eye(n), (m, n, n)).copy()
    step = np.zeros((m, horizon, n))  # step[:, j] = Ad^j Bd
    for i in range(horizon):
        step[:, i] = np.einsum("mij,mj->mi", power, bd)
        power = ad @ power
        phi[:, i] = power
    for i in range(horizon):
        for j in range(i + 1):  # the move at step j reaches step i + 1 through Ad^(i-j) Bd
            gamma[:, i, :, block_of[j]] += step[:, i - j]
    return phi, gamma


class MPC(SpringDesigned):
    """Constrained linear MPC with an input-disturbance observer, solved by OSQP.

    Parameters
    ----------
    params : pneumatic_gym.PlantParams, optional
        The plant (the default plant if omitted). ``params.spring`` is used where the observation does
        not report the spring constant.
    dt : float
        Sampling time (s).
    blocks : sequence of int
        Move blocking: the number of steps each planned move is held; the prediction horizon is their
        sum. Default: 8 moves over 30 steps (150 ms, about two periods of the piston's resonance),
        finest first; ``(1,) * n`` plans a move for every one of ``n`` steps.
    position_weight : float
        Weight on the position error, per m^2 (the action is in units of full valve voltage).
    velocity_weight : float
        Weight on the velocity, per (m/s)^2.
    acceleration_weight : float
        Weight on the deviation of ``acc = (A/M)(dPp - dPn)`` from its value at rest at the setpoint,
        per (m/s^2)^2.
    disturbance_variance : float
        Random-walk variance of the input disturbance per step (normalised action squared): the speed
        of the offset-free correction.
    terminal_cost : bool
        Weight the last predicted state by the LQR's cost-to-go (default) rather than by ``Q``.
    tolerance : float
        OSQP's absolute and relative tolerance (no polishing: at 1e-6 the plan agrees with an exact
        solve to about 1e-5 of full voltage).
    observation_fields : sequence of str, optional
        Column names (``env.unwrapped.observation_fields``); inferred from the width if omitted
        (`controllers.oracle.observation_columns`).

    Attributes
    ----------
    qp_solves : int
        Row-steps that needed OSQP (on the others the unconstrained plan was inside the valve limit).
    largest_violation : float
        The largest amount by which any planned move (all of a plan, not only the applied one) left the
        valve limit before the final clip: about zero when the constraint is handled (diagnostic).
    """

    #: What the MPC asks of the environment: the load (the model's spring).
    env_requirements: dict[str, Any] = {"observe_spring": True}
    batched = True

    def __init__(
        self,
        params: Any = None,
        dt: float = 0.005,
        blocks: Sequence[int] = DEFAULT_BLOCKS,
        position_weight: float = 1.0e6,
        velocity_weight: float = 10.0,
        acceleration_weight: float = 1.0e-3,
        disturbance_variance: float = 1.0e-6,
        terminal_cost: bool = True,
        tolerance: float = 1.0e-6,
        observation_fields: Sequence[str] | None = None,
    ) -> None:
        self._osqp = _osqp()
        if params is None:
            from pneumatic_gym import PlantParams

            params = PlantParams()
        self.params = params
        self.dt = _positive("dt", dt)
        blocks = tuple(blocks)
        if not blocks or any(isinstance(b, bool) or int(b) != b or b < 1 for b in blocks):
            raise ValueError(f"blocks must be a non-empty sequence of positive integers, got {blocks!r}")
        self.blocks = tuple(int(b) for b in blocks)
        self.horizon = sum(self.blocks)
        self.position_weight = _positive("position_weight", position_weight)
        non_negative = (("velocity_weight", velocity_weight), ("acceleration_weight", acceleration_weight),
                        ("disturbance_variance", disturbance_variance))  # fmt: skip
        for name, value in non_negative:
            v = float(value)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be non-negative, got {value!r}")
            setattr(self, name, v)
        self.terminal_cost = bool(terminal_cost)
        self.tolerance = _positive("tolerance", tolerance)
        self.observation_fields = None if observation_fields is None else tuple(observation_fields)
        self._designs: dict[float, tuple[np.ndarray, ...]] = {}
        nb = len(self.blocks)
        cols = np.concatenate([np.full(j + 1, j) for j in range(nb)])
        self._triu = (np.concatenate([np.arange(j + 1) for j in range(nb)]), cols)  # CSC order of P
        self._n = 0
        self._layout: tuple[int, int, int, int] | None = None
        self.qp_solves = 0  # rows that needed OSQP (the others' unconstrained plan was feasible)
        self.largest_violation = 0.0  # largest excess of a plan over the valve limit (diagnostic)

    def config(self) -> dict[str, Any]:
        """Constructor arguments (without the plant)."""
        return {"dt": self.dt, "blocks": list(self.blocks),
                "position_weight": self.position_weight, "velocity_weight": self.velocity_weight,
                "acceleration_weight": self.acceleration_weight,
                "disturbance_variance": self.disturbance_variance, "terminal_cost": self.terminal_cost,
                "tolerance": self.tolerance}  # fmt: skip

    def __repr__(self) -> str:
        return "MPC(" + ", ".join(f"{k}={v!r}" for k, v in self.config().items()) + ")"

    # -- design ----------------------------------------------------------------------------------
    def _solve(self, springs: np.ndarray) -> None:
        """Design for every spring of ``springs`` (N/m, distinct, not cached yet) at once, and cache."""
        springs = np.asarray(springs, dtype=float)
        m = len(springs)
        ad, bd = _motion_models(self.params, self.dt, springs)
        bd = bd * self.params.max_voltage  # per unit of normalised action
        q = np.diag([self.position_weight, self.velocity_weight, self.acceleration_weight])
        phi, gamma = prediction_matrices(ad, bd, self.blocks)
        weights = np.broadcast_to(q, (m, self.horizon, 3, 3)).copy()
        if self.terminal_cost:
            weights[:, -1] = solve_dare_batch(ad, bd[:, :, None], q, np.ones((1, 1)))
        qg = weights @ gamma  # (m, N, 3, nb)
        blocks = np.asarray(self.blocks, dtype=float)
        hess = np.einsum("mian,miak->mnk", gamma, qg) + np.diag(blocks)  # R = 1 per step of each block
        hess = 0.5 * (hess + np.swapaxes(hess, -1, -2))
        lin = np.einsum("mian,miab->mnb", qg, phi)  # F: the QP's q is F e_0
        plan = np.linalg.solve(hess, lin)  # the unconstrained plan is -plan e_0
        # Kalman filter on [x, xdot, acc, d] from the position
        a4 = np.zeros((m, 4, 4))
        a4[:, :3, :3] = ad
        a4[:, :3, 3] = bd
        a4[:, 3, 3] = 1.0
        b4 = np.zeros((m, 4))
        b4[:, :3] = bd
        w = np.zeros((m, 4, 4))
        w[:, :3, :3] = process_noise(bd)
        w[:, 3, 3] = self.disturbance_variance
        c = np.zeros((m, 1, 4))
        c[:, 0, 0] = 1.0
        gain = kalman_gains(a4, c, w, np.full((m, 1, 1), _MEAS_VAR[0]))[:, :, 0]
        for i, s in enumerate(springs):
            self._designs[self._key(s)] = (a4[i], b4[i], gain[i], hess[i], lin[i], plan[i])

    def design(self, spring: float) -> tuple[np.ndarray, ...]:
        """The design for one spring constant (N/m), cached.

        Returns ``(a, b, l, H, F, G)``: the estimator's model of ``[x, xdot, acc, d]`` (4x4, (4,)) and
        Kalman gain (4,), the QP's Hessian ``H`` (nb x nb) and linear term ``F`` (``q = F e_0``,
        nb x 3), and the unconstrained plan ``G = H^-1 F`` (``U = -G e_0``).
        """
        key = self._key(spring)
        if key not in self._designs:
            self._solve(np.array([float(spring)]))
        return self._designs[key]

    # -- protocol --------------------------------------------------------------------------------
    def _allocate(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"number of rows must be positive, got {n}")
        nb = len(self.blocks)
        self._n = n
        self._s = np.zeros((n, 4))
        self._u = np.zeros(n)
        self._fresh = np.ones(n, dtype=bool)
        self._spring = np.full(n, np.nan)
        self._row_key = [math.nan] * n
        self._a = np.zeros((n, 4, 4))
        self._b = np.zeros((n, 4))
        self._l = np.zeros((n, 4))
        self._lin = np.zeros((n, nb, 3))
        self._plan = np.zeros((n, nb, 3))
        self._previous = np.zeros((n, nb))  # the last plan of absolute moves (for the warm start)
        self._solvers: list[Any] = [None] * n
        self._solver_key: list[float] = [math.nan] * n

    def _clear(self, rows: np.ndarray) -> None:
        self._s[rows] = 0.0
        self._u[rows] = 0.0
        self._previous[rows] = 0.0
        self._fresh[rows] = True
        for i in np.flatnonzero(rows):
            self._solvers[i] = None  # a fresh OSQP object per episode: its numbers depend on that alone
            self._solver_key[i] = math.nan

    def _design_rows(self) -> tuple[tuple[np.ndarray, int], ...]:
        return ((self._a, 0), (self._b, 1), (self._l, 2), (self._lin, 4), (self._plan, 5))

    def _qp(self, row: int, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, warm: np.ndarray) -> np.ndarray:
        """OSQP on one row's QP (the row's solver, set up or given the new Hessian as needed)."""
        key = self._row_key[row]
        hess = self._designs[key][3]
        solver = self._solvers[row]
        if solver is None:
            import scipy.sparse as sp

            nb = len(self.blocks)
            rows, cols = self._triu
            p = sp.csc_matrix((hess[rows, cols], (rows, cols)), shape=(nb, nb))
            solver = _QP(self._osqp, p, q, lo, hi, verbose=False, eps_abs=self.tolerance,
                         eps_rel=self.tolerance, polishing=False, max_iter=20000,
                         warm_starting=True)  # fmt: skip
            self._solvers[row] = solver
            x, status_val, status = solver.solve(warm)
        else:
            if self._solver_key[row] != key:
                solver.update_hessian(hess[self._triu])
            x, status_val, status = solver.solve(warm, q, lo, hi)
        self._solver_key[row] = key
        if status_val not in (1, 2):  # solved, solved inaccurate
            raise RuntimeError(f"OSQP failed on an MPC step: {status}")
        self.qp_solves += 1
        return np.clip(x, lo, hi)  # inside the bounds to OSQP's tolerance before the clip

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for ``(d,)`` -> ``(1,)`` or ``(N, d)`` -> ``(N, 1)`` (see the policy protocol)."""
        obs, single, springs = self._begin(observation, episode_start)
        p = self.params
        x, r = obs[:, 0], obs[:, 1]
        pred = kalman_predict(self._a, self._b, self._s, self._u, self._fresh)
        self._fresh[:] = False
        self._s = pred + self._l * (x - pred[:, 0])[:, None]
        dist = self._s[:, 3]
        # deviation from the steady state at the setpoint: at rest at x = r, acc = (k/M) r (eq. 19)
        e0 = np.stack([self._s[:, 0] - r, self._s[:, 1], self._s[:, 2] - (springs / p.mass) * r], axis=1)
        moves = -np.einsum("nbi,ni->nb", self._plan, e0)  # the unconstrained plan, du = u + d
        lo, hi = (-1.0 + dist)[:, None], (1.0 + dist)[:, None]
        outside = (moves < lo - _FEASIBLE_TOL) | (moves > hi + _FEASIBLE_TOL)
        for i in np.flatnonzero(outside.any(axis=1)):
            warm = np.empty_like(self._previous[i])
            warm[:-1], warm[-1] = self._previous[i, 1:], self._previous[i, -1]
            moves[i] = self._qp(i, self._lin[i] @ e0[i], np.full(len(self.blocks), lo[i, 0]),
                                np.full(len(self.blocks), hi[i, 0]), warm + dist[i])  # fmt: skip
        self._previous = moves - dist[:, None]
        excess = float(np.abs(self._previous).max()) - 1.0
        self.largest_violation = max(self.largest_violation, excess)
        u = np.clip(moves[:, 0] - dist, -1.0, 1.0)
        self._u = u
        out = u.astype(np.float32)[:, None]
        return (out[0] if single else out), state

    __call__ = predict
