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

import math
from typing import Any

import numpy as np
from numba import njit

from pneumatic_gym.kernels import PlantModel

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


@njit(cache=True)
def motion_zoh(alpha: float, beta: float, gamma: float, h: float) -> tuple[float, ...]:
    """Exact ZOH of the motion model in closed form, one member, in the `plant.MOTION_COEFFICIENTS` layout.

    The model ``dx' = dxdot``, ``dxdot' = -beta dxdot + q``, ``q' = -alpha dxdot + gamma u`` has the
    poles ``0`` and ``-beta/2 +- sqrt(beta^2/4 - alpha)``. With ``s = beta/2`` and ``w^2 = alpha - s^2``,
    the ``(dxdot, q)`` block of ``expm(A h)`` is ``e^{-sh} [[C - sS, S], [-alpha S, C + sS]]`` where
    ``C = cos(wh)``, ``S = sin(wh)/w`` (``cosh``, ``sinh`` when overdamped, ``S = h`` at ``w = 0``). The
    integrals this block gives the position row and ``Bd`` follow from ``int_0^h Phi = M^-1 (Phi - I)``:
    ``a01 = a12``, ``a02 = (1 - a22)/alpha``, ``b0 = gamma (h - a12 - beta a02)/alpha``, ``b1 = gamma a02``,
    ``b2 = gamma (a12 + beta a02)``. Where the step is short against the plant (``(beta + sqrt(alpha)) h
    <= 1``) those differences cancel, so ``a02`` and ``b0`` come from the Taylor series of the impulse
    response instead (``y'' + beta y' + alpha y = 0``, ``y(0) = 0``, ``y'(0) = 1``; ``a02`` is its
    integral, ``b0 / gamma`` its double integral). Elementwise relative error against a 40-digit matrix
    exponential (tests/test_plant.py): below 1e-12 for under- and critically damped plants (damping ratio
    up to 1, the pneumatic range), below 1e-8 up to a damping ratio of about 100, where ``b0``'s
    difference cancels. Scalar arithmetic, so a member's coefficients never depend on the batch it was
    computed in.
    """
    s = 0.5 * beta
    w2 = alpha - s * s
    if w2 >= 0.0:  # a complex (or double) pole pair
        w = math.sqrt(w2)
        e = math.exp(-s * h)
        half = math.sin(0.5 * w * h)
        ec = e * (1.0 - 2.0 * half * half)  # e^{-sh} cos(wh), accurate where cos(wh) is near 1
        es = e * (math.sin(w * h) / w if w > 0.0 else h)
    else:  # overdamped: two real poles
        w = math.sqrt(-w2)
        if w * h <= 1.0:
            e = math.exp(-s * h)
            ec = e * math.cosh(w * h)
            es = e * math.sinh(w * h) / w
        else:  # e^{-sh} cosh(wh) and e^{-sh} sinh(wh)/w as two decaying exponentials (no overflow)
            fast, slow = math.exp(-(s + w) * h), math.exp(-(s - w) * h)
            ec, es = 0.5 * (slow + fast), (slow - fast) / (2.0 * w)
    a22 = ec + s * es
    bh, ah2 = beta * h, alpha * h * h
    if bh + math.sqrt(ah2) <= 1.0:
        # scaled Taylor coefficients d_n = y^(n)(0) h^n / n!; a02 = h sum d_n/(n+1), b0 = gamma h^2 sum
        # d_n/((n+1)(n+2)); |d_n| falls like rho^n/n!, so some 20 terms reach double precision
        d0, d1 = 0.0, h
        i1 = i2 = 0.0
        n = 0
        while True:
            i1 += d0 / (n + 1)
            i2 += d0 / ((n + 1) * (n + 2))
            d0, d1 = d1, -(bh * (n + 1) * d1 + ah2 * d0) / ((n + 2) * (n + 1))
            n += 1
            if n > 3 and abs(d0) + abs(d1) <= 1e-18 * h:
                break
        a02 = h * i1
        b0 = gamma * h * h * i2
    else:
        a02 = (1.0 - a22) / alpha
        b0 = gamma * (h - es - beta * a02) / alpha
    return (es, a02, ec - s * es, es, -alpha * es, a22, b0, gamma * a02, gamma * (es + beta * a02))


@njit(cache=True)
def motion_zoh_batch(springs, kp, mass, beta, gamma, h, out):  # type: ignore[no-untyped-def]
    """`motion_zoh` for each spring constant into ``out`` (shape ``(9, m)``): ``alpha = (k + kp) / mass``."""
    for j in range(springs.shape[0]):
        r = motion_zoh((springs[j] + kp) / mass, beta, gamma, h)
        for row in range(9):
            out[row, j] = r[row]


@njit(cache=True)
def motion_update(c0, c1, c2, c3, c4, c5, c6, c7, c8, x, v, q, u):  # type: ignore[no-untyped-def]
    """One ZOH step ``z[k+1] = Ad z[k] + Bd u[k]`` of ``z = [dx, dxdot, q]`` (`plant.motion_step`)."""
    return (x + c0 * v + c1 * q + c6 * u,
            c2 * v + c3 * q + c7 * u,
            c4 * v + c5 * q + c8 * u)  # fmt: skip


@njit(cache=True)
def motion_update_batch(c, x, v, q, u, out):  # type: ignore[no-untyped-def]
    """`motion_update` for a batch: ``c`` of shape ``(9, N)``, the new state into ``out[:3]``."""
    for i in range(x.shape[0]):
        r = motion_update(c[i, 0], c[i, 1], c[i, 2], c[i, 3], c[i, 4], c[i, 5], c[i, 6], c[i, 7], c[i, 8],
                          x[i], v[i], q[i], u[i])  # fmt: skip
        out[0, i], out[1, i], out[2, i] = r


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
    from pneumatic_gym.plant import pressure_coefficients, sum_mode_gain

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
