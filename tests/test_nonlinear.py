"""The nonlinear plant against independent references: eqs. 17-19 typed from the paper, the ISO 6358
formulas typed from the standard's description, finite differences, solve_ivp, conservation laws."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from pneumatic_gym import PlantParams
from pneumatic_gym.nonlinear import (
    NonlinearParams,
    balanced_null_pressure,
    derivative,
    flow_function,
    friction_force,
    one_sided_valve_gains,
    orifice_flow,
    valve_flows,
)

RHO0, T0 = 1.185, 293.15  # ISO 8778 reference atmosphere, typed here again


def iso_phi(r: float, b: float, b_lam: float) -> float:
    """ISO 6358 flow function with the laminar branch, written from its description (not the package)."""
    ell = lambda q: math.sqrt(1.0 - ((q - b) / (1.0 - b)) ** 2)  # noqa: E731
    return 1.0 if r <= b else ell(r) if r <= b_lam else ell(b_lam) * (1.0 - r) / (1.0 - b_lam)


def eqs_17_19(lin: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """The paper's eqs. 17-19 as a matrix in the state order [dPp, dPn, dx, dxdot], typed from the paper."""
    g, a, m = lin.gamma, lin.area, lin.mass
    rt = lin.gas_constant * lin.temperature
    mat = np.array([
        [0.0, 0.0, 0.0, -g * a * lin.p_p0 / lin.v_p0],  # eq. 17
        [0.0, 0.0, 0.0, g * a * lin.p_n0 / lin.v_n0],  # eq. 18
        [0.0, 0.0, 0.0, 1.0],
        [a / m, -a / m, -lin.spring / m, -lin.damping / m],  # eq. 19
    ])  # fmt: skip
    vec = np.array([lin.valve_gain * g * rt / lin.v_p0, -lin.valve_gain * g * rt / lin.v_n0, 0.0, 0.0])
    return mat, vec


def fd_jacobian(params: NonlinearParams, z0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Central differences in the state, one-sided in the voltage (both sides) at 0 V."""
    steps = np.array([1.0, 1.0, 1e-6, 1e-5])  # Pa, Pa, m, m/s
    jac = np.empty((4, 4))
    for j in range(4):
        dz = np.zeros(4)
        dz[j] = steps[j]
        jac[:, j] = (derivative(params, z0 + dz, 0.0) - derivative(params, z0 - dz, 0.0)) / (2 * steps[j])
    du = 1e-3
    f0 = derivative(params, z0, 0.0)
    plus = (derivative(params, z0, du) - f0) / du
    minus = (f0 - derivative(params, z0, -du)) / du
    return jac, plus, minus


def assert_rel(actual: np.ndarray, expected: np.ndarray, rtol: float) -> None:
    """Elementwise relative error, zero entries compared against their row's scale."""
    actual, expected = np.atleast_2d(actual), np.atleast_2d(expected)
    scale = np.maximum(np.abs(expected), rtol * np.abs(expected).max(axis=-1, keepdims=True))
    scale = np.where(scale == 0, 1.0, scale)
    err = np.abs(actual - expected) / scale
    assert err.max() <= rtol, f"max relative error {err.max():.3g}\n{actual}\n{expected}"


# -- parameters --------------------------------------------------------------------------------------

BAD_VALUES = {
    "mass": (0.0, -1.0, 0.005, 1e3), "damping": (-1.0,), "spring": (-1.0, 2e5), "area": (0.0, 0.1),
    "stroke": (0.0, 3.0), "gamma": (0.9, 2.5), "gas_constant": (0.0,), "temperature": (0.0, 100.0),
    "max_voltage": (0.0,), "p_supply": (0.0, 2e6), "p_atm": (0.0,), "dead_volume_p": (0.0, 1e-8),
    "dead_volume_n": (0.0, 1e-8), "sonic_conductance": (-1e-9, 1e-6), "critical_ratio": (-0.1, 0.95),
    "laminar_ratio": (0.8, 1.0), "leak_conductance": (-1e-12, 1e-7), "valve_dead_band": (-0.1,),
    "spool_time_constant": (-1e-3, 2.0), "alpha_in": (0.9, 2.5), "alpha_out": (0.9,), "alpha": (0.9,),
    "static_friction": (-1.0,), "coulomb_friction": (-1.0,), "stribeck_velocity": (0.0, 2.0),
    "viscous_friction": (-1.0,), "null_pressure": (0.0, 5e4, 7e5),
}  # fmt: skip


def test_every_field_has_bad_values_listed() -> None:
    assert set(BAD_VALUES) == {f.name for f in dataclasses.fields(NonlinearParams)}


@pytest.mark.parametrize(
    ("name", "value"),
    [(n, v) for n, vals in BAD_VALUES.items() for v in (*vals, math.nan, math.inf, "1", True)],
)
def test_bad_value_is_a_value_error_naming_the_field(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"NonlinearParams\.{name}\b"):
        NonlinearParams(**{name: value})


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"p_supply": 1e5, "p_atm": 1.013e5}, "p_supply"),
        ({"valve_dead_band": 10.0}, "valve_dead_band"),
        ({"coulomb_friction": 7.0, "static_friction": 6.0}, "coulomb_friction"),
        ({"critical_ratio": 0.9, "laminar_ratio": 0.9}, "laminar_ratio"),
        ({"null_pressure": 1e5}, "null_pressure"),
    ],
)
def test_cross_field_checks(changes: dict, field: str) -> None:
    with pytest.raises(ValueError, match=rf"NonlinearParams\.{field}\b"):
        NonlinearParams(**changes)


