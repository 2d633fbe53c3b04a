"""Setpoint profiles: pure functions of time, and generators that draw them at reset.

Every reference has ``sample(rng, duration) -> profile``; a deterministic profile is its own generator
(``sample`` returns itself), a random one (`RandomSteps`) draws its levels and hold times there. A profile
is called with a time (s, float or array) and returns the setpoint (m, deviation from mid-stroke).
Piecewise-constant profiles also expose ``as_steps(duration)``: switch times and levels, which the
environments follow with a cursor instead of evaluating the profile every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from pneumatic_gym.kernels.references import random_steps
from pneumatic_gym.validation import real_number

__all__ = [
    "Reference",
    "Constant",
    "PiecewiseConstant",
    "SquareWave",
    "RandomSteps",
    "RandomSquareWave",
    "Ramp",
    "Sine",
    "PointToPoint",
    "PAPER_SQUARE_WAVE",
]


@runtime_checkable
class Reference(Protocol):
    """A setpoint generator: draws the episode's profile at reset."""

    def sample(self, rng: np.random.Generator, duration: float) -> Any: ...

    def __call__(self, t: Any) -> Any: ...


def _finite(name: str, value: Any) -> float:
    value = real_number(name, value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _positive(name: str, value: Any) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return value


class _Deterministic:
    """Mixin: a fixed profile is its own generator."""

    def sample(self, rng: np.random.Generator | None = None, duration: float = math.inf) -> Any:
        return self

    def as_steps(self, duration: float) -> tuple[np.ndarray, np.ndarray] | None:
        return None

    def extent(self) -> float:
        """Largest absolute setpoint the profile reaches (m), for validation against the stroke."""
        raise NotImplementedError


@dataclass(frozen=True)
class PiecewiseConstant(_Deterministic):
    """``levels[i]`` on ``[times[i], times[i+1])``; ``times[0]`` is 0 and the last level holds on."""

    times: tuple[float, ...]
    levels: tuple[float, ...]

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float).ravel()
        levels = np.asarray(self.levels, dtype=float).ravel()
        if times.size == 0 or times.size != levels.size:
            raise ValueError("PiecewiseConstant needs as many times as levels, at least one")
        if not (np.isfinite(times).all() and np.isfinite(levels).all()):
            raise ValueError("PiecewiseConstant.times and levels must be finite")
        if times[0] != 0.0 or (times.size > 1 and not (np.diff(times) > 0.0).all()):
            raise ValueError("PiecewiseConstant.times must start at 0 and increase strictly")
        object.__setattr__(self, "times", tuple(times.tolist()))
        object.__setattr__(self, "levels", tuple(levels.tolist()))

    @classmethod
    def _trusted(cls, times: tuple[float, ...], levels: tuple[float, ...]) -> PiecewiseConstant:
        """Build without validation, for generators whose output is valid by construction."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "times", times)
        object.__setattr__(obj, "levels", levels)
        return obj

    def __call__(self, t: Any) -> Any:
        idx = np.searchsorted(self.times, t, side="right") - 1
        out = np.asarray(self.levels)[np.maximum(idx, 0)]
        return float(out) if np.ndim(out) == 0 else out

    def as_steps(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.times), np.asarray(self.levels)

    def extent(self) -> float:
        return max(abs(v) for v in self.levels)


@dataclass(frozen=True)
class Constant(_Deterministic):
    """A fixed setpoint (m)."""

    value: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _finite("Constant.value", self.value))

    def __call__(self, t: Any) -> Any:
        return self.value if np.ndim(t) == 0 else np.full(np.shape(t), self.value)

    def as_steps(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1), np.array([self.value])

    def extent(self) -> float:
        return abs(self.value)


@dataclass(frozen=True)
class SquareWave(_Deterministic):
    """Square wave between ``low`` and ``high`` (m), ``high`` for the first half of each period.

    Our reading of the paper's Fig. 6 (no numbers are printed): +-50 mm about mid-stroke, 16 s period,
    so that the load change at t = 196 s falls in the middle of a hold (12.25 periods).
    """

    low: float = -0.05
    high: float = 0.05
    period: float = 16.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "low", _finite("SquareWave.low", self.low))
        object.__setattr__(self, "high", _finite("SquareWave.high", self.high))
        object.__setattr__(self, "period", _positive("SquareWave.period", self.period))

    def __call__(self, t: Any) -> Any:
        phase = np.mod(t, self.period) < 0.5 * self.period
        out = np.where(phase, self.high, self.low)
        return float(out) if np.ndim(out) == 0 else out

    def as_steps(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 * self.period
        n = max(1, math.ceil(duration / half) + 1)
        times = np.arange(n) * half
        levels = np.where(np.arange(n) % 2 == 0, self.high, self.low).astype(float)
        return times, levels

    def extent(self) -> float:
        return max(abs(self.low), abs(self.high))


PAPER_SQUARE_WAVE = SquareWave()
"""The square-wave setpoint of our Fig. 6 reading (see `SquareWave`)."""


@dataclass(frozen=True)
class RandomSquareWave:
    """A square wave ``+-a`` about mid-stroke whose amplitude ``a`` (m) is drawn per episode, uniform in
    ``amplitude_range``; ``period`` (s) as `SquareWave`. ``sample`` takes one uniform from the env's
    generator (after the load's draws), so equal seeds give equal waves.

    Examples
    --------
    >>> import numpy as np
    >>> wave = RandomSquareWave((0.04, 0.06)).sample(np.random.default_rng(0), 192.0)
    >>> round(wave.high, 4), wave.low == -wave.high, wave.period
    (0.0527, True, 16.0)
    """

    amplitude_range: tuple[float, float] = (0.04, 0.06)
    period: float = 16.0

    def __post_init__(self) -> None:
        lo, hi = (_positive("RandomSquareWave.amplitude_range", v) for v in self.amplitude_range)
        if hi < lo:
            raise ValueError("RandomSquareWave.amplitude_range must be (low, high) with low <= high")
        object.__setattr__(self, "amplitude_range", (lo, hi))
        object.__setattr__(self, "period", _positive("RandomSquareWave.period", self.period))

    def sample(self, rng: np.random.Generator, duration: float) -> SquareWave:
        a = float(rng.uniform(*self.amplitude_range))
        return SquareWave(low=-a, high=a, period=self.period)

    def __call__(self, t: Any) -> Any:
        raise TypeError("RandomSquareWave is a generator: call .sample(rng, duration) for a profile")

    def extent(self) -> float:
        return self.amplitude_range[1]


@dataclass(frozen=True)
class Ramp(_Deterministic):
    """``start`` until ``t0``, then a ramp of ``slope`` (m/s) that stops at ``end``."""

    start: float = 0.0
    end: float = 0.08
    slope: float = 0.02
    t0: float = 0.5

    def __post_init__(self) -> None:
        for name in ("start", "end", "t0"):
            object.__setattr__(self, name, _finite(f"Ramp.{name}", getattr(self, name)))
        object.__setattr__(self, "slope", _positive("Ramp.slope", self.slope))

    def __call__(self, t: Any) -> Any:
        direction = 1.0 if self.end >= self.start else -1.0
        travel = np.clip((np.asarray(t) - self.t0) * self.slope, 0.0, abs(self.end - self.start))
        out = self.start + direction * travel
        return float(out) if np.ndim(out) == 0 else out

    def extent(self) -> float:
        return max(abs(self.start), abs(self.end))


@dataclass(frozen=True)
class Sine(_Deterministic):
    """``offset + amplitude sin(2 pi t / period + phase)`` (m)."""

    amplitude: float = 0.05
    period: float = 4.0
    offset: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        for name in ("amplitude", "offset", "phase"):
            object.__setattr__(self, name, _finite(f"Sine.{name}", getattr(self, name)))
        object.__setattr__(self, "period", _positive("Sine.period", self.period))

    def __call__(self, t: Any) -> Any:
        out = self.offset + self.amplitude * np.sin(2.0 * np.pi * np.asarray(t) / self.period
                                                    + self.phase)  # fmt: skip
        return float(out) if np.ndim(out) == 0 else out

    def extent(self) -> float:
        return abs(self.offset) + abs(self.amplitude)


@dataclass(frozen=True)
class PointToPoint(_Deterministic):
    """Jerk-limited move from ``start`` to ``end`` (m) over ``duration`` (s) beginning at ``t0``.

    The minimum-jerk quintic ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``: zero velocity and acceleration
    at both ends, peak speed ``1.875 |end - start| / duration``, bounded jerk.
    """

    start: float = 0.0
    end: float = 0.08
    duration: float = 1.0
    t0: float = 0.5

    def __post_init__(self) -> None:
        for name in ("start", "end", "t0"):
            object.__setattr__(self, name, _finite(f"PointToPoint.{name}", getattr(self, name)))
        object.__setattr__(self, "duration", _positive("PointToPoint.duration", self.duration))

    def __call__(self, t: Any) -> Any:
        tau = np.clip((np.asarray(t) - self.t0) / self.duration, 0.0, 1.0)
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        out = self.start + (self.end - self.start) * s
        return float(out) if np.ndim(out) == 0 else out

    def extent(self) -> float:
        return max(abs(self.start), abs(self.end))


@dataclass(frozen=True)
class RandomSteps:
    """Random step setpoints: levels uniform in ``[low, high]`` (m), holds uniform in
    ``[min_hold, max_hold]`` (s), consecutive levels at least ``min_step`` apart (m).

    ``sample`` draws the whole episode's profile at reset (levels and hold times), from the env's
    generator, so equal seeds give equal setpoints.
    """

    low: float = -0.08
    high: float = 0.08
    min_hold: float = 1.0
    max_hold: float = 3.0
    min_step: float = 0.02

    def __post_init__(self) -> None:
        for name in ("low", "high", "min_step"):
            object.__setattr__(self, name, _finite(f"RandomSteps.{name}", getattr(self, name)))
        for name in ("min_hold", "max_hold"):
            object.__setattr__(self, name, _positive(f"RandomSteps.{name}", getattr(self, name)))
        if self.high <= self.low:
            raise ValueError("RandomSteps.high must exceed RandomSteps.low")
        if self.max_hold < self.min_hold:
            raise ValueError("RandomSteps.max_hold must be at least RandomSteps.min_hold")
        if not 0.0 <= self.min_step < 0.5 * (self.high - self.low):
            raise ValueError("RandomSteps.min_step must lie in [0, (high - low) / 2)")

    def draws_per_episode(self, duration: float) -> int:
        """How many uniforms `sample` draws for an episode of ``duration`` s (``2 n_max``)."""
        return 2 * max(1, math.ceil(duration / self.min_hold))

    def sample(self, rng: np.random.Generator, duration: float) -> PiecewiseConstant:
        duration = _positive("duration", duration)
        # one draw of 2n uniforms per episode (holds, then levels): the stream length is fixed,
        # so equal seeds give equal profiles; the arithmetic after it is a compiled kernel
        # (kernels.references, shared with the vector env's autoreset)
        count = self.draws_per_episode(duration)
        draws = rng.random(count)
        times, levels = random_steps(draws, count // 2, duration, self.min_hold, self.max_hold,
                                     self.low, self.high, self.min_step)  # fmt: skip
        return PiecewiseConstant._trusted(tuple(times.tolist()), tuple(levels.tolist()))

    def __call__(self, t: Any) -> Any:
        raise TypeError("RandomSteps is a generator: call .sample(rng, duration) for a profile")

    def extent(self) -> float:
        return max(abs(self.low), abs(self.high))
