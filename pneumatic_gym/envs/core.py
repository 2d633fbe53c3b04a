"""What the single and the vector environment share: configuration, episode draws, spaces.

Physics lives in `pneumatic_gym.plant` and its compiled kernels (`pneumatic_gym.kernels`, which step
both envs); this module holds the rest of the common code (configuration, the episode draws of a
reset), so that the two envs differ only in holding one state or a batch of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from pneumatic_gym.kernels.references import change_step as _change_step
from pneumatic_gym.kernels.references import first_step, first_steps
from pneumatic_gym.loads import LoadContext, SpringSchedule
from pneumatic_gym.plants.linear import (
    PlantParams,
    motion_from_paper_state,
    paper_state_from_motion,
    sum_mode_gain,
)
from pneumatic_gym.plants.nonlinear import NonlinearParams
from pneumatic_gym.references import Constant, RandomSteps, Reference
from pneumatic_gym.validation import check_real_dtype, real_number

DEFAULT_DT = 0.005
"""Default sampling time (s): 200 Hz, 14x the fastest natural frequency of the default plant (89 rad/s,
14 Hz) and far above any closed-loop bandwidth the valve limit allows (docs/reproduction.md)."""

DEFAULT_MAX_EPISODE_STEPS = 2000
"""Registered time limit: 10 s at the default dt, several random setpoint steps."""

DEFAULT_EPISODE_DURATION = 60.0
"""Horizon (s) of the random setpoint draws at reset: six times the registered time limit. An episode
run past it keeps its last setpoint; pass ``episode_duration`` to match a longer time limit. (An env
cannot see the time limit ``gym.make`` wraps it in, and the draws must not depend on it: a native vector
env and a sync vector env of the same seed must draw the same profiles.)"""

RESET_OPTIONS = ("spring_constant", "spring_after", "change_time", "reference", "initial_state")

MAX_EPISODE_DURATION = 30_000.0
"""Largest ``episode_duration`` (s, 8.3 h): the setpoint draws at reset cost time and memory in proportion
to it (about 4 ms at this cap on the default RandomSteps). Longer runs: let the episode run past it
(the last setpoint holds), use a profile evaluated in time (`Sine`, `Ramp`), or chain episodes with
``reset(options={"initial_state": env.unwrapped.state, ...})``."""


@dataclass(frozen=True)
class EnvConfig:
    """Validated constructor arguments of `PneumaticPositionEnv` (shared with the vector env)."""

    params: PlantParams | NonlinearParams | None = None  # None: PlantParams()
    dt: float = DEFAULT_DT
    reference: Any = None  # None: RandomSteps()
    load: LoadContext | None = None  # None: LoadContext()
    observe_pressures: bool = False
    observe_spring: bool | None = None
    error_scale: float = 0.1
    effort_weight: float = 0.01
    sensor_noise_std: float = 0.0
    valve_deadband: float = 0.0
    terminate_on_invalid_pressure: bool = False
    episode_duration: float = DEFAULT_EPISODE_DURATION

    def __post_init__(self) -> None:
        for name, default in (("params", PlantParams), ("reference", RandomSteps), ("load", LoadContext)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, default())
        if not isinstance(self.params, (PlantParams, NonlinearParams)):
            raise ValueError(
                f"params must be a PlantParams (or a NonlinearParams for the nonlinear plant), "
                f"got {type(self.params).__name__}"
            )
        if not isinstance(self.load, LoadContext):
            raise ValueError(f"load must be a LoadContext, got {type(self.load).__name__}")
        object.__setattr__(self, "reference", check_reference("reference", self.reference, self.params))
        for name in ("dt", "error_scale", "episode_duration"):
            value = real_number(name, getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("effort_weight", "sensor_noise_std", "valve_deadband"):
            value = real_number(name, getattr(self, name))
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("observe_pressures", "terminate_on_invalid_pressure"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.valve_deadband >= self.params.max_voltage:
            raise ValueError("valve_deadband must be below params.max_voltage (V)")
        if self.episode_duration > MAX_EPISODE_DURATION:
            raise ValueError(
                f"episode_duration must be at most {MAX_EPISODE_DURATION:g} s, got {self.episode_duration!r}:"
                " "
                "the setpoints are drawn for it at every reset. To run longer, let the episode run past it "
                "(the last setpoint holds), use a setpoint profile evaluated in time (Sine, Ramp), or chain "
                "episodes with reset(options={'initial_state': env.unwrapped.state, ...})"
            )
        if self.observe_spring is None:
            object.__setattr__(self, "observe_spring", self.load.observable)

    # -- observation layout ----------------------------------------------------------------------
    @property
    def observation_fields(self) -> tuple[str, ...]:
        fields = ["position", "setpoint", "error", "error_change"]
        if self.observe_pressures:
            fields += ["pressure_p", "pressure_n"]
        if self.observe_spring:
            fields.append("spring_constant")
        return tuple(fields)

    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 * self.params.stroke
        # |error| <= stroke and |error change| <= 2 stroke / dt hold by construction (the reported
        # position is clipped to the stroke, the setpoint validated inside it); 1 % slack absorbs rounding
        hi = [half, half, 1.01 * 2 * half, 1.01 * 4 * half / self.dt]
        lo = [-h for h in hi]
        if self.observe_pressures:
            p_lo, p_hi = observed_pressure_range(self.params)
            lo += [p_lo] * 2
            hi += [p_hi] * 2
        if self.observe_spring:
            lo.append(0.0)
            hi.append(2.0 * self.load.spring_bounds[1])
        return np.array(lo, dtype=np.float32), np.array(hi, dtype=np.float32)

    def observation_space(self) -> spaces.Box:
        lo, hi = self.observation_bounds()
        return spaces.Box(lo, hi, dtype=np.float32)

    @property
    def sum_gain_dt(self) -> float:
        """Per-step increment of the pressure-sum mode per volt (exact: it integrates the voltage)."""
        return sum_mode_gain(self.params) * self.dt



def observed_pressure_range(params: PlantParams | NonlinearParams) -> tuple[float, float]:
    """Bounds of the observed chamber pressures (Pa abs).

    The linear model is physical only inside ``[p_atm, p_supply]``, so its observation is clipped
    there. The nonlinear plant's pressures are physical everywhere but can leave that range when the
    piston compresses or expands a chamber faster than the valve refills or vents it
    (docs/nonlinear.md): its observation is the true pressure, inside ``[0, 2 p_supply]``.
    """
    if isinstance(params, NonlinearParams):
        return 0.0, 2.0 * params.p_supply
    return params.p_atm, params.p_supply


def check_reference(name: str, reference: Any, params: PlantParams | NonlinearParams) -> Any:
    """A setpoint generator inside the stroke; a number (NumPy scalars too, not a bool) means a constant."""
    if not isinstance(reference, Reference):
        try:
            reference = Constant(real_number(name, reference))
        except ValueError:
            pass  # not a number either: the error below
    if not isinstance(reference, Reference) or not hasattr(reference, "extent"):
        raise ValueError(
            f"{name} must be a setpoint profile from pneumatic_gym.references, got {reference!r}"
        )
    if reference.extent() > 0.5 * params.stroke:
        raise ValueError(
            f"{name} reaches {reference.extent():.4g} m, outside the stroke (+-{0.5 * params.stroke} m)"
        )
    return reference


def first_step_at(times: Any, dt: float) -> Any:
    """Index of the first sample ``k`` with ``k dt >= t`` (as a float; inf stays inf).

    Both envs place setpoint switches and load changes on samples through this one rule
    (`kernels.references.first_step`, which the compiled resets call too).
    """
    if np.ndim(times) == 0:
        return first_step(float(times), dt)
    return first_steps(np.ascontiguousarray(times, dtype=float), dt)


@dataclass(frozen=True)
class Episode:
    """Everything drawn at reset for one episode."""

    schedule: SpringSchedule
    profile: Any
    steps: tuple[np.ndarray, np.ndarray] | None  # (switch step indices, levels) if piecewise constant
    change_step: float  # first sample index that uses schedule.after (inf if none)
    motion: tuple[float, float, float, float]  # (dx, dxdot, q, sigma) at t = 0 (the linear plant)
    start: tuple[float, ...] | None = None  # the initial_state option, validated (`check_initial_state`)


def check_options(options: Any) -> dict[str, Any]:
    """Reset options as a fresh dict: a mapping (or None), with ``spring_after`` only beside ``change_time``
    (without it, the change would happen only in the episodes that drew one)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        kind = type(options).__name__
        raise ValueError(f"reset options must be a dict of {list(RESET_OPTIONS)}, got a {kind}")
    options = dict(options)
    if "spring_after" in options and "change_time" not in options:
        raise ValueError("reset option spring_after needs change_time as well (the time of the change, s)")
    return options


