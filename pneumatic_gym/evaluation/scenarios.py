"""Named, seeded evaluation scenarios: what every controller is scored on.

A `Scenario` fixes everything a run depends on: the environment's keyword arguments (setpoint
generator, load context, dt), the reset options (a fixed spring schedule, say), the duration, the
seeds, whether adaptive controllers start from scratch and learn, and the time windows that are scored.
Two runs of the same scenario give identical numbers.

The scenarios (`SCENARIOS`; ``get_scenario(name)``):

* ``paper-static`` (192 s, seed 0): `PAPER_SQUARE_WAVE` (+-50 mm, 16 s period), spring fixed at
  1000 N/m, adaptive controllers from zero weights, learning on. Windows ``during_learning`` (first
  period, 0-16 s) and ``after_learning`` (last period, 176-192 s).
* ``paper-load-change`` (256 s, seed 0): the same, the spring stepping 1000 -> 3000 N/m at t = 196 s
  (`PAPER_CHANGE_TIME`, mid-hold). Windows ``before_change`` (176-192 s), ``around_change``
  (192-208 s, with the recovery time after 196 s) and ``after_change`` (240-256 s).
* ``random-steps`` (20 s, seeds 0-7): `RandomSteps` (+-80 mm, 1-3 s holds), spring drawn from the
  training range, changing once with probability 0.5 at 2-18 s.
* ``sine-tracking`` (20 s, seeds 0-3): a 50 mm, 4 s sine, spring from the training range (changing
  with probability 0.5). Window ``last_period`` (16-20 s).
* ``monte-carlo`` (10 s, seeds 0-999): random steps over the training load distribution
  (`LoadContext()`), as in training.
* ``monte-carlo-heldout`` (10 s, seeds 0-999): the same over the held-out range (``split="test"``,
  3000-6000 N/m): out of distribution.

Every scenario runs the default plant at dt = 5 ms. Each episode (seed) starts adaptive controllers
from their initial parameters (``learn_from_scratch``; ANFC from zero weights) with learning on: the
paper's setting, online adaptation, and the same for every controller. ``quick=True`` gives the short
variants used by ``pneumatic_gym.studies.score --quick``, a smoke run: the paper runs of 4 / 6 periods at a
quarter of the time scale (`QUICK_PAPER_SCALE`: the square wave of 4 s periods, 16 s and 24 s, the load
change at 13 s, mid-hold as at 196 s), one random-step episode of 10 s and one sine episode of 8 s
(seed 0), and the first 64 episodes of each Monte Carlo scenario (the full runs' seeds 0-63).

**Seeds.**
Scoring seeds count from 0. A tuning script must draw its episodes from `TUNING_SEEDS`
(10000-10063), which no scenario uses, so that tuned parameters are never scored on the episodes
they were tuned on.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from pneumatic_gym.envs.core import DEFAULT_DT
from pneumatic_gym.loads import PAPER_CHANGE_TIME, LoadContext
from pneumatic_gym.plants.linear import PlantParams
from pneumatic_gym.plants.nonlinear import NonlinearParams
from pneumatic_gym.references import PAPER_SQUARE_WAVE, RandomSteps, Sine

__all__ = [
    "QUICK_PAPER_SCALE",
    "Scenario",
    "ScoringWindow",
    "SCENARIOS",
    "SCENARIO_NAMES",
    "TUNING_SEEDS",
    "get_scenario",
    "describe_scenario",
    "is_prefix_of",
]

TUNING_SEEDS: tuple[int, ...] = tuple(range(10_000, 10_064))
"""Seeds reserved for tuning (parameter searches); no scoring scenario uses them."""

_PERIOD = PAPER_SQUARE_WAVE.period


@dataclass(frozen=True)
class ScoringWindow:
    """A time window ``[start, stop]`` (s) of a trajectory, scored on its own.

    Parameters
    ----------
    name : str
        Window name, used as a key prefix in results (``after_learning``).
    start, stop : float
        Window limits (s); samples with ``start <= t < stop`` are scored.
    load_change_time : float, optional
        Time (s) of a load change inside the window: enables ``recovery_time``.
    """

    name: str
    start: float
    stop: float
    load_change_time: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and math.isfinite(self.stop) and 0.0 <= self.start < self.stop):
            raise ValueError(f"window {self.name!r} needs 0 <= start < stop, got {self.start}, {self.stop}")

    def scaled(self, factor: float) -> ScoringWindow:
        """The window with every time multiplied by ``factor``."""
        change = None if self.load_change_time is None else self.load_change_time * factor
        return ScoringWindow(self.name, self.start * factor, self.stop * factor, change)


PLANTS = ("linear", "nonlinear")
"""The plants a scenario can run on (`Scenario.plant`)."""


@dataclass(frozen=True, eq=False)
class Scenario:
    """One named, seeded evaluation setting (see the module docstring for the list).

    Parameters
    ----------
    name : str
        Scenario id (lowercase, dashes).
    description : str
        One line for tables and reports.
    duration : float
        Episode length (s); the trajectory has ``round(duration / dt) + 1`` samples.
    seeds : tuple of int
        One episode per seed (the env's reset seed).
    env_kwargs : mapping
        Keyword arguments of `PneumaticPositionEnv` / `PneumaticPositionVectorEnv` (``dt``,
        ``reference``, ``load``, ...). The runner adds ``episode_duration`` and whatever the policy's
        ``env_requirements`` ask for.
    reset_options : mapping
        Options passed to every ``reset`` (``spring_constant``, ``spring_after``, ``change_time``, ...).
    learn_from_scratch : bool
        Call ``forget()`` (where the policy has it) before every episode: adaptive controllers start
        from their initial parameters.
    learning : bool or None
        Set the policy's ``learning`` flag (where it has one) for the run; None leaves it alone.
    load_change_time : float, optional
        Time (s) of a scripted load change, for ``recovery_time`` over the whole run.
    windows : tuple of ScoringWindow
        Extra windows scored besides the whole run.
    plant : {"linear", "nonlinear"}
        The plant the episodes run on: ``PneumaticPosition-v0`` (the paper's linear model) or
        ``PneumaticPositionNonlinear-v0`` (`pneumatic_gym.nonlinear`); `with_plant` switches it.
    """

    name: str
    description: str
    duration: float
    seeds: tuple[int, ...]
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    reset_options: Mapping[str, Any] = field(default_factory=dict)
    learn_from_scratch: bool = True
    learning: bool | None = True
    load_change_time: float | None = None
    windows: tuple[ScoringWindow, ...] = ()
    plant: str = "linear"

    def __post_init__(self) -> None:
        if self.plant not in PLANTS:
            raise ValueError(f"scenario {self.name!r}: plant must be one of {PLANTS}, got {self.plant!r}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"scenario {self.name!r}: duration must be positive, got {self.duration!r}")
        if not self.seeds:
            raise ValueError(f"scenario {self.name!r} needs at least one seed")
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        object.__setattr__(self, "reset_options", dict(self.reset_options))
        for w in self.windows:
            if w.stop > self.duration + 1e-9:
                raise ValueError(f"scenario {self.name!r}: window {w.name!r} ends after the duration")

    @property
    def dt(self) -> float:
        """Sampling time (s)."""
        return float(self.env_kwargs.get("dt", DEFAULT_DT))

    @property
    def num_steps(self) -> int:
        """Number of env steps (the trajectory has one sample more)."""
        return int(round(self.duration / self.dt))

    def with_plant(self, plant: str, params: Any = None) -> Scenario:
        """The same scenario on another plant (``"linear"`` or ``"nonlinear"``).

        ``params``: that plant's parameters (a `PlantParams` for ``"linear"``, a `NonlinearParams` for
        ``"nonlinear"``), put in `env_kwargs`; None keeps the scenario's (by default the package's).

        Raises
        ------
        ValueError
            If ``params`` is not of the plant's class.
        """
        if params is None:
            return replace(self, plant=plant)
        cls = NonlinearParams if plant == "nonlinear" else PlantParams
        if not isinstance(params, cls):
            raise ValueError(
                f"scenario {self.name!r}: the {plant} plant takes {cls.__name__}, got {type(params).__name__}"
            )
        return replace(self, plant=plant, env_kwargs={**self.env_kwargs, "params": params})

    def with_seeds(self, seeds: Any) -> Scenario:
        """The same scenario on other seeds (an int ``n`` means the first ``n`` seeds)."""
        if isinstance(seeds, int):
            if seeds < 1:
                raise ValueError(f"number of seeds must be positive, got {seeds}")
            seeds = (
                self.seeds[:seeds]
                if seeds <= len(self.seeds)
                else range(self.seeds[0], self.seeds[0] + seeds)
            )
        return replace(self, seeds=tuple(seeds))

    def scaled(self, factor: float) -> Scenario:
        """Every time (duration, change time, windows, setpoint period) multiplied by ``factor``.

        For smoke tests: ``factor = 0.05`` runs the paper scenarios in a few hundred steps with the
        same structure (learning phase, load change mid-hold, after-change window).
        """
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"horizon scale must be positive, got {factor!r}")
        if factor == 1.0:
            return self
        env_kwargs = dict(self.env_kwargs)
        ref = env_kwargs.get("reference")
        if ref is not None and hasattr(ref, "period"):
            env_kwargs["reference"] = replace(ref, period=ref.period * factor)
        load = env_kwargs.get("load")
        if isinstance(load, LoadContext):
            lo, hi = load.change_time_range
            env_kwargs["load"] = replace(load, change_time_range=(lo * factor, hi * factor))
        options = dict(self.reset_options)
        if "change_time" in options:
            options["change_time"] = options["change_time"] * factor
        change = None if self.load_change_time is None else self.load_change_time * factor
        return replace(
            self,
            duration=self.duration * factor,
            env_kwargs=env_kwargs,
            reset_options=options,
            load_change_time=change,
            windows=tuple(w.scaled(factor) for w in self.windows),
        )


def is_prefix_of(short: Scenario, long: Scenario) -> bool:
    """Whether ``short``'s episodes are the first samples of ``long``'s, for every policy.

    True when both script their load (a fixed ``spring_constant`` reset option, the load context not
    randomised) and follow a deterministic reference (a fixed profile: a random one draws its setpoints
    for the episode's length), on the same plant, dt, seeds and learning flags, and ``long`` differs only
    by running longer and by a scripted spring change after ``short``'s last sample (the paper runs:
    ``paper-static``'s 192 s end before ``paper-load-change``'s change at 196 s). A run of ``long`` then
    gives ``short``'s trajectories (`pneumatic_gym.evaluation.runner.prefix`; checked bit for bit for every
    controller on both plants in ``tests/test_scenarios_runner.py``).
    """
    from pneumatic_gym.references import _Deterministic

    load = short.env_kwargs.get("load")
    scripted = isinstance(load, LoadContext) and not load.randomize
    references = [short.env_kwargs.get("reference"), short.reset_options.get("reference")]
    if not (scripted and "spring_constant" in short.reset_options
            and all(r is None or isinstance(r, _Deterministic) for r in references)):  # fmt: skip
        return False
    if long.duration <= short.duration or dict(short.env_kwargs) != dict(long.env_kwargs):
        return False
    same = ("seeds", "learn_from_scratch", "learning", "plant")
    if any(getattr(short, f) != getattr(long, f) for f in same) or short.load_change_time is not None:
        return False
    missing = object()
    if any(long.reset_options.get(k, missing) != v for k, v in short.reset_options.items()):
        return False
    extra = set(long.reset_options) - set(short.reset_options)
    if not extra:
        return True
    change = long.reset_options.get("change_time")
    # the spring in force over [t_i, t_i+1) changes at the first sample at or after the change time
    return extra <= {"spring_after", "change_time"} and change is not None and (
        float(change) > short.duration + 1e-6 * short.dt)  # fmt: skip


def describe_scenario(scenario: Scenario) -> dict[str, Any]:
    """A JSON-ready description of a scenario (objects shown by their ``repr``)."""

    def plain(value: Any) -> Any:
        if isinstance(value, (bool, int, float, str)) or value is None:
            return value
        return repr(value)

    return {
        "name": scenario.name,
        "plant": scenario.plant,
        "description": scenario.description,
        "duration": scenario.duration,
        "dt": scenario.dt,
        "seeds": list(scenario.seeds),
        "env_kwargs": {k: plain(v) for k, v in scenario.env_kwargs.items()},
        "reset_options": {k: plain(v) for k, v in scenario.reset_options.items()},
        "learn_from_scratch": scenario.learn_from_scratch,
        "learning": scenario.learning,
        "load_change_time": scenario.load_change_time,
        "windows": [
            {"name": w.name, "start": w.start, "stop": w.stop, "load_change_time": w.load_change_time}
            for w in scenario.windows
        ],
    }


# -- the definitions -------------------------------------------------------------------------------


def _paper_static(periods: int, scale: float = 1.0) -> Scenario:
    end = periods * _PERIOD
    return Scenario(
        name="paper-static",
        description=f"paper square wave, k = 1000 N/m, learning from zero weights ({periods} periods"
                    + _scale_note(scale) + ")",
        duration=end,
        seeds=(0,),
        env_kwargs={"reference": PAPER_SQUARE_WAVE, "load": LoadContext(randomize=False)},
        reset_options={"spring_constant": 1000.0},
        windows=(
            ScoringWindow("during_learning", 0.0, _PERIOD),
            ScoringWindow("after_learning", end - _PERIOD, end),
        ),
    ).scaled(scale)  # fmt: skip


def _paper_load_change(change_time: float, periods: int, scale: float = 1.0) -> Scenario:
    end = periods * _PERIOD
    before = math.floor(change_time / _PERIOD) * _PERIOD  # start of the period holding the change
    return Scenario(
        name="paper-load-change",
        description=f"paper square wave, k = 1000 -> 3000 N/m at {change_time * scale:g} s ({periods} periods"
                    + _scale_note(scale) + ")",
        duration=end,
        seeds=(0,),
        env_kwargs={"reference": PAPER_SQUARE_WAVE, "load": LoadContext(randomize=False)},
        reset_options={"spring_constant": 1000.0, "spring_after": 3000.0, "change_time": change_time},
        load_change_time=change_time,
        windows=(
            ScoringWindow("before_change", before - _PERIOD, before),
            ScoringWindow("around_change", before, before + _PERIOD, load_change_time=change_time),
            ScoringWindow("after_change", end - _PERIOD, end),
        ),
    ).scaled(scale)  # fmt: skip


def _scale_note(scale: float) -> str:
    return "" if scale == 1.0 else f" of {_PERIOD * scale:g} s: the time scale x {scale:g}"


def _random_steps(seeds: int, duration: float = 20.0) -> Scenario:
    return Scenario(
        name="random-steps",
        description="random steps (+-80 mm, 1-3 s holds), training loads, changing with p = 0.5",
        duration=duration,
        seeds=tuple(range(seeds)),
        env_kwargs={"reference": RandomSteps(),
                    "load": LoadContext(change_time_range=(2.0, duration - 2.0))},  # fmt: skip
    )


def _sine_tracking(seeds: int, duration: float = 20.0) -> Scenario:
    period = 4.0
    return Scenario(
        name="sine-tracking",
        description="50 mm, 4 s sine, training loads, changing with p = 0.5",
        duration=duration,
        seeds=tuple(range(seeds)),
        env_kwargs={
            "reference": Sine(amplitude=0.05, period=period),
            "load": LoadContext(change_time_range=(2.0, duration - 2.0)),
        },
        windows=(ScoringWindow("last_period", duration - period, duration),),
    )


def _monte_carlo(episodes: int, split: str) -> Scenario:
    heldout = split == "test"
    return Scenario(
        name="monte-carlo-heldout" if heldout else "monte-carlo",
        description=(
            f"{episodes} random-step episodes, "
            + ("held-out loads 3000-6000 N/m" if heldout else "training loads 500-3000 N/m")
        ),
        duration=10.0,
        seeds=tuple(range(episodes)),
        env_kwargs={"reference": RandomSteps(), "load": LoadContext(split="test" if heldout else "train")},
    )


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        _paper_static(12),
        _paper_load_change(PAPER_CHANGE_TIME, 16),
        _random_steps(8),
        _sine_tracking(4),
        _monte_carlo(1000, "train"),
        _monte_carlo(1000, "test"),
    )
}
"""Every scenario at full length, by name."""

QUICK_PAPER_SCALE = 0.25
"""The time scale of the quick suite's paper runs: the square wave with 4 s periods (`Scenario.scaled`)."""

