"""Metrics against independent references: python-control's step_info, closed forms, hand counts."""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import brentq

from pneumatic_gym.evaluation.metrics import (
    compute_metrics,
    control_effort,
    control_variation,
    iae,
    ise,
    itae,
    rmse,
    step_metrics,
    step_segments,
)

STEP_KEYS = ("overshoot", "rise_time", "settling_time")


def second_order(zeta: float, wn: float, gain: float = 1.0) -> ct.TransferFunction:
    return ct.tf([gain * wn**2], [1.0, 2.0 * zeta * wn, wn**2])


def second_order_step(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    """Closed-form unit step response of an underdamped second-order system."""
    wd = wn * math.sqrt(1.0 - zeta**2)
    c = zeta / math.sqrt(1.0 - zeta**2)
    return 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + c * np.sin(wd * t))


def first_crossing(f, level: float, t_hi: float) -> float:
    """The first time f(t) = level, by a dense scan then brentq."""
    grid = np.linspace(0.0, t_hi, 200_001)
    i = int(np.flatnonzero(f(grid) >= level)[0])
    return brentq(lambda s: f(s) - level, grid[i - 1], grid[i], xtol=1e-14)


def last_band_exit(f, band: float, t_hi: float) -> float:
    """The last time |f(t) - 1| = band, by a dense scan then brentq."""
    grid = np.linspace(0.0, t_hi, 400_001)
    i = int(np.flatnonzero(np.abs(f(grid) - 1.0) >= band)[-1])
    return brentq(lambda s: abs(f(s) - 1.0) - band, grid[i], grid[i + 1], xtol=1e-14)


# --------------------------------------------------------------------------------------------------
# step metrics against python-control and closed forms


@pytest.mark.parametrize("zeta", [0.12, 0.3, 0.6])
def test_second_order_step_matches_step_info(zeta: float) -> None:
    wn, dt = 3.0, 1e-3
    sys = second_order(zeta, wn)
    t = np.arange(0.0, 40.0, dt)
    t, y = ct.step_response(sys, t)
    m = compute_metrics(t, y, np.ones_like(t), np.zeros_like(t))

    # step_info(sys) scores against the DC gain, 1, which is our setpoint: same rules, same numbers
    info = ct.step_info(sys, T=t)
    assert m["overshoot"] == pytest.approx(info["Overshoot"], rel=1e-12, abs=1e-12)
    assert m["rise_time"] == pytest.approx(info["RiseTime"], abs=1e-12)
    assert m["settling_time"] == pytest.approx(info["SettlingTime"], abs=1e-12)
    assert len(m["segments"]) == 1

    # step_info on the data uses its last sample as the final value; the response has nearly
    # settled, and its overshoot moves with the last sample's distance from the setpoint
    info_data = ct.step_info(y, T=t)
    assert m["overshoot"] == pytest.approx(info_data["Overshoot"], abs=200 * abs(y[-1] - 1) + 1e-9)
    assert m["rise_time"] == pytest.approx(info_data["RiseTime"], abs=dt + 1e-12)
    assert m["settling_time"] == pytest.approx(info_data["SettlingTime"], abs=dt + 1e-12)

    # closed forms: sampling misses the peak by at most y'' (dt/2)^2 / 2 <= wn^2 dt^2 / 4 (in units
    # of the step) and delays each crossing by less than one dt
    def f(s):
        return second_order_step(np.asarray(s), zeta, wn)

    assert m["overshoot"] == pytest.approx(
        100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2)), abs=100.0 * wn**2 * dt**2 / 4
    )
    rise = first_crossing(f, 0.9, 5.0) - first_crossing(f, 0.1, 5.0)
    assert m["rise_time"] == pytest.approx(rise, abs=dt + 1e-9)
    settle = last_band_exit(f, 0.02, 40.0)
    assert settle <= m["settling_time"] <= settle + dt + 1e-9