def draw_episode(config: EnvConfig, rng: np.random.Generator, options: dict[str, Any] | None) -> Episode:
    """Draw one episode (load schedule, then setpoint profile) and apply the reset options."""
    options = check_options(options)
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; valid options are {list(RESET_OPTIONS)}")
    duration = config.episode_duration
    schedule = config.load.sample(rng, config.params.spring)
    if any(k in options for k in ("spring_constant", "spring_after", "change_time")):
        fixed = "spring_constant" in options
        before = options.get("spring_constant", schedule.before)
        # a fixed initial spring drops the drawn change unless the change is also given
        after = options.get("spring_after", before if fixed else schedule.after)
        change = options.get("change_time", math.inf if fixed else schedule.change_time)
        schedule = SpringSchedule(before, after, change)
    if "reference" in options:
        reference = check_reference("reset option reference", options["reference"], config.params)
    else:
        reference = config.reference  # validated with the config
    profile = reference.sample(rng, duration)
    steps = profile.as_steps(duration)
    if steps is not None:
        steps = (first_step_at(steps[0], config.dt), np.asarray(steps[1], dtype=float))
    motion = (0.0, 0.0, 0.0, 0.0)
    start = None
    if "initial_state" in options:
        start = check_initial_state(config.params, options["initial_state"])
        if isinstance(config.params, PlantParams):
            at_start = config.params.replace(spring=schedule.before)
            motion = tuple(float(v) for v in motion_from_paper_state(at_start, np.array(start)))
    if config.observe_spring:
        check_observed_spring(config, max(schedule.before, schedule.after))
    change = change_step(schedule.before, schedule.after, schedule.change_time, config.dt)
    return Episode(schedule, profile, steps, change, motion, start)


