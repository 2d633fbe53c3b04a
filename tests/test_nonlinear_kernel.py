"""The compiled fixed-step integrator of the nonlinear plant against solve_ivp, itself, and physics."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from pneumatic_gym.kernels.nonlinear import MIN_SUBSTEPS, integrate, rest_states, substeps_for
from pneumatic_gym.nonlinear import _BOUNDS, NonlinearParams, balanced_null_pressure, derivative

DT = 0.005
FRICTIONLESS = {"static_friction": 0.0, "coulomb_friction": 0.0}


def open_loop_profile(volts: float = 3.0) -> np.ndarray:
    """2 s of voltages, piecewise constant per control step, reaching +-volts, staying off the stops."""
    levels = [(0.3, volts), (0.5, -volts), (0.2, 0.4 * volts), (0.25, -0.7 * volts), (0.15, 0.0),
              (0.3, volts), (0.3, -0.5 * volts)]  # fmt: skip
    u = np.concatenate([np.full(round(d / DT), v) for d, v in levels])
    assert u.size == 400
    return u


def run_kernel(p: NonlinearParams, u: np.ndarray, substeps: int | None = None, state=None) -> np.ndarray:  # noqa: ANN001
    """Kernel states after each control step, shape (steps, 5)."""
    n = substeps_for(p, DT) if substeps is None else substeps
    rows = np.array([p.row])
    st = rest_states(p) if state is None else np.array([state], dtype=float)
    out = np.empty((len(u), 5))
    for k, volts in enumerate(u):
        integrate(rows, st, np.array([volts]), DT, n)
        out[k] = st[0]
    return out


def run_solve_ivp(p: NonlinearParams, u: np.ndarray) -> np.ndarray:
    """``solve_ivp`` of `derivative` (rtol 1e-10), restarted at every control step (the voltage jumps)."""
    z = p.rest_state.astype(float)
    atol = [1e-4, 1e-4, 1e-12, 1e-10, 1e-10][: z.size]
    out = []
    for volts in u:
        sol = solve_ivp(lambda t, y, v=volts: derivative(p, y, v), (0.0, DT), z, method="DOP853",
                        rtol=1e-10, atol=atol)  # fmt: skip
        z = sol.y[:, -1]
        out.append(z.copy())
    return np.array(out)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"spring": 3000.0},
        {"sonic_conductance": 1.38e-8, "spring": 6000.0},  # MPYE-5-1/8 LF, the stiffest test load
        {"spool_time_constant": 0.004, "valve_dead_band": 0.3, "leak_conductance": 2e-11},
        {"alpha_in": 1.0, "alpha_out": 1.0, "alpha": 1.0, "dead_volume_n": 2e-5},
    ],
)
def test_friction_off_matches_solve_ivp(changes: dict) -> None:
    """Friction off, 2 s open loop reaching +-3 V: the position within 1e-5 m of solve_ivp (rtol 1e-10)."""
    p = NonlinearParams(**changes).replace(**FRICTIONLESS)
    u = open_loop_profile()
    ref = run_solve_ivp(p, u)
    got = run_kernel(p, u)
    assert np.abs(ref[:, 2]).max() < 0.45 * p.stroke  # off the end stops
    assert np.abs(ref[:, 2]).max() > 0.01  # and it moved
    assert np.abs(got[:, 2] - ref[:, 2]).max() < 1e-5
    np.testing.assert_allclose(got[:, :2], ref[:, :2], rtol=1e-4)  # a spool crossing the dead band: a kink


def test_friction_on_converges_under_substep_halving() -> None:
    """Friction on (stiction, stick-slip at the slow parts): halving the substep moves x by < 1e-4 m."""
    p = NonlinearParams()
    u = open_loop_profile(1.5)
    n = substeps_for(p, DT)
    coarse, fine = run_kernel(p, u, n), run_kernel(p, u, 2 * n)
    assert np.any(coarse[:, 3] == 0.0) and np.any(np.abs(coarse[:, 3]) > 0.02)  # it sticks and slides
    assert np.abs(coarse[:, 2] - fine[:, 2]).max() < 1e-4
    finer = run_kernel(p, u, 4 * n)
    assert np.abs(fine[:, 2] - finer[:, 2]).max() < np.abs(coarse[:, 2] - fine[:, 2]).max()  # converging


def test_stick_slip_sticks_without_chatter() -> None:
    """A small constant command against friction: the piston alternates between exact rest (v == 0,
    x constant) and slipping, never chattering about v = 0."""
    p = NonlinearParams(stribeck_velocity=0.005)
    out = run_kernel(p, np.full(400, 0.25))
    stuck = out[:, 3] == 0.0
    assert stuck.sum() > 20 and (~stuck).sum() > 20
    assert np.all(np.diff(out[:, 2])[stuck[1:] & stuck[:-1]] == 0.0)  # no creep while stuck
    applied = p.area * (out[:, 0] - out[:, 1]) - p.spring * out[:, 2]
    assert np.all(np.abs(applied[stuck]) <= p.static_friction)
    assert np.all(np.sign(out[~stuck, 3]) >= 0)  # it slips forward only: no reversal chatter


def test_static_balance_at_rest() -> None:
    """Valve closed, friction off: the piston comes to rest where A (p_p - p_n) = k x."""
    p = NonlinearParams().replace(**FRICTIONLESS)
    out = run_kernel(p, np.zeros(1000), state=[5.0e5, 4.0e5, 0.0, 0.0, 0.0])
    pp, pn, x, v, _ = out[-1]
    assert abs(v) < 1e-9 and abs(x) > 0.005
    assert p.area * (pp - pn) == pytest.approx(p.spring * x, rel=1e-7)


def test_stuck_piston_holds_below_breakaway() -> None:
    """With friction, a force below breakaway leaves the piston exactly where it is."""
    p = NonlinearParams()
    force = 0.9 * p.static_friction
    start = [p.rest_pressure + force / p.area, p.rest_pressure, 0.0, 0.0, 0.0]
    out = run_kernel(p, np.zeros(200), state=start)
    assert np.all(out[:, 2] == 0.0) and np.all(out[:, 3] == 0.0)
    out = run_kernel(p, np.zeros(200), state=[start[0] + 0.2 * force / p.area, *start[1:]])
    assert out[-1, 2] > 0.0  # above breakaway it moves


def test_closed_valve_conserves_p_v_alpha_in_the_kernel() -> None:
    p = NonlinearParams.ideal()
    out = run_kernel(p, np.zeros(200), state=[5.0e5, 3.0e5, -0.02, 0.3, 0.0])
    v_p = p.dead_volume_p + p.area * (0.5 * p.stroke + out[:, 2])
    v_n = p.dead_volume_n + p.area * (0.5 * p.stroke - out[:, 2])
    for invariant in (out[:, 0] * v_p**p.gamma, out[:, 1] * v_n**p.gamma):
        np.testing.assert_allclose(invariant, invariant[0], rtol=1e-7)


def test_leaky_valve_settles_at_the_balanced_null_pressure() -> None:
    """Equal leaks on the null edges: each chamber settles where filling and venting balance, the balanced
    null pressure, when inflow and outflow carry the same exponent. With Richer & Hurmuzlu's unequal
    exponents the pressure equation balances ``alpha_in mdot_in = alpha_out mdot_out`` instead (a known
    limit of that heat-transfer shortcut, docs/nonlinear.md): typed here with the ISO flow function."""
    p = NonlinearParams(leak_conductance=1e-9, alpha_in=1.2, alpha_out=1.2)
    out = run_kernel(p, np.zeros(1000), state=[4.0e5, 4.0e5, 0.0, 0.0, 0.0])
    p0 = balanced_null_pressure(p)
    assert out[-1, 0] == pytest.approx(p0, rel=1e-6) and out[-1, 1] == pytest.approx(p0, rel=1e-6)
    rh = p.replace(alpha_in=1.4, alpha_out=1.0)
    out = run_kernel(rh, np.zeros(1000), state=[4.0e5, 4.0e5, 0.0, 0.0, 0.0])
    phi = lambda r: 1.0 if r <= 0.3 else math.sqrt(1 - ((r - 0.3) / 0.7) ** 2)  # noqa: E731 (subsonic here)
    rest = brentq(lambda q: 1.4 * 6e5 * phi(q / 6e5) - 1.0 * q * phi(1.013e5 / q), 2e5, 5.9e5, xtol=1e-6)
    assert rest > 1.05 * p0 and out[-1, 0] == pytest.approx(rest, rel=1e-5)


def test_end_stops_are_inelastic() -> None:
    """Full valve into a stop: the piston stops on it (x = L/2 exactly, v = 0), the chambers then fill
    to supply and vent to atmosphere."""
    p = NonlinearParams()
    out = run_kernel(p, np.full(600, 10.0))
    on_stop = out[:, 2] == 0.5 * p.stroke
    first = np.argmax(on_stop)
    assert first > 0 and np.all(on_stop[first:]) and np.all(out[first:, 3] == 0.0)
    assert np.all(np.abs(out[:, 2]) <= 0.5 * p.stroke)
    assert out[-1, 0] == pytest.approx(p.p_supply, rel=1e-3)
    assert out[-1, 1] == pytest.approx(p.p_atm, rel=1e-3)
    back = run_kernel(p, np.full(100, -10.0), state=out[-1])
    assert back[-1, 2] < 0.5 * p.stroke  # and it leaves the stop when pushed back


def test_spool_lag_is_exact() -> None:
    tau = 0.004
    p = NonlinearParams(spool_time_constant=tau)
    out = run_kernel(p, np.full(3, 5.0))
    np.testing.assert_allclose(out[:, 4], 5.0 * (1 - np.exp(-DT * np.arange(1, 4) / tau)), rtol=1e-13)
    instant = run_kernel(p.replace(spool_time_constant=0.0), np.full(3, 5.0))
    assert np.all(instant[:, 4] == 5.0) and np.all(out[:, 0] < instant[:, 0])


def test_voltage_is_clipped_to_the_valve_limit() -> None:
    p = NonlinearParams()
    np.testing.assert_array_equal(run_kernel(p, np.full(20, 25.0)), run_kernel(p, np.full(20, 10.0)))


def test_batch_rows_are_independent() -> None:
    """A sub-env's trajectory does not depend on its neighbours in the batch (own row, own state)."""
    ps = [NonlinearParams(), NonlinearParams(spring=3000.0), NonlinearParams(sonic_conductance=5e-9)]
    n = max(substeps_for(p, DT) for p in ps)
    rows = np.array([p.row for p in ps])
    st = np.concatenate([rest_states(p) for p in ps])
    rng = np.random.default_rng(3)
    u = rng.uniform(-10, 10, (50, 3))
    for k in range(50):
        integrate(rows, st, u[k], DT, n)
    for i, p in enumerate(ps):
        np.testing.assert_array_equal(run_kernel(p, u[:, i], n)[-1], st[i])