def test_offset_and_negative_step_scores_relative_to_the_step() -> None:
    """position[0] -> setpoint[0] is the step; step_info sees the same response shifted to 0."""
    zeta, wn, dt = 0.25, 5.0, 1e-3
    t = np.arange(0.0, 20.0, dt)
    unit = second_order_step(t, zeta, wn)
    y0, r = 0.03, -0.02
    position = y0 + (r - y0) * unit
    m = compute_metrics(t, position, np.full_like(t, r), np.zeros_like(t))
    info = ct.step_info(unit, T=t, yfinal=1.0)
    assert m["overshoot"] == pytest.approx(info["Overshoot"], rel=1e-9)
    assert m["rise_time"] == pytest.approx(info["RiseTime"], abs=dt + 1e-12)
    assert m["settling_time"] == pytest.approx(info["SettlingTime"], abs=dt + 1e-12)
    (segment,) = m["segments"]
    assert segment["step_size"] == pytest.approx(r - y0)
    assert segment["initial_position"] == y0
    assert segment["start_time"] == 0.0


def test_setpoint_not_final_value_differs_from_step_info_as_documented() -> None:
    """A response settling at 0.9 of the setpoint: step_info measures against 0.9, we against 1."""
    sys = second_order(0.3, 4.0, gain=0.9)
    t = np.arange(0.0, 30.0, 1e-3)
    t, y = ct.step_response(sys, t)
    m = compute_metrics(t, y, np.ones_like(t), np.zeros_like(t))
    info = ct.step_info(sys, T=t)
    peak = 0.9 * (1.0 + info["Overshoot"] / 100.0)
    assert m["overshoot"] == pytest.approx(100.0 * max(0.0, peak - 1.0), rel=1e-9)
    assert m["settling_time"] is None  # 10 % off the setpoint: never within 2 % of the step
    assert m["steady_state_error"] == pytest.approx(0.1, rel=1e-6)


def test_first_order_step_closed_forms() -> None:
    tau, dt, size, y0 = 0.5, 1e-3, 0.04, 0.01
    t = np.arange(0.0, 15.0, dt)
    position = y0 + size * (1.0 - np.exp(-t / tau))
    m = compute_metrics(t, position, np.full_like(t, y0 + size), np.zeros_like(t))

    # rectangle rule on e_k = size q^k, k = 0 .. n-2: a geometric series, summed exactly
    q, n = math.exp(-dt / tau), t.shape[0]
    assert m["iae"] == pytest.approx(size * dt * (1.0 - q ** (n - 1)) / (1.0 - q), rel=1e-9)
    assert m["ise"] == pytest.approx(size**2 * dt * (1.0 - q ** (2 * (n - 1))) / (1.0 - q**2))
    # and the continuous integrals, within the rectangle rule's bias (e(0)^2 dt / 2 for ISE)
    assert m["iae"] == pytest.approx(size * tau, rel=dt / tau)
    assert m["ise"] == pytest.approx(size**2 * tau / 2.0, rel=2 * dt / tau)
    assert m["itae"] == pytest.approx(size * tau**2, rel=dt / tau)
    assert m["rmse"] == pytest.approx(math.sqrt(size**2 * tau / 2.0 / t[-1]), rel=dt / tau)

    assert m["overshoot"] == 0.0
    assert m["rise_time"] == pytest.approx(tau * math.log(9.0), abs=dt + 1e-9)
    assert m["settling_time"] == pytest.approx(tau * math.log(50.0), abs=dt + 1e-9)
    assert m["steady_state_error"] == pytest.approx(0.0, abs=1e-12)


def test_step_never_reaching_90_percent_has_no_rise_or_settling_time() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    position = 0.5 * (1.0 - np.exp(-t))
    m = compute_metrics(t, position, np.ones_like(t), np.zeros_like(t))
    assert m["rise_time"] is None
    assert m["settling_time"] is None
    assert m["overshoot"] == 0.0
    assert m["steady_state_error"] == pytest.approx(0.5, abs=1e-3)


def test_step_metrics_helper_agrees_with_compute_metrics() -> None:
    t = np.arange(0.0, 10.0, 2e-3)
    y = 0.2 * second_order_step(t, 0.2, 4.0)
    single = step_metrics(t, y, 0.2)
    (segment,) = compute_metrics(t, y, np.full_like(t, 0.2), np.zeros_like(t))["segments"]
    assert single == segment


