"""`PneumaticPositionVectorEnv`: N independent cylinders stepped as one batch.

Same physics (`pneumatic_gym.plant.motion_step`), same episode draws (`core.draw_episode`) as the single
env; sub-environment ``i`` has its own generator, seeded with ``seed + i`` as Gymnasium's
``SyncVectorEnv`` seeds its sub-envs, so a native vector env and ``gym.make_vec(...,
vectorization_mode="sync")`` give the same trajectories. It handles the time limit and autoreset itself
(``AutoresetMode.NEXT_STEP``: the step after an episode ends returns the reset observation, reward 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.spaces import Box
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pneumatic_gym.envs.core import DEFAULT_DT, DEFAULT_EPISODE_DURATION, EnvConfig, draw_episode, reward
from pneumatic_gym.loads import LoadContext
from pneumatic_gym.plant import (
    PlantParams,
    chamber_pressure_deviations,
    motion_coefficients,
    motion_step,
    pressure_coefficients,
)
from pneumatic_gym.references import RandomSteps

_INFO_KEYS = ("time", "position", "setpoint", "voltage", "spring_constant", "pressure_valid")


class PneumaticPositionVectorEnv(VectorEnv):
    """A batch of `PneumaticPositionEnv` episodes; each sub-env draws its own load and setpoints.

    Takes the single env's arguments (see ``help(PneumaticPositionEnv)``) plus ``num_envs`` and
    ``max_episode_steps`` (the time limit, applied per sub-env; ``None`` for none). Observations have
    shape ``(num_envs, d)``, actions ``(num_envs, 1)``; ``info`` holds the single env's keys as arrays,
    each with its ``_key`` mask, as ``SyncVectorEnv`` stacks them. Reset options apply to every
    sub-env. The plant parameters in force per sub-env are in `spring_constants` (only the spring
    differs between sub-envs).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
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
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}"
            )
        if render_mode is not None:
            raise ValueError("the native vector env does not render; render a single env instead")
        self.config = EnvConfig(
            params=PlantParams() if params is None else params,
            dt=dt,
            reference=RandomSteps() if reference is None else reference,
            load=LoadContext() if load is None else load,
            observe_pressures=observe_pressures,
            observe_spring=observe_spring,
            error_scale=error_scale,
            effort_weight=effort_weight,
            sensor_noise_std=sensor_noise_std,
            valve_deadband=valve_deadband,
            terminate_on_invalid_pressure=terminate_on_invalid_pressure,
            episode_duration=episode_duration,
        )
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = None
        self.single_action_space = Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.single_observation_space = self.config.observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        self._rngs: list[np.random.Generator | None] = [None] * n
        # plant state in motion coordinates, double-buffered: rows dx, dxdot, acc and a work row
        self._z, self._z_next = np.zeros((4, n)), np.zeros((4, n))
        self._x, self._v, self._q = self._z[0], self._z[1], self._z[2]
        self._sigma = np.zeros(n)
        self._error = np.zeros(n)
        self._setpoint = np.zeros(n)
        self._voltage = np.zeros(n)
        self._spring = np.zeros(n)
        self._spring_after = np.zeros(n)
        self._k = np.zeros(n, dtype=np.int64)
        self._change_step = np.full(n, np.inf)
        self._coef = np.zeros((9, n))
        self._coef_after = np.zeros((9, n))
        # piecewise-constant setpoints: switch steps and levels per sub-env, followed by a cursor
        self._switch = np.full((n, 2), np.inf)
        self._levels = np.zeros((n, 1))
        self._cursor = np.zeros(n, dtype=np.int64)
        self._next_switch = np.full(n, np.inf)
        self._profiles: list[Any] = [None] * n
        self._generic = np.zeros(n, dtype=bool)  # sub-envs whose setpoint is evaluated every step
        self._needs_reset = np.zeros(n, dtype=bool)
        self._rows = np.arange(n)
        self._started = False
        # dPp, dPn as linear forms of the state (columns per sub-env; see plant.pressure_coefficients)
        self._pcoef = tuple(np.zeros(n) for _ in range(6))
        p = self.config.params
        self._p_limits = (p.p_atm - p.p_p0, p.p_supply - p.p_p0, p.p_atm - p.p_n0, p.p_supply - p.p_n0)

    # -- public ----------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Sampling time (s)."""
        return self.config.dt

    @property
    def params(self) -> PlantParams:
        """The configured plant parameters (per sub-env spring constants: `spring_constants`)."""
        return self.config.params

    @property
    def spring_constants(self) -> np.ndarray:
        """Spring constant in force in each sub-env (N/m)."""
        return self._spring.copy()

    @property
    def observation_fields(self) -> tuple[str, ...]:
        """Names of the observation columns."""
        return self.config.observation_fields

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed list must have num_envs = {n} entries, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(s)
        self._reset_rows(self._rows, options)
        self._needs_reset[:] = False
        self._started = True
        return self._observation(self._measured), self._info()

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        c = self.config
        u = a * c.params.max_voltage
        if c.valve_deadband:
            u[np.abs(u) <= c.valve_deadband] = 0.0
        self._voltage = u
        motion_step(self._coef, self._x, self._v, self._q, u, out=self._z_next)
        self._z, self._z_next = self._z_next, self._z
        self._x, self._v, self._q = self._z[0], self._z[1], self._z[2]
        if c.sum_gain_dt:
            self._sigma += c.sum_gain_dt * u
        k = self._k
        k += 1
        if (k >= self._change_step).any():  # the load changes in some sub-envs
            rows = np.flatnonzero(k >= self._change_step)
            self._change_step[rows] = np.inf
            self._coef[:, rows] = self._coef_after[:, rows]
            dk = (self._spring[rows] - self._spring_after[rows]) / c.params.mass
            self._q[rows] += dk * self._x[rows]  # q is taken with the spring constant
            self._spring = self._spring.copy()  # copy on write: the last info keeps its array
            self._spring[rows] = self._spring_after[rows]
            self._set_pressure_coefficients(rows)
        self._advance_setpoints()
        measured = self._measure(~self._needs_reset)
        error = self._setpoint - measured
        error_change = (error - self._error) / c.dt
        self._error = error
        rewards = reward(error, a, c.error_scale, c.effort_weight)
        half = 0.5 * c.params.stroke
        terminated = np.abs(self._x) >= half
        info = self._info()
        if c.terminate_on_invalid_pressure:
            terminated |= ~info["pressure_valid"]
        if self.max_episode_steps is not None:
            truncated = k >= self.max_episode_steps
        else:
            truncated = np.zeros(self.num_envs, dtype=bool)
        obs = self._observation(measured, error_change)
        done_before = self._needs_reset
        if done_before.any():  # NEXT_STEP autoreset: these return their reset observation
            rows = np.flatnonzero(done_before)
            self._reset_rows(rows, None)
            obs[rows] = self._observation(self._measured[rows], rows=rows)
            rewards[rows] = 0.0
            terminated[rows] = False
            truncated[rows] = False
            info = self._info()
        self._needs_reset = terminated | truncated
        return obs, rewards, terminated, truncated, info

    # -- internals -------------------------------------------------------------------------------
    def _check_actions(self, actions: Any) -> np.ndarray:
        arr = np.asarray(actions, dtype=float)
        n = self.num_envs
        if arr.shape == (n, 1):
            arr = arr[:, 0]
        elif arr.shape != (n,):
            raise ValueError(f"actions must have shape ({n}, 1), got shape {arr.shape}")
        # min and max propagate NaN and infinity: two reductions, no temporary array
        if not (np.isfinite(arr.min()) and np.isfinite(arr.max())):
            bad = np.flatnonzero(~np.isfinite(arr)).tolist()
            raise ValueError(f"actions must be finite; sub-env(s) {bad[:10]} got NaN or infinity")
        return np.clip(arr, -1.0, 1.0)

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None) -> None:
        c = self.config
        episodes = [draw_episode(c, self._rngs[i], options) for i in rows]
        m = len(rows)
        springs = np.array([ep.schedule.before for ep in episodes]
                           + [ep.schedule.after for ep in episodes])  # fmt: skip
        coef = motion_coefficients(c.params, c.dt, springs)
        self._coef[:, rows] = coef[:, :m]
        self._coef_after[:, rows] = coef[:, m:]
        self._spring = self._spring.copy()
        self._spring[rows] = springs[:m]
        self._set_pressure_coefficients(rows)
        self._spring_after[rows] = springs[m:]
        self._change_step[rows] = [ep.change_step for ep in episodes]
        motion = np.array([ep.motion for ep in episodes]).T
        self._x[rows], self._v[rows], self._q[rows], self._sigma[rows] = motion
        self._k[rows] = 0
        self._voltage[rows] = 0.0
        width = max((len(ep.steps[0]) for ep in episodes if ep.steps is not None), default=1)
        if width + 1 > self._switch.shape[1]:
            grow = width + 1 - self._switch.shape[1]
            self._switch = np.pad(self._switch, ((0, 0), (0, grow)), constant_values=np.inf)
            self._levels = np.pad(self._levels, ((0, 0), (0, grow)), mode="edge")
        for i, ep in zip(rows, episodes, strict=True):
            self._profiles[i] = ep.profile
            self._switch[i] = np.inf
            if ep.steps is None:
                self._generic[i] = True
                self._levels[i] = 0.0
                self._setpoint[i] = float(ep.profile(0.0))
            else:
                steps, levels = ep.steps
                self._generic[i] = False
                self._switch[i, : len(steps)] = steps
                self._levels[i, : len(levels)] = levels
                self._levels[i, len(levels):] = levels[-1]
                self._setpoint[i] = levels[0]
        self._cursor[rows] = 0
        self._next_switch[rows] = self._switch[rows, 1]
        draw = np.zeros(self.num_envs, dtype=bool)
        draw[rows] = True
        measured = self._measure(draw)
        self._error[rows] = self._setpoint[rows] - measured[rows]
        self._measured = measured

    def _advance_setpoints(self) -> None:
        k = self._k
        rows = np.flatnonzero(k >= self._next_switch)
        while rows.size:  # the switch table is padded with inf, so cursor + 1 stays inside it
            cursor = self._cursor[rows] + 1
            self._cursor[rows] = cursor
            self._setpoint[rows] = self._levels[rows, cursor]
            self._next_switch[rows] = self._switch[rows, cursor + 1]
            rows = rows[k[rows] >= self._next_switch[rows]]
        if self._generic.any():
            dt = self.config.dt
            for i in np.flatnonzero(self._generic):
                self._setpoint[i] = float(self._profiles[i](int(k[i]) * dt))

    def _measure(self, draw: np.ndarray) -> np.ndarray:
        """Measured positions, clipped to the stroke; sensor noise drawn for the rows in ``draw``."""
        c = self.config
        half = 0.5 * c.params.stroke
        x = self._x
        if c.sensor_noise_std:
            noise = np.zeros(self.num_envs)
            for i in np.flatnonzero(draw):
                noise[i] = c.sensor_noise_std * float(self._rngs[i].standard_normal())
            x = x + noise
        return np.clip(x, -half, half)

    def _set_pressure_coefficients(self, rows: np.ndarray) -> None:
        coef = pressure_coefficients(self.config.params, self._spring[rows])
        for column, value in zip(self._pcoef, coef, strict=True):
            column[rows] = value

    def _pressure_deviations(self) -> tuple[np.ndarray, np.ndarray]:
        return chamber_pressure_deviations(self._pcoef, self._x, self._q, self._sigma)

    def _observation(
        self, measured: np.ndarray, error_change: Any = 0.0, rows: Any = slice(None)
    ) -> np.ndarray:
        c = self.config
        obs = np.empty((len(measured), len(c.observation_fields)), dtype=np.float32)
        obs[:, 0] = measured
        obs[:, 1] = self._setpoint[rows]
        obs[:, 2] = self._error[rows]
        obs[:, 3] = error_change
        if c.observe_pressures:
            dpp, dpn = self._pressure_deviations()
            p = c.params
            obs[:, 4] = np.clip(p.p_p0 + dpp[rows], p.p_atm, p.p_supply)
            obs[:, 5] = np.clip(p.p_n0 + dpn[rows], p.p_atm, p.p_supply)
        if c.observe_spring:
            obs[:, -1] = self._spring[rows]
        return obs

    def _info(self) -> dict[str, Any]:
        dpp, dpn = self._pressure_deviations()
        lo_p, hi_p, lo_n, hi_n = self._p_limits
        valid = (dpp >= lo_p) & (dpp <= hi_p) & (dpn >= lo_n) & (dpn <= hi_n)
        # voltage and spring arrays are replaced, never written in place, so they need no copy
        values = (self._k * self.config.dt, self._x.copy(), self._setpoint.copy(),
                  self._voltage, self._spring, valid)  # fmt: skip
        info: dict[str, Any] = {}
        mask = np.ones(self.num_envs, dtype=bool)
        mask.flags.writeable = False  # every key is present for every sub-env; one shared mask
        for key, value in zip(_INFO_KEYS, values, strict=True):
            info[key] = value
            info[f"_{key}"] = mask
        return info