def _random_params(rng: np.random.Generator) -> NonlinearParams:
    """A parameter set drawn over the validation bounds (log-uniform where the range spans decades)."""
    def draw(name: str, lo: float | None = None, hi: float | None = None) -> float:
        a, b = _BOUNDS[name]
        a, b = (a if lo is None else lo), (b if hi is None else hi)
        if a > 0 and b / a > 10:
            return float(np.exp(rng.uniform(np.log(a), np.log(b))))
        return float(rng.uniform(a, b))

    p_atm = draw("p_atm", 0.5e5, 1.1e5)
    static = draw("static_friction", 1e-3, 50.0) if rng.random() < 0.7 else 0.0
    b = draw("critical_ratio")
    return NonlinearParams(
        mass=draw("mass"), damping=draw("damping", 0.0, 200.0), spring=draw("spring", 1.0),
        area=draw("area"), stroke=draw("stroke", 0.01), temperature=draw("temperature"),
        p_supply=draw("p_supply", 1.5 * p_atm), p_atm=p_atm, dead_volume_p=draw("dead_volume_p"),
        dead_volume_n=draw("dead_volume_n"), sonic_conductance=draw("sonic_conductance", 1e-10),
        critical_ratio=b, laminar_ratio=draw("laminar_ratio", max(0.9, b + 0.01)),
        leak_conductance=draw("leak_conductance", 1e-13) if rng.random() < 0.3 else 0.0,
        valve_dead_band=draw("valve_dead_band", 0.0, 2.0), spool_time_constant=rng.choice([0.0, 0.003]),
        alpha_in=draw("alpha_in", 1.0, 1.4), alpha_out=draw("alpha_out", 1.0, 1.4),
        alpha=draw("alpha", 1.0, 1.4), static_friction=static, coulomb_friction=0.7 * static,
        stribeck_velocity=draw("stribeck_velocity"), viscous_friction=draw("viscous_friction", 0.0, 50.0),
    )  # fmt: skip


