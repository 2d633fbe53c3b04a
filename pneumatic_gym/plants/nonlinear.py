"""The nonlinear pneumatic cylinder: the paper's eqs. 9-11 before linearisation, with a real valve.

Physics only: a frozen parameter dataclass and small pure functions, one per part of the actuator
(Simscape's names in brackets), wired together by `derivative`:

- valve opening law (the spool): `valve_opening`, a linear opening past an optional dead band;
- orifice flow [Orifice ISO 6358]: `orifice_flow`, choked, subsonic (the ISO ellipse) and a laminar
  branch near pressure ratio 1 that keeps the flow Lipschitz;
- the 5/3 closed-centre valve: `valve_flows`, supply to chamber p and chamber n to exhaust for a
  positive command, mirrored for a negative one, plus an optional null leakage on all four edges;
- chambers [Pneumatic Piston Chamber]: `chamber_volumes`, `chamber_pressure_rate` (eqs. 10-11 with
  polytropic exponents for inflow, outflow and compression);
- piston [Translational Friction, Translational Hard Stop]: `friction_force` (Coulomb + Stribeck +
  viscous, with stiction at zero velocity), `end_stop_rates` (an inelastic stop at +-stroke/2).

State ``[p_p, p_n, x, v]``: absolute chamber pressures (Pa), position from mid-stroke (m), velocity
(m/s); with a spool lag (``spool_time_constant > 0``) a fifth state, the spool's effective command
(V). Stiction needs no state of its own: a stuck piston is ``v == 0`` exactly (Karnopp), which the
fixed-step integrator (`pneumatic_gym.kernels.nonlinear`) enforces with a stick band.

The part functions take plain floats and use only `math`, and are compiled with numba where they are
defined (``@njit(cache=True)``, no fastmath; plain Python under ``NUMBA_DISABLE_JIT=1``): one source of
the physics for `derivative` (NumPy in and out, for ``solve_ivp``) and for the compiled integrator that
the environments step. Every part reads its parameters from a float64 *parameter row*
(`NonlinearParams.row`, layout `ROW_FIELDS`), the form compiled code takes.

Sources of every default value and the choices behind them: ``docs/nonlinear.md``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from pneumatic_gym.params_file import load_params, save_params
from pneumatic_gym.plants.linear import PlantParams
from pneumatic_gym.validation import real_number

__all__ = [
    "NonlinearParams",
    "ROW_FIELDS",
    "REFERENCE_DENSITY",
    "REFERENCE_TEMPERATURE",
    "derivative",
    "flow_function",
    "orifice_flow",
    "valve_opening",
    "valve_flows",
    "chamber_volumes",
    "chamber_pressure_rate",
    "friction_force",
    "end_stop_rates",
    "rates",
    "balanced_null_pressure",
    "one_sided_valve_gains",
    "stable_substep",
]

REFERENCE_DENSITY = 1.185
"""Density of air at the ISO 8778 standard reference atmosphere (kg/m^3): 20 degC, 100 kPa, 65 % RH."""
REFERENCE_TEMPERATURE = 293.15
"""Temperature of the ISO 8778 standard reference atmosphere (K)."""

# -- the parameter row: what compiled code reads, one float64 per field ----------------------------
ROW_FIELDS = (
    "mass", "damping", "spring", "area", "stroke", "gas_constant", "temperature", "max_voltage",
    "p_supply", "p_atm", "dead_volume_p", "dead_volume_n", "sonic_conductance", "critical_ratio",
    "laminar_ratio", "leak_conductance", "valve_dead_band", "spool_time_constant", "alpha_in",
    "alpha_out", "alpha", "static_friction", "coulomb_friction", "stribeck_velocity",
    "viscous_friction",
)  # fmt: skip
"""Layout of `NonlinearParams.row`: the indices below name its columns."""
(MASS, DAMPING, SPRING, AREA, STROKE, GAS_CONSTANT, TEMPERATURE, MAX_VOLTAGE, P_SUPPLY, P_ATM,
 DEAD_VOLUME_P, DEAD_VOLUME_N, SONIC_CONDUCTANCE, CRITICAL_RATIO, LAMINAR_RATIO, LEAK_CONDUCTANCE,
 VALVE_DEAD_BAND, SPOOL_TIME_CONSTANT, ALPHA_IN, ALPHA_OUT, ALPHA, STATIC_FRICTION, COULOMB_FRICTION,
 STRIBECK_VELOCITY, VISCOUS_FRICTION) = range(len(ROW_FIELDS))  # fmt: skip

# Bounds of the validation, (low, high), both inclusive unless named in _OPEN_BELOW. They keep every
# allowed parameter set inside the range where `stable_substep` gives a finite, tested substep.
_BOUNDS: dict[str, tuple[float, float]] = {
    "mass": (0.01, 100.0),  # kg
    "damping": (0.0, 1e4),  # N s/m
    "spring": (0.0, 1e5),  # N/m
    "area": (1e-5, 1e-2),  # m^2: 3.6 mm to 113 mm bore
    "stroke": (1e-3, 2.0),  # m
    "gamma": (1.0, 2.0),
    "gas_constant": (1.0, 1e4),  # J/(kg K)
    "temperature": (150.0, 500.0),  # K
    "max_voltage": (1e-3, 1e3),  # V
    "p_supply": (1e3, 1.2e6),  # Pa abs (12 bar abs: above the 10 bar gauge of industrial valves)
    "p_atm": (1e3, 1.2e6),  # Pa abs
    "dead_volume_p": (1e-7, 1e-2),  # m^3
    "dead_volume_n": (1e-7, 1e-2),  # m^3
    "sonic_conductance": (0.0, 1e-7),  # m^3/(s Pa): 0 (no valve) to 2500 l/min ANR
    "critical_ratio": (0.0, 0.9),  # ISO 6358 b
    "laminar_ratio": (0.9, 0.9999),  # ISO 6358 laminar transition (Simscape default 0.999)
    "leak_conductance": (0.0, 1e-8),  # m^3/(s Pa) on each null edge
    "valve_dead_band": (0.0, 1e3),  # V (also below max_voltage, checked apart)
    "spool_time_constant": (0.0, 1.0),  # s
    "alpha_in": (1.0, 2.0),
    "alpha_out": (1.0, 2.0),
    "alpha": (1.0, 2.0),
    "static_friction": (0.0, 1e4),  # N
    "coulomb_friction": (0.0, 1e4),  # N (also at most static_friction)
    "stribeck_velocity": (1e-5, 1.0),  # m/s
    "viscous_friction": (0.0, 1e4),  # N s/m
    "null_pressure": (1e3, 1.2e6),  # Pa abs (also inside [p_atm, p_supply])
}


@dataclass(frozen=True)
class NonlinearParams:
    """Physical parameters of the nonlinear cylinder, valve and load (SI units, pressures absolute).

    Defaults: a 25 mm-bore, 200 mm-stroke cylinder at 6 bar abs supply with a proportional valve of the
    project's size (``linear_equivalent().valve_gain`` near v0's 1.17e-4 kg/(s V)); sources and reasons
    in ``docs/nonlinear.md``. Fields shared with `PlantParams` mean the same there.

    Parameters
    ----------
    mass, damping, spring, area, stroke : float
        Moving mass M (kg), viscous ("air") damping C (N s/m), load spring k (N/m), piston area A
        (m^2, both sides: a through-rod or rodless cylinder), stroke L (m; the end stops sit at
        +-L/2 about mid-stroke).
    gamma, gas_constant, temperature : float
        Ratio of specific heats (-), gas constant R (J/(kg K)), supply and chamber temperature T (K).
    max_voltage : float
        Valve command limit (V); a command is a deviation from the valve's null (5 V on a 0-10 V MPYE).
    p_supply, p_atm : float
        Supply and exhaust (atmospheric) pressures (Pa).
    dead_volume_p, dead_volume_n : float
        Inactive volume of each chamber at its end of the stroke, ports and tubes included (m^3).
    sonic_conductance, critical_ratio, laminar_ratio : float
        ISO 6358 sonic conductance C at full opening (m^3/(s Pa)), critical pressure ratio b, and the
        pressure ratio above which the flow is laminar (linear in the pressure drop).
    leak_conductance : float
        Sonic conductance of each of the four null edges, open at every command (m^3/(s Pa)); 0: none.
    valve_dead_band : float
        Spool overlap: commands with ``|u|`` up to it leave the valve closed; the opening then grows
        linearly to full at ``max_voltage`` (V).
    spool_time_constant : float
        First-order lag of the spool (s); 0: instantaneous.
    alpha_in, alpha_out, alpha : float
        Polytropic exponents of inflow, outflow and of compression by the piston (1: isothermal,
        gamma: adiabatic, the paper's eqs. 10-11).
    static_friction, coulomb_friction, stribeck_velocity, viscous_friction : float
        Breakaway force F_s (N), Coulomb force F_C <= F_s (N), Stribeck velocity v_s (m/s) and a
        viscous friction coefficient added to ``damping`` (N s/m).
    null_pressure : float or None
        Chamber pressure at rest at mid-stroke (Pa); None: the balanced null pressure, where the
        filling and venting flows of the valve balance (`balanced_null_pressure`).

    Raises
    ------
    ValueError
        Naming the field, for a non-number, NaN or infinity, a value outside its bounds (the
        module's ``_BOUNDS``, listed in ``docs/nonlinear.md``), ``p_supply <= p_atm``, a dead band at or
        above ``max_voltage``, ``coulomb_friction > static_friction`` or ``laminar_ratio <=
        critical_ratio``, or a null pressure outside ``[p_atm, p_supply]``.

    Examples
    --------
    >>> p = NonlinearParams()
    >>> lin = p.linear_equivalent()
    >>> round(lin.p_p0 / 1e5, 2), round(lin.valve_gain * 1e4, 2)
    (4.54, 1.17)
    >>> NonlinearParams.ideal().static_friction
    0.0
    """

    mass: float = 1.0
    damping: float = 20.0
    spring: float = 1000.0
    area: float = 4.909e-4
    stroke: float = 0.2
    gamma: float = 1.4
    gas_constant: float = 287.0
    temperature: float = 293.0
    max_voltage: float = 10.0
    p_supply: float = 6.0e5
    p_atm: float = 1.013e5
    dead_volume_p: float = 5.01e-6
    dead_volume_n: float = 5.01e-6
    sonic_conductance: float = 2.17e-9
    critical_ratio: float = 0.3
    laminar_ratio: float = 0.995
    leak_conductance: float = 0.0
    valve_dead_band: float = 0.0
    spool_time_constant: float = 0.0
    alpha_in: float = 1.4
    alpha_out: float = 1.0
    alpha: float = 1.2
    static_friction: float = 6.0
    coulomb_friction: float = 4.2
    stribeck_velocity: float = 0.01
    viscous_friction: float = 0.0
    null_pressure: float | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "null_pressure" and value is None:
                continue
            value = real_number(f"NonlinearParams.{f.name}", value)
            if not math.isfinite(value):
                raise ValueError(f"NonlinearParams.{f.name} must be finite, got {value!r}")
            lo, hi = _BOUNDS[f.name]
            if not lo <= value <= hi:
                raise ValueError(f"NonlinearParams.{f.name} = {value!r} lies outside its bounds [{lo}, {hi}]")
            object.__setattr__(self, f.name, value)
        if self.p_supply <= self.p_atm:
            raise ValueError(
                f"NonlinearParams.p_supply ({self.p_supply}) must exceed p_atm ({self.p_atm})"
            )
        if self.valve_dead_band >= self.max_voltage:
            raise ValueError(
                f"NonlinearParams.valve_dead_band ({self.valve_dead_band} V) must be below "
                f"max_voltage ({self.max_voltage} V)"
            )
        if self.coulomb_friction > self.static_friction:
            raise ValueError(
                f"NonlinearParams.coulomb_friction ({self.coulomb_friction} N) must not exceed "
                f"static_friction ({self.static_friction} N)"
            )
        if self.laminar_ratio <= self.critical_ratio:
            raise ValueError(
                f"NonlinearParams.laminar_ratio ({self.laminar_ratio}) must exceed critical_ratio "
                f"({self.critical_ratio})"
            )
        if self.null_pressure is not None and not self.p_atm <= self.null_pressure <= self.p_supply:
            raise ValueError(
                f"NonlinearParams.null_pressure = {self.null_pressure} Pa lies outside the range between "
                f"p_atm ({self.p_atm}) and p_supply ({self.p_supply})"
            )

    # -- configurations --------------------------------------------------------------------------
    @classmethod
    def ideal(cls, **changes: Any) -> NonlinearParams:
        """The configuration in which the paper's linearisation (eqs. 12-22) is exact at mid-stroke rest.

        No friction, no leakage, no dead band, an instantaneous spool, every polytropic exponent equal
        to ``gamma`` (the paper's adiabatic eqs. 10-11) and the null pressure at the balanced value
        (the only one where the filling and venting valve gains are equal, so that ``mdot(u)`` has no
        kink at 0 V). ``changes`` override any field of the defaults first (a bigger valve, another
        spring); the ideal settings are applied last.
        """
        base = cls(**changes)
        return base.replace(
            static_friction=0.0, coulomb_friction=0.0, viscous_friction=0.0, leak_conductance=0.0,
            valve_dead_band=0.0, spool_time_constant=0.0, alpha_in=base.gamma, alpha_out=base.gamma,
            alpha=base.gamma, null_pressure=None,
        )  # fmt: skip

    def replace(self, **changes: Any) -> NonlinearParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- files -----------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write these parameters to ``path`` as JSON, atomically (`pneumatic_gym.params_file`).

        ``{"format": "pneumatic-gym.NonlinearParams", "version": 1, "params": {...}}``: floats bit for
        bit, ``None`` kept.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> f = pathlib.Path(tempfile.mkdtemp()) / "cylinder.json"
        >>> p = NonlinearParams(static_friction=9.0, coulomb_friction=6.3)
        >>> _ = p.save(f)
        >>> NonlinearParams.load(f) == p
        True
        """
        return save_params(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> NonlinearParams:
        """Read a file written by `save` or by ``CalibrationResult.save`` (fields missing: defaults).

        Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the file for another
        format or version, an unknown field or a value that fails validation.
        """
        return load_params(cls, path)

    # -- derived quantities ----------------------------------------------------------------------
    @cached_property
    def row(self) -> np.ndarray:
        """The parameters as a read-only float64 array in the layout `ROW_FIELDS` (for compiled code)."""
        row = np.array([getattr(self, name) for name in ROW_FIELDS], dtype=np.float64)
        row.setflags(write=False)
        return row

    @property
    def rest_pressure(self) -> float:
        """Pressure of both chambers at rest at mid-stroke (Pa): ``null_pressure`` or the balanced one."""
        return balanced_null_pressure(self) if self.null_pressure is None else self.null_pressure

    @property
    def mid_stroke_volumes(self) -> tuple[float, float]:
        """Chamber volumes at mid-stroke ``V_dead + A L/2`` (m^3)."""
        half = 0.5 * self.area * self.stroke
        return self.dead_volume_p + half, self.dead_volume_n + half

    @property
    def has_spool_state(self) -> bool:
        """True when the spool lag adds a fifth state (the spool's effective command, V)."""
        return self.spool_time_constant > 0.0

    @property
    def rest_state(self) -> np.ndarray:
        """At rest at mid-stroke at the rest pressure: ``[p0, p0, 0, 0]`` (plus the spool at 0 V)."""
        p0 = self.rest_pressure
        return np.array([p0, p0, 0.0, 0.0] + ([0.0] if self.has_spool_state else []))

    def linear_equivalent(self) -> PlantParams:
        """The `PlantParams` of the linear model (eqs. 12-22) at mid-stroke rest.

        Exact for `ideal` parameters (the Jacobian of `derivative` there is eqs. 17-19 built from the
        result). Otherwise an approximation: the exponent is ``alpha`` (compression by the piston, which
        sets the air-spring stiffness in k2); the valve gain is the mean of the filling and venting
        one-sided gains at the rest pressure (`one_sided_valve_gains`, the slope past any dead band),
        each weighted by its exponent, ``(alpha_in K_fill + alpha_out K_vent) / (2 alpha)``, so that k1
        is the mean of the two one-sided k1 of a symmetric cylinder; viscous friction is added to the
        damping; Coulomb friction, stiction, leakage and the spool lag are left out.
        """
        p0 = self.rest_pressure
        v_p0, v_n0 = self.mid_stroke_volumes
        k_fill, k_vent = one_sided_valve_gains(self, p0)
        gain = (self.alpha_in * k_fill + self.alpha_out * k_vent) / (2.0 * self.alpha)
        return PlantParams(
            mass=self.mass, damping=self.damping + self.viscous_friction, spring=self.spring,
            area=self.area, p_p0=p0, p_n0=p0, v_p0=v_p0, v_n0=v_n0, gamma=self.alpha,
            gas_constant=self.gas_constant, temperature=self.temperature, valve_gain=gain,
            max_voltage=self.max_voltage, stroke=self.stroke, p_supply=self.p_supply, p_atm=self.p_atm,
        )  # fmt: skip


# -- the parts: plain floats in, plain floats out (compiled as they are by the kernels) -----------


@njit(cache=True)
def flow_function(ratio: float, critical_ratio: float, laminar_ratio: float) -> float:
    """ISO 6358 flow function ``phi(r)`` of the pressure ratio ``r = p_down / p_up`` in ``[0, 1]``.

    1 while choked (``r <= b``), the ellipse ``sqrt(1 - ((r - b)/(1 - b))^2)`` while subsonic, and a
    straight line to 0 at ``r = 1`` above ``laminar_ratio`` (continuous there), so that the flow is
    linear in the pressure drop near equal pressures and its slope stays finite.
    """
    b = critical_ratio
    if ratio <= b:
        return 1.0
    if ratio <= laminar_ratio:
        t = (ratio - b) / (1.0 - b)
        return math.sqrt(1.0 - t * t)
    t = (laminar_ratio - b) / (1.0 - b)
    return math.sqrt(1.0 - t * t) * (1.0 - ratio) / (1.0 - laminar_ratio)


@njit(cache=True)
def orifice_flow(
    conductance: float, p_up: float, p_down: float, critical_ratio: float, laminar_ratio: float,
    temperature: float,
) -> float:  # fmt: skip
    """ISO 6358 mass flow from ``p_up`` to ``p_down`` (kg/s; negative when ``p_down > p_up``).

    ``mdot = C rho0 p_up sqrt(T0 / T) phi(p_down / p_up)`` with the reference atmosphere's density
    rho0 and temperature T0 (`REFERENCE_DENSITY`, `REFERENCE_TEMPERATURE`) and the upstream
    temperature T; the orifice passes flow both ways.
    """
    if conductance == 0.0:
        return 0.0
    sign = 1.0
    if p_down > p_up:
        p_up, p_down = p_down, p_up
        sign = -1.0
    if p_up <= 0.0:
        return 0.0
    scale = conductance * REFERENCE_DENSITY * math.sqrt(REFERENCE_TEMPERATURE / temperature)
    return sign * scale * p_up * flow_function(p_down / p_up, critical_ratio, laminar_ratio)


@njit(cache=True)
def valve_opening(command: float, max_voltage: float, dead_band: float) -> float:
    """Signed opening of the spool in ``[-1, 1]`` for a command (V), linear past the dead band."""
    magnitude = abs(command)
    if magnitude <= dead_band:
        return 0.0
    fraction = (magnitude - dead_band) / (max_voltage - dead_band)
    if fraction > 1.0:
        fraction = 1.0
    return fraction if command > 0.0 else -fraction


@njit(cache=True)
def valve_flows(row: Any, opening: float, p_p: float, p_n: float) -> tuple[float, float, float, float]:
    """Mass flows (kg/s, each >= 0) of the 5/3 closed-centre valve: ``(in_p, out_p, in_n, out_n)``.

    A positive opening connects supply to chamber p and chamber n to exhaust, a negative one the
    mirror; every edge also leaks through ``leak_conductance``. An edge passes flow both ways (a
    chamber compressed above supply flows back into the supply line), so each signed edge flow is
    split into the chamber's inflow and outflow, which `chamber_pressure_rate` weighs by different
    exponents.
    """
    c_max, leak = row[SONIC_CONDUCTANCE], row[LEAK_CONDUCTANCE]
    b, b_lam, temp = row[CRITICAL_RATIO], row[LAMINAR_RATIO], row[TEMPERATURE]
    p_s, p_a = row[P_SUPPLY], row[P_ATM]
    pos = c_max * opening if opening > 0.0 else 0.0
    neg = -c_max * opening if opening < 0.0 else 0.0
    supply_p = orifice_flow(pos + leak, p_s, p_p, b, b_lam, temp)  # supply -> p
    exhaust_p = orifice_flow(neg + leak, p_p, p_a, b, b_lam, temp)  # p -> exhaust
    supply_n = orifice_flow(neg + leak, p_s, p_n, b, b_lam, temp)  # supply -> n
    exhaust_n = orifice_flow(pos + leak, p_n, p_a, b, b_lam, temp)  # n -> exhaust
    in_p = max(supply_p, 0.0) + max(-exhaust_p, 0.0)
    out_p = max(-supply_p, 0.0) + max(exhaust_p, 0.0)
    in_n = max(supply_n, 0.0) + max(-exhaust_n, 0.0)
    out_n = max(-supply_n, 0.0) + max(exhaust_n, 0.0)
    return in_p, out_p, in_n, out_n


@njit(cache=True)
def chamber_volumes(row: Any, x: float) -> tuple[float, float]:
    """``V_p = V_dead,p + A (L/2 + x)``, ``V_n = V_dead,n + A (L/2 - x)`` (m^3); x held inside the stops."""
    half = 0.5 * row[STROKE]
    if x > half:
        x = half
    elif x < -half:
        x = -half
    area = row[AREA]
    return row[DEAD_VOLUME_P] + area * (half + x), row[DEAD_VOLUME_N] + area * (half - x)


@njit(cache=True)
def chamber_pressure_rate(
    row: Any, pressure: float, volume: float, volume_rate: float, inflow: float, outflow: float
) -> float:
    """``dp/dt = (R T / V)(alpha_in mdot_in - alpha_out mdot_out) - alpha (p / V) dV/dt`` (Pa/s).

    Eqs. 10-11 of the paper with the heat-transfer generalisation of Richer & Hurmuzlu (2000); all
    three exponents equal to gamma is the paper's adiabatic form.
    """
    rt = row[GAS_CONSTANT] * row[TEMPERATURE]
    return (rt * (row[ALPHA_IN] * inflow - row[ALPHA_OUT] * outflow)
            - row[ALPHA] * pressure * volume_rate) / volume  # fmt: skip


@njit(cache=True)
def friction_force(row: Any, v: float, applied: float) -> float:
    """Friction on the piston (N, opposing the motion), for velocity v and the other forces ``applied``.

    Sliding: ``sgn(v) (F_C + (F_s - F_C) exp(-(v/v_s)^2)) + f v`` (Coulomb + Stribeck + viscous). At
    ``v == 0`` the piston sticks (Karnopp): friction balances ``applied`` up to the breakaway force
    F_s and holds F_s against it beyond.
    """
    f_s, f_c = row[STATIC_FRICTION], row[COULOMB_FRICTION]
    if v == 0.0:
        if abs(applied) <= f_s:
            return applied
        return f_s if applied > 0.0 else -f_s
    ratio = v / row[STRIBECK_VELOCITY]
    dry = f_c + (f_s - f_c) * math.exp(-ratio * ratio)
    return (dry if v > 0.0 else -dry) + row[VISCOUS_FRICTION] * v


@njit(cache=True)
def end_stop_rates(row: Any, x: float, v: float, acceleration: float) -> tuple[float, float]:
    """``(dx/dt, dv/dt)`` with the inelastic end stops at +-L/2: no motion and no force into a stop."""
    half = 0.5 * row[STROKE]
    if x >= half and v >= 0.0:
        return 0.0, min(acceleration, 0.0)
    if x <= -half and v <= 0.0:
        return 0.0, max(acceleration, 0.0)
    return v, acceleration


@njit(cache=True)
def rates(
    row: Any, p_p: float, p_n: float, x: float, v: float, command: float
) -> tuple[float, float, float, float]:
    """Time derivatives of ``[p_p, p_n, x, v]`` for the valve command (V) the spool passes now.

    The plant's right-hand side: it only wires the parts.
    """
    opening = valve_opening(command, row[MAX_VOLTAGE], row[VALVE_DEAD_BAND])
    in_p, out_p, in_n, out_n = valve_flows(row, opening, p_p, p_n)
    v_p, v_n = chamber_volumes(row, x)
    area = row[AREA]
    dp_p = chamber_pressure_rate(row, p_p, v_p, area * v, in_p, out_p)
    dp_n = chamber_pressure_rate(row, p_n, v_n, -area * v, in_n, out_n)
    # eq. 9: M x'' = A (p_p - p_n) - k x - C v - F_friction
    applied = area * (p_p - p_n) - row[SPRING] * x
    net = applied - row[DAMPING] * v
    accel = (net - friction_force(row, v, net)) / row[MASS]
    dx, dv = end_stop_rates(row, x, v, accel)
    return dp_p, dp_n, dx, dv


# -- the NumPy front door --------------------------------------------------------------------------


def derivative(params: NonlinearParams, state: Any, voltage: float) -> np.ndarray:
    """Continuous-time right-hand side of the nonlinear plant (usable by ``scipy.integrate.solve_ivp``).

    Parameters
    ----------
    params : NonlinearParams
    state : array_like
        ``[p_p, p_n, x, v]`` (Pa abs, Pa abs, m, m/s), plus the spool's effective command (V) as a fifth
        entry when ``params.spool_time_constant > 0``.
    voltage : float
        Valve command (V), clipped to ``+-max_voltage``.

    Returns
    -------
    numpy.ndarray
        The time derivatives of ``state``, same length. Friction is the sliding law, with stiction at
        ``v == 0`` exactly (`friction_force`); the fixed-step integrator adds the stick band.

    Examples
    --------
    >>> p = NonlinearParams.ideal()
    >>> derivative(p, p.rest_state, 0.0)
    array([0., 0., 0., 0.])
    """
    row = params.row
    s = np.asarray(state, dtype=float)
    n = 5 if params.has_spool_state else 4
    if s.shape != (n,):
        raise ValueError(f"state must have shape ({n},) for these parameters, got {s.shape}")
    u_max = params.max_voltage
    u = min(max(float(voltage), -u_max), u_max)
    command = float(s[4]) if n == 5 else u
    out = np.empty(n)
    out[:4] = rates(row, float(s[0]), float(s[1]), float(s[2]), float(s[3]), command)
    if n == 5:
        out[4] = (u - command) / params.spool_time_constant
    return out


# -- the link to the linear plant, and the substep -------------------------------------------------


def _flow_scale(params: NonlinearParams) -> float:
    """``rho0 sqrt(T0 / T)``: choked mass flow per unit conductance and upstream pressure (kg/m^3)."""
    return REFERENCE_DENSITY * math.sqrt(REFERENCE_TEMPERATURE / params.temperature)


def one_sided_valve_gains(params: NonlinearParams, pressure: float) -> tuple[float, float]:
    """Valve gains ``(K_fill, K_vent)`` (kg/(s V)) at a chamber pressure, the valve just past its null.

    ``K_fill = C' rho0 sqrt(T0/T) p_supply phi(p / p_supply)`` (the chamber filling from supply) and
    ``K_vent = C' rho0 sqrt(T0/T) p phi(p_atm / p)`` (venting), with ``C' = C / (u_max - u_db)`` the
    conductance per volt past the dead band. The two are equal only at `balanced_null_pressure`.
    """
    b, b_lam = params.critical_ratio, params.laminar_ratio
    per_volt = params.sonic_conductance / (params.max_voltage - params.valve_dead_band)
    scale = per_volt * _flow_scale(params)
    k_fill = scale * params.p_supply * flow_function(pressure / params.p_supply, b, b_lam)
    k_vent = scale * pressure * flow_function(params.p_atm / pressure, b, b_lam)
    return k_fill, k_vent


def balanced_null_pressure(params: NonlinearParams) -> float:
    """The chamber pressure at which filling and venting flows balance (Pa abs).

    The root of ``p_supply phi(p / p_supply) = p phi(p_atm / p)`` in ``(p_atm, p_supply)``: the one
    pressure where the valve's two one-sided gains are equal (so the linearisation at 0 V exists), and
    where a valve whose null edges leak equally settles. Independent of the conductance and the
    temperature; depends on ``p_supply``, ``p_atm``, ``critical_ratio`` and ``laminar_ratio``.
    """
    b, b_lam, p_s, p_a = params.critical_ratio, params.laminar_ratio, params.p_supply, params.p_atm
    lo, hi = p_a, p_s  # g(lo) > 0 > g(hi), g decreasing

    def g(p: float) -> float:
        return p_s * flow_function(p / p_s, b, b_lam) - p * flow_function(p_a / p, b, b_lam)

    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(mid) > 0.0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


RK4_REAL_LIMIT = 2.785
"""RK4 is stable for a real eigenvalue ``lambda`` with ``-2.785 < lambda h < 0``."""
RK4_IMAG_LIMIT = 2.828
"""RK4 is stable for an imaginary eigenvalue ``i w`` with ``|w| h < 2 sqrt(2)``."""


def stable_substep(params: NonlinearParams, spring: float | None = None, safety: float = 0.7) -> float:
    """The longest RK4 substep (s) that is stable, with margin, in every state the plant can reach.

    Bounds the stiffest modes over all states with pressures in ``[p_atm, p_supply]`` and the piston
    anywhere in its stroke (either chamber at its dead volume):

    - pressure mode: ``alpha_max R T / V_dead * (C + 2 C_leak) rho0 sqrt(T0/T) (1 + phi(b_lam)/(1 - b_lam))``,
      the largest slope of the ISO flow in a chamber pressure (the laminar branch) times the chamber's
      compliance;
    - piston mode: ``w = sqrt((k + alpha A^2 p_supply (1/V_dead,p + 1/V_dead,n)) / M)`` and the damping
      rate ``(C + f) / M``.

    The substep is ``safety`` times the RK4 limit for the worst of these (``safety * 2.785 / lambda``
    and ``safety * 2.828 / (w + (C + f)/M)``). ``spring`` (N/m) is the stiffest load the substep must
    serve (default ``params.spring``).
    """
    k = params.spring if spring is None else float(spring)
    v_min = min(params.dead_volume_p, params.dead_volume_n)
    alpha_max = max(params.alpha_in, params.alpha_out, params.alpha)
    phi_lam = flow_function(params.laminar_ratio, params.critical_ratio, params.laminar_ratio)
    slope = (params.sonic_conductance + 2.0 * params.leak_conductance) * _flow_scale(params) * (
        1.0 + phi_lam / (1.0 - params.laminar_ratio))  # fmt: skip
    lam = alpha_max * params.gas_constant * params.temperature / v_min * slope
    stiffness = k + params.alpha * params.area**2 * params.p_supply * (
        1.0 / params.dead_volume_p + 1.0 / params.dead_volume_n)  # fmt: skip
    w = math.sqrt(stiffness / params.mass) + (params.damping + params.viscous_friction) / params.mass
    h_pressure = RK4_REAL_LIMIT / lam if lam > 0.0 else math.inf
    return safety * min(h_pressure, RK4_IMAG_LIMIT / w)
