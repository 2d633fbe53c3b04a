"""The env's step and reset, one source for the single env and the vector env (templates of `env_kernels`).

These functions are templates: they call the plant through the names ``plant_step``, ``plant_observe``,
``plant_load_change`` and ``plant_reset``, which `pneumatic_gym.kernels.env_kernels` binds to a plant's
functions before it compiles them (so they are not compiled here, and cannot be called from this
module). Tables, one column per sub-env (the single env is one column):

* ``z`` (plant state, row 0 the position), ``c`` (plant coefficients), ``pc`` (plant constants): the
  plant's (`pneumatic_gym.kernels`);
* ``fs`` float rows `SETPOINT`, `ERROR` (the last error, for the error change), `SPRING` (in force),
  `SPRING_AFTER`, `CHANGE_STEP` (the first sample of the spring after; inf if none), `NEXT_SWITCH` (the
  step of the next setpoint switch);
* ``ks`` int rows `K` (steps into the episode), `CURSOR` (the setpoint segment);
* ``switch``, ``levels``: the setpoint table, shape ``(W, N)``: switch steps then inf, levels then the
  last level repeated (a profile that is not piecewise constant has an all-inf table; its setpoint is
  written into ``fs`` by the env before each step);
* ``prm``: the env's constants (`HALF` ... `OBSERVE_SPRING`), from ``EnvConfig`` (`env_constants`).

Outputs of a step, per sub-env: the observation row (float32), reward, terminated, truncated, the
``info`` rows `INFO_TIME` ... `INFO_SPRING` and the pressure validity. The operations and their order are
those of the NumPy envs these kernels replaced (tests/test_reference_trajectories.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# fs rows
SETPOINT, ERROR, SPRING, SPRING_AFTER, CHANGE_STEP, NEXT_SWITCH = range(6)
N_FLOAT = 6
# ks rows
K, CURSOR = 0, 1
N_INT = 2
# prm entries
(HALF, DT, VMAX, DEADBAND, ERROR_SCALE, EFFORT_WEIGHT, MAX_STEPS, NOISE, OBSERVE_PRESSURES,
 OBSERVE_SPRING, TERMINATE_INVALID, MARK_PENDING) = range(12)  # fmt: skip
N_PRM = 12
# rows of the float info table
INFO_TIME, INFO_POSITION, INFO_SETPOINT, INFO_VOLTAGE, INFO_SPRING = range(5)
N_INFO = 5

# bound per plant by env_kernels (placeholders here)
N_STATE = N_COEF = 0
plant_step = plant_observe = plant_load_change = plant_reset = None


def env_constants(config: Any, max_episode_steps: int | None, mark_pending: bool) -> np.ndarray:
    """``prm`` of an `EnvConfig` (``max_episode_steps`` None or 0: no time limit)."""
    p = config.params
    prm = np.zeros(N_PRM)
    prm[HALF] = 0.5 * p.stroke
    prm[DT] = config.dt
    prm[VMAX] = p.max_voltage
    prm[DEADBAND] = config.valve_deadband
    prm[ERROR_SCALE] = config.error_scale
    prm[EFFORT_WEIGHT] = config.effort_weight
    prm[MAX_STEPS] = float(max_episode_steps or 0)
    prm[NOISE] = float(config.sensor_noise_std != 0.0)
    prm[OBSERVE_PRESSURES] = float(config.observe_pressures)
    prm[OBSERVE_SPRING] = float(config.observe_spring)
    prm[TERMINATE_INVALID] = float(config.terminate_on_invalid_pressure)
    prm[MARK_PENDING] = float(mark_pending)
    return prm


def step_row(i, a, noise, z, c, pc, fs, ks, switch, levels, prm, obs):  # type: ignore[no-untyped-def]
    """One step of sub-env ``i`` with the checked, clipped action ``a``; the observation into ``obs``.

    Returns ``(reward, terminated, truncated, voltage, pressure_valid)``.
    """
    u = a * prm[VMAX]
    db = prm[DEADBAND]
    if db > 0.0 and abs(u) <= db:
        u = 0.0
    plant_step(z, c, pc, i, u)
    k = ks[K, i] + 1
    ks[K, i] = k
    kf = float(k)
    if kf >= fs[CHANGE_STEP, i]:  # the load changes (eq. 12's k steps, as at t = 196 s)
        plant_load_change(z, c, pc, i, fs[SPRING, i], fs[SPRING_AFTER, i])
        fs[SPRING, i] = fs[SPRING_AFTER, i]
        fs[CHANGE_STEP, i] = math.inf
    if kf >= fs[NEXT_SWITCH, i]:  # past every switch reached (the table ends in inf)
        cursor = ks[CURSOR, i] + 1
        while kf >= switch[cursor + 1, i]:
            cursor += 1
        ks[CURSOR, i] = cursor
        fs[NEXT_SWITCH, i] = switch[cursor + 1, i]
        fs[SETPOINT, i] = levels[cursor, i]
    truncated = prm[MAX_STEPS] > 0.0 and kf >= prm[MAX_STEPS]
    x = z[0, i]
    half = prm[HALF]
    xm = x + noise if prm[NOISE] != 0.0 else x
    measured = half if xm > half else (-half if xm < -half else xm)
    setpoint = fs[SETPOINT, i]
    error = setpoint - measured
    error_change = (error - fs[ERROR, i]) / prm[DT]
    fs[ERROR, i] = error
    terminated = x >= half or x <= -half
    reward = -abs(error) / prm[ERROR_SCALE] - prm[EFFORT_WEIGHT] * a * a
    pp, pn, valid = plant_observe(z, c, pc, i)
    if prm[TERMINATE_INVALID] != 0.0 and not valid:
        terminated = True
    obs[0] = measured
    obs[1] = setpoint
    obs[2] = error
    obs[3] = error_change
    col = 4
    if prm[OBSERVE_PRESSURES] != 0.0:
        obs[4] = pp
        obs[5] = pn
        col = 6
    if prm[OBSERVE_SPRING] != 0.0:
        obs[col] = fs[SPRING, i]
    return reward, terminated, truncated, u, valid


def vector_step(actions, pending, noise, z, c, pc, fs, ks, switch, levels, prm,  # type: ignore[no-untyped-def]
                obs, rewards, terminated, truncated, info, valid, ended):  # fmt: skip
    """The vector env's step over the batch; returns the number of episodes ended (their rows in ``ended``).

    ``actions`` (float32 or float64, shape ``(N,)``) are checked first: if one is NaN or infinite,
    nothing changes and the return value is ``-1 - i`` for the first such sub-env ``i``. Sub-envs with
    ``pending`` set (NEXT_STEP: their episode ended in the last step) are skipped and unmarked (the env
    resets them next, with `reset_rows`); with ``prm[MARK_PENDING]`` the sub-envs ending now are marked.
    """
    n = actions.shape[0]
    for i in range(n):
        a = actions[i]
        if not (a >= -1.0 and a <= 1.0) and not math.isfinite(a):
            return -1 - i
    mark = prm[MARK_PENDING] != 0.0
    count = 0
    dt = prm[DT]
    for i in range(n):
        if pending[i]:
            pending[i] = False
            continue
        a = float(actions[i])
        if a > 1.0:
            a = 1.0
        elif a < -1.0:
            a = -1.0
        r, te, tr, u, ok = step_row(i, a, noise[i], z, c, pc, fs, ks, switch, levels, prm, obs[i])
        rewards[i] = r
        terminated[i] = te
        truncated[i] = tr
        valid[i] = ok
        info[INFO_TIME, i] = float(ks[K, i]) * dt
        info[INFO_POSITION, i] = z[0, i]
        info[INFO_SETPOINT, i] = fs[SETPOINT, i]
        info[INFO_VOLTAGE, i] = u
        info[INFO_SPRING, i] = fs[SPRING, i]
        if te or tr:
            ended[count] = i
            count += 1
            if mark:
                pending[i] = True
    return count


def single_step(a, noise, fb, kb, obs):  # type: ignore[no-untyped-def]
    """The single env's step: `step_row` for its one sub-env, the tables packed in two blocks.

    ``fb`` (float64, ``(R, 1)``) holds ``z``, ``c``, ``pc``, ``fs``, ``prm``, ``switch`` and ``levels``
    one after the other (`single_blocks`), ``kb`` is ``ks``. Returns ``(ok, reward, terminated, voltage,
    pressure_valid, time, position, setpoint, spring)``; ``ok`` False (nothing changed) if ``a`` is NaN or
    infinite. ``a`` outside [-1, 1] is clipped.
    """
    if not (a >= -1.0 and a <= 1.0):
        if not math.isfinite(a):
            return False, 0.0, False, 0.0, False, 0.0, 0.0, 0.0, 0.0
        a = 1.0 if a > 1.0 else -1.0
    o_c = N_STATE
    o_pc = o_c + N_COEF
    n_pc = int(fb[o_pc, 0])
    o_fs = o_pc + 1 + n_pc
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    width = (fb.shape[0] - o_tab) // 2
    z = fb[0:o_c]
    c = fb[o_c:o_pc]
    pc = fb[o_pc + 1 : o_fs, 0]
    fs = fb[o_fs:o_prm]
    prm = fb[o_prm:o_tab, 0]
    switch = fb[o_tab : o_tab + width]
    levels = fb[o_tab + width : o_tab + 2 * width]
    r, te, tr, u, ok = step_row(0, a, noise, z, c, pc, fs, kb, switch, levels, prm, obs)
    return (True, r, te, u, ok, float(kb[K, 0]) * prm[DT], z[0, 0], fs[SETPOINT, 0], fs[SPRING, 0])


def reset_rows(rows, before, after, change_step, init, steps, step_levels, seg_lo, seg_hi,  # type: ignore[no-untyped-def]
               setpoint0, noise, z, c, pc, fs, ks, switch, levels, prm,
               obs, rewards, terminated, truncated, info, valid):  # fmt: skip
    """Start new episodes in sub-envs ``rows`` from their draws, and write their first outputs.

    Entry ``j`` belongs to sub-env ``rows[j]``: its spring schedule (``before``, ``after``, the sample
    ``change_step`` of the change), the plant's initial state ``init[j]``, its setpoint table
    ``steps[seg_lo[j]:seg_hi[j]]`` / ``step_levels[...]`` (an empty segment: a profile evaluated by the
    env, starting at ``setpoint0[j]``) and the measurement noise ``noise[j]``. The outputs of row ``i``
    are those of a reset: the first observation (error change 0), reward 0, no flags, the ``info`` at
    t = 0 (voltage 0).
    """
    width = switch.shape[0]
    half = prm[HALF]
    for j in range(rows.shape[0]):
        i = rows[j]
        plant_reset(z, c, pc, i, before[j], after[j], init[j])
        fs[SPRING, i] = before[j]
        fs[SPRING_AFTER, i] = after[j]
        fs[CHANGE_STEP, i] = change_step[j]
        ks[K, i] = 0
        ks[CURSOR, i] = 0
        lo, hi = seg_lo[j], seg_hi[j]
        if hi == lo:
            for w in range(width):
                switch[w, i] = math.inf
                levels[w, i] = 0.0
            fs[SETPOINT, i] = setpoint0[j]
        else:
            length = hi - lo
            for w in range(length):
                switch[w, i] = steps[lo + w]
                levels[w, i] = step_levels[lo + w]
            last = step_levels[hi - 1]
            for w in range(length, width):
                switch[w, i] = math.inf
                levels[w, i] = last
            fs[SETPOINT, i] = step_levels[lo]
        fs[NEXT_SWITCH, i] = switch[1, i]
        x = z[0, i]
        xm = x + noise[j] if prm[NOISE] != 0.0 else x
        measured = half if xm > half else (-half if xm < -half else xm)
        setpoint = fs[SETPOINT, i]
        error = setpoint - measured
        fs[ERROR, i] = error
        pp, pn, ok = plant_observe(z, c, pc, i)
        row = obs[i]
        row[0] = measured
        row[1] = setpoint
        row[2] = error
        row[3] = 0.0
        col = 4
        if prm[OBSERVE_PRESSURES] != 0.0:
            row[4] = pp
            row[5] = pn
            col = 6
        if prm[OBSERVE_SPRING] != 0.0:
            row[col] = fs[SPRING, i]
        rewards[i] = 0.0
        terminated[i] = False
        truncated[i] = False
        valid[i] = ok
        info[INFO_TIME, i] = 0.0
        info[INFO_POSITION, i] = x
        info[INFO_SETPOINT, i] = setpoint
        info[INFO_VOLTAGE, i] = 0.0
        info[INFO_SPRING, i] = fs[SPRING, i]


def single_blocks(n_state: int, n_coef: int, pc: np.ndarray, prm: np.ndarray, width: int) -> tuple:
    """The float block ``fb`` of `single_step` and the views of its tables (z, c, pc, fs, prm, switch,
    levels): ``fb[N_STATE + N_COEF]`` holds ``len(pc)``, so the kernel finds the rest."""
    o_c = n_state
    o_pc = o_c + n_coef
    o_fs = o_pc + 1 + len(pc)
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    fb = np.zeros((o_tab + 2 * width, 1))
    fb[o_pc, 0] = len(pc)
    fb[o_pc + 1 : o_fs, 0] = pc
    fb[o_prm:o_tab, 0] = prm
    fb[o_tab : o_tab + width] = math.inf
    return fb, block_views(fb, n_state, n_coef)


def block_views(fb: np.ndarray, n_state: int, n_coef: int) -> tuple:
    """The table views of a `single_blocks` block."""
    o_c = n_state
    o_pc = o_c + n_coef
    o_fs = o_pc + 1 + int(fb[o_pc, 0])
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    width = (fb.shape[0] - o_tab) // 2
    return (fb[0:o_c], fb[o_c:o_pc], fb[o_pc + 1 : o_fs, 0], fb[o_fs:o_prm], fb[o_prm:o_tab, 0],
            fb[o_tab : o_tab + width], fb[o_tab + width : o_tab + 2 * width])  # fmt: skip
