"""Fixed-step integration of the nonlinear plant (`pneumatic_gym.nonlinear`) over a batch, compiled.

One control period ``dt`` is ``substeps`` classical Runge-Kutta (RK4) steps of `nonlinear.rates`, the
plant's right-hand side, with the valve command held (zero-order hold, as the env applies an action).
After each substep two projections do what a smooth right-hand side cannot:

- the inelastic end stops: a piston at or past +-L/2 is put on the stop and its outward velocity
  zeroed;
- Karnopp stiction: when the velocity reaches or crosses zero within the substep, or would within the
  next one (a decelerating piston with ``|v| <= |a| h``: the stick band), and the force on the piston
  is at most the breakaway force, the velocity is set to exactly 0; `nonlinear.friction_force` then
  holds the piston until the force exceeds the breakaway force.

A spool lag (``spool_time_constant > 0``) is integrated exactly: over a substep the spool's command
relaxes as ``u + (s - u) exp(-t/tau)``, and the RK4 stages read it at their times (0, h/2, h).

Choose ``substeps`` with `substeps_for` (from `nonlinear.stable_substep`: stable in every reachable
state for the parameters, and accurate: see tests/test_nonlinear_kernel.py). No ``fastmath``: the same
source gives the same numbers compiled and as plain Python (``NUMBA_DISABLE_JIT=1``;
tests/test_nonlinear_kernel.py checks them bit for bit).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from pneumatic_gym.kernels import PlantModel
from pneumatic_gym.plants import nonlinear as _nonlinear
from pneumatic_gym.plants.nonlinear import (
    AREA,
    COULOMB_FRICTION,
    DAMPING,
    MASS,
    MAX_VOLTAGE,
    ROW_FIELDS,
    SPOOL_TIME_CONSTANT,
    SPRING,
    STATIC_FRICTION,
    STROKE,
    NonlinearParams,
    friction_force,
    rates,
    stable_substep,
)

__all__ = [
    "STATE_COLUMNS", "MIN_SUBSTEPS", "NONLINEAR", "advance", "integrate", "rest_states", "substeps_for",
]  # fmt: skip

STATE_COLUMNS = ("p_p", "p_n", "x", "v", "spool")
"""Columns of the kernel's state array (Pa, Pa, m, m/s, V); the spool column is the valve's effective
command, equal to the voltage when the spool is instantaneous."""

_CACHE = False
"""These functions call `pneumatic_gym.nonlinear`'s parts, and numba's cache watches only the file of the
function it caches: a cached integrator would keep running the parts as they were when it was compiled
after nonlinear.py changes (measured). So they compile once per process (about a second); the env
kernels that inline them are cached under a hash of both files (`NONLINEAR.sources`)."""

MIN_SUBSTEPS = 4
"""At least this many substeps per control period, for accuracy where stability alone would allow fewer."""


def substeps_for(params: NonlinearParams, dt: float, spring: float | None = None) -> int:
    """Substeps per control period ``dt`` (s): ``ceil(dt / stable_substep)``, at least `MIN_SUBSTEPS`.

    ``spring`` is the stiffest load spring the env will apply (N/m; default ``params.spring``).
    """
    return max(MIN_SUBSTEPS, math.ceil(dt / stable_substep(params, spring) - 1e-9))


@njit(cache=_CACHE)
def _rk4(row, p_p, p_n, x, v, c0, c1, c2, h):  # noqa: ANN001, ANN202 - compiled, plain floats
    """One RK4 step of `rates`, the command at the stage times 0, h/2, h being c0, c1, c2."""
    a1, b1, x1, v1 = rates(row, p_p, p_n, x, v, c0)
    hh = 0.5 * h
    a2, b2, x2, v2 = rates(row, p_p + hh * a1, p_n + hh * b1, x + hh * x1, v + hh * v1, c1)
    a3, b3, x3, v3 = rates(row, p_p + hh * a2, p_n + hh * b2, x + hh * x2, v + hh * v2, c1)
    a4, b4, x4, v4 = rates(row, p_p + h * a3, p_n + h * b3, x + h * x3, v + h * v3, c2)
    sixth = h / 6.0
    return (p_p + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
            p_n + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
            x + sixth * (x1 + 2.0 * x2 + 2.0 * x3 + x4),
            v + sixth * (v1 + 2.0 * v2 + 2.0 * v3 + v4))  # fmt: skip


@njit(cache=_CACHE)
def _project(row, p_p, p_n, x, v, v_old, h):  # noqa: ANN001, ANN202
    """End stops, then the Karnopp stick test; returns the new ``(x, v)``."""
    half = 0.5 * row[STROKE]
    if x >= half:
        x = half
        if v > 0.0:
            v = 0.0
    elif x <= -half:
        x = -half
        if v < 0.0:
            v = 0.0
    f_s = row[STATIC_FRICTION]
    if f_s > 0.0 or row[COULOMB_FRICTION] > 0.0:
        applied = row[AREA] * (p_p - p_n) - row[SPRING] * x
        stop = (v_old > 0.0 and v <= 0.0) or (v_old < 0.0 and v >= 0.0)
        if not stop and v != 0.0:
            net = applied - row[DAMPING] * v
            accel = (net - friction_force(row, v, net)) / row[MASS]
            stop = accel * v < 0.0 and abs(v) <= abs(accel) * h  # it would stop within a substep
        if stop and abs(applied) <= f_s:
            v = 0.0
    return x, v


@njit(cache=_CACHE)
def advance(row, p_p, p_n, x, v, s, u, dt, substeps):  # noqa: ANN001, ANN201
    """One control period ``dt`` of one sub-env: ``substeps`` RK4 steps and projections.

    ``row`` is its parameter row, ``(p_p, p_n, x, v, s)`` its state (`STATE_COLUMNS`), ``u`` the valve
    command (V), held and clipped to ``+-max_voltage``. Returns the new state.
    """
    h = dt / substeps
    u_max = row[MAX_VOLTAGE]
    u = u_max if u > u_max else (-u_max if u < -u_max else u)
    tau = row[SPOOL_TIME_CONSTANT]
    decay_half = math.exp(-0.5 * h / tau) if tau > 0.0 else 0.0
    decay_full = decay_half * decay_half
    if tau <= 0.0:
        s = u
    for _ in range(substeps):
        c1 = u + (s - u) * decay_half
        c2 = u + (s - u) * decay_full
        v_old = v
        p_p, p_n, x, v = _rk4(row, p_p, p_n, x, v, s, c1, c2, h)
        x, v = _project(row, p_p, p_n, x, v, v_old, h)
        s = c2
    return p_p, p_n, x, v, s


@njit(cache=_CACHE)
def integrate(rows, states, voltages, dt, substeps):  # noqa: ANN001, ANN201
    """Advance every row of ``states`` by one control period ``dt`` (s), in place (`advance` per row).

    Parameters
    ----------
    rows : float64 array (N, len(ROW_FIELDS))
        Each sub-env's parameter row (`NonlinearParams.row`, its spring the one in force).
    states : float64 array (N, 5)
        ``[p_p, p_n, x, v, spool]`` per sub-env (`STATE_COLUMNS`), updated in place.
    voltages : float64 array (N,)
        Valve commands (V), held over the period; clipped to ``+-max_voltage``.
    dt : float
        Control period (s).
    substeps : int
        RK4 substeps per period (`substeps_for`).
    """
    for i in range(states.shape[0]):
        p_p, p_n, x, v, s = advance(rows[i], states[i, 0], states[i, 1], states[i, 2], states[i, 3],
                                    states[i, 4], voltages[i], dt, substeps)  # fmt: skip
        states[i, 0] = p_p
        states[i, 1] = p_n
        states[i, 2] = x
        states[i, 3] = v
        states[i, 4] = s


def rest_states(params: NonlinearParams, n: int = 1) -> np.ndarray:
    """``n`` kernel states at rest at mid-stroke at the rest pressure, spool at 0 V, shape (n, 5)."""
    p0 = params.rest_pressure
    out = np.zeros((n, 5))
    out[:, 0] = p0
    out[:, 1] = p0
    return out


# -- the plant functions of the env kernels (the plug-in point of pneumatic_gym.kernels) -------------
# field-major tables (pneumatic_gym.kernels): z, the state, a column per sub-env with the position first
# (as the env kernels need); c: the parameter row (`ROW_FIELDS`) of each sub-env as its column (the
# spring the one in force); pc: the constants below, then the base parameter row.
Z_X, Z_V, Z_PP, Z_PN, Z_SPOOL = range(5)
N_STATE = 5
N_COEF = len(ROW_FIELDS)
PC_DT, PC_SUBSTEPS, PC_P0, PC_P_ATM, PC_P_SUPPLY, PC_OBS_LO, PC_OBS_HI, PC_ROW = range(8)


@njit(inline="always")
def plant_step(z, c, pc, i, u):  # noqa: ANN001, ANN201
    p_p, p_n, x, v, s = advance(c[:, i], z[Z_PP, i], z[Z_PN, i], z[Z_X, i], z[Z_V, i], z[Z_SPOOL, i], u,
                                pc[PC_DT], int(pc[PC_SUBSTEPS]))  # fmt: skip
    z[Z_X, i] = x
    z[Z_V, i] = v
    z[Z_PP, i] = p_p
    z[Z_PN, i] = p_n
    z[Z_SPOOL, i] = s


@njit(inline="always")
def plant_observe(z, c, pc, i):  # noqa: ANN001, ANN201
    """The true pressures, inside the observation box; valid: both inside ``[p_atm, p_supply]``."""
    pp, pn = z[Z_PP, i], z[Z_PN, i]
    lo, hi = pc[PC_P_ATM], pc[PC_P_SUPPLY]
    valid = lo <= pp <= hi and lo <= pn <= hi
    lo, hi = pc[PC_OBS_LO], pc[PC_OBS_HI]
    pp = lo if pp < lo else (hi if pp > hi else pp)
    pn = lo if pn < lo else (hi if pn > hi else pn)
    return pp, pn, valid


@njit(inline="always")
def plant_load_change(z, c, pc, i, spring_before, spring_after):  # noqa: ANN001, ANN201
    c[SPRING, i] = spring_after


@njit(inline="always")
def plant_reset(z, c, pc, i, spring_before, spring_after, init):  # noqa: ANN001, ANN201
    """The base parameter row with the episode's first spring; the state ``init``, absolute
    ``[x, v, p_p, p_n, spool]`` (`initial_state`, `rest_state`)."""
    for r in range(N_COEF):
        c[r, i] = pc[PC_ROW + r]
    c[SPRING, i] = spring_before
    z[Z_X, i] = init[0]
    z[Z_V, i] = init[1]
    z[Z_PP, i] = init[2]
    z[Z_PN, i] = init[3]
    z[Z_SPOOL, i] = init[4]


def design_spring(config: Any) -> float:
    """The stiffest load spring the env's substeps are chosen for (N/m): twice the LoadContext's largest
    (the bound an observed spring may reach) or the parameters' spring, whichever is larger."""
    return max(float(config.params.spring), 2.0 * float(config.load.spring_bounds[1]))