def test_defaults_pose_the_projects_task() -> None:
    p = NonlinearParams()
    assert p.spring == 1000.0
    shared = {"mass", "damping", "spring", "area", "stroke", "gamma", "gas_constant", "temperature",
              "max_voltage", "p_supply", "p_atm"}  # fmt: skip
    v0 = PlantParams()
    for name in shared:
        assert getattr(p, name) == getattr(v0, name), name
    lin = p.linear_equivalent()
    assert abs(lin.valve_gain / 1.17e-4 - 1) <= 0.25
    assert abs(NonlinearParams.ideal().linear_equivalent().valve_gain / 1.17e-4 - 1) <= 0.25
    # the mid-stroke volume is v0's (dead volume + A L/2)
    assert lin.v_p0 == pytest.approx(v0.v_p0, rel=1e-3) and lin.v_n0 == pytest.approx(v0.v_n0, rel=1e-3)
    # the balanced null pressure raises k2 by 11-17 % over v0's 4 bar
    ideal = NonlinearParams.ideal().linear_equivalent()
    assert 1.11 <= ideal.k2 / v0.k2 <= 1.17
    assert p.row.flags.writeable is False and p.row.dtype == np.float64


def test_ideal_and_replace() -> None:
    ideal = NonlinearParams.ideal(spring=3000.0, sonic_conductance=1e-8)
    assert ideal.spring == 3000.0 and ideal.sonic_conductance == 1e-8
    assert ideal.static_friction == ideal.coulomb_friction == ideal.viscous_friction == 0.0
    assert ideal.leak_conductance == ideal.valve_dead_band == ideal.spool_time_constant == 0.0
    assert ideal.alpha_in == ideal.alpha_out == ideal.alpha == ideal.gamma
    assert ideal.null_pressure is None and ideal.rest_pressure == balanced_null_pressure(ideal)
    with pytest.raises(ValueError, match="NonlinearParams.mass"):
        ideal.replace(mass=-1.0)


# -- the valve -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("b", "expected"), [(0.528, 4.84e5), (0.30, 4.54e5), (0.21, 4.445e5)])
def test_balanced_null_pressure_values(b: float, expected: float) -> None:
    """The research note's values (6 bar supply, 1.013 bar atmosphere), and a root of the typed equation."""
    p = NonlinearParams(critical_ratio=b)
    p0 = balanced_null_pressure(p)
    assert p0 == pytest.approx(expected, rel=2e-3)
    root = brentq(lambda q: 6e5 * iso_phi(q / 6e5, b, 0.995) - q * iso_phi(1.013e5 / q, b, 0.995),
                  1.02e5, 5.99e5, xtol=1e-6)  # fmt: skip
    assert p0 == pytest.approx(root, rel=1e-10)
    k_fill, k_vent = one_sided_valve_gains(p, p0)
    assert k_fill == pytest.approx(k_vent, rel=1e-9)


