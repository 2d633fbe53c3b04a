"""The paper's linearised pneumatic cylinder: parameters, state space, transfer function, exact ZOH.

Physics only: frozen dataclasses and pure functions, no mutable state (the environment holds that).

The model (paper, eqs. 12-19), all quantities deviations from the operating point at mid-stroke:

    M dx'' + C dx' + k dx = A (dPp - dPn)                        (12, 19)
    dPp' = -(gamma A Pp0 / Vp0) dx' + K (gamma R Ts / Vp0) dv      (17)
    dPn' = +(gamma A Pn0 / Vn0) dx' - K (gamma R Ts / Vn0) dv      (18)

and the position transfer function (eq. 22)

    G(s) = dx(s) / dv(s) = k1 / (s (s^2 + (C/M) s + k2)),
    k1 = (gamma A R Ts K / M) (1/Vp0 + 1/Vn0),
    k2 = k/M + (gamma A^2 / M) (Pp0/Vp0 + Pn0/Vn0).

The paper's matrix (21) does not match its own state order ``[dPp, dPn, dxdot, dx]``; we derive the matrix
from eqs. 17-19 in the order ``X = [dPp, dPn, dx, dxdot]`` (DESIGN.md) and check it against eq. 22 in the
tests. Only the pressure difference drives the piston, so the position dynamics are third order. The
environment therefore steps the *motion coordinates* ``z = [dx, dxdot, q]`` with
``q = (A (dPp - dPn) - k dx) / M`` (a similarity transform of the piston part of the model), plus the pressure
*sum mode* ``sigma = alpha_n dPp + alpha_p dPn``, which the piston never sees (the unobservable mode of the
4-state realisation: a pure integrator of the voltage, with zero gain for a symmetric cylinder).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from pneumatic_gym.params_file import load_params, save_params
from pneumatic_gym.validation import real_number

__all__ = [
    "PlantParams",
    "DiscretePlant",
    "state_space",
    "motion_state_space",
    "transfer_function",
    "discretize",
    "motion_coefficients",
    "motion_step",
    "MOTION_COEFFICIENTS",
    "sum_mode_gain",
    "paper_state_from_motion",
    "pressure_coefficients",
    "chamber_pressure_deviations",
    "motion_from_paper_state",
    "expm_batch",
    "to_scipy",
    "to_control",
]

_POSITIVE = (
    "mass", "area", "p_p0", "p_n0", "v_p0", "v_n0", "gamma", "gas_constant", "temperature",
    "valve_gain", "max_voltage", "stroke", "p_supply", "p_atm",
)  # fmt: skip
_NON_NEGATIVE = ("damping", "spring")


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the cylinder, valve and load (SI units).

    The paper gives no numbers; these defaults are a design choice documented in
    ``docs/reproduction.md`` (25 mm bore, 6 bar abs supply, mid-stroke operating point).

    Parameters
    ----------
    mass : float
        Moving mass M (kg).
    damping : float
        Viscous damping C (N s/m).
    spring : float
        Load spring constant k (N/m); the paper changes it at t = 196 s.
    area : float
        Piston area A (m^2).
    p_p0, p_n0 : float
        Operating absolute pressures of chambers p and n (Pa).
    v_p0, v_n0 : float
        Chamber volumes at the operating point (m^3).
    gamma : float
        Ratio of specific heats (-).
    gas_constant : float
        Specific gas constant of air R (J/(kg K)).
    temperature : float
        Supply temperature Ts (K).
    valve_gain : float
        Proportional valve constant K, mass flow per volt (kg/(s V)).
    max_voltage : float
        Valve voltage limit (V); the action is the voltage over this.
    stroke : float
        Cylinder stroke (m); the end stops sit at +-stroke/2 about the operating point.
    p_supply, p_atm : float
        Supply and atmospheric absolute pressures (Pa); the linear model is physical only while
        both chamber pressures stay between them.

    Raises
    ------
    ValueError
        Naming the field, for a NaN or infinite value, a non-positive quantity that must be positive,
        a negative damping or spring, or operating pressures outside ``[p_atm, p_supply]``.

    Examples
    --------
    >>> p = PlantParams()
    >>> round(p.k1, 1), round(p.k2)
    (250.0, 5989)
    >>> PlantParams(spring=3000.0).natural_frequency > p.natural_frequency
    True
    """

    mass: float = 1.0
    damping: float = 20.0
    spring: float = 1000.0
    area: float = 4.909e-4
    p_p0: float = 4.0e5
    p_n0: float = 4.0e5
    v_p0: float = 5.41e-5
    v_n0: float = 5.41e-5
    gamma: float = 1.4
    gas_constant: float = 287.0
    temperature: float = 293.0
    valve_gain: float = 1.17e-4
    max_voltage: float = 10.0
    stroke: float = 0.2
    p_supply: float = 6.0e5
    p_atm: float = 1.013e5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = real_number(f"PlantParams.{f.name}", getattr(self, f.name))
            if not math.isfinite(value):
                raise ValueError(f"PlantParams.{f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, value)  # normalise numpy scalars and ints to float
        for name in _POSITIVE:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"PlantParams.{name} must be positive, got {getattr(self, name)!r}")
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"PlantParams.{name} must be non-negative, got {getattr(self, name)!r}"
                )
        if self.p_supply <= self.p_atm:
            raise ValueError(
                f"PlantParams.p_supply ({self.p_supply}) must exceed p_atm ({self.p_atm})"
            )
        for name in ("p_p0", "p_n0"):
            value = getattr(self, name)
            if not self.p_atm <= value <= self.p_supply:
                raise ValueError(
                    f"PlantParams.{name} = {value} Pa lies outside the range between p_atm "
                    f"({self.p_atm}) and p_supply ({self.p_supply})"
                )

    # -- derived quantities (eq. 22) -------------------------------------------------------------
    @property
    def k1(self) -> float:
        """High-frequency gain of eq. 22, ``(gamma A R Ts K / M)(1/Vp0 + 1/Vn0)`` (m/(V s^3))."""
        return (self.gamma * self.area * self.gas_constant * self.temperature * self.valve_gain
                / self.mass) * (1.0 / self.v_p0 + 1.0 / self.v_n0)  # fmt: skip

    @property
    def k2(self) -> float:
        """Stiffness term of eq. 22, ``k/M + (gamma A^2/M)(Pp0/Vp0 + Pn0/Vn0)`` (s^-2)."""
        return self.spring / self.mass + self.pneumatic_stiffness / self.mass

    @property
    def pneumatic_stiffness(self) -> float:
        """Air-spring stiffness ``gamma A^2 (Pp0/Vp0 + Pn0/Vn0)`` (N/m)."""
        return self.gamma * self.area**2 * (self.p_p0 / self.v_p0 + self.p_n0 / self.v_n0)

    @property
    def natural_frequency(self) -> float:
        """Undamped natural frequency ``sqrt(k2)`` of the piston mode (rad/s)."""
        return math.sqrt(self.k2)

    @property
    def damping_ratio(self) -> float:
        """Damping ratio ``(C/M) / (2 sqrt(k2))`` of the piston mode (-)."""
        return (self.damping / self.mass) / (2.0 * self.natural_frequency)

    @property
    def velocity_gain(self) -> float:
        """Steady piston speed per volt ``k1/k2`` ((m/s)/V): the plant has a free integrator."""
        return self.k1 / self.k2

    def replace(self, **changes: Any) -> PlantParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def save(self, path: str | os.PathLike) -> Path:
        """Write these parameters to ``path`` as JSON, atomically (`pneumatic_gym.params_file`)."""
        return save_params(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> PlantParams:
        """Read a file written by `save` (fields missing: defaults); errors name the file and field."""
        return load_params(cls, path)

    # coefficients of the pressure equations (17)-(18)
    @property
    def _alpha(self) -> tuple[float, float]:
        return (self.gamma * self.area * self.p_p0 / self.v_p0,
                self.gamma * self.area * self.p_n0 / self.v_n0)  # fmt: skip

    @property
    def _beta(self) -> tuple[float, float]:
        g = self.valve_gain * self.gamma * self.gas_constant * self.temperature
        return g / self.v_p0, g / self.v_n0


def state_space(params: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous 4-state model from eqs. 17-19, state ``[dPp, dPn, dx, dxdot]``, input ``dv`` (V).

    Returns ``(A, B, C, D)`` with shapes (4, 4), (4, 1), (1, 4), (1, 1); the output is the position.
    """
    (ap, an), (bp, bn) = params._alpha, params._beta
    m = params.mass
    a = np.array([
        [0.0, 0.0, 0.0, -ap],                                   # eq. 17
        [0.0, 0.0, 0.0, an],                                    # eq. 18
        [0.0, 0.0, 0.0, 1.0],
        [params.area / m, -params.area / m, -params.spring / m, -params.damping / m],  # eq. 19
    ])  # fmt: skip
    b = np.array([[bp], [-bn], [0.0], [0.0]])
    c = np.array([[0.0, 0.0, 1.0, 0.0]])
    d = np.zeros((1, 1))
    return a, b, c, d


def motion_state_space(params: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Third-order realisation of eq. 22 in motion coordinates ``z = [dx, dxdot, q]``.

    ``q = (A (dPp - dPn) - k dx) / M`` is the piston's acceleration before damping (m/s^2). In these
    coordinates the free integrator stands alone (``dx' = dxdot``) and ``(dxdot, q)`` is a second-order
    system of its own, ``dxdot' = -(C/M) dxdot + q``, ``q' = -k2 dxdot + k1 dv``, so the discrete model
    has the structure `motion_step` exploits. Returns ``(A3, B3)``.
    """
    a3 = np.array([
        [0.0, 1.0, 0.0],
        [0.0, -params.damping / params.mass, 1.0],
        [0.0, -params.k2, 0.0],
    ])  # fmt: skip
    b3 = np.array([0.0, 0.0, params.k1])
    return a3, b3


def transfer_function(params: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of eq. 22, ``k1 / (s^3 + (C/M) s^2 + k2 s)``, highest power first."""
    return np.array([params.k1]), np.array([1.0, params.damping / params.mass, params.k2, 0.0])


# -- exact zero-order-hold discretisation ---------------------------------------------------------

_PADE13 = (
    64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
    129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
    40840800.0, 960960.0, 16380.0, 182.0, 1.0,
)  # fmt: skip
_THETA13 = 5.371920351148152


def expm_batch(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack ``(..., n, n)``, vectorised over the stack.

    Higham's (2005) scaling and squaring with the degree-13 Pade approximant, the algorithm behind
    ``scipy.linalg.expm`` (which loops in Python over a stack). Each member gets its own scaling, so a
    member's result does not depend on the others in the stack.
    """
    a = np.asarray(a, dtype=float)
    norm = np.abs(a).sum(axis=-2).max(axis=-1)  # 1-norm of each member
    with np.errstate(divide="ignore"):
        s = np.maximum(0, np.ceil(np.log2(norm / _THETA13))).astype(int)
    a = a * np.ldexp(1.0, -s)[..., None, None]
    b = _PADE13
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a2 @ a4
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2)
             + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)  # fmt: skip
    v = (a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2)
         + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye)  # fmt: skip
    r = np.linalg.solve(v - u, v + u)
    for j in range(int(s.max(initial=0))):
        r = np.where((s > j)[..., None, None], r @ r, r)
    return r


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of ``x' = A x + B u`` for stacks: ``expm([[A, B], [0, 0]] dt)``."""
    n = a.shape[-1]
    aug = np.zeros(a.shape[:-2] + (n + 1, n + 1))
    aug[..., :n, :n] = a * dt
    aug[..., :n, n] = b * dt
    e = expm_batch(aug)
    return e[..., :n, :n], e[..., :n, n]


