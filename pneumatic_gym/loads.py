"""Load variation: the spring constant as a function of time, and its randomisation.

The paper varies the load by changing the spring constant ``k`` (section IV) and steps it at t = 196 s
(Fig. 7). Here a `SpringSchedule` is the spring constant over one episode (constant, or one step change),
and a `LoadContext` declares, CARL-style, how schedules are drawn: the range and distribution of ``k``, a
separate held-out test range for out-of-distribution scoring, the chance and timing of an in-episode
change, and whether the agent may observe the current spring constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from pneumatic_gym.validation import real_number

__all__ = ["SpringSchedule", "LoadContext", "PAPER_CHANGE_TIME"]

PAPER_CHANGE_TIME = 196.0
"""Time (s) of the paper's spring-constant change (section V, Fig. 7)."""


def _check_spring(name: str, value: Any) -> float:
    value = real_number(f"{name} (a spring constant in N/m)", value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be finite and non-negative (N/m), got {value!r}")
    return value


@dataclass(frozen=True)
class SpringSchedule:
    """The spring constant over an episode: ``before`` until ``change_time``, then ``after``.

    The spring constant acting over the sample interval ``[t_k, t_k + dt)`` is ``self(t_k)``: a
    change at ``change_time`` takes effect from the first sample at or after it.

    Examples
    --------
    >>> s = SpringSchedule(1000.0, 3000.0, change_time=196.0)
    >>> s(195.0), s(196.0)
    (1000.0, 3000.0)
    """

    before: float
    after: float | None = None
    change_time: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "before", _check_spring("spring_constant", self.before))
        after = self.before if self.after is None else _check_spring("spring_after", self.after)
        object.__setattr__(self, "after", after)
        change_time = real_number("change_time (a time in s)", self.change_time)
        if math.isnan(change_time) or change_time < 0.0:
            raise ValueError(f"change_time must be a non-negative time in s, got {change_time!r}")
        object.__setattr__(self, "change_time", change_time)

    def __call__(self, t: Any) -> Any:
        """Spring constant (N/m) at time ``t`` (s); vectorised over arrays."""
        if np.ndim(t) == 0:
            return self.after if t >= self.change_time else self.before
        return np.where(np.asarray(t) >= self.change_time, self.after, self.before)

    @property
    def changes(self) -> bool:
        """Whether the spring constant changes inside the episode."""
        return math.isfinite(self.change_time) and self.after != self.before


def _draw_spring(rng: np.random.Generator, lo: float, hi: float, log: bool) -> float:
    if log:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


@dataclass(frozen=True)
class LoadContext:
    """How an episode's spring-constant schedule is drawn (a declared, CARL-style context).

    Parameters
    ----------
    train_range : (float, float)
        Spring constants drawn in training episodes (N/m). The default spans the paper's two loads,
        1000 and 3000 N/m, and reaches down to a light load.
    test_range : (float, float)
        Held-out range for out-of-distribution scoring (N/m); stiffer than anything seen in training:
        above the pneumatic stiffness of the default cylinder (about 5 kN/m).
    split : {"train", "test"}
        Which range episodes draw from.
    distribution : {"uniform", "log-uniform"}
        Distribution of ``k`` over the range.
    change_probability : float
        Probability that the spring constant steps to a second draw inside the episode.
    change_time_range : (float, float)
        The change time (s) is uniform over this range (default inside the registered 10 s episode).
    observable : bool
        Whether the agent observes the current spring constant (appended to the observation).
    randomize : bool
        If False, every episode uses the plant's own ``spring`` and no change (unless reset options
        say otherwise).
    """

    train_range: tuple[float, float] = (500.0, 3000.0)
    test_range: tuple[float, float] = (3000.0, 6000.0)
    split: Literal["train", "test"] = "train"
    distribution: Literal["uniform", "log-uniform"] = "uniform"
    change_probability: float = 0.5
    change_time_range: tuple[float, float] = (1.0, 9.0)
    observable: bool = False
    randomize: bool = True

    def __post_init__(self) -> None:
        for name in ("train_range", "test_range"):
            lo, hi = (_check_spring(f"LoadContext.{name}", v) for v in getattr(self, name))
            if hi < lo:
                raise ValueError(f"LoadContext.{name} must be (low, high) with low <= high")
            if self.distribution == "log-uniform" and lo <= 0.0:
                raise ValueError(f"LoadContext.{name} must be positive for a log-uniform draw")
            object.__setattr__(self, name, (lo, hi))
        if self.split not in ("train", "test"):
            raise ValueError(f"LoadContext.split must be 'train' or 'test', got {self.split!r}")
        if self.distribution not in ("uniform", "log-uniform"):
            raise ValueError(
                "LoadContext.distribution must be 'uniform' or 'log-uniform', "
                f"got {self.distribution!r}"
            )
        if not 0.0 <= real_number("LoadContext.change_probability", self.change_probability) <= 1.0:
            raise ValueError(
                f"LoadContext.change_probability must lie in [0, 1], got {self.change_probability!r}"
            )
        lo, hi = (real_number("LoadContext.change_time_range", v) for v in self.change_time_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
            raise ValueError("LoadContext.change_time_range must be (low, high) s with 0 <= low <= high")
        object.__setattr__(self, "change_time_range", (lo, hi))

    @property
    def spring_range(self) -> tuple[float, float]:
        """The range episodes draw from (the split's)."""
        return self.train_range if self.split == "train" else self.test_range

    @property
    def spring_bounds(self) -> tuple[float, float]:
        """Bounds over both ranges: the observation box of the spring constant (N/m)."""
        return (min(self.train_range[0], self.test_range[0]),
                max(self.train_range[1], self.test_range[1]))  # fmt: skip

    def draw_spring(self, rng: np.random.Generator) -> float:
        """One spring constant from the split's range (N/m)."""
        lo, hi = self.spring_range
        return _draw_spring(rng, lo, hi, self.distribution == "log-uniform")

    def draw(self, rng: np.random.Generator, default_spring: float) -> tuple[float, float, float]:
        """The draws of `sample` as ``(before, after, change_time)`` (N/m, N/m, s; inf: no change).

        The vector env's autoreset calls this for every sub-env it resets, so the attribute lookups are
        hoisted; the generator calls are `draw_spring`'s and `sample`'s, in the same order.
        """
        if not self.randomize:
            return default_spring, default_spring, math.inf
        lo, hi = self.train_range if self.split == "train" else self.test_range
        log = self.distribution == "log-uniform"
        before = _draw_spring(rng, lo, hi, log)
        p = self.change_probability
        if p > 0.0 and rng.uniform() < p:
            change_time = rng.uniform(*self.change_time_range)
            return before, _draw_spring(rng, lo, hi, log), change_time
        return before, before, math.inf

    def sample(self, rng: np.random.Generator, default_spring: float) -> SpringSchedule:
        """Draw an episode's schedule (``default_spring`` when not randomised)."""
        return SpringSchedule(*self.draw(rng, default_spring))

    def with_split(self, split: Literal["train", "test"]) -> LoadContext:
        """The same context drawing from the other range."""
        from dataclasses import replace

        return replace(self, split=split)