def state_convention(params: PlantParams | NonlinearParams) -> str:
    """How a plant's state reads (``env.unwrapped.state``) and is set (the ``initial_state`` option)."""
    if isinstance(params, NonlinearParams):
        spool = ", plus the spool's command (V) with a spool lag" if params.has_spool_state else ""
        return f"the absolute state [p_p, p_n, x, v] (Pa abs, Pa abs, m, m/s){spool}"
    return "4 deviations [dPp, dPn, dx, dxdot] (Pa, Pa, m, m/s) from the linearisation point"


def check_initial_state(params: PlantParams | NonlinearParams, value: Any) -> tuple[float, ...]:
    """The ``initial_state`` reset option, validated, in the convention of ``env.unwrapped.state``.

    The linear plant (``PneumaticPosition-v0``): 4 deviations ``[dPp, dPn, dx, dxdot]`` from the
    linearisation point. The nonlinear plant: the absolute state ``[p_p, p_n, x, v]`` (Pa abs, Pa abs,
    m, m/s; plus the spool's command in V with a spool lag: 4 entries start the spool at 0 V), each
    chamber pressure inside ``(0, 2 p_supply]`` (the range of the plant's pressure observation). Either
    way the piston inside the stroke. So ``reset(options={"initial_state": env.unwrapped.state})``
    chains episodes.

    Raises
    ------
    ValueError
        A wrong shape, a value that is not a finite real number, a pressure out of range, a piston at an
        end stop: the message names the convention and the offending entry.
    """
    state = check_real_dtype("reset option initial_state", np.asarray(value)).astype(float)
    nonlinear = isinstance(params, NonlinearParams)
    sizes = (4, 5) if nonlinear and params.has_spool_state else (4,)
    if state.ndim != 1 or state.shape[0] not in sizes or not np.all(np.isfinite(state)):
        raise ValueError(
            f"reset option initial_state must be {state_convention(params)}, finite, as env.unwrapped.state "
            f"gives it; got {value!r}"
        )
    if nonlinear:
        top = 2.0 * params.p_supply
        for k, name in enumerate(("p_p", "p_n")):
            if not (0.0 < state[k] <= top):
                raise ValueError(
                    f"reset option initial_state gives the chamber pressure {name} = {float(state[k])!r} Pa "
                    f"(absolute), outside (0, 2 p_supply] = (0, {top:.6g}] Pa: the nonlinear env's "
                    f"initial_state is {state_convention(params)} (at rest: {params.rest_pressure:.6g} Pa "
                    "in both chambers)"
                )
        if len(state) == 5 and abs(state[4]) > params.max_voltage:
            raise ValueError(f"reset option initial_state gives the spool's command {state[4]!r} V, beyond "
                             f"max_voltage = {params.max_voltage} V")  # fmt: skip
    if abs(state[2]) >= 0.5 * params.stroke:
        raise ValueError("reset option initial_state puts the piston at or past an end stop")
    return tuple(float(v) for v in state)