# --------------------------------------------------------------------------------------------------
# signal metrics


def test_sine_error_closed_forms_and_no_step_metrics() -> None:
    amplitude, omega, periods, per_period = 0.01, 2.0 * math.pi * 0.5, 10, 2000
    duration = periods * 2.0 * math.pi / omega
    t = np.linspace(0.0, duration, periods * per_period + 1)
    setpoint = amplitude * np.sin(omega * t)
    m = compute_metrics(t, np.zeros_like(t), setpoint, np.zeros_like(t))
    assert m["iae"] == pytest.approx(2.0 * amplitude * duration / math.pi, rel=1e-5)
    assert m["ise"] == pytest.approx(amplitude**2 * duration / 2.0, rel=1e-9)
    # |sin| is symmetric within each half period, so ITAE = mean|e| * T^2 / 2
    assert m["itae"] == pytest.approx(amplitude * duration**2 / math.pi, rel=1e-5)
    assert m["rmse"] == pytest.approx(amplitude / math.sqrt(2.0), rel=1e-9)
    assert m["segments"] == []
    for key in STEP_KEYS:
        assert m[key] is None
    # no steps: the steady-state error is mean |e| over the last 10 % (one whole period here)
    assert m["steady_state_error"] == pytest.approx(2.0 * amplitude / math.pi, rel=1e-3)


def test_control_effort_of_constant_voltage_on_nonuniform_time() -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(1e-4, 1e-2, 500))
    volts = np.full_like(t, -3.5)
    expected = 3.5**2 * (t[-1] - t[0])
    assert control_effort(t, volts) == pytest.approx(expected, rel=1e-12)
    m = compute_metrics(t, np.zeros_like(t), np.zeros_like(t), volts)
    assert m["control_effort"] == pytest.approx(expected, rel=1e-12)
    assert m["control_variation"] == 0.0


def test_control_variation_of_a_square_wave() -> None:
    t = np.arange(0.0, 4.0, 1e-3)
    volts = np.where(np.floor(t / 0.25) % 2 == 0, 2.0, -2.0)  # 16 half periods: 15 switches
    assert control_variation(volts) == pytest.approx(15 * 4.0)
    m = compute_metrics(t, np.zeros_like(t), np.zeros_like(t), volts)
    assert m["control_variation"] == pytest.approx(60.0)
    assert m["control_effort"] == pytest.approx(4.0 * (t[-1] - t[0]), rel=1e-12)


def test_helpers_match_hand_sums() -> None:
    t = [0.0, 1.0, 3.0, 3.5]
    e = [1.0, -2.0, 5.0, 7.0]
    assert iae(t, e) == 1.0 + 4.0 + 2.5
    assert ise(t, e) == 1.0 + 8.0 + 12.5
    assert itae(t, e) == 0.0 + 4.0 + 7.5
    assert rmse(t, e) == pytest.approx(math.sqrt(21.5 / 3.5))
    m = compute_metrics(t, np.zeros(4), e, np.zeros(4))
    assert (m["iae"], m["ise"], m["itae"]) == (iae(t, e), ise(t, e), itae(t, e))


# --------------------------------------------------------------------------------------------------
# segmentation


def test_step_segments_finds_held_runs_after_jumps() -> None:
    assert step_segments([0.0, 0.0, 1.0, 1.0, 1.0, -1.0, -1.0]) == [(0, 2), (2, 5), (5, 7)]
    # a sine or a ramp changes every sample: no steps, nor is the hold at the ramp's end one
    assert step_segments(np.sin(np.linspace(0.0, 6.0, 50))) == []
    assert step_segments([0.0, 0.1, 0.2, 0.3, 0.3, 0.3]) == []
    # a single-sample value between held runs breaks the run after it
    assert step_segments([0.0, 0.0, 0.5, 1.0, 1.0]) == [(0, 2)]