_QUICK: dict[str, Scenario] = {
    s.name: s
    for s in (
        _paper_static(4, QUICK_PAPER_SCALE),
        _paper_load_change(3 * _PERIOD + 4.0, 6, QUICK_PAPER_SCALE),  # the change mid-hold, as at 196 s
        _random_steps(1, 10.0),
        _sine_tracking(1, 8.0),
        _monte_carlo(64, "train"),
        _monte_carlo(64, "test"),
    )
}

SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)
"""Valid scenario names, in benchmark order."""


def get_scenario(name: str, *, quick: bool = False, horizon_scale: float = 1.0) -> Scenario:
    """A scenario by name.

    Parameters
    ----------
    name : str
        One of `SCENARIO_NAMES`.
    quick : bool
        The short variant for smoke runs (``score --quick``): the paper runs at a quarter of the time
        scale, one random-step and one sine episode, 64 Monte Carlo episodes (the module docstring).
    horizon_scale : float
        Multiply every time by this factor (`Scenario.scaled`), for tests.

    Returns
    -------
    Scenario

    Raises
    ------
    KeyError
        For an unknown name; the message lists the valid ones.

    Examples
    --------
    >>> s = get_scenario("paper-load-change")
    >>> s.duration, s.load_change_time, [w.name for w in s.windows]
    (256.0, 196.0, ['before_change', 'around_change', 'after_change'])
    """
    table = _QUICK if quick else SCENARIOS
    if name not in table:
        raise KeyError(f"unknown scenario {name!r}; valid scenarios are {', '.join(SCENARIO_NAMES)}")
    return table[name].scaled(horizon_scale)