@pytest.mark.parametrize(("b", "ratio"), [(0.3, 1.28), (0.528, 1.43)])
def test_one_sided_gains_differ_away_from_the_balanced_pressure(b: float, ratio: float) -> None:
    k_fill, k_vent = one_sided_valve_gains(NonlinearParams(critical_ratio=b), 4.0e5)
    assert k_fill / k_vent == pytest.approx(ratio, abs=0.006)


def test_orifice_flow_is_iso_6358() -> None:
    b, b_lam, temp, c = 0.3, 0.995, 300.0, 2e-9
    for p_up, p_down in [(6e5, 1e5), (6e5, 1.8e5), (6e5, 4e5), (6e5, 5.99e5), (2e5, 1.013e5), (3e5, 3e5)]:
        expected = c * RHO0 * p_up * math.sqrt(T0 / temp) * iso_phi(p_down / p_up, b, b_lam)
        assert orifice_flow(c, p_up, p_down, b, b_lam, temp) == pytest.approx(expected, rel=1e-13)
        assert orifice_flow(c, p_down, p_up, b, b_lam, temp) == -orifice_flow(c, p_up, p_down, b, b_lam, temp)
    # continuous at b and at b_lam; linear in the pressure drop above b_lam
    for r in (b, b_lam):
        lo, hi = flow_function(r - 1e-12, b, b_lam), flow_function(r + 1e-12, b, b_lam)
        assert abs(lo - hi) < 1e-5
    f1 = orifice_flow(c, 6e5, 6e5 * 0.998, b, b_lam, temp)
    f2 = orifice_flow(c, 6e5, 6e5 * 0.999, b, b_lam, temp)
    assert f1 == pytest.approx(2 * f2, rel=1e-9)


def test_valve_edges() -> None:
    p = NonlinearParams()
    row = p.row
    in_p, out_p, in_n, out_n = valve_flows(row, 0.5, 4e5, 4e5)  # half open, positive
    assert in_p > 0 and out_n > 0 and out_p == 0 and in_n == 0
    assert valve_flows(row, -0.5, 4e5, 4e5) == (0.0, out_n, in_p, 0.0)  # the mirror
    assert valve_flows(row, 0.0, 4e5, 3e5) == (0.0, 0.0, 0.0, 0.0)  # closed centre, no leakage
    # a chamber compressed above supply flows back into the supply line: no inflow
    in_p, out_p, _, _ = valve_flows(row, 1.0, 6.5e5, 2e5)
    assert in_p == 0 and out_p > 0
    leaky = p.replace(leak_conductance=1e-10).row
    in_p, out_p, in_n, out_n = valve_flows(leaky, 0.0, 4e5, 4e5)
    assert min(in_p, out_p, in_n, out_n) > 0 and in_p == in_n and out_p == out_n


def test_dead_band_and_opening_law() -> None:
    p = NonlinearParams.ideal().replace(valve_dead_band=1.0)
    z = p.rest_state
    assert np.all(derivative(p, z, 0.99) == 0.0)
    # past the dead band the opening is linear, full at max_voltage
    rate = lambda u: derivative(p, z, u)[0]  # noqa: E731
    assert rate(5.5) == pytest.approx(0.5 * rate(10.0), rel=1e-12)
    assert rate(12.0) == rate(10.0)  # clipped at max_voltage


# -- the link to the linear plant -------------------------------------------------------------------

IDEAL_CASES = [
    {},
    {"spring": 3000.0},
    {"sonic_conductance": 1.38e-8},  # an MPYE-5-1/8 LF (350 l/min)
    {"critical_ratio": 0.528, "laminar_ratio": 0.999},
    {"dead_volume_n": 2e-5, "mass": 2.0, "damping": 50.0},  # asymmetric chambers
]


@pytest.mark.parametrize("changes", IDEAL_CASES)
def test_jacobian_at_the_ideal_rest_is_eqs_17_19(changes: dict) -> None:
    p = NonlinearParams.ideal(**changes)
    lin = p.linear_equivalent()
    z0 = np.array([lin.p_p0, lin.p_n0, 0.0, 0.0])
    np.testing.assert_array_equal(derivative(p, z0, 0.0), np.zeros(4))
    jac, plus, minus = fd_jacobian(p, z0)
    mat, vec = eqs_17_19(lin)
    assert_rel(jac, mat, 1e-6)
    assert_rel(plus, vec, 1e-6)
    assert_rel(minus, vec, 1e-6)