CORNERS = [
    # the stiffest corners the validation allows: the largest valve into the smallest dead volume,
    # the lightest piston on the stiffest air spring and load, the highest supply
    {"sonic_conductance": 1e-7, "dead_volume_p": 1e-7, "dead_volume_n": 1e-7, "laminar_ratio": 0.9999,
     "critical_ratio": 0.0, "leak_conductance": 1e-8},
    {"mass": 0.01, "area": 1e-2, "p_supply": 1.2e6, "dead_volume_p": 1e-7, "spring": 1e5,
     "damping": 0.0, "sonic_conductance": 1e-7},
    {"mass": 0.01, "damping": 1e4, "viscous_friction": 1e4},
]  # fmt: skip


@pytest.mark.parametrize("case", range(len(CORNERS) + 12))
def test_stable_for_allowed_parameter_sets(case: int) -> None:
    """Random bang-bang commands on corner and random parameter sets, substeps from the parameters: the
    state stays finite and physical (pressures positive, piston inside the stroke, bounded energy),
    and halving the substep changes little."""
    rng = np.random.default_rng(case)
    p = NonlinearParams(**CORNERS[case]) if case < len(CORNERS) else _random_params(rng)
    n = substeps_for(p, DT)
    assert n >= MIN_SUBSTEPS
    u = np.repeat(rng.uniform(-p.max_voltage, p.max_voltage, 12), 5)  # 60 steps, switching every 5
    out = run_kernel(p, u, n)
    assert np.all(np.isfinite(out))
    assert out[:, :2].min() > 0.0 and np.abs(out[:, 2]).max() <= 0.5 * p.stroke
    # a gas spring cannot exceed the energy supply can give it: a loose bound that any instability breaks
    assert out[:, :2].max() < 10 * p.p_supply
    fine = run_kernel(p, u, 2 * n)
    assert np.abs(out[:, 2] - fine[:, 2]).max() <= 1e-2 * p.stroke  # first order at the stops


