"""`PneumaticPositionEnv`: position control of the paper's linearised pneumatic cylinder."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pneumatic_gym.envs.core import (
    DEFAULT_DT,
    DEFAULT_EPISODE_DURATION,
    EnvConfig,
    Episode,
    draw_episode,
    reward,
)
from pneumatic_gym.loads import LoadContext
from pneumatic_gym.plant import (
    PlantParams,
    chamber_pressure_deviations,
    motion_coefficients,
    motion_step,
    paper_state_from_motion,
    pressure_coefficients,
)
from pneumatic_gym.validation import check_real_dtype


class PneumaticPositionEnv(gym.Env[np.ndarray, np.ndarray]):
    """Position control of a pneumatic cylinder through a proportional valve, with a varying load.

    ## Description

    The plant is the linearised cylinder of "Design of an Adaptive Neuro-Fuzzy Position Controller for
    a Pneumatic System" (eqs. 12-22): a piston of mass M on a spring k, driven by the pressure difference
    of two chambers that a proportional valve fills and empties. From valve voltage to position it is
    the third-order plant ``G(s) = k1 / (s (s^2 + (C/M) s + k2))`` (eq. 22), with a free integrator: a
    constant voltage moves the piston at a constant speed. The load varies as the paper varies it,
    through the spring constant: drawn per episode from a declared range, and (with probability
    ``load.change_probability``) stepped to a second draw at a random time inside the episode, as the
    paper does at t = 196 s. The task is to track a setpoint (by default random steps).

    The plant is stepped exactly: zero-order hold through the matrix exponential, computed once per
    (parameters, dt, spring constant) and cached; no ODE solver, no Euler steps.

    The linear model stays physical only near its operating point: when an absolute chamber pressure
    leaves the range between atmosphere and supply, ``info["pressure_valid"]`` is False (and the episode
    terminates if ``terminate_on_invalid_pressure``).

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the valve voltage over ``params.max_voltage``. Values outside are
    clipped to the valve's limits; NaN or infinite actions raise ``ValueError``.

    | Num | Action                                | Min  | Max |
    |-----|---------------------------------------|------|-----|
    | 0   | valve voltage / max_voltage (10 V)    | -1   | 1   |

    ## Observation Space

    A flat float32 ``Box``; ``env.unwrapped.observation_fields`` names the columns. Positions are
    deviations from mid-stroke. The default observation is what a rig's position sensor gives, so the
    task is *partially observable* (velocity and chamber pressures are hidden; a controller needs memory
    or an observer); ``observe_pressures=True`` adds the two chamber pressures, which with the position
    history makes the state observable.

    | Num | Observation                                   | Min                | Max                |
    |-----|-----------------------------------------------|--------------------|--------------------|
    | 0   | position x (m), clipped to the stroke         | -stroke/2          | stroke/2           |
    | 1   | setpoint y_r (m)                              | -stroke/2          | stroke/2           |
    | 2   | error e = y_r - x (m), eq. 1                  | -1.01 stroke       | 1.01 stroke        |
    | 3   | error change (e_k - e_{k-1}) / dt (m/s), eq. 2| -2.02 stroke / dt  | 2.02 stroke / dt   |
    | 4,5 | chamber pressures p_p, p_n (Pa abs), optional | p_atm              | p_supply           |
    | -1  | spring constant k (N/m), optional             | 0                  | 2 max(load ranges) |

    The error change is zero at reset; right after a setpoint jump it spikes to (jump / dt), which the
    bounds include. With ``sensor_noise_std`` the position (and so the error) is measured with Gaussian
    noise; the pressure columns are clipped to their physical range (``info`` has the model's values).

    ## Rewards

    ``r = -|e| / error_scale - effort_weight * a^2`` with ``e`` the error after the step (m) and ``a``
    the normalised action; defaults ``error_scale = 0.1`` m and ``effort_weight = 0.01``. The sum over an
    episode is ``-IAE / (error_scale dt)`` minus a small effort term.

    ## Starting State

    At rest at the linearisation point: all deviations zero (``reset`` options may ask otherwise).

    ## Episode End

    * Termination: the piston reaches an end stop (``|x| >= stroke / 2``), or, if
      ``terminate_on_invalid_pressure``, a chamber pressure leaves ``[p_atm, p_supply]``.
    * Truncation: the time limit, ``max_episode_steps = 2000`` (10 s at the default dt) when made
      with ``gym.make``.

    ## Arguments

    ``gym.make("PneumaticPosition-v0", **kwargs)`` with

    * ``params`` (`PlantParams`): plant parameters (defaults in docs/reproduction.md);
    * ``dt`` (float, 0.005 s): sampling time; 200 Hz is 14x the highest natural frequency (89 rad/s);
    * ``reference``: a setpoint generator from `pneumatic_gym.references` (default `RandomSteps()`);
    * ``load`` (`LoadContext`): spring-constant randomisation (ranges, held-out split, change
      probability, observability);
    * ``observe_pressures`` (bool, False), ``observe_spring`` (bool, default ``load.observable``);
    * ``error_scale``, ``effort_weight``: the reward;
    * ``sensor_noise_std`` (m, 0), ``valve_deadband`` (V, 0): rig imperfections, off by default;
    * ``terminate_on_invalid_pressure`` (bool, False);
    * ``episode_duration`` (s, 60): horizon of the random draws at reset (setpoint steps; past it
      the last setpoint holds): raise it for time limits longer than 60 s;
    * ``render_mode``: ``"rgb_array"`` or ``"human"``.

    ``reset(options=...)`` accepts ``spring_constant``, ``spring_after``, ``change_time`` (N/m, N/m, s;
    a fixed ``spring_constant`` alone means no change), ``reference`` (a generator or profile, or a
    number for a constant setpoint), ``initial_state`` (``[dPp, dPn, dx, dxdot]`` deviations).

    ``info`` of every ``reset`` and ``step`` holds ``time`` (s), ``position`` (m, true), ``setpoint``
    (m), ``voltage`` (V, after clipping and dead band), ``spring_constant`` (N/m) and ``pressure_valid``
    (both absolute chamber pressures inside ``[p_atm, p_supply]``); ``env.unwrapped.chamber_pressures``
    gives the model's pressures (Pa abs) and ``env.unwrapped.state`` the paper's state vector.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 50}

    def __init__(
        self,
        params: PlantParams | None = None,
        dt: float = DEFAULT_DT,
        reference: Any = None,
        load: LoadContext | None = None,
        observe_pressures: bool = False,
        observe_spring: bool | None = None,
        error_scale: float = 0.1,
        effort_weight: float = 0.01,
        sensor_noise_std: float = 0.0,
        valve_deadband: float = 0.0,
        terminate_on_invalid_pressure: bool = False,
        episode_duration: float = DEFAULT_EPISODE_DURATION,
        render_mode: str | None = None,
    ) -> None:
        self.config = EnvConfig(
            params=params,
            dt=dt,
            reference=reference,
            load=load,
            observe_pressures=observe_pressures,
            observe_spring=observe_spring,
            error_scale=error_scale,
            effort_weight=effort_weight,
            sensor_noise_std=sensor_noise_std,
            valve_deadband=valve_deadband,
            terminate_on_invalid_pressure=terminate_on_invalid_pressure,
            episode_duration=episode_duration,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.observation_space = self.config.observation_space()
        self._renderer: Any = None
        self._episode: Episode | None = None
        self._params = self.config.params
        # constants of the hot path, read once
        p = self.config.params
        self._half_stroke = 0.5 * p.stroke
        self._sum_gain_dt = self.config.sum_gain_dt
        self._p_limits = (p.p_atm - p.p_p0, p.p_supply - p.p_p0, p.p_atm - p.p_n0, p.p_supply - p.p_n0)
        self._max_voltage = p.max_voltage  # the same in every PlantParams.replace(spring=...)
        self._dt = self.config.dt
        # the default observation (four columns) is built in `step` itself, from a zero template
        self._plain_obs = not (self.config.observe_pressures or self.config.observe_spring)
        self._obs_template = np.zeros(4, dtype=np.float32)
        # rig imperfections and options that the common path skips with one test
        self._extras = bool(self.config.valve_deadband or self.config.sensor_noise_std
                            or self.config.terminate_on_invalid_pressure)  # fmt: skip

    # -- public properties -----------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Sampling time (s)."""
        return self.config.dt

    @property
    def params(self) -> PlantParams:
        """Plant parameters in force now (the spring changes when the load does)."""
        return self._params

    @property
    def observation_fields(self) -> tuple[str, ...]:
        """Names of the observation columns."""
        return self.config.observation_fields

    @property
    def chamber_pressures(self) -> tuple[float, float]:
        """Absolute pressures ``(p_p, p_n)`` of the two chambers in the linear model (Pa)."""
        dpp, dpn = chamber_pressure_deviations(self._pcoef, self._x, self._q, self._sigma)
        return self._params.p_p0 + dpp, self._params.p_n0 + dpn

    @property
    def state(self) -> np.ndarray:
        """The plant state in the paper's variables ``[dPp, dPn, dx, dxdot]`` (Pa, Pa, m, m/s)."""
        return np.array(paper_state_from_motion(self._params, self._x, self._v, self._q, self._sigma))

    # -- gym API ---------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        ep = draw_episode(self.config, self.np_random, options)
        self._episode = ep
        base = self.config.params
        # both springs in one batched call (random draws never repeat: a per-spring cache would not help)
        coef = motion_coefficients(base, self.dt, np.array([ep.schedule.before, ep.schedule.after]))
        self._coef, self._coef_after = tuple(coef[:, 0].tolist()), tuple(coef[:, 1].tolist())
        self._params = base.replace(spring=ep.schedule.before)
        self._pcoef = pressure_coefficients(base, ep.schedule.before)
        self._change_step = ep.change_step
        self._x, self._v, self._q, self._sigma = ep.motion
        self._k = 0
        self._warned_after_end = False
        self._voltage = 0.0
        self._spring = ep.schedule.before
        if ep.steps is not None:
            self._switch_steps = ep.steps[0].tolist() + [math.inf]
            self._levels = ep.steps[1].tolist()
            self._cursor = 0
            self._next_switch = self._switch_steps[1]
            self._setpoint = self._levels[0]
        else:
            self._next_switch = math.inf
            self._setpoint = float(ep.profile(0.0))
        measured = self._measure()
        self._error = self._setpoint - measured
        obs = self._observation(measured, 0.0)
        if self.render_mode == "human":
            self.render()
        return obs, self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        # one pass of plain float arithmetic: the helpers (`_measure`, `_info`, `_observation`) are
        # inlined for the default configuration, with the same operations in the
        # same order, so the numbers are theirs
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        if self._x >= self._half_stroke or self._x <= -self._half_stroke or (self._extras and self._ended()):
            return self._step_after_end(action)  # past `terminated` (an end stop, or a pressure)
        if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
            a = float(action[0])
        else:
            a = self._action_float(action)
        if not -1.0 <= a <= 1.0:  # out of range, or NaN
            a = self._clip_action(a)
        c = self.config
        extras = self._extras
        u = a * self._max_voltage
        if extras and c.valve_deadband and abs(u) <= c.valve_deadband:
            u = 0.0
        self._voltage = u
        x, v, q = motion_step(self._coef, self._x, self._v, self._q, u)
        self._v = v
        sigma = self._sigma
        if self._sum_gain_dt:
            sigma = self._sigma = sigma + self._sum_gain_dt * u
        k = self._k = self._k + 1
        if k >= self._change_step:  # the load changes (eq. 12's k steps, as at t = 196 s)
            after = self._episode.schedule.after
            self._coef = self._coef_after
            q += (self._spring - after) / self._params.mass * x  # q is taken with k
            self._spring = after
            self._params = c.params.replace(spring=after)
            self._pcoef = pressure_coefficients(self._params)
            self._change_step = math.inf
        self._x, self._q = x, q
        if k >= self._next_switch:
            while k >= self._switch_steps[self._cursor + 1]:
                self._cursor += 1
            self._next_switch = self._switch_steps[self._cursor + 1]
            self._setpoint = self._levels[self._cursor]
        elif self._episode.steps is None:
            self._setpoint = float(self._episode.profile(k * c.dt))
        half = self._half_stroke
        if extras and c.sensor_noise_std:
            measured = self._measure()
        else:
            measured = half if x > half else (-half if x < -half else x)
        setpoint = self._setpoint
        error = setpoint - measured
        error_change = (error - self._error) / self._dt
        self._error = error
        terminated = x >= half or x <= -half
        ps, pq, px, ns, nq, nx = self._pcoef
        dpp = pq * q + px * x + ps * sigma
        dpn = nq * q + nx * x + ns * sigma
        lo_p, hi_p, lo_n, hi_n = self._p_limits
        valid = lo_p <= dpp <= hi_p and lo_n <= dpn <= hi_n
        info = {
            "time": k * self._dt,
            "position": x,
            "setpoint": setpoint,
            "voltage": u,
            "spring_constant": self._spring,
            "pressure_valid": valid,
        }
        if extras and c.terminate_on_invalid_pressure and not valid:
            terminated = True
        if self._plain_obs:  # as np.array([...], dtype=np.float32) gives it: the same casts
            obs = self._obs_template.copy()
            obs[0] = measured
            obs[1] = setpoint
            obs[2] = error
            obs[3] = error_change
        else:
            obs = self._observation(measured, error_change)
        if self.render_mode == "human":
            self.render()
        return obs, reward(error, a, c.error_scale, c.effort_weight), terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to the env")
            return None
        from pneumatic_gym.envs.rendering import HumanRenderer, render_frame

        pp, pn = self.chamber_pressures
        frame = render_frame(
            self._x, self._setpoint, self._params.stroke, p_p=pp, p_n=pn,
            p_atm=self._params.p_atm, p_supply=self._params.p_supply,
            voltage=self._voltage, max_voltage=self._params.max_voltage,
        )  # fmt: skip
        if self.render_mode == "rgb_array":
            return frame
        if self._renderer is None:
            self._renderer = HumanRenderer()
        self._renderer.show(frame, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers ---------------------------------------------------------------------------------
    @staticmethod
    def _action_float(action: Any) -> float:
        arr = check_real_dtype("action (voltage / max_voltage)", np.asarray(action)).astype(float)
        if arr.shape not in ((1,), ()):
            raise ValueError(
                f"action must have shape (1,) (voltage / max_voltage), got shape {arr.shape}"
            )
        return float(arr.reshape(-1)[0])

    @staticmethod
    def _clip_action(a: float) -> float:
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {a!r}")
        return 1.0 if a > 1.0 else -1.0

    def _ended(self) -> bool:
        """A step ended the episode on an invalid chamber pressure (``terminate_on_invalid_pressure``)."""
        c = self.config
        return bool(self._k and c.terminate_on_invalid_pressure and not self._info()["pressure_valid"])

    def _step_after_end(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """A step past ``terminated``: warn once (as CartPole does) and hold the plant where it ended.

        The linear model knows no end stop, so integrating on would carry the piston through it (0.45 m
        on a 0.1 m half-stroke); instead the piston rests against the stop it reached (the last step may
        have carried it up to a step's travel past it; the chamber pressures are kept), nothing moves,
        the reward is 0 and ``terminated`` stays True.
        """
        a = self._action_float(action)  # still a valid action, or the same error as before the end
        if not -1.0 <= a <= 1.0:
            self._clip_action(a)
        if not self._warned_after_end:
            gym.logger.warn(
                "You are calling 'step()' even though this environment has already returned terminated = "
                "True. You should always call 'reset()' once you receive 'terminated = True'; the plant is "
                "held where the episode ended until then."
            )
            self._warned_after_end = True
        half = self._half_stroke
        if self._x > half or self._x < -half:  # the last step carried it past the stop: rest against it
            stop = half if self._x > half else -half
            self._q += self._spring / self._params.mass * (self._x - stop)  # the pressures unchanged
            self._x, self._v = stop, 0.0
        return self._observation(self._x, 0.0), 0.0, True, False, self._info()

    def _measure(self) -> float:
        half = self._half_stroke
        x = self._x
        if self.config.sensor_noise_std:
            x += self.config.sensor_noise_std * float(self.np_random.standard_normal())
        return half if x > half else (-half if x < -half else x)

    def _observation(self, measured: float, error_change: float) -> np.ndarray:
        values = [measured, self._setpoint, self._error, error_change]
        if self.config.observe_pressures:
            p = self._params
            values += [min(max(v, p.p_atm), p.p_supply) for v in self.chamber_pressures]
        if self.config.observe_spring:
            values.append(self._spring)
        return np.array(values, dtype=np.float32)

    def _info(self) -> dict[str, Any]:
        dpp, dpn = chamber_pressure_deviations(self._pcoef, self._x, self._q, self._sigma)
        lo_p, hi_p, lo_n, hi_n = self._p_limits
        return {
            "time": self._k * self.config.dt,
            "position": self._x,
            "setpoint": self._setpoint,
            "voltage": self._voltage,
            "spring_constant": self._spring,
            "pressure_valid": lo_p <= dpp <= hi_p and lo_n <= dpn <= hi_n,
        }