def test_one_sided_voltage_derivatives_off_balance() -> None:
    """At v0's 4 bar the two one-sided derivatives are the filling and venting gains, typed from ISO."""
    p = NonlinearParams.ideal().replace(null_pressure=4.0e5)
    v0 = p.mid_stroke_volumes[0]
    z0 = np.array([4e5, 4e5, 0.0, 0.0])
    _, plus, minus = fd_jacobian(p, z0)
    per_volt = p.sonic_conductance / p.max_voltage * RHO0 * math.sqrt(T0 / p.temperature)
    k_fill = per_volt * 6e5 * iso_phi(4e5 / 6e5, 0.3, 0.995)
    k_vent = per_volt * 4e5 * iso_phi(1.013e5 / 4e5, 0.3, 0.995)
    g_rt = p.gamma * p.gas_constant * p.temperature / v0
    assert_rel(plus, np.array([g_rt * k_fill, -g_rt * k_vent, 0, 0]), 1e-6)  # p fills, n vents
    assert_rel(minus, np.array([g_rt * k_vent, -g_rt * k_fill, 0, 0]), 1e-6)  # p vents, n fills
    # linear_equivalent takes the mean gain
    assert p.linear_equivalent().valve_gain == pytest.approx(0.5 * (k_fill + k_vent), rel=1e-9)


def test_jacobian_of_the_default_plant_uses_its_exponents() -> None:
    """Away from ideal: pressure rows carry alpha (piston), the voltage column alpha_in / alpha_out."""
    p = NonlinearParams().replace(static_friction=0.0, coulomb_friction=0.0, alpha=1.1)
    lin = p.linear_equivalent()
    z0 = np.array([lin.p_p0, lin.p_n0, 0.0, 0.0])
    jac, plus, minus = fd_jacobian(p, z0)
    mat, _ = eqs_17_19(lin)  # lin.gamma is alpha
    assert_rel(jac, mat, 1e-6)
    k = one_sided_valve_gains(p, lin.p_p0)[0]
    rt_v = p.gas_constant * p.temperature / lin.v_p0
    assert_rel(plus, np.array([p.alpha_in * rt_v * k, -p.alpha_out * rt_v * k, 0, 0]), 1e-6)
    # the linear gain is the exponent-weighted mean: k1 of the linear model is the mean one-sided k1
    assert lin.k1 == pytest.approx(p.area / p.mass * (plus[0] - plus[1]), rel=1e-9)


# -- friction ---------------------------------------------------------------------------------------


def test_friction_law() -> None:
    row = NonlinearParams(static_friction=6.0, coulomb_friction=4.2, stribeck_velocity=0.01,
                          viscous_friction=3.0).row  # fmt: skip
    assert friction_force(row, 0.0, 5.0) == 5.0  # stuck: balances the force
    assert friction_force(row, 0.0, -7.0) == -6.0  # breaking away: holds F_s against it
    v = 0.01
    assert friction_force(row, v, 0.0) == pytest.approx(4.2 + 1.8 * math.exp(-1) + 3.0 * v, rel=1e-14)
    assert friction_force(row, -v, 0.0) == -friction_force(row, v, 0.0)
    assert friction_force(row, 1.0, 0.0) == pytest.approx(4.2 + 3.0, rel=1e-12)


# -- physics identities (continuous model, solve_ivp) ------------------------------------------------


def _solve(p: NonlinearParams, z0: np.ndarray, voltage: float, t_end: float, **kw: object):  # noqa: ANN202
    return solve_ivp(lambda t, z: derivative(p, z, voltage), (0.0, t_end), z0, method="DOP853",
                     rtol=1e-11, atol=[1e-5, 1e-5, 1e-13, 1e-11], dense_output=False, **kw)  # fmt: skip