def test_substeps_follow_the_parameters() -> None:
    p = NonlinearParams()
    assert substeps_for(p, DT) == 4
    assert substeps_for(p.replace(sonic_conductance=1.38e-8), DT) > 20  # an MPYE-5-1/8 LF
    assert substeps_for(p, DT, spring=6000.0) >= substeps_for(p, DT)
    assert substeps_for(p, 0.001) == MIN_SUBSTEPS


def test_plain_python_gives_the_same_numbers() -> None:
    """The same source under NUMBA_DISABLE_JIT=1 (a subprocess) and compiled: equal trajectories."""
    code = (
        "import json, numpy as np\n"
        "from tests.test_nonlinear_kernel import run_kernel, open_loop_profile\n"
        "from pneumatic_gym.nonlinear import NonlinearParams\n"
        "u = open_loop_profile()[:60]\n"
        "a = run_kernel(NonlinearParams(spool_time_constant=0.004, leak_conductance=1e-11), u)\n"
        "b = run_kernel(NonlinearParams(), np.full(60, 1.0))\n"
        "print(json.dumps([a.tolist(), b.tolist()]))\n"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True,
                         check=True, timeout=300)  # fmt: skip
    plain_a, plain_b = (np.array(x) for x in json.loads(res.stdout))
    u = open_loop_profile()[:60]
    compiled_a = run_kernel(NonlinearParams(spool_time_constant=0.004, leak_conductance=1e-11), u)
    compiled_b = run_kernel(NonlinearParams(), np.full(60, 1.0))
    np.testing.assert_array_equal(plain_a, compiled_a)
    np.testing.assert_array_equal(plain_b, compiled_b)
    assert math.isfinite(plain_a.sum())


@pytest.mark.parametrize(("spring", "tolerance"), [(1000.0, 0.0075), (3000.0, 0.02)])
def test_small_signal_matches_the_linear_plant(spring: float, tolerance: float) -> None:
    """The issue's square wave (0.5 s period over 2 s), scaled so the linear response peaks at 0.5 mm:
    the nonlinear plant with ideal() parameters follows the exact ZOH of linear_equivalent() within 2 %
    of the peak (measured 0.48 % at 1000 N/m, 1.41 % at 3000 N/m; the valve's pressure-dependent flow
    makes the error grow with the spring)."""
    from pneumatic_gym.plant import discretize

    p = NonlinearParams.ideal(spring=spring)
    d = discretize(p.linear_equivalent(), DT)
    t = np.arange(400) * DT
    wave = np.where((t % 0.5) < 0.25, 1.0, -1.0)
    state, linear = np.zeros(4), []
    for u in wave:
        state = d.ad @ state + d.bd * u
        linear.append(state[2])
    scale = 5e-4 / np.abs(linear).max()
    nonlinear = run_kernel(p, wave * scale)[:, 2]
    error = np.abs(nonlinear - scale * np.array(linear)).max() / 5e-4
    assert 0.1 * tolerance < error < tolerance


def test_integrator_is_not_cached_apart_from_its_parts() -> None:
    """numba's cache watches only the file of the function it caches: a cached integrator kept running the
    parts of nonlinear.py as they were when it was compiled, after nonlinear.py changed (measured). The
    integrator therefore compiles per process; the env kernels' cache name hashes both files."""
    import numba

    from pneumatic_gym import nonlinear
    from pneumatic_gym.kernels import nonlinear as kernel

    if numba.config.DISABLE_JIT:
        pytest.skip("plain Python: nothing is cached")
    assert type(nonlinear.rates._cache).__name__ == "FunctionCache"  # the parts are (their own file)
    for fn in (kernel.integrate, kernel.advance, kernel._rk4, kernel._project):
        assert type(fn._cache).__name__ == "NullCache", fn.__name__
    assert nonlinear.__file__ in kernel.NONLINEAR.sources and kernel.__file__ in kernel.NONLINEAR.sources
