"""`PneumaticPositionVectorEnv`: N independent cylinders stepped as one batch.

Same physics (`pneumatic_gym.plant.motion_step`), same episode draws (`core.draw_episode`) as the single
env; sub-environment ``i`` has its own generator, seeded with ``seed + i`` as Gymnasium's
``SyncVectorEnv`` seeds its sub-envs, so a native vector env and ``gym.make_vec(...,
vectorization_mode="sync")`` give the same trajectories. It handles the time limit and autoreset itself
(``AutoresetMode.NEXT_STEP``: the step after an episode ends returns the reset observation, reward 0).

The step is written for throughput (docs/performance.md): the plant is updated in place, per-sub-env
events (setpoint switches, load changes, time limits) sit in a calendar keyed by step, so a step does
not scan every sub-env for them, and whole-batch checks (end stops, pressure validity, action range)
use two reductions where nothing is out of range. Every number is the one the straightforward
elementwise code gives: same operations, same order.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium.spaces import Box
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pneumatic_gym.envs.core import EnvConfig, draw_episode, reward
from pneumatic_gym.plant import (
    PlantParams,
    chamber_pressure_deviations,
    motion_coefficients,
    motion_step,
    pressure_coefficients,
)
from pneumatic_gym.validation import check_real_dtype

INFO_KEYS = ("time", "position", "setpoint", "voltage", "spring_constant", "pressure_valid")
"""The ``info`` keys of every step and reset (each with its ``_key`` mask)."""


class PneumaticPositionVectorEnv(VectorEnv):
    """A batch of `PneumaticPositionEnv` episodes; each sub-env draws its own load and setpoints.

    Takes the single env's keyword arguments (``**env_kwargs``, see ``help(PneumaticPositionEnv)``)
    plus ``num_envs`` and ``max_episode_steps`` (the time limit, applied per sub-env; ``None`` for
    none); it does not render. ``autoreset_mode`` is Gymnasium's ``NEXT_STEP`` (default: the step after
    an episode ends returns the reset observation with reward 0) or ``SAME_STEP`` (the step that ends an
    episode returns the new episode's first observation, and ``info["final_obs"]`` /
    ``info["final_info"]`` hold the last ones, as ``SyncVectorEnv`` does; SB3's convention). Observations have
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
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **env_kwargs: Any,
    ) -> None:
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                f"autoreset_mode must be AutoresetMode.NEXT_STEP or SAME_STEP, got {autoreset_mode!r}"
            )
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self._same_step = mode is AutoresetMode.SAME_STEP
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
        self.config = EnvConfig(**env_kwargs)  # the single env's arguments, validated once
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = None
        self.single_action_space = Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.single_observation_space = self.config.observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        c = self.config
        p = c.params
        self._rngs: list[np.random.Generator | None] = [None] * n
        # plant state in motion coordinates, double-buffered: rows dx, dxdot, acc and a work row
        self._z, self._z_next = np.zeros((4, n)), np.zeros((4, n))
        self._x, self._v, self._q = self._z[0], self._z[1], self._z[2]
        self._sigma = np.zeros(n)
        self._sigma_zero = True  # sigma is zero in every sub-env (its pressure terms can be skipped)
        # the error, double-buffered: the previous step's buffer receives the error change
        self._error, self._error_spare = np.zeros(n), np.zeros(n)
        self._setpoint = np.zeros(n)
        self._voltage = np.zeros(n)
        self._spring = np.zeros(n)
        self._spring_after = np.zeros(n)
        self._k = np.zeros(n)  # steps into the episode, as floats (exact integers)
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
        self._generic_rows = np.zeros(0, dtype=np.intp)
        self._needs_reset = np.zeros(n, dtype=bool)
        self._measured = np.zeros(n)
        self._rows = np.arange(n)
        self._started = False
        # event calendar: global step -> sub-envs with a setpoint switch, load change or time limit
        # due then (entries are hints: each is checked against the sub-env's own state when it pops)
        self._clock = 0
        self._events: dict[int, set[int]] = {}
        # dPp, dPn as linear forms of the state (see plant.pressure_coefficients): coefficients that
        # do not depend on the spring stay scalars, the others are columns per sub-env
        probe = pressure_coefficients(p, np.zeros(2))
        self._pvarying = tuple(np.ndim(value) > 0 for value in probe)
        self._pcoef = tuple(np.zeros(n) if vary else float(value)
                            for vary, value in zip(self._pvarying, probe, strict=True))  # fmt: skip
        self._p_limits = (p.p_atm - p.p_p0, p.p_supply - p.p_p0, p.p_atm - p.p_n0, p.p_supply - p.p_n0)
        lo_p, hi_p, lo_n, hi_n = self._p_limits
        self._mirror_limits = (max(lo_p, -hi_n), min(hi_p, -lo_n))  # limits on dPp when dPn = -dPp
        # mirrored: in a symmetric cylinder (equal alpha_p, alpha_n) dPn's coefficients are minus dPp's
        # for every spring, computed by the same operations (plant.pressure_coefficients), so with
        # sigma = 0, dPn = -dPp bit for bit (rounding is symmetric) and one chamber decides the validity
        # of both (checked against the coefficients in tests/test_vector_env.py)
        alpha_p, alpha_n = p._alpha
        self._mirrored = alpha_p == alpha_n
        # constants and work buffers of the hot path
        self._half = 0.5 * p.stroke
        self._dt = c.dt
        self._vmax = p.max_voltage
        self._sum_gain_dt = c.sum_gain_dt
        self._work = np.empty(n)
        self._dp = (np.empty(n), np.empty(n), np.empty(n))
        mask = np.ones(n, dtype=bool)
        mask.flags.writeable = False  # every key is present for every sub-env; one shared mask
        self._mask = mask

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
        self._events.clear()
        self._sigma_zero = True
        self._reset_rows(self._rows, options)
        self._needs_reset = np.zeros(n, dtype=bool)
        self._started = True
        return self._observation(self._measured), self._info()

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        c = self.config
        n = self.num_envs
        u = a * self._vmax
        if c.valve_deadband:
            u[np.abs(u) <= c.valve_deadband] = 0.0
        self._voltage = u
        z = self._z_next
        motion_step(self._coef, self._x, self._v, self._q, u, out=z)
        self._z_next, self._z = self._z, z
        x = self._x = z[0]
        self._v, self._q = z[1], z[2]
        work = self._work
        if self._sum_gain_dt:
            np.multiply(u, self._sum_gain_dt, out=work)
            self._sigma += work
        k = self._k
        k += 1.0
        self._clock += 1
        truncated = np.zeros(n, dtype=bool)
        due = self._events.pop(self._clock, None)
        if due is not None:
            self._process_events(np.fromiter(due, np.intp, len(due)), truncated)
        if self._generic_rows.size:
            dt = self._dt
            for i in self._generic_rows.tolist():
                self._setpoint[i] = float(self._profiles[i](int(k[i]) * dt))
        half = self._half
        if c.sensor_noise_std:
            measured = self._measure(~self._needs_reset)
            terminated = np.abs(x) >= half
        elif x.min() > -half and x.max() < half:  # no piston at an end stop: nothing to clip either
            measured = x
            terminated = np.zeros(n, dtype=bool)
        else:
            measured = np.clip(x, -half, half)
            terminated = np.abs(x) >= half
        error = self._error_spare
        np.subtract(self._setpoint, measured, out=error)
        error_change = self._error  # the previous error's buffer
        np.subtract(error, error_change, out=error_change)
        error_change /= self._dt
        self._error, self._error_spare = error, error_change
        rewards = reward(error, a, c.error_scale, c.effort_weight, out=np.empty(n), work=work)
        valid = None
        if c.observe_pressures or c.terminate_on_invalid_pressure:
            dpp, dpn = self._pressure_deviations()
            valid = self._pressure_valid(dpp, dpn)
            if c.terminate_on_invalid_pressure:
                terminated |= ~valid
        obs = np.empty((n, len(c.observation_fields)), dtype=np.float32)
        obs[:, 0] = measured
        obs[:, 1] = self._setpoint
        obs[:, 2] = error
        obs[:, 3] = error_change
        if c.observe_pressures:
            self._pressure_columns(obs, dpp, dpn)
        if c.observe_spring:
            obs[:, -1] = self._spring
        if self._needs_reset.any():  # NEXT_STEP autoreset: these return their reset observation
            rows = np.flatnonzero(self._needs_reset)
            self._reset_rows(rows, None)
            obs[rows] = self._observation(self._measured[rows], rows=rows)
            rewards[rows] = 0.0
            terminated[rows] = False
            truncated[rows] = False
            if valid is not None:
                valid[rows] = self._pressure_valid_rows(rows)
        if valid is None:
            valid = self._pressure_valid_all()
        if self._same_step:
            return self._same_step_reset(obs, rewards, terminated, truncated, valid)
        self._needs_reset = terminated | truncated
        return obs, rewards, terminated, truncated, self._info_dict(valid)

    def _same_step_reset(
        self, obs: np.ndarray, rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
        valid: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """SAME_STEP autoreset: ended rows start their next episode now; the last step goes to info."""
        done = terminated | truncated
        if not done.any():
            return obs, rewards, terminated, truncated, self._info_dict(valid)
        rows = np.flatnonzero(done)
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in rows.tolist():
            final_obs[i] = obs[i].copy()
        final_info = {key: value for key, value in self._info_dict(valid).items() if not key.startswith("_")}
        for key in list(final_info):
            final_info[f"_{key}"] = done
        self._reset_rows(rows, None)
        obs[rows] = self._observation(self._measured[rows], rows=rows)
        valid = valid.copy()
        valid[rows] = self._pressure_valid_rows(rows)
        info = self._info_dict(valid)
        info.update(final_obs=final_obs, _final_obs=done, final_info=final_info, _final_info=done)
        return obs, rewards, terminated, truncated, info

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._mask.flags.writeable = False  # a copied array comes back writeable

    # -- internals -------------------------------------------------------------------------------
    def _check_actions(self, actions: Any) -> np.ndarray:
        arr = np.asarray(actions)
        if arr.dtype.kind != "f":  # bools, strings, complex: an error, not a conversion
            check_real_dtype("actions (voltage / max_voltage)", arr)
        arr = np.asarray(arr, dtype=float)
        n = self.num_envs
        if arr.shape == (n, 1):
            arr = arr[:, 0]
        elif arr.shape != (n,):
            raise ValueError(f"actions must have shape ({n}, 1), got shape {arr.shape}")
        # min and max propagate NaN and infinity: two reductions, no temporary array; inside the
        # range there is nothing to clip (the array is only read, never kept)
        lo, hi = arr.min(), arr.max()
        if lo >= -1.0 and hi <= 1.0:
            return arr
        if not (np.isfinite(lo) and np.isfinite(hi)):
            bad = np.flatnonzero(~np.isfinite(arr)).tolist()
            raise ValueError(f"actions must be finite; sub-env(s) {bad[:10]} got NaN or infinity")
        return np.clip(arr, -1.0, 1.0)

    def _process_events(self, rows: np.ndarray, truncated: np.ndarray) -> None:
        """Load changes, setpoint switches and time limits of the sub-envs the calendar names now."""
        c = self.config
        k = self._k
        k_rows = k[rows]
        change = rows[k_rows >= self._change_step[rows]]
        if change.size:  # the load changes in these sub-envs
            self._change_step[change] = np.inf
            self._coef[:, change] = self._coef_after[:, change]
            dk = (self._spring[change] - self._spring_after[change]) / c.params.mass
            self._q[change] += dk * self._x[change]  # q is taken with the spring constant
            self._spring = self._spring.copy()  # copy on write: the last info keeps its array
            self._spring[change] = self._spring_after[change]
            self._set_pressure_coefficients(change)
        switch = rows[k_rows >= self._next_switch[rows]]
        if switch.size:
            self._advance_setpoints(switch)
        if self.max_episode_steps is not None:
            truncated[rows[k_rows >= self.max_episode_steps]] = True

    def _schedule(self, rows: list[int], steps: list[float]) -> None:
        """Enter sub-envs ``rows`` in the calendar ``steps`` (floats, >= 1, inf for never) from now."""
        events = self._events
        clock = self._clock
        limit = math.inf if self.max_episode_steps is None else self.max_episode_steps
        for i, s in zip(rows, steps, strict=True):
            if s <= limit and s != math.inf:  # not never, not past the time limit (reset before)
                key = clock + int(s)
                if key in events:
                    events[key].add(i)
                else:
                    events[key] = {i}

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None) -> None:
        c = self.config
        rows = np.asarray(rows, dtype=np.intp)
        index = rows.tolist()
        rngs = self._rngs
        episodes = [draw_episode(c, rngs[i], options) for i in index]
        m = len(index)
        before = [ep.schedule.before for ep in episodes]
        coef = motion_coefficients(c.params, c.dt, np.array(before + [ep.schedule.after for ep in episodes]))
        self._coef[:, rows] = coef[:, :m]
        self._coef_after[:, rows] = coef[:, m:]
        width = max((len(ep.steps[0]) for ep in episodes if ep.steps is not None), default=1)
        if width + 1 > self._switch.shape[1]:
            grow = width + 1 - self._switch.shape[1]
            self._switch = np.pad(self._switch, ((0, 0), (0, grow)), constant_values=np.inf)
            self._levels = np.pad(self._levels, ((0, 0), (0, grow)), mode="edge")
        # copy on write: the last info keeps these arrays
        spring = self._spring = self._spring.copy()
        voltage = self._voltage = self._voltage.copy()
        x, v, q, sigma, k = self._x, self._v, self._q, self._sigma, self._k
        spring_after, change_step = self._spring_after, self._change_step
        switch, levels, setpoint, generic = self._switch, self._levels, self._setpoint, self._generic
        profiles, cursor, next_switch = self._profiles, self._cursor, self._next_switch
        was_generic = bool(generic[rows].any())
        # item writes per sub-env: an autoreset resets one or two sub-envs at a time, where the fixed
        # cost of a fancy-indexed write per field would dominate (docs/performance.md)
        for i, ep, spring_i in zip(index, episodes, before, strict=True):
            spring[i] = spring_i
            spring_after[i] = ep.schedule.after
            change_step[i] = ep.change_step
            x[i], v[i], q[i], sigma[i] = ep.motion
            k[i] = 0.0
            voltage[i] = 0.0
            profiles[i] = ep.profile
            cursor[i] = 0
            if ep.steps is None:  # evaluated every step
                generic[i] = True
                switch[i] = np.inf
                levels[i] = 0.0
                setpoint[i] = float(ep.profile(0.0))
            else:  # the switch table: steps then inf; levels then the last level repeated
                times, values = ep.steps
                length = len(values)
                generic[i] = False
                switch[i, :length] = times
                switch[i, length:] = np.inf
                levels[i, :length] = values
                levels[i, length:] = values[-1]
                setpoint[i] = values[0]
            next_switch[i] = switch[i, 1]
        if self._sigma_zero and (self._sum_gain_dt or any(ep.motion[3] for ep in episodes)):
            self._sigma_zero = False
        self._set_pressure_coefficients(rows)
        if was_generic or any(ep.steps is None for ep in episodes):
            self._generic_rows = np.flatnonzero(generic)
        # calendar: the first switch, the load change and the time limit (all checked at k >= 1)
        self._schedule(index, [max(next_switch[i], 1.0) for i in index])
        self._schedule(index, [max(ep.change_step, 1.0) for ep in episodes])
        if self.max_episode_steps is not None:
            self._events.setdefault(self._clock + self.max_episode_steps, set()).update(index)
        measured = self._measure_rows(rows)
        self._measured[rows] = measured
        self._error[rows] = setpoint[rows] - measured

    def _advance_setpoints(self, rows: np.ndarray) -> None:
        """Move the setpoint cursors of ``rows`` (due now) past every switch reached."""
        k = self._k
        done = rows
        while rows.size:  # the switch table is padded with inf, so cursor + 1 stays inside it
            cursor = self._cursor[rows] + 1
            self._cursor[rows] = cursor
            self._setpoint[rows] = self._levels[rows, cursor]
            self._next_switch[rows] = self._switch[rows, cursor + 1]
            rows = rows[k[rows] >= self._next_switch[rows]]
        self._schedule(done.tolist(), (self._next_switch[done] - k[done]).tolist())

    def _measure(self, draw: np.ndarray) -> np.ndarray:
        """Measured positions, clipped to the stroke; sensor noise drawn for the rows in ``draw``."""
        c = self.config
        half = self._half
        x = self._x
        if c.sensor_noise_std:
            noise = np.zeros(self.num_envs)
            for i in np.flatnonzero(draw):
                noise[i] = c.sensor_noise_std * float(self._rngs[i].standard_normal())
            x = x + noise
        return np.clip(x, -half, half)

    def _measure_rows(self, rows: np.ndarray) -> np.ndarray:
        """`_measure` for the sub-envs ``rows`` only (noise drawn for each of them)."""
        c = self.config
        x = self._x[rows]
        if c.sensor_noise_std:
            noise = np.zeros(len(rows))
            for j, i in enumerate(rows.tolist()):
                noise[j] = c.sensor_noise_std * float(self._rngs[i].standard_normal())
            x = x + noise
        return np.clip(x, -self._half, self._half)

    def _set_pressure_coefficients(self, rows: np.ndarray) -> None:
        coef = pressure_coefficients(self.config.params, self._spring[rows])
        for vary, column, value in zip(self._pvarying, self._pcoef, coef, strict=True):
            if vary:
                column[rows] = value

    def _chamber_deviation(self, out: np.ndarray, cq: Any, cx: Any, cs: Any) -> np.ndarray:
        """``cq q + cx x + cs sigma`` into ``out`` (`plant.chamber_pressure_deviations`, in place; the
        sigma term is exactly zero, and skipped, while no sub-env has a pressure-sum deviation)."""
        tmp = self._dp[2]
        np.multiply(self._q, cq, out=out)
        np.multiply(self._x, cx, out=tmp)
        out += tmp
        if not self._sigma_zero:
            np.multiply(self._sigma, cs, out=tmp)
            out += tmp
        return out

    def _pressure_deviations(self) -> tuple[np.ndarray, np.ndarray]:
        """``(dPp, dPn)`` of every sub-env, in work buffers (valid until the next call)."""
        ps, pq, px, ns, nq, nx = self._pcoef
        dpp, dpn, _ = self._dp
        self._chamber_deviation(dpp, pq, px, ps)
        if self._mirrored and self._sigma_zero:
            np.negative(dpp, out=dpn)
        else:
            self._chamber_deviation(dpn, nq, nx, ns)
        return dpp, dpn

    def _pressure_valid(self, dpp: np.ndarray, dpn: np.ndarray) -> np.ndarray:
        """Both absolute chamber pressures inside ``[p_atm, p_supply]``, per sub-env (a fresh array).

        Where every sub-env is inside, two reductions per chamber tell, and the array is all True.
        """
        if self._mirrored and self._sigma_zero:  # dpn = -dpp: the limits on dPn are limits on dPp
            lo, hi = self._mirror_limits
            if dpp.min() >= lo and dpp.max() <= hi:
                return np.ones(self.num_envs, dtype=bool)
            valid = dpp >= lo
            valid &= dpp <= hi
            return valid
        lo_p, hi_p, lo_n, hi_n = self._p_limits
        if dpp.min() >= lo_p and dpp.max() <= hi_p and dpn.min() >= lo_n and dpn.max() <= hi_n:
            return np.ones(self.num_envs, dtype=bool)
        valid = dpp >= lo_p
        valid &= dpp <= hi_p
        valid &= dpn >= lo_n
        valid &= dpn <= hi_n
        return valid

    def _pressure_valid_all(self) -> np.ndarray:
        """`_pressure_valid` of the current state (dPp alone when the chambers mirror each other)."""
        if self._mirrored and self._sigma_zero:
            ps, pq, px = self._pcoef[:3]
            dpp = self._chamber_deviation(self._dp[0], pq, px, ps)
            return self._pressure_valid(dpp, dpp)
        return self._pressure_valid(*self._pressure_deviations())

    def _pressure_deviations_rows(self, rows: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(dPp, dPn)`` of the sub-envs ``rows`` (fresh arrays)."""
        coef = tuple(value[rows] if vary else value
                     for vary, value in zip(self._pvarying, self._pcoef, strict=True))  # fmt: skip
        return chamber_pressure_deviations(coef, self._x[rows], self._q[rows], self._sigma[rows])

    def _pressure_valid_rows(self, rows: np.ndarray) -> np.ndarray:
        dpp, dpn = self._pressure_deviations_rows(rows)
        lo_p, hi_p, lo_n, hi_n = self._p_limits
        return (dpp >= lo_p) & (dpp <= hi_p) & (dpn >= lo_n) & (dpn <= hi_n)

    def _pressure_columns(self, obs: np.ndarray, dpp: Any, dpn: Any) -> None:
        p = self.config.params
        obs[:, 4] = np.clip(p.p_p0 + dpp, p.p_atm, p.p_supply)
        obs[:, 5] = np.clip(p.p_n0 + dpn, p.p_atm, p.p_supply)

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
            if isinstance(rows, slice):
                dpp, dpn = self._pressure_deviations()
                self._pressure_columns(obs, dpp[rows], dpn[rows])
            else:
                self._pressure_columns(obs, *self._pressure_deviations_rows(rows))
        if c.observe_spring:
            obs[:, -1] = self._spring[rows]
        return obs

    def _info(self) -> dict[str, Any]:
        return self._info_dict(self._pressure_valid_all())

    def _info_dict(self, valid: np.ndarray) -> dict[str, Any]:
        # voltage and spring arrays are replaced, never written in place, so they need no copy
        mask = self._mask
        return {
            "time": self._k * self._dt, "_time": mask,
            "position": self._x.copy(), "_position": mask,
            "setpoint": self._setpoint.copy(), "_setpoint": mask,
            "voltage": self._voltage, "_voltage": mask,
            "spring_constant": self._spring, "_spring_constant": mask,
            "pressure_valid": valid, "_pressure_valid": mask,
        }  # fmt: skip