@pytest.mark.parametrize("alpha", [1.4, 1.0])
def test_closed_valve_conserves_p_v_alpha(alpha: float) -> None:
    """Valve closed, no friction: each chamber's gas is sealed, so p V^alpha is constant along the motion
    (alpha = 1: p V = m R T, the gas mass)."""
    p = NonlinearParams.ideal(gamma=1.4).replace(alpha_in=alpha, alpha_out=alpha, alpha=alpha)
    z0 = np.array([5.0e5, 3.0e5, -0.02, 0.3])
    sol = _solve(p, z0, 0.0, 0.5, t_eval=np.linspace(0, 0.5, 101))
    v_p = p.dead_volume_p + p.area * (0.1 + sol.y[2])
    v_n = p.dead_volume_n + p.area * (0.1 - sol.y[2])
    assert np.ptp(sol.y[2]) > 0.02  # it moved
    for pressure, volume in ((sol.y[0], v_p), (sol.y[1], v_n)):
        invariant = pressure * volume**alpha
        np.testing.assert_allclose(invariant, invariant[0], rtol=1e-9)


def test_isothermal_chamber_mass_balance() -> None:
    """alpha = 1 everywhere: d(p V)/dt = R T mdot, so the gas mass p V/(R T) changes by the integrated
    valve flow (which the test integrates alongside from `valve_flows`)."""
    p = NonlinearParams.ideal().replace(alpha_in=1.0, alpha_out=1.0, alpha=1.0)
    row, rt = p.row, p.gas_constant * p.temperature

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        u = 4.0 if t < 0.15 else -6.0
        in_p, out_p, in_n, out_n = valve_flows(row, u / p.max_voltage, z[0], z[1])
        return np.concatenate([derivative(p, z[:4], u), [in_p - out_p, in_n - out_n]])

    z0 = np.array([*p.rest_state, 0.0, 0.0])
    sol = solve_ivp(rhs, (0, 0.3), z0, method="DOP853", rtol=1e-11, atol=1e-13, t_eval=[0.15, 0.3])
    x = sol.y[2]
    assert np.abs(x).max() > 0.01
    mass_p = sol.y[0] * (p.dead_volume_p + p.area * (0.1 + x)) / rt
    mass_n = sol.y[1] * (p.dead_volume_n + p.area * (0.1 - x)) / rt
    m0 = p.rest_pressure * p.mid_stroke_volumes[0] / rt
    np.testing.assert_allclose(mass_p - m0, sol.y[4], rtol=1e-8)
    np.testing.assert_allclose(mass_n - m0, sol.y[5], rtol=1e-8)


def test_valve_alone_keeps_pressures_between_atmosphere_and_supply() -> None:
    """With the piston pressed on a stop, filling and venting drive each chamber to supply or atmosphere,
    never past (the valve alone cannot; only the piston's motion can, see docs/nonlinear.md)."""
    p = NonlinearParams(spring=0.0)
    for u in (10.0, 3.0, -10.0, -3.0):
        side = math.copysign(0.5 * p.stroke, u)  # the stop the valve pushes the piston into
        sol = _solve(p, np.array([4.0e5, 4.0e5, side, 0.0]), u, 1.0)
        np.testing.assert_array_equal(sol.y[2:], [[side] * sol.y.shape[1], [0.0] * sol.y.shape[1]])
        assert sol.y[:2].min() >= p.p_atm * (1 - 1e-8) and sol.y[:2].max() <= p.p_supply * (1 + 1e-8)
        filled, vented = (sol.y[0, -1], sol.y[1, -1]) if u > 0 else (sol.y[1, -1], sol.y[0, -1])
        assert filled == pytest.approx(p.p_supply, rel=1e-4) and vented == pytest.approx(p.p_atm, rel=1e-4)


def test_full_valve_speed_tends_to_the_choked_vent_limit() -> None:
    """Full valve, no spring (adiabatic): the venting chamber's outlet is choked, so its pressure is steady
    only at ``v = R T C rho0 sqrt(T0/T) / A``, whatever its pressure; the piston speed tends to it."""
    p = NonlinearParams.ideal(spring=0.0, stroke=2.0)
    sol = _solve(p, p.rest_state, 10.0, 2.0)
    pp, pn, x, v = sol.y[:, -1]
    assert abs(x) < 0.9 and pn / p.p_atm > 1 / 0.3  # off the stop; the vent is choked (ratio below b)
    choked = p.sonic_conductance * RHO0 * math.sqrt(T0 / p.temperature)  # kg/(s Pa)
    limit = p.gas_constant * p.temperature * choked / p.area
    assert v == pytest.approx(limit, rel=2e-3)
    assert v < limit
