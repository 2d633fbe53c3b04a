"""Setpoint profiles and load schedules: analytic values, determinism, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumatic_gym.loads import PAPER_CHANGE_TIME, LoadContext, SpringSchedule
from pneumatic_gym.references import (
    PAPER_SQUARE_WAVE,
    Constant,
    PiecewiseConstant,
    PointToPoint,
    Ramp,
    RandomSteps,
    Sine,
    SquareWave,
)


def test_square_wave_and_its_step_table_agree() -> None:
    w = SquareWave(-0.05, 0.05, 16.0)
    t = np.arange(0, 400, 0.005)
    times, levels = w.as_steps(400.0)
    table = PiecewiseConstant(tuple(times), tuple(levels))
    np.testing.assert_array_equal(w(t), table(t))
    assert w(0.0) == 0.05 and w(8.0) == -0.05 and w(16.0) == 0.05
    # our Fig. 6 reading: the paper's load change at 196 s falls in the middle of a hold
    assert (PAPER_CHANGE_TIME % 8.0) == 4.0 and PAPER_SQUARE_WAVE == w


def test_point_to_point_is_minimum_jerk() -> None:
    m = PointToPoint(start=0.0, end=0.08, duration=1.0, t0=0.5)
    h = 1e-4
    t = np.array([0.5, 1.5])
    assert m(0.0) == 0.0 and m(2.0) == pytest.approx(0.08)
    v = (m(t + h) - m(t - h)) / (2 * h)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)
    peak = (m(1.0 + h) - m(1.0 - h)) / (2 * h)
    assert peak == pytest.approx(1.875 * 0.08, rel=1e-6)
    assert m(1.0) == pytest.approx(0.04)  # symmetric about the midpoint


def test_ramp_sine_constant() -> None:
    r = Ramp(start=0.0, end=0.05, slope=0.02, t0=1.0)
    assert r(0.5) == 0.0 and r(2.0) == pytest.approx(0.02) and r(10.0) == pytest.approx(0.05)
    assert Ramp(start=0.05, end=-0.05, slope=0.1, t0=0.0)(0.5) == pytest.approx(0.0)
    s = Sine(amplitude=0.04, period=2.0, offset=0.01)
    assert s(0.5) == pytest.approx(0.05) and s(1.5) == pytest.approx(-0.03)
    np.testing.assert_array_equal(Constant(0.02)(np.zeros(3)), [0.02] * 3)


def test_random_steps_deterministic_and_within_bounds() -> None:
    gen = RandomSteps(low=-0.06, high=0.06, min_hold=0.5, max_hold=1.5, min_step=0.02)
    a = gen.sample(np.random.default_rng(4), 30.0)
    b = gen.sample(np.random.default_rng(4), 30.0)
    assert a == b
    assert a != gen.sample(np.random.default_rng(5), 30.0)
    lv = np.array(a.levels)
    holds = np.diff(a.times)
    assert lv.min() >= -0.06 and lv.max() <= 0.06
    assert np.all(np.abs(np.diff(lv)) >= 0.02 - 1e-12)
    assert holds.min() >= 0.5 and holds.max() <= 1.5
    assert a.times[-1] < 30.0 <= a.times[-1] + 1.5


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10_000), min_step=st.floats(0.0, 0.05))
def test_random_steps_gap_rule_is_uniform_outside_the_band(seed: int, min_step: float) -> None:
    gen = RandomSteps(low=-0.08, high=0.08, min_step=min_step)
    prof = gen.sample(np.random.default_rng(seed), 20.0)
    lv = np.array(prof.levels)
    assert np.all(np.abs(np.diff(lv)) >= min_step - 1e-12)
    assert np.all((lv >= -0.08) & (lv <= 0.08))


def test_spring_schedule() -> None:
    s = SpringSchedule(1000.0, 3000.0, PAPER_CHANGE_TIME)
    assert s(195.999) == 1000.0 and s(196.0) == 3000.0 and s.changes
    np.testing.assert_array_equal(s(np.array([0.0, 200.0])), [1000.0, 3000.0])
    const = SpringSchedule(1500.0)
    assert not const.changes and const(1e6) == 1500.0
    with pytest.raises(ValueError, match="spring_after"):
        SpringSchedule(1.0, -2.0, 1.0)
    with pytest.raises(ValueError, match="change_time"):
        SpringSchedule(1.0, 2.0, math.nan)


def test_load_context_draws() -> None:
    ctx = LoadContext(distribution="log-uniform", change_probability=0.0)
    draws = np.array([ctx.sample(np.random.default_rng(s), 1000.0).before for s in range(2000)])
    assert draws.min() >= 500 and draws.max() <= 3000
    # log-uniform: the median is the geometric mean of the range
    assert np.median(draws) == pytest.approx(math.sqrt(500 * 3000), rel=0.05)
    fixed = LoadContext(randomize=False).sample(np.random.default_rng(0), 1234.0)
    assert fixed == SpringSchedule(1234.0)
    assert LoadContext().with_split("test").spring_range == (3000.0, 6000.0)


@pytest.mark.parametrize(
    "factory,match",
    [(lambda: SquareWave(period=0), "period"), (lambda: Sine(period=-1), "period"),
     (lambda: RandomSteps(low=0.1, high=0.0), "high"),
     (lambda: RandomSteps(min_hold=2, max_hold=1), "max_hold"),
     (lambda: Constant(math.nan), "Constant.value"), (lambda: PiecewiseConstant((0.0, 0.0), (1, 2)), "times"),
     (lambda: PiecewiseConstant((1.0,), (1,)), "times"), (lambda: PointToPoint(duration=0), "duration")],
)  # fmt: skip
def test_invalid_profiles_raise(factory, match) -> None:
    with pytest.raises(ValueError, match=match):
        factory()
