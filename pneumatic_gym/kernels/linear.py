"""Kernels of the linear plant (eqs. 12-22): the exact ZOH step in motion coordinates, and its coefficients.

The state of sub-env ``i`` is the column ``z[:, i] = [dx, dxdot, q, sigma]`` (`plant.motion_step`'s
reduced coordinates plus the pressure-sum mode; the tables are field-major, see `pneumatic_gym.kernels`);
its coefficients are the column ``c[:, i]``: the 9 ZOH coefficients (`plant.MOTION_COEFFICIENTS`)
for the spring in force and the spring-dependent pressure coefficients ``px``, ``nx``
(`plant.pressure_coefficients`); a load change computes the new spring's (a reset does not compute
them in advance: the table a step reads stays small). The operations and their order are those of
the NumPy code these kernels replaced, so the numbers are the same bit for bit on one machine.
`LINEAR` is the `PlantModel` the envs step (see `pneumatic_gym.kernels`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from pneumatic_gym.kernels import PlantModel
from pneumatic_gym.plants.linear import motion_update, motion_zoh, pressure_coefficients, sum_mode_gain

# rows of the state table z
X, V, Q, SIGMA = 0, 1, 2, 3
N_STATE = 4
# rows of the coefficient table c: the coefficients for the spring in force (88 bytes a sub-env;
# the load change computes the new ones when it comes, rather than every reset storing them)
COEF, PX, NX = 0, 9, 10
N_COEF = 11
# entries of the constants pc (from `constants`)
(PS, PQ, NS, NQ, LO_P, HI_P, LO_N, HI_N, P_P0, P_N0, P_ATM, P_SUPPLY, MASS, SUM_GAIN_DT, KP, BETA, GAMMA,
 DT, AREA, AP_INV, AN_INV) = range(21)  # fmt: skip
N_CONST = 21


# -- the plant functions of the env kernels (see pneumatic_gym.kernels) ------------------------------


@njit(inline="always")
def plant_step(z, c, pc, i, u):  # type: ignore[no-untyped-def]
    x, v, q = motion_update(c[0, i], c[1, i], c[2, i], c[3, i], c[4, i], c[5, i], c[6, i], c[7, i],
                            c[8, i], z[X, i], z[V, i], z[Q, i], u)  # fmt: skip
    z[X, i] = x
    z[V, i] = v
    z[Q, i] = q
    # the pressure-sum mode integrates the voltage (zero gain for a symmetric cylinder: sigma kept as it
    # is, a select, so that the store is unconditional; a conditional store kept LLVM's vectorised loop
    # from ever running: its run-time overlap check of the row with itself always failed)
    g = pc[SUM_GAIN_DT]
    sigma = z[SIGMA, i]
    z[SIGMA, i] = sigma + g * u if g != 0.0 else sigma


@njit(inline="always")
def plant_observe(z, c, pc, i):  # type: ignore[no-untyped-def]
    x, q, sigma = z[X, i], z[Q, i], z[SIGMA, i]
    dpp = pc[PQ] * q + c[PX, i] * x + pc[PS] * sigma  # plant.chamber_pressure_deviations
    dpn = pc[NQ] * q + c[NX, i] * x + pc[NS] * sigma
    # branch-free (a step over 8192 sub-envs 10 % faster than with `and` and conditional expressions;
    # the same numbers: the state is finite, and lo > 0 leaves no signed zero to choose between)
    valid = (pc[LO_P] <= dpp) & (dpp <= pc[HI_P]) & (pc[LO_N] <= dpn) & (dpn <= pc[HI_N])
    lo, hi = pc[P_ATM], pc[P_SUPPLY]
    pp = min(max(pc[P_P0] + dpp, lo), hi)
    pn = min(max(pc[P_N0] + dpn, lo), hi)
    return pp, pn, valid


@njit
def _coefficients_into(c, pc, i, spring):  # type: ignore[no-untyped-def]
    """The coefficients of sub-env ``i`` for ``spring`` (the same numbers as `plant.motion_coefficients`
    and `plant.pressure_coefficients` give: same closed form, same operations)."""
    r = motion_zoh((spring + pc[KP]) / pc[MASS], pc[BETA], pc[GAMMA], pc[DT])
    for row in range(9):
        c[COEF + row, i] = r[row]
    dx = spring / pc[AREA]  # plant.pressure_coefficients: ap inv (k / A), -an inv (k / A)
    c[PX, i] = pc[AP_INV] * dx
    c[NX, i] = pc[AN_INV] * dx


@njit(inline="always")
def plant_load_change(z, c, pc, i, spring_before, spring_after):  # type: ignore[no-untyped-def]
    _coefficients_into(c, pc, i, spring_after)
    z[Q, i] = z[Q, i] + (spring_before - spring_after) / pc[MASS] * z[X, i]  # q is taken with k


@njit(inline="always")
def plant_reset(z, c, pc, i, spring_before, spring_after, init):  # type: ignore[no-untyped-def]
    _coefficients_into(c, pc, i, spring_before)
    for row in range(N_STATE):
        z[row, i] = init[row]


def constants(config: Any) -> np.ndarray:
    """The plant constants ``pc`` of an `EnvConfig` (same Python float operations as `plant.py`)."""
    p = config.params
    ps, pq, _, ns, nq, _ = pressure_coefficients(p, 0.0)
    ap, an = p._alpha
    inv = 1.0 / (ap + an)
    pc = np.zeros(N_CONST)
    pc[PS], pc[PQ], pc[NS], pc[NQ] = ps, pq, ns, nq
    pc[LO_P], pc[HI_P] = p.p_atm - p.p_p0, p.p_supply - p.p_p0
    pc[LO_N], pc[HI_N] = p.p_atm - p.p_n0, p.p_supply - p.p_n0
    pc[P_P0], pc[P_N0], pc[P_ATM], pc[P_SUPPLY] = p.p_p0, p.p_n0, p.p_atm, p.p_supply
    pc[MASS] = p.mass
    pc[SUM_GAIN_DT] = sum_mode_gain(p) * config.dt
    pc[KP], pc[BETA], pc[GAMMA], pc[DT] = p.pneumatic_stiffness, p.damping / p.mass, p.k1, config.dt
    pc[AREA], pc[AP_INV], pc[AN_INV] = p.area, ap * inv, -an * inv
    return pc


def initial_state(config: Any, episode: Any) -> tuple[float, ...]:
    """``(dx, dxdot, q, sigma)`` at t = 0 (`core.draw_episode` computes it from ``initial_state``)."""
    return tuple(episode.motion)


LINEAR = PlantModel(
    name="linear",
    n_state=N_STATE,
    n_coef=N_COEF,
    functions={"plant_step": plant_step, "plant_observe": plant_observe,
               "plant_load_change": plant_load_change, "plant_reset": plant_reset},  # fmt: skip
    constants=constants,
    initial_state=initial_state,
    sources=(__file__,),
)
"""The linear plant of eqs. 12-22 (`PneumaticPosition-v0`)."""