def constants(config: Any) -> np.ndarray:
    """``pc`` of an `EnvConfig` with `NonlinearParams`: dt, substeps, rest pressure, pressure bounds, row."""
    from pneumatic_gym.envs.core import observed_pressure_range

    p = config.params
    pc = np.zeros(PC_ROW + N_COEF)
    pc[PC_DT] = config.dt
    pc[PC_SUBSTEPS] = substeps_for(p, config.dt, design_spring(config))
    pc[PC_P0] = p.rest_pressure
    pc[PC_P_ATM], pc[PC_P_SUPPLY] = p.p_atm, p.p_supply
    pc[PC_OBS_LO], pc[PC_OBS_HI] = observed_pressure_range(p)
    pc[PC_ROW:] = p.row
    return pc


def rest_state(config: Any) -> tuple[float, ...]:
    """``init`` of a reset without the ``initial_state`` option: at rest at mid-stroke, both chambers at
    the rest pressure, the spool at 0 V (``[0, 0, p0, p0, 0]``)."""
    p0 = float(config.params.rest_pressure)
    return (0.0, 0.0, p0, p0, 0.0)


def initial_state(config: Any, episode: Any) -> tuple[float, ...]:
    """``init`` of a reset: the ``initial_state`` option's absolute state ``[p_p, p_n, x, v(, spool)]``
    (validated by `core.check_initial_state`), reordered position first (``[x, v, p_p, p_n, spool]``, the
    spool at 0 V unless given), or `rest_state` without the option."""
    if episode.start is None:
        init = rest_state(config)
    else:
        pp, pn, x, v, *spool = episode.start
        init = (x, v, pp, pn, spool[0] if spool else 0.0)
    top = design_spring(config)
    spring = max(episode.schedule.before, episode.schedule.after)
    if spring > top:
        raise ValueError(
            f"reset option spring constant {spring} N/m exceeds the {top} N/m the nonlinear env's substeps "
            "are chosen for (twice the LoadContext's largest spring): widen the LoadContext"
        )
    return init


NONLINEAR = PlantModel(
    name="nonlinear",
    n_state=N_STATE,
    n_coef=N_COEF,
    functions={"plant_step": plant_step, "plant_observe": plant_observe,
               "plant_load_change": plant_load_change, "plant_reset": plant_reset},  # fmt: skip
    constants=constants,
    initial_state=initial_state,
    rest_state=rest_state,
    sources=(__file__, _nonlinear.__file__),
)
"""The nonlinear plant (`PneumaticPositionNonlinear-v0`): z = [x, v, p_p, p_n, spool], c = parameter rows."""
