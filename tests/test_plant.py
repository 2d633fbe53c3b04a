"""The plant against independent references: eq. 22 from raw parameters, scipy, analytic facts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from pneumatic_gym import PlantParams
from pneumatic_gym.plant import (
    discretize,
    expm_batch,
    motion_coefficients,
    motion_from_paper_state,
    motion_step,
    paper_state_from_motion,
    state_space,
    to_control,
    to_scipy,
    transfer_function,
)

DT = 0.005


def eq22_from_raw(p: PlantParams) -> tuple[float, float]:
    """k1 and k2 typed from the paper's eq. 22, independently of the package's properties."""
    g, a, r, t, kv, m = p.gamma, p.area, p.gas_constant, p.temperature, p.valve_gain, p.mass
    k1 = g * a * r * t * kv / m * (1 / p.v_p0 + 1 / p.v_n0)
    k2 = p.spring / m + g * a**2 / m * (p.p_p0 / p.v_p0 + p.p_n0 / p.v_n0)
    return k1, k2


def test_default_parameters_match_design_table() -> None:
    p = PlantParams()
    k1, k2 = eq22_from_raw(p)
    assert p.k1 == pytest.approx(k1, rel=1e-12) and p.k2 == pytest.approx(k2, rel=1e-12)
    # DESIGN.md: k1 about 250 m/(V s^3), k2 5990 -> 7990 s^-2, wn 77 -> 89 rad/s, zeta about 0.12
    assert p.k1 == pytest.approx(250, rel=0.01)
    assert p.k2 == pytest.approx(5990, rel=0.001)
    assert p.replace(spring=3000.0).k2 == pytest.approx(7990, rel=0.001)
    assert 77 < p.natural_frequency < 78 and 89 < p.replace(spring=3000).natural_frequency < 90
    assert 0.11 < p.damping_ratio < 0.14
    assert p.velocity_gain == pytest.approx(k1 / k2)


def test_state_space_transfer_function_is_eq22() -> None:
    """The 4-state model from eqs. 17-19 has eq. 22 as its position transfer function."""
    for spring in (0.0, 1000.0, 3000.0):
        p = PlantParams(spring=spring, p_p0=3.5e5, v_n0=7e-5)  # asymmetric, to exercise both chambers
        num, den = signal.ss2tf(*state_space(p))
        k1, k2 = eq22_from_raw(p)
        # ss2tf of the 4-state model has an extra pole-zero pair at s = 0 (the unobservable mode)
        np.testing.assert_allclose(num[0], [0, 0, 0, k1, 0], rtol=1e-9, atol=1e-9 * k1)
        expected_den = np.polymul([1, p.damping / p.mass, k2, 0], [1, 0])
        np.testing.assert_allclose(den, expected_den, rtol=1e-9, atol=1e-9 * k2)
        tn, td = transfer_function(p)
        np.testing.assert_allclose(tn, [k1], rtol=1e-12)
        np.testing.assert_allclose(td, [1, p.damping / p.mass, k2, 0], rtol=1e-12)


def test_unobservable_mode_of_four_state_model() -> None:
    a, b, c, d = state_space(PlantParams())
    obs = np.vstack([c @ np.linalg.matrix_power(a, i) for i in range(4)])
    assert np.linalg.matrix_rank(obs) == 3  # one pressure combination never reaches the piston


def eq22_dlsim(k1: float, k2: float, c_over_m: float, dt: float, u: np.ndarray) -> np.ndarray:
    """scipy's ZOH simulation of eq. 22: tf2ss of the printed transfer function, then cont2discrete.

    (Discretising the polynomial form directly loses about 1e-6 to round-off on slow plants at small
    dt; the canonical state-space form keeps scipy's reference at machine precision.)
    """
    a, b, c, d = signal.tf2ss([k1], [1.0, c_over_m, k2, 0.0])
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), dt, method="zoh")
    _, y, _ = signal.dlsim((ad, bd, cd, dd, dt), u)
    return y[:, 0]


def random_voltages(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-10, 10, n)


@pytest.mark.parametrize("spring", [0.0, 1000.0, 3000.0, 6000.0])
def test_env_position_equals_dlsim_of_eq22(spring: float) -> None:
    """Stepping the env's motion model gives scipy's ZOH simulation of eq. 22 (k1, k2 from raw params)."""
    p = PlantParams(spring=spring)
    k1, k2 = eq22_from_raw(p)
    u = random_voltages(4000)
    y = eq22_dlsim(k1, k2, p.damping / p.mass, DT, u)
    coef = tuple(motion_coefficients(p, DT).tolist())
    x = v = q = 0.0
    ours = np.empty(len(u))
    for i, ui in enumerate(u):
        ours[i] = x
        x, v, q = motion_step(coef, x, v, q, ui)
    scale = np.abs(y).max()
    np.testing.assert_allclose(ours, y, rtol=0, atol=1e-6 * scale)


def test_four_state_zoh_equals_continuous_solution() -> None:
    """The 4-state ZOH model equals the continuous solution with piecewise-constant voltage."""
    p = PlantParams(p_n0=3.0e5, v_p0=4.5e-5)  # asymmetric: the sum mode moves
    a, b, _, _ = state_space(p)
    d = discretize(p, DT)
    u = random_voltages(60, seed=1)
    x_d = np.zeros(4)
    x_c = np.zeros(4)
    for ui in u:
        x_d = d.ad @ x_d + d.bd * ui
        # exact continuous solution over one hold by the variation-of-constants formula, via the
        # matrix exponential of the augmented system, computed with scipy (independent of expm_batch)
        aug = np.zeros((5, 5))
        aug[:4, :4], aug[:4, 4] = a, b[:, 0] * ui
        x_c = (scipy.linalg.expm(aug * DT) @ np.append(x_c, 1.0))[:4]
    np.testing.assert_allclose(x_d, x_c, rtol=1e-9, atol=1e-12 * np.abs(x_c).max())
    # and it agrees with scipy.signal.lsim through an ODE-free route with the same ZOH input
    t = np.arange(len(u) + 1) * DT
    _, y, _ = signal.lsim(to_scipy(p), np.append(u, u[-1]), t, interp=False)
    np.testing.assert_allclose(y[-1], x_d[2], rtol=1e-6)


def test_motion_coordinates_reproduce_four_state_model() -> None:
    p = PlantParams(spring=1500.0, p_n0=3.2e5, v_p0=4.0e-5)
    d = discretize(p, DT)
    coef = tuple(motion_coefficients(p, DT).tolist())
    gain = (p._alpha[1] * p._beta[0] - p._alpha[0] * p._beta[1]) * DT
    state = np.array([1500.0, -800.0, 0.01, -0.05])
    x, v, q, sigma = motion_from_paper_state(p, state)
    for ui in random_voltages(500, seed=2):
        state = d.ad @ state + d.bd * ui
        x, v, q = motion_step(coef, x, v, q, ui)
        sigma += gain * ui
    ours = np.array(paper_state_from_motion(p, x, v, q, sigma))
    np.testing.assert_allclose(ours[:2], state[:2], rtol=1e-7, atol=1e-3)  # Pa
    np.testing.assert_allclose(ours[2:], state[2:], rtol=1e-7, atol=1e-10)  # m, m/s


@pytest.mark.parametrize("spring", [0.0, 1000.0, 3000.0])
def test_discrete_poles_are_exp_of_continuous_poles(spring: float) -> None:
    p = PlantParams(spring=spring)
    cont = np.linalg.eigvals(state_space(p)[0])
    disc = discretize(p, DT).poles
    np.testing.assert_allclose(np.sort_complex(disc), np.sort_complex(np.exp(cont * DT)), atol=1e-12)


def test_free_integrator_ramp_slope() -> None:
    p = PlantParams()
    coef = tuple(motion_coefficients(p, DT).tolist())
    volts = 2.0
    x = v = q = 0.0
    xs = []
    for _ in range(2000):  # 10 s: the 0.13-damped mode is long gone
        x, v, q = motion_step(coef, x, v, q, volts)
        xs.append(x)
    slope = (xs[-1] - xs[-101]) / (100 * DT)
    k1, k2 = eq22_from_raw(p)
    assert slope == pytest.approx(k1 / k2 * volts, rel=1e-6)


def test_expm_batch_matches_scipy() -> None:
    rng = np.random.default_rng(3)
    stack = rng.normal(size=(40, 4, 4)) * rng.choice([0.01, 1.0, 30.0], size=(40, 1, 1))
    ours = expm_batch(stack)
    for a, e in zip(stack, ours, strict=True):
        np.testing.assert_allclose(e, scipy.linalg.expm(a), rtol=1e-10, atol=1e-12)
    # each member is scaled on its own: a member's result does not depend on its neighbours
    np.testing.assert_array_equal(expm_batch(stack[:1]), ours[:1])


def _mp_motion_coefficients(alpha: float, beta: float, gamma: float, h: float) -> np.ndarray:
    """The `MOTION_COEFFICIENTS` of ``expm([[A3, B3], [0, 0]] h)`` to 40 digits (mpmath), typed from the
    motion model's definition (``dx' = dxdot``, ``dxdot' = -beta dxdot + q``, ``q' = -alpha dxdot +
    gamma u``), independently of the package."""
    mpmath = pytest.importorskip("mpmath")
    with mpmath.workdps(40):
        aug = mpmath.matrix([[0, 1, 0, 0], [0, -beta, 1, 0], [0, -alpha, 0, gamma], [0, 0, 0, 0]])
        e = mpmath.expm(aug * h)
        picks = [(0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2), (0, 3), (1, 3), (2, 3)]
        return np.array([float(e[i, j]) for i, j in picks])


def _natural_scales(alpha: float, gamma: float, h: float) -> np.ndarray:
    """Each coefficient's size for a short step (h, h^2/2, 1, h, alpha h, 1, gamma h^3/6, ...): where an
    entry passes near zero (an oscillation half done in one step) its relative error means nothing, so
    the comparison allows 1e-14 of this scale besides the relative tolerance."""
    return np.array([h, h * h / 2, 1.0, h, alpha * h, 1.0, gamma * h**3 / 6, gamma * h * h / 2, gamma * h])


@pytest.mark.parametrize("dt", [1e-4, 1e-3, 0.005, 0.01, 0.05])
def test_motion_coefficients_equal_a_40_digit_matrix_exponential(dt: float) -> None:
    """The closed form (with its series branch for short steps) against mpmath, elementwise: the small
    entries (the voltage's one-step effect on position, b0 ~ k1 dt^3 / 6) are where cancellation would
    show."""
    base = PlantParams()
    springs = np.array([0.0, 500.0, 1000.0, 3000.0, 6000.0, 2.0e4])
    ours = motion_coefficients(base, dt, springs)
    for i, k in enumerate(springs):
        p = base.replace(spring=float(k))
        ref = _mp_motion_coefficients(eq22_from_raw(p)[1], p.damping / p.mass, eq22_from_raw(p)[0], dt)
        k1, k2 = eq22_from_raw(p)
        atol = 1e-14 * _natural_scales(k2, k1, dt)
        assert np.all(np.abs(ours[:, i] - ref) <= 1e-12 * np.abs(ref) + atol), (k, ours[:, i] - ref)


def test_motion_coefficients_equal_a_40_digit_matrix_exponential_far_from_defaults() -> None:
    """Random plants from light to heavily overdamped (damping ratio up to ~60), steps 0.1 to 50 ms."""
    rng = np.random.default_rng(11)
    for _ in range(60):
        mass = rng.uniform(0.1, 20.0)
        p = PlantParams(mass=mass, damping=rng.uniform(0.0, 500.0) * rng.choice([1.0, 10.0]),
                        spring=rng.uniform(0.0, 2.0e4))  # fmt: skip
        dt = float(rng.choice([1e-4, 1e-3, 5e-3, 1e-2, 5e-2]))
        k1, k2 = eq22_from_raw(p)
        ref = _mp_motion_coefficients(k2, p.damping / p.mass, k1, dt)
        ours = motion_coefficients(p, dt, np.array([p.spring]))[:, 0]
        zeta = p.damping / p.mass / (2.0 * math.sqrt(k2))
        rtol = 1e-11 if zeta < 1.0 else 1e-8  # heavy overdamping: b0 cancels in the closed form
        err = np.abs(ours - ref) - rtol * np.abs(ref) - 1e-14 * _natural_scales(k2, k1, dt)
        assert np.all(err <= 0.0), f"{p}, dt={dt}, zeta={zeta:.3g}: {ours - ref}"


def test_batched_coefficients_equal_scalar_ones() -> None:
    p = PlantParams()
    springs = np.array([0.0, 750.0, 3000.0, 5999.0])
    batch = motion_coefficients(p, DT, springs)
    for i, k in enumerate(springs):
        # one closed form per member: bit-identical whatever batch a spring is computed in
        np.testing.assert_array_equal(batch[:, i], motion_coefficients(p, DT, float(k)))
        np.testing.assert_array_equal(batch[:, i], motion_coefficients(p, DT, springs[i:i + 1])[:, 0])


def test_discretisation_is_cached() -> None:
    p = PlantParams(spring=1234.0)
    assert discretize(p, DT) is discretize(PlantParams(spring=1234.0), DT)
    assert motion_coefficients(p, DT) is motion_coefficients(p, DT)


def test_exports() -> None:
    p = PlantParams()
    s = to_scipy(p)
    assert isinstance(s, signal.StateSpace)
    assert to_scipy(p, DT).dt == DT
    control = pytest.importorskip("control")
    sys = to_control(p)
    np.testing.assert_array_equal(sys.A, state_space(p)[0])
    np.testing.assert_allclose(np.sort_complex(control.poles(sys)),
                               np.sort_complex(np.linalg.eigvals(state_space(p)[0])))  # fmt: skip
    # python-control's own ZOH agrees with ours
    np.testing.assert_allclose(to_control(p, DT).A, discretize(p, DT).ad, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "field,value",
    [("mass", 0.0), ("mass", -1.0), ("area", 0.0), ("v_p0", -1e-5), ("temperature", 0.0),
     ("valve_gain", 0.0), ("max_voltage", 0.0), ("stroke", -0.1), ("damping", -1.0),
     ("spring", -5.0), ("mass", math.nan), ("spring", math.inf), ("p_p0", 9e5), ("p_n0", 5e4),
     ("gamma", "1.4"), ("p_atm", 0.0)],
)  # fmt: skip
def test_invalid_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        PlantParams(**{field: value})


def test_invalid_dt() -> None:
    for dt in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt"):
            discretize(PlantParams(), dt)


@settings(max_examples=40, deadline=None)
@given(
    mass=st.floats(0.1, 20),
    damping=st.floats(0, 500),
    spring=st.floats(0, 2e4),
    bore=st.floats(0.01, 0.08),
    p0=st.floats(1.5e5, 5.5e5),
    v0=st.floats(1e-5, 5e-4),
    dt=st.sampled_from([0.001, 0.005, 0.01]),
)
def test_random_valid_parameters_match_eq22(mass, damping, spring, bore, p0, v0, dt) -> None:
    p = PlantParams(mass=mass, damping=damping, spring=spring, area=math.pi * bore**2 / 4,
                    p_p0=p0, p_n0=p0, v_p0=v0, v_n0=v0)  # fmt: skip
    k1, k2 = eq22_from_raw(p)
    u = random_voltages(300, seed=4)
    y = eq22_dlsim(k1, k2, damping / mass, dt, u)
    coef = tuple(motion_coefficients(p, dt).tolist())
    x = v = q = 0.0
    ours = []
    for ui in u:
        ours.append(x)
        x, v, q = motion_step(coef, x, v, q, ui)
    np.testing.assert_allclose(ours, y, rtol=0, atol=1e-6 * max(np.abs(y).max(), 1e-12))