def exact_motion(
    params: PlantParams, state: tuple[float, ...], read: tuple[tuple[float, ...], tuple[float, ...], float]
) -> tuple[float, float, float, float] | None:
    """The linear plant's motion coordinates that give back ``state`` bit for bit, for a state the env read.

    The linear env holds ``(dx, dxdot, q, sigma)`` and reads out the paper's ``[dPp, dPn, dx, dxdot]``
    (`pneumatic_gym.plant.paper_state_from_motion`); the way back (`motion_from_paper_state`) can be an
    ulp off, so ``reset(options={"initial_state": env.unwrapped.state})`` would not restore the state
    exactly. ``read`` is ``(state, motion, spring)`` of the last read-out: if ``state`` is that state,
    bit for bit, the motion coordinates come from it (``q`` for the start spring ``params.spring``
    when the spring changed, nudged by up to `NUDGE_ULPS` to read back exactly, which the floats do not
    always allow). None: not the state read.
    """
    read_state, motion, spring = read
    if [v.hex() for v in state] != [v.hex() for v in read_state]:  # (bit for bit: -0.0 is not 0.0)
        return None
    if spring == params.spring:
        return motion  # type: ignore[return-value]
    x, v, q_read, sigma = motion
    # the read-out's ``q m + k x`` (`paper_state_from_motion`), made again with the start spring
    q = (q_read * params.mass + spring * x - params.spring * x) / params.mass
    target = tuple(state)
    for cand in _ulps_around(q, NUDGE_ULPS):  # nearest first (sigma does not depend on the spring)
        if paper_state_from_motion(params, x, v, cand, sigma) == target:
            return x, v, cand, sigma
    return x, v, q, sigma  # (no float q reads back exactly: the pressures one ulp off)


NUDGE_ULPS = 16
"""How far (ulps each way) `exact_motion` looks for motion coordinates that read back exactly."""


def _ulps_around(value: float, n: int) -> list[float]:
    """``value``, then the floats 1, 2, ... ``n`` ulps above and below it, nearest first."""
    out, up, down = [value], value, value
    for _ in range(n):
        up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
        out += [up, down]
    return out


def check_observed_spring(config: EnvConfig, spring: float) -> None:
    """An observed spring constant must lie inside the observation box."""
    top = float(config.observation_bounds()[1][-1])
    if spring > top:
        raise ValueError(
            f"reset option spring constant {spring} N/m exceeds the "
            f"observation bound {top} N/m (twice the LoadContext's largest spring)"
        )


def change_step(before: float, after: float, change_time: float, dt: float) -> float:
    """The first sample that uses the spring ``after`` (inf if the spring does not change)."""
    return _change_step(float(before), float(after), float(change_time), dt)
