"""`PneumaticPositionEnv`: position control of the paper's linearised pneumatic cylinder."""

from __future__ import annotations

import math
from dataclasses import replace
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
    exact_motion,
)
from pneumatic_gym.kernels import HoldsKernels, env_kernels
from pneumatic_gym.kernels import env as ke
from pneumatic_gym.kernels.linear import LINEAR
from pneumatic_gym.loads import LoadContext
from pneumatic_gym.plants.linear import (
    PlantParams,
    chamber_pressure_deviations,
    paper_state_from_motion,
    pressure_coefficients,
)
from pneumatic_gym.validation import check_real_dtype


class PneumaticPositionEnv(HoldsKernels, gym.Env[np.ndarray, np.ndarray]):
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

    The plant is stepped exactly: zero-order hold, with the matrix exponential in closed form, computed
    at reset for the episode's spring constant (and at a load change for the new one); no ODE solver,
    no Euler steps. A step is one call of a compiled kernel (`pneumatic_gym.kernels`), the same one
    the native vector env runs for each of its sub-envs.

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
    number for a constant setpoint), ``initial_state`` (``[dPp, dPn, dx, dxdot]`` deviations, the
    convention of ``env.unwrapped.state``: ``reset(options={"initial_state": env.unwrapped.state})``
    chains episodes, restoring the state bit for bit while the spring in force is kept
    (``spring_constant``, or a ``LoadContext(randomize=False)``; with a spring drawn anew the pressures
    are the nearest the model's spring-dependent coordinates hold: mostly the same floats, else one ulp
    off)).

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
        # the tables of pneumatic_gym.kernels.env for one sub-env (field-major tables of one column), in
        # two blocks (few kernel arguments)
        plant = self._plant
        self._kernels = env_kernels(plant)
        pc = plant.constants(self.config)
        prm = ke.env_constants(self.config, None, mark_pending=False)
        self._fb, _ = ke.single_blocks(plant.n_state, plant.n_coef, pc, prm, 2)
        self._kb = np.zeros((ke.N_INT, 1), dtype=np.int64)
        self._noise_std = self.config.sensor_noise_std
        self._obs_dim = len(self.config.observation_fields)
        self._generic = False  # a setpoint profile evaluated every step (not piecewise constant)
        self._voltage = 0.0
        self._terminated = False  # the last step ended the episode (the next is a step past the end)
        self._warned_after_end = False
        self._params_now = (self.config.params.spring, self.config.params)
        self._state_read: tuple[Any, ...] | None = None  # (state, motion, spring) of the last `state` read

    _plant = LINEAR

    # -- public properties -----------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Sampling time (s)."""
        return self.config.dt

    @property
    def params(self) -> PlantParams:
        """Plant parameters in force now (the spring changes when the load does)."""
        spring = float(self._tables()[3][ke.SPRING, 0])
        if self._params_now[0] != spring:
            self._params_now = (spring, self.config.params.replace(spring=spring))
        return self._params_now[1]

    @property
    def observation_fields(self) -> tuple[str, ...]:
        """Names of the observation columns."""
        return self.config.observation_fields

    @property
    def chamber_pressures(self) -> tuple[float, float]:
        """Absolute pressures ``(p_p, p_n)`` of the two chambers in the linear model (Pa)."""
        params = self.params
        x, _, q, sigma = self._tables()[0][:, 0].tolist()
        dpp, dpn = chamber_pressure_deviations(pressure_coefficients(params), x, q, sigma)
        return params.p_p0 + dpp, params.p_n0 + dpn

    @property
    def state(self) -> np.ndarray:
        """The plant state in the paper's variables ``[dPp, dPn, dx, dxdot]`` (Pa, Pa, m, m/s): what the
        ``initial_state`` reset option takes (``reset(options={"initial_state": env.unwrapped.state})``
        restores it bit for bit while the spring in force is kept: see the class docstring)."""
        x, v, q, sigma = self._tables()[0][:, 0].tolist()
        params = self.params
        state = paper_state_from_motion(params, x, v, q, sigma)
        self._state_read = (tuple(state), (x, v, q, sigma), params.spring)
        return np.array(state)

    def _tables(self) -> tuple[np.ndarray, ...]:
        """Views ``(z, c, pc, fs, prm, switch, levels)`` of the kernel tables (see `kernels.env`)."""
        return ke.block_views(self._fb, self._plant.n_state, self._plant.n_coef)

    # -- gym API ---------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        c = self.config
        plant = self._plant
        ep = draw_episode(c, self.np_random, options)
        if ep.start is not None and self._state_read is not None and isinstance(c.params, PlantParams):
            # the state this env handed out: its motion coordinates exactly (`core.exact_motion`)
            exact = exact_motion(c.params.replace(spring=ep.schedule.before), ep.start, self._state_read)
            if exact is not None:
                ep = replace(ep, motion=exact)
        self._episode = ep
        noise = np.zeros(1)
        if self._noise_std:
            noise[0] = self._noise_std * float(self.np_random.standard_normal())
        segs = np.zeros((1, 2), dtype=np.int64)
        if ep.steps is None:
            steps = levels = np.zeros(0)
            setpoint0 = np.array([float(ep.profile(0.0))])
        else:
            steps = np.ascontiguousarray(ep.steps[0], dtype=float)
            levels = np.ascontiguousarray(ep.steps[1], dtype=float)
            segs[0, 1] = len(steps)
            setpoint0 = np.zeros(1)
        self._generic = ep.steps is None
        z, coef, pc, fs, prm, switch, table = self._tables()
        if len(steps) + 1 > switch.shape[1]:  # a wider setpoint table
            self._fb, (z, coef, pc, fs, prm, switch, table) = ke.single_blocks(
                plant.n_state, plant.n_coef, pc.copy(), prm.copy(), len(steps) + 1
            )
        obs = np.empty(self._obs_dim, dtype=np.float32)
        voltage = np.empty(1)
        valid = np.empty(1, dtype=bool)
        s = ep.schedule
        self._kernels.reset_rows(
            np.zeros(1, dtype=np.int64), np.zeros(0), np.array([[s.before, s.after, s.change_time]]),
            np.array([plant.initial_state(c, ep)], dtype=float), ke.NO_BITGENS, np.zeros((0, 0)), np.zeros(7),
            np.zeros(1), steps, levels, segs, setpoint0, noise, z, coef, pc, fs, self._kb, switch, table,
            prm, obs.reshape(1, -1), np.empty(1), np.empty(1, dtype=bool), np.empty(1, dtype=bool), voltage,
            valid,
        )  # fmt: skip
        self._voltage = 0.0
        self._terminated = False
        self._warned_after_end = False
        if self.render_mode == "human":
            self.render()
        t, x, setpoint, u, spring = (float(row[0]) for row in ke.info_rows(z, fs, self._kb, voltage, prm, 1))
        return obs, {"time": t, "position": x, "setpoint": setpoint, "voltage": u,
                     "spring_constant": spring, "pressure_valid": bool(valid[0])}  # fmt: skip

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        # the whole step is one compiled call (kernels.env.single_step, the vector env's row step)
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        if self._terminated:
            return self._step_after_end(action)  # past `terminated` (an end stop, or a pressure)
        if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
            a = float(action[0])
        else:
            a = self._action_float(action)
        noise = 0.0
        if self._noise_std:
            if not math.isfinite(a):  # before the draw: a refused action changes nothing
                raise ValueError(f"action must be finite, got {a!r}")
            noise = self._noise_std * float(self.np_random.standard_normal())
        if self._generic:
            self._generic_setpoint()
        obs = np.empty(self._obs_dim, dtype=np.float32)
        ok, r, terminated, u, valid, t, x, setpoint, spring = self._kernels.single_step(
            a, noise, self._fb, self._kb, obs
        )
        if not ok:
            raise ValueError(f"action must be finite, got {a!r}")
        self._voltage = u
        self._terminated = terminated
        if self.render_mode == "human":
            self.render()
        info = {"time": t, "position": x, "setpoint": setpoint, "voltage": u, "spring_constant": spring,
                "pressure_valid": valid}  # fmt: skip
        return obs, r, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to the env")
            return None
        from pneumatic_gym.envs.rendering import HumanRenderer, render_frame

        pp, pn = self.chamber_pressures
        p = self.config.params
        z, _, _, fs, *_ = self._tables()
        frame = render_frame(
            float(z[0, 0]), float(fs[ke.SETPOINT, 0]), p.stroke, p_p=pp, p_n=pn,
            p_atm=p.p_atm, p_supply=p.p_supply, voltage=self._voltage, max_voltage=p.max_voltage,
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

    def _generic_setpoint(self) -> None:
        """The next step's setpoint of a profile that is not piecewise constant (evaluated here)."""
        k = int(self._kb[ke.K, 0]) + 1
        self._tables()[3][ke.SETPOINT, 0] = float(self._episode.profile(k * self.config.dt))

    def _rest_against_stop(self, spring: float) -> None:
        """After an end-stop termination, the piston rests against the stop the last step carried it
        past (up to a step's travel; the linear model knows no stop), velocity zero, the chamber pressures
        kept (`_step_after_end`; a plant with end stops of its own overrides it)."""
        z = self._tables()[0]
        p = self.params
        x, half = float(z[0, 0]), 0.5 * p.stroke
        if x > half or x < -half:
            stop = half if x > half else -half
            q = float(z[2, 0]) + spring / p.mass * (x - stop)  # q is taken with k: the pressures unchanged
            z[:3, 0] = (stop, 0.0, q)

    def _held_pressures(self) -> tuple[list[float], bool]:
        """The observed chamber pressures (clipped to the observation box) and ``pressure_valid`` of the
        state held after the end (`_step_after_end`; the plant's, so a subclass with another plant
        overrides it)."""
        p = self.params
        x, _, q, sigma = self._tables()[0][:, 0].tolist()
        dpp, dpn = chamber_pressure_deviations(pressure_coefficients(p), x, q, sigma)
        observed = [min(max(v, p.p_atm), p.p_supply) for v in (p.p_p0 + dpp, p.p_n0 + dpn)]
        valid = (p.p_atm - p.p_p0 <= dpp <= p.p_supply - p.p_p0
                 and p.p_atm - p.p_n0 <= dpn <= p.p_supply - p.p_n0)  # fmt: skip
        return observed, valid

    def _step_after_end(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """A step past ``terminated``: warn once (as CartPole does) and hold the plant where it ended.

        The linear model knows no end stop, so integrating on would carry the piston through it (0.45 m
        on a 0.1 m half-stroke); instead the piston rests against the stop it reached (the last step may
        have carried it up to a step's travel past it; the chamber pressures are kept), nothing moves,
        the reward is 0 and ``terminated`` stays True.
        (A rare path: Python, not the kernel.)
        """
        a = self._action_float(action)  # still a valid action, or the same error as before the end
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {a!r}")
        if not self._warned_after_end:
            gym.logger.warn(
                "You are calling 'step()' even though this environment has already returned terminated = "
                "True. You should always call 'reset()' once you receive 'terminated = True'; the plant is "
                "held where the episode ended until then."
            )
            self._warned_after_end = True
        c = self.config
        z, _, _, fs, *_ = self._tables()
        setpoint, error, spring = float(fs[ke.SETPOINT, 0]), float(fs[ke.ERROR, 0]), float(fs[ke.SPRING, 0])
        self._rest_against_stop(spring)
        x = float(z[0, 0])
        values = [x, setpoint, error, 0.0]
        observed, valid = self._held_pressures()
        if c.observe_pressures:
            values += observed
        if c.observe_spring:
            values.append(spring)
        info = {"time": int(self._kb[ke.K, 0]) * c.dt, "position": x, "setpoint": setpoint,
                "voltage": self._voltage, "spring_constant": spring, "pressure_valid": valid}  # fmt: skip
        return np.array(values, dtype=np.float32), 0.0, True, False, info