@dataclass(frozen=True)
class DiscretePlant:
    """Exact ZOH model ``X[k+1] = Ad X[k] + Bd dv[k]`` of the 4-state plant (state order as `state_space`)."""

    params: PlantParams
    dt: float
    ad: np.ndarray
    bd: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of ``Ad`` (equal to ``exp(continuous poles * dt)``)."""
        return np.linalg.eigvals(self.ad)


def _check_dt(dt: float) -> float:
    dt = real_number("dt", dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    return float(dt)


@lru_cache(maxsize=256)
def discretize(params: PlantParams, dt: float) -> DiscretePlant:
    """Exact ZOH discretisation of the 4-state model, computed once per ``(params, dt)`` and cached."""
    dt = _check_dt(dt)
    a, b, _, _ = state_space(params)
    ad, bd = _zoh(a, b[:, 0], dt)
    ad.setflags(write=False)
    bd.setflags(write=False)
    return DiscretePlant(params, dt, ad, bd)


MOTION_COEFFICIENTS = ("a01", "a02", "a11", "a12", "a21", "a22", "b0", "b1", "b2")
"""Layout of `motion_coefficients`: the ZOH ``Ad`` entries that are not structurally 0 or 1, then ``Bd``."""


# -- the exact ZOH of the motion model, compiled (the env kernels step with these) ----------------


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


_motion_zoh = motion_zoh
"""The closed-form ZOH of one member (`motion_zoh`, compiled)."""


def motion_coefficients(
    params: PlantParams, dt: float, springs: np.ndarray | float | None = None
) -> np.ndarray:
    """Exact ZOH coefficients of the motion model for one or many spring constants.

    Parameters
    ----------
    params : PlantParams
        Everything but the spring constant (``params.spring`` is used when ``springs`` is None).
    dt : float
        Sampling time (s).
    springs : array_like, optional
        Spring constants (N/m), shape ``(m,)``.

    Returns
    -------
    numpy.ndarray
        Shape ``(9,)`` for a scalar spring, ``(9, m)`` for many, in the layout `MOTION_COEFFICIENTS`
        that `motion_step` reads. Closed form (`_motion_zoh`, equal to the matrix exponential of the
        augmented system to about 1e-12 elementwise), a few microseconds per spring: the vector env's
        autoreset computes them for one or two sub-envs at a time.
    """
    dt = _check_dt(dt)
    if springs is None:
        return _motion_coefficients_cached(params, dt)
    k = np.asarray(springs, dtype=float)
    if k.ndim == 0:
        return _motion_coefficients_cached(params.replace(spring=float(k)), dt)
    if not np.all(np.isfinite(k)) or np.any(k < 0.0):
        raise ValueError("springs must be finite and non-negative (N/m)")
    m, kp, beta, gamma = params.mass, params.pneumatic_stiffness, params.damping / params.mass, params.k1
    out = np.empty((9, k.size))
    motion_zoh_batch(np.ascontiguousarray(k.ravel()), kp, m, beta, gamma, dt, out)
    return out


@lru_cache(maxsize=4096)
def _motion_coefficients_cached(params: PlantParams, dt: float) -> np.ndarray:
    coef = motion_coefficients(params, dt, np.array([params.spring]))[:, 0].copy()
    coef.setflags(write=False)
    return coef


def motion_step(coef: Any, x: Any, v: Any, q: Any, u: Any, out: Any = None) -> tuple[Any, Any, Any]:
    """One exact ZOH step of the motion model: ``z[k+1] = Ad z[k] + Bd u[k]``, ``z = [dx, dxdot, q]``.

    ``coef`` is the layout of `motion_coefficients`; ``u`` is the valve voltage (V). With Python floats
    (one env) it returns the new ``(dx, dxdot, q)``. With arrays of shape ``(N,)`` (a batch, ``coef`` of
    shape ``(9, N)``) pass ``out``, a ``(4, N)`` work buffer: the new state is written into its first
    three rows without allocating, with the same operations in the same order, so both paths give the
    same numbers.
    """
    c = coef
    if out is None:
        return motion_update(c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], x, v, q, u)
    motion_update_batch(c, x, v, q, u, out)
    return out[0], out[1], out[2]


def sum_mode_gain(params: PlantParams) -> float:
    """Rate ``d sigma / dt`` per volt of the unobservable pressure-sum mode (zero if symmetric)."""
    (ap, an), (bp, bn) = params._alpha, params._beta
    return an * bp - ap * bn


def paper_state_from_motion(
    params: PlantParams, x: Any, v: Any, q: Any, sigma: Any, spring: Any = None
) -> tuple[Any, Any, Any, Any]:
    """``[dPp, dPn, dx, dxdot]`` from motion coordinates and the pressure-sum mode (works batched).

    ``spring`` (N/m) is the spring constant the coordinates ``q`` were taken with (default
    ``params.spring``).
    """
    ap, an = params._alpha
    k = params.spring if spring is None else spring
    delta = (q * params.mass + k * x) / params.area  # dPp - dPn
    dpp = (sigma + ap * delta) / (ap + an)
    dpn = (sigma - an * delta) / (ap + an)
    return dpp, dpn, x, v


def pressure_coefficients(params: PlantParams, spring: Any = None) -> tuple[Any, ...]:
    """Chamber pressure deviations as linear forms of the motion state, for one or many springs.

    Returns ``(ps, pq, px, ns, nq, nx)`` with ``dPp = ps sigma + pq q + px dx`` and
    ``dPn = ns sigma + nq q + nx dx`` (the inverse transform of `paper_state_from_motion`, expanded so
    that an env evaluates it with five operations per chamber).
    """
    ap, an = params._alpha
    k = params.spring if spring is None else spring
    inv = 1.0 / (ap + an)
    dq, dx = params.mass / params.area, k / params.area  # dPp - dPn = dq q + dx x
    return inv, ap * inv * dq, ap * inv * dx, inv, -an * inv * dq, -an * inv * dx


def chamber_pressure_deviations(coef: tuple[Any, ...], x: Any, q: Any, sigma: Any) -> tuple[Any, Any]:
    """``(dPp, dPn)`` (Pa) from `pressure_coefficients` (floats for one env, arrays for a batch)."""
    ps, pq, px, ns, nq, nx = coef
    return pq * q + px * x + ps * sigma, nq * q + nx * x + ns * sigma


def motion_from_paper_state(params: PlantParams, state: Any) -> tuple[Any, Any, Any, Any]:
    """Inverse of `paper_state_from_motion`: ``(dx, dxdot, q, sigma)`` from ``[dPp, dPn, dx, dxdot]``."""
    dpp, dpn, x, v = state
    ap, an = params._alpha
    q = (params.area * (dpp - dpn) - params.spring * x) / params.mass
    return x, v, q, an * dpp + ap * dpn


# -- exports to the tools users know ---------------------------------------------------------------


def to_scipy(params: PlantParams, dt: float | None = None) -> Any:
    """The 4-state model as a ``scipy.signal.StateSpace`` (discrete ZOH when ``dt`` is given)."""
    from scipy import signal

    if dt is None:
        return signal.StateSpace(*state_space(params))
    d = discretize(params, dt)
    _, _, c, dd = state_space(params)
    return signal.StateSpace(np.array(d.ad), np.array(d.bd)[:, None], c, dd, dt=d.dt)


def to_control(params: PlantParams, dt: float | None = None) -> Any:
    """The 4-state model as a python-control ``StateSpace`` (``pip install "pneumatic-gym[control]"``)."""
    try:
        import control
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            'to_control needs python-control: pip install "pneumatic-gym[control]"'
        ) from exc
    sys = control.ss(*state_space(params), inputs="voltage", outputs="position",
                     states=["dPp", "dPn", "dx", "dxdot"])  # fmt: skip
    return sys if dt is None else control.c2d(sys, dt, method="zoh")