def test_multi_step_setpoint_per_segment_and_aggregate() -> None:
    zeta, wn, dt, hold = 0.3, 6.0, 1e-3, 5.0
    levels = [0.02, -0.03, 0.01, 0.04]
    t = np.arange(0.0, hold * len(levels), dt)
    setpoint = np.asarray(levels)[np.minimum((t // hold).astype(int), len(levels) - 1)]
    response = ct.forced_response(second_order(zeta, wn), t, setpoint)
    position = response.outputs
    m = compute_metrics(t, position, setpoint, np.zeros_like(t))

    assert len(m["segments"]) == len(levels)
    unit = ct.step_info(second_order(zeta, wn), T=t[t < hold])
    for k, (segment, level) in enumerate(zip(m["segments"], levels, strict=True)):
        start = int(np.flatnonzero(setpoint == level)[0])
        stop = start + int(round(hold / dt))
        assert segment["start_time"] == pytest.approx(k * hold, abs=dt)
        assert segment["end_time"] == (t[stop] if stop < t.shape[0] else t[-1])
        assert segment["setpoint"] == level
        assert segment["step_size"] == pytest.approx(level - position[start], abs=1e-12)
        # step_info on the slice, shifted to start at 0 and scored against the setpoint
        y = position[start:stop]
        info = ct.step_info(y - y[0], T=t[start:stop] - t[start], yfinal=level - y[0])
        assert segment["overshoot"] == pytest.approx(info["Overshoot"], rel=1e-9)
        assert segment["rise_time"] == pytest.approx(info["RiseTime"], abs=1e-9)
        assert segment["settling_time"] == pytest.approx(info["SettlingTime"], abs=1e-9)
        # each jump starts from (nearly) rest: the unit step's numbers, within sampling
        assert segment["overshoot"] == pytest.approx(unit["Overshoot"], rel=1e-3)
        assert segment["rise_time"] == pytest.approx(unit["RiseTime"], abs=dt + 1e-9)
        assert segment["settling_time"] == pytest.approx(unit["SettlingTime"], abs=2 * dt)
    for key in (*STEP_KEYS, "steady_state_error"):
        assert m[key] == pytest.approx(np.mean([s[key] for s in m["segments"]]))


def test_run_starting_at_its_setpoint_has_no_first_step() -> None:
    t = np.arange(0.0, 2.0, 1e-3)
    setpoint = np.where(t < 1.0, 0.0, 0.05)
    position = np.where(t < 1.0, 0.0, 0.05 * (1.0 - np.exp(-(t - 1.0) / 0.05)))
    m = compute_metrics(t, position, setpoint, np.zeros_like(t))
    (segment,) = m["segments"]
    assert segment["start_time"] == pytest.approx(1.0)
    assert segment["step_size"] == pytest.approx(0.05)


def test_one_unsettled_segment_makes_the_aggregate_none() -> None:
    t = np.arange(0.0, 2.0, 1e-3)
    setpoint = np.where(t < 1.0, 1.0, 2.0)
    position = np.where(t < 1.0, 1.0 - np.exp(-t / 0.05), 1.0 + 0.5 * (1.0 - np.exp(-(t - 1.0))))
    m = compute_metrics(t, position, setpoint, np.zeros_like(t))
    first, second = m["segments"]
    assert first["settling_time"] is not None
    assert second["settling_time"] is None
    assert m["settling_time"] is None


# --------------------------------------------------------------------------------------------------
# recovery after a load change


def disturbed(t: np.ndarray, t_load: float, kick: float, tau: float) -> np.ndarray:
    """A unit step settled well before t_load, then knocked by `kick` decaying with `tau`."""
    y = 1.0 - np.exp(-t / 0.1)
    return y - np.where(t >= t_load, kick * np.exp(-(t - t_load) / tau), 0.0)


def test_recovery_time_of_a_decaying_disturbance() -> None:
    dt, t_load, kick, tau = 1e-3, 5.0, 0.2, 0.3
    t = np.arange(0.0, 10.0, dt)
    m = compute_metrics(
        t,
        disturbed(t, t_load, kick, tau),
        np.ones_like(t),
        np.zeros_like(t),
        load_change_time=t_load,
    )
    # band = 2 % of the unit step: kick exp(-s / tau) = 0.02
    assert m["recovery_time"] == pytest.approx(tau * math.log(kick / 0.02), abs=dt + 1e-9)
    # an absolute band overrides the step-relative one
    m = compute_metrics(
        t,
        disturbed(t, t_load, kick, tau),
        np.ones_like(t),
        np.zeros_like(t),
        load_change_time=t_load,
        recovery_band=0.05,
    )
    assert m["recovery_time"] == pytest.approx(tau * math.log(kick / 0.05), abs=dt + 1e-9)


def test_recovery_time_none_zero_and_unrecovered() -> None:
    t = np.arange(0.0, 10.0, 1e-3)
    ones, zeros = np.ones_like(t), np.zeros_like(t)
    assert compute_metrics(t, disturbed(t, 5.0, 0.2, 0.3), ones, zeros)["recovery_time"] is None
    small = compute_metrics(t, disturbed(t, 5.0, 0.01, 0.3), ones, zeros, load_change_time=5.0)
    assert small["recovery_time"] == 0.0
    stuck = disturbed(t, 5.0, 0.0, 1.0) - np.where(t >= 5.0, 0.1, 0.0)  # a lasting offset
    assert compute_metrics(t, stuck, ones, zeros, load_change_time=5.0)["recovery_time"] is None


def test_recovery_window_ends_at_the_next_step() -> None:
    """A load change the controller does not recover from before the next jump is unrecovered."""
    t = np.arange(0.0, 10.0, 1e-3)
    setpoint = np.where(t < 6.0, 1.0, 0.0)
    held_off = disturbed(t, 5.0, 0.0, 1.0) - np.where(t >= 5.0, 0.1, 0.0)
    position = np.where(t < 6.0, held_off, 0.9 * np.exp(-(t - 6.0) / 0.1))
    m = compute_metrics(t, position, setpoint, np.zeros_like(t), load_change_time=5.0)
    assert m["recovery_time"] is None


# --------------------------------------------------------------------------------------------------
# results are JSON-ready


def test_results_are_plain_json() -> None:
    t = np.arange(0.0, 4.0, 1e-3)
    setpoint = np.where(t < 2.0, 0.05, -0.05)
    position = np.where(t < 2.0, 0.05 * (1 - np.exp(-t / 0.1)), 0.0)
    m = compute_metrics(t, position, setpoint, np.sin(t), load_change_time=1.0)
    json.dumps(m, allow_nan=False)
    for key, value in m.items():
        if key != "segments":
            assert value is None or type(value) is float, key
    for segment in m["segments"]:
        assert all(v is None or type(v) is float for v in segment.values())


# --------------------------------------------------------------------------------------------------
# errors


def good_arrays(n: int = 5) -> dict[str, np.ndarray]:
    return {
        "time": np.linspace(0.0, 1.0, n),
        "position": np.zeros(n),
        "setpoint": np.ones(n),
        "voltage": np.zeros(n),
    }


@pytest.mark.parametrize("name", ["time", "position", "setpoint", "voltage"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_names_the_argument(name: str, bad: float) -> None:
    arrays = good_arrays()
    arrays[name][2] = bad
    with pytest.raises(ValueError, match=name):
        compute_metrics(**arrays)


@pytest.mark.parametrize("name", ["position", "setpoint", "voltage"])
def test_mismatched_length_names_the_argument(name: str) -> None:
    arrays = good_arrays()
    arrays[name] = arrays[name][:-1]
    with pytest.raises(ValueError, match=name):
        compute_metrics(**arrays)


@pytest.mark.parametrize("time", [[0.0, 1.0, 1.0, 2.0, 3.0], [0.0, 2.0, 1.0, 3.0, 4.0]])
def test_non_increasing_time(time: list[float]) -> None:
    arrays = good_arrays()
    arrays["time"] = np.asarray(time)
    with pytest.raises(ValueError, match="time must be strictly increasing"):
        compute_metrics(**arrays)


def test_too_few_samples_and_wrong_shape() -> None:
    with pytest.raises(ValueError, match="time needs at least 2 samples"):
        compute_metrics(**good_arrays(1))
    arrays = good_arrays()
    arrays["position"] = arrays["position"].reshape(5, 1)
    with pytest.raises(ValueError, match="position must be a 1-D array"):
        compute_metrics(**arrays)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"settling_band": 0.0}, "settling_band"),
        ({"settling_band": 1.0}, "settling_band"),
        ({"load_change_time": 2.0}, "load_change_time"),
        ({"load_change_time": -0.1}, "load_change_time"),
        ({"load_change_time": float("nan")}, "load_change_time"),
        ({"load_change_time": 0.5, "recovery_band": -1.0}, "recovery_band"),
    ],
)
def test_bad_options_name_the_option(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        compute_metrics(**good_arrays(), **kwargs)


def test_helper_errors_name_the_argument() -> None:
    with pytest.raises(ValueError, match="error"):
        iae([0.0, 1.0], [0.0, np.nan])
    with pytest.raises(ValueError, match="voltage"):
        control_variation([[1.0, 2.0]])
    with pytest.raises(ValueError, match="no step"):
        step_metrics([0.0, 1.0], [1.0, 1.0], 1.0)


# --------------------------------------------------------------------------------------------------
# invariants


@st.composite
def trajectories(draw):
    n = draw(st.integers(2, 40))
    finite = st.floats(-1.0, 1.0, allow_nan=False)
    dts = draw(hnp.arrays(float, n - 1, elements=st.floats(1e-3, 1.0)))
    t0 = draw(st.floats(-100.0, 100.0))
    time = t0 + np.concatenate(([0.0], np.cumsum(dts)))
    position = draw(hnp.arrays(float, n, elements=finite))
    levels = draw(hnp.arrays(float, 3, elements=finite))
    setpoint = levels[np.minimum(np.arange(n) * 3 // n, 2)]
    voltage = draw(hnp.arrays(float, n, elements=st.floats(-10.0, 10.0)))
    return time, position, setpoint, voltage


@settings(max_examples=60, deadline=None)
@given(trajectories(), st.integers(-8, 8), st.sampled_from([1.0, -1.0]))
def test_scaling_the_signals(traj, exponent: int, sign: float) -> None:
    """Scaling by a power of two is exact: integrals scale, step metrics do not change."""
    time, position, setpoint, voltage = traj
    c = sign * 2.0**exponent
    base = compute_metrics(time, position, setpoint, voltage)
    scaled = compute_metrics(time, c * position, c * setpoint, c * voltage)
    assert scaled["iae"] == pytest.approx(abs(c) * base["iae"], rel=1e-12, abs=1e-300)
    assert scaled["itae"] == pytest.approx(abs(c) * base["itae"], rel=1e-12, abs=1e-300)
    assert scaled["ise"] == pytest.approx(c**2 * base["ise"], rel=1e-12, abs=1e-300)
    assert scaled["control_effort"] == pytest.approx(c**2 * base["control_effort"], rel=1e-12)
    assert len(scaled["segments"]) == len(base["segments"])
    for key in STEP_KEYS:
        assert scaled[key] == base[key]


@settings(max_examples=60, deadline=None)
@given(trajectories(), st.floats(-1e3, 1e3))
def test_time_shift_invariance(traj, shift: float) -> None:
    time, position, setpoint, voltage = traj
    base = compute_metrics(time, position, setpoint, voltage)
    moved = compute_metrics(time + shift, position, setpoint, voltage)
    for key in ("iae", "ise", "itae", "rmse", "control_effort"):
        assert moved[key] == pytest.approx(base[key], rel=1e-8, abs=1e-9), key


@settings(max_examples=60, deadline=None)
@given(trajectories())
def test_integral_inequalities(traj) -> None:
    time, position, setpoint, voltage = traj
    m = compute_metrics(time, position, setpoint, voltage)
    duration = time[-1] - time[0]
    assert m["iae"] >= 0.0 and m["ise"] >= 0.0 and m["itae"] >= 0.0
    assert m["iae"] ** 2 <= m["ise"] * duration * (1.0 + 1e-9) + 1e-300  # Cauchy-Schwarz
    assert m["itae"] <= m["iae"] * duration * (1.0 + 1e-9) + 1e-300
    assert m["rmse"] ** 2 * duration == pytest.approx(m["ise"], rel=1e-9, abs=1e-300)
    assert m["iae"] == iae(time, setpoint - position)
