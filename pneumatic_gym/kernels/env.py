"""The env's step and reset, one source for the single env and the vector env (templates of `env_kernels`).

These functions are templates: they call the plant through the names ``plant_step``, ``plant_observe``,
``plant_load_change`` and ``plant_reset``, which `pneumatic_gym.kernels.env_kernels` binds to a plant's
functions before it compiles them (so they are not compiled here, and cannot be called from this
module). Tables, one row per sub-env (the single env is one row; a sub-env's data is contiguous: rows
of a field-major table would lie a power of two apart and fight over the same cache sets, which made
a step 25 times slower in a first version):

* ``z`` (plant state, column 0 the position), ``c`` (plant coefficients), ``pc`` (plant constants):
  the plant's (`pneumatic_gym.kernels`);
* ``fs`` float columns `SETPOINT`, `ERROR` (the last error, for the error change), `SPRING` (in force),
  `SPRING_AFTER`, `CHANGE_STEP` (the first sample of the spring after; inf if none), `NEXT_SWITCH` (the
  step of the next setpoint switch);
* ``ks`` int columns `K` (steps into the episode), `CURSOR` (the setpoint segment);
* ``switch``, ``levels``: the setpoint table, shape ``(N, W)``: switch steps then inf, levels then the
  last level repeated (a profile that is not piecewise constant has an all-inf table; its setpoint is
  written into ``fs`` by the env before each step);
* ``prm``: the env's constants (`HALF` ... `OBSERVE_SPRING`), from ``EnvConfig`` (`env_constants`).

Outputs of a step, per sub-env: the observation row (float32), reward, terminated, truncated, the
``info`` rows `INFO_TIME` ... `INFO_SPRING` and the pressure validity. The operations and their order are
those of the NumPy envs these kernels replaced (tests/test_reference_trajectories.py).
"""

from __future__ import annotations

import ctypes
import math
from typing import Any

import numpy as np
from numba import config, njit, types
from numba.extending import intrinsic

from pneumatic_gym.kernels.references import change_step, first_step, random_steps_row

# fs columns
SETPOINT, ERROR, SPRING, SPRING_AFTER, CHANGE_STEP, NEXT_SWITCH = range(6)
N_FLOAT = 6
# ks columns
K, CURSOR = 0, 1
N_INT = 2
# prm entries
(HALF, DT, VMAX, DEADBAND, ERROR_SCALE, EFFORT_WEIGHT, MAX_STEPS, NOISE, OBSERVE_PRESSURES,
 OBSERVE_SPRING, TERMINATE_INVALID, MARK_PENDING) = range(12)  # fmt: skip
N_PRM = 12
# entries of the load-draw constants ``ld`` of `reset_rows` (`load_constants`)
LD_DOUBLES, LD_LO, LD_HI, LD_LOG, LD_P, LD_CT_LO, LD_CT_HI, LD_DEFAULT = range(8)
N_LD = 8
# rows of the float info table
INFO_TIME, INFO_POSITION, INFO_SETPOINT, INFO_VOLTAGE, INFO_SPRING = range(5)
N_INFO = 5

NO_BITGENS = np.zeros(0, dtype=np.uint64)  # `reset_rows` draws nothing itself (`bitgen_table`)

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


class _Bitgen(ctypes.Structure):
    """NumPy's ``bitgen_t`` (numpy/random/bitgen.h, its public C API for bit generators)."""

    _fields_ = [(name, ctypes.c_void_p) for name in ("state", "next_uint64", "next_uint32", "next_double",
                                                    "next_raw")]  # fmt: skip


_capsule_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_capsule_pointer.restype = ctypes.c_void_p
_capsule_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
_NEXT_DOUBLE = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p)


def bitgen_table(rngs: list) -> np.ndarray:
    """The address of each generator's ``bitgen_t`` (from its bit generator's ``capsule``), for
    `reset_rows` to draw from with `next_double`: the generators must outlive the table (the env holds
    both)."""
    return np.array([_capsule_pointer(rng.bit_generator.capsule, b"BitGenerator") for rng in rngs],
                    dtype=np.uint64)  # fmt: skip


if config.DISABLE_JIT:

    def next_double(bitgen):  # type: ignore[no-untyped-def]
        """One ``Generator.random()`` double from the ``bitgen_t`` at ``bitgen`` (plain Python: ctypes)."""
        bg = _Bitgen.from_address(int(bitgen))
        return _NEXT_DOUBLE(bg.next_double)(bg.state)

else:

    @intrinsic
    def next_double(typingctx, bitgen):  # type: ignore[no-untyped-def]
        """One ``Generator.random()`` double: ``bitgen->next_double(bitgen->state)`` of the ``bitgen_t`` at
        address ``bitgen``, the call NumPy's ``Generator.random`` makes for each element
        (``random_standard_uniform_fill``): the same stream, the same bits (tests/test_load_draws.py)."""
        from llvmlite import ir

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            ptr = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.DoubleType(), [ptr])
            fields = builder.inttoptr(args[0], ptr.as_pointer())  # bitgen_t: five pointers
            state = builder.load(fields)
            callee = builder.bitcast(builder.load(builder.gep(fields, [ir.Constant(ir.IntType(32), 3)])),
                                     fnty.as_pointer())  # fmt: skip
            return builder.call(callee, [state])

        return types.float64(types.uint64), codegen


@njit(inline="always")
def write_observation(obs, i, measured, setpoint, error, error_change, pp, pn, spring, pressures,  # type: ignore[no-untyped-def]
                      observe_spring):  # fmt: skip
    """Observation row ``obs[i]``: the four columns, then the pressures and the spring if observed
    (float32)."""
    obs[i, 0] = measured
    obs[i, 1] = setpoint
    obs[i, 2] = error
    obs[i, 3] = error_change
    if pressures:
        obs[i, 4] = pp
        obs[i, 5] = pn
        if observe_spring:
            obs[i, 6] = spring
    elif observe_spring:
        obs[i, 4] = spring


def row_advance(i, a, z, c, pc, ks, vmax, deadband):  # type: ignore[no-untyped-def]
    """Step 1 of sub-env ``i`` with the checked, clipped action ``a``: the plant over one control period
    (dead band, voltage held) and the step count. Returns the voltage and the new step count (float)."""
    u = a * vmax
    if deadband > 0.0 and abs(u) <= deadband:
        u = 0.0
    plant_step(z, c, pc, i, u)
    k = ks[i, K] + 1
    ks[i, K] = k
    return u, float(k)


def row_due(i, kf, fs):  # type: ignore[no-untyped-def]
    """Whether a load change or a setpoint switch is due at step ``kf`` (then `row_events`)."""
    return (kf >= fs[i, CHANGE_STEP]) | (kf >= fs[i, NEXT_SWITCH])


def row_events(i, kf, z, c, pc, fs, ks, switch, levels):  # type: ignore[no-untyped-def]
    """Step 2 (the rare branch, where `row_due`): the load change and the setpoint switches due at
    step ``kf``."""
    if kf >= fs[i, CHANGE_STEP]:  # the load changes (eq. 12's k steps, as at t = 196 s)
        plant_load_change(z, c, pc, i, fs[i, SPRING], fs[i, SPRING_AFTER])
        fs[i, SPRING] = fs[i, SPRING_AFTER]
        fs[i, CHANGE_STEP] = math.inf
    if kf >= fs[i, NEXT_SWITCH]:  # past every switch reached (the table ends in inf)
        cursor = ks[i, CURSOR] + 1
        while kf >= switch[i, cursor + 1]:
            cursor += 1
        ks[i, CURSOR] = cursor
        fs[i, NEXT_SWITCH] = switch[i, cursor + 1]
        fs[i, SETPOINT] = levels[i, cursor]


def row_outputs(i, a, noise, z, c, pc, fs, obs, half, dt, error_scale, effort_weight, use_noise,  # type: ignore[no-untyped-def]
                terminate_invalid, pressures, observe_spring):  # fmt: skip
    """Step 3: measurement, error, error change, reward, pressures, end stops; the observation row
    ``obs[i]``. The env's constants come as arguments (read once per call of the kernel: the tables
    might alias as far as the compiler knows, so a constant read from ``prm`` in the loop is read again
    in every row). Returns ``(reward, terminated, pressure_valid, position, setpoint)``."""
    x = z[i, 0]
    xm = x + noise if use_noise else x
    measured = min(max(xm, -half), half)
    setpoint = fs[i, SETPOINT]
    error = setpoint - measured
    error_change = (error - fs[i, ERROR]) / dt
    fs[i, ERROR] = error
    terminated = (x >= half) | (x <= -half)
    reward = -abs(error) / error_scale - effort_weight * a * a
    pp, pn, valid = plant_observe(z, c, pc, i)
    if terminate_invalid:
        terminated = terminated | (not valid)
    write_observation(obs, i, measured, setpoint, error, error_change, pp, pn, fs[i, SPRING], pressures,
                      observe_spring)  # fmt: skip
    return reward, terminated, valid, x, setpoint


def vector_step(actions, pending, noise, z, c, pc, fs, ks, switch, levels, prm,  # type: ignore[no-untyped-def]
                obs, rewards, terminated, truncated, info, valid, ended):  # fmt: skip
    """The vector env's step over the batch; returns the number of episodes ended (their rows in ``ended``).

    ``actions`` (float32 or float64, shape ``(N,)``) are checked first: if one is NaN or infinite,
    nothing changes and the return value is ``-1 - i`` for the first such sub-env ``i``. Then the row
    steps as passes over the batch: the plant and the step count (`row_advance`), listing the sub-envs
    with an event due (`row_due`, into ``ended``, used as scratch); the events of the listed sub-envs
    (`row_events`: the rare branches out of the arithmetic passes); the outputs (`row_outputs`) and
    the episodes ended (rarely taken branches, cheaper than a branch-free count). Sub-envs with
    ``pending`` set (NEXT_STEP: their episode ended in the last step) are stepped too, harmlessly: the
    env resets them next (`reset_rows` overwrites their whole state and outputs); they are unmarked,
    and with ``prm[MARK_PENDING]`` the sub-envs ending now are marked.
    """
    n = actions.shape[0]
    finite = True
    for i in range(n):  # a reduction without branches; the first culprit is looked for only if needed
        finite = finite & (abs(actions[i]) < math.inf)
    if not finite:
        for i in range(n):
            if not math.isfinite(actions[i]):
                return -1 - i
    vmax, deadband, dt = prm[VMAX], prm[DEADBAND], prm[DT]
    max_steps = prm[MAX_STEPS]
    limit = max_steps > 0.0
    due = 0
    for i in range(n):
        a = min(max(float(actions[i]), -1.0), 1.0)
        u, kf = row_advance(i, a, z, c, pc, ks, vmax, deadband)
        info[INFO_VOLTAGE, i] = u
        truncated[i] = limit & (kf >= max_steps)
        if row_due(i, kf, fs):
            ended[due] = i
            due += 1
    for j in range(due):
        i = ended[j]
        row_events(i, float(ks[i, K]), z, c, pc, fs, ks, switch, levels)
    half, error_scale, effort_weight = prm[HALF], prm[ERROR_SCALE], prm[EFFORT_WEIGHT]
    use_noise = prm[NOISE] != 0.0
    terminate_invalid = prm[TERMINATE_INVALID] != 0.0
    pressures, observe_spring = prm[OBSERVE_PRESSURES] != 0.0, prm[OBSERVE_SPRING] != 0.0
    mark = prm[MARK_PENDING] != 0.0
    count = 0
    for i in range(n):
        a = min(max(float(actions[i]), -1.0), 1.0)
        nz = noise[i] if use_noise else 0.0
        r, te, ok, x, setpoint = row_outputs(i, a, nz, z, c, pc, fs, obs, half, dt, error_scale,
                                             effort_weight, use_noise, terminate_invalid, pressures,
                                             observe_spring)  # fmt: skip
        rewards[i] = r
        terminated[i] = te
        valid[i] = ok
        info[INFO_TIME, i] = float(ks[i, K]) * dt
        info[INFO_POSITION, i] = x
        info[INFO_SETPOINT, i] = setpoint
        info[INFO_SPRING, i] = fs[i, SPRING]
        if pending[i]:
            pending[i] = False
        elif te or truncated[i]:
            ended[count] = i
            count += 1
            if mark:
                pending[i] = True
    return count


def single_step(a, noise, fb, kb, obs):  # type: ignore[no-untyped-def]
    """The single env's step: the vector env's row steps for its one sub-env, the tables packed in
    two blocks.

    ``fb`` (float64, ``(1, R)``) holds ``z``, ``c``, ``pc``, ``fs``, ``prm``, ``switch`` and ``levels``
    one after the other (`single_blocks`), ``kb`` is ``ks``; ``obs`` the observation (1-D). Returns
    ``(ok, reward, terminated, voltage, pressure_valid, time, position, setpoint, spring)``; ``ok``
    False (nothing changed) if ``a`` is NaN or infinite. ``a`` outside [-1, 1] is clipped.
    """
    if not (a >= -1.0 and a <= 1.0):
        if not math.isfinite(a):
            return False, 0.0, False, 0.0, False, 0.0, 0.0, 0.0, 0.0
        a = 1.0 if a > 1.0 else -1.0
    o_c = N_STATE
    o_pc = o_c + N_COEF
    n_pc = int(fb[0, o_pc])
    o_fs = o_pc + 1 + n_pc
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    width = (fb.shape[1] - o_tab) // 2
    z = fb[:, 0:o_c]
    c = fb[:, o_c:o_pc]
    pc = fb[0, o_pc + 1 : o_fs]
    fs = fb[:, o_fs:o_prm]
    prm = fb[0, o_prm:o_tab]
    switch = fb[:, o_tab : o_tab + width]
    levels = fb[:, o_tab + width : o_tab + 2 * width]
    dt = prm[DT]
    u, kf = row_advance(0, a, z, c, pc, kb, prm[VMAX], prm[DEADBAND])
    if row_due(0, kf, fs):  # (no time limit here: gym.make's TimeLimit)
        row_events(0, kf, z, c, pc, fs, kb, switch, levels)
    r, te, ok, x, setpoint = row_outputs(
        0, a, noise, z, c, pc, fs, obs[np.newaxis, :], prm[HALF], dt, prm[ERROR_SCALE],
        prm[EFFORT_WEIGHT], prm[NOISE] != 0.0, prm[TERMINATE_INVALID] != 0.0, prm[OBSERVE_PRESSURES] != 0.0,
        prm[OBSERVE_SPRING] != 0.0,
    )  # fmt: skip
    return (True, r, te, u, ok, kf * dt, x, setpoint, fs[0, SPRING])


def load_constants(load: Any, default_spring: float) -> np.ndarray:
    """``ld`` of `reset_rows`: what `LoadContext.draw` needs besides its uniforms, and how many of them
    come before a possible change (``LD_DOUBLES``: 0 not randomised, 1 no change possible, else 2)."""
    ld = np.zeros(N_LD)
    lo, hi = load.train_range if load.split == "train" else load.test_range
    log = load.distribution == "log-uniform"
    p = float(load.change_probability)
    ld[LD_DOUBLES] = 0.0 if not load.randomize else (2.0 if p > 0.0 else 1.0)
    ld[LD_LO], ld[LD_HI] = (math.log(lo), math.log(hi)) if log else (lo, hi)
    ld[LD_LOG] = float(log)
    ld[LD_P] = p
    ld[LD_CT_LO], ld[LD_CT_HI] = load.change_time_range
    ld[LD_DEFAULT] = default_spring
    return ld


@njit(inline="always")
def load_draw(row, ld, sched_row):  # type: ignore[no-untyped-def]
    """`LoadContext.draw` from its uniforms ``row`` (``rng.uniform(lo, hi)`` is ``lo + (hi - lo) d``
    of one ``rng.random()``, bit for bit: tests/test_kernels.py): the schedule into ``sched_row``;
    returns how many uniforms it used (the setpoint draws follow)."""
    k0 = int(ld[LD_DOUBLES])
    if k0 == 0:
        sched_row[0] = ld[LD_DEFAULT]
        sched_row[1] = ld[LD_DEFAULT]
        sched_row[2] = math.inf
        return 0
    lo, hi = ld[LD_LO], ld[LD_HI]
    before = lo + (hi - lo) * row[0]
    if ld[LD_LOG] != 0.0:
        before = math.exp(before)
    sched_row[0] = before
    sched_row[1] = before
    sched_row[2] = math.inf
    if k0 == 2 and row[1] < ld[LD_P]:
        sched_row[2] = ld[LD_CT_LO] + (ld[LD_CT_HI] - ld[LD_CT_LO]) * row[2]
        after = lo + (hi - lo) * row[3]
        if ld[LD_LOG] != 0.0:
            after = math.exp(after)
        sched_row[1] = after
        return 4
    return k0


def reset_rows(rows, ld, sched, init, bitgens, draws, rs, times, steps, step_levels, segs, setpoint0, noise,  # type: ignore[no-untyped-def]
               z, c, pc, fs, ks, switch, levels, prm,
               obs, rewards, terminated, truncated, info, valid):  # fmt: skip
    """Start new episodes in sub-envs ``rows`` from their draws, and write their first outputs.

    Entry ``j`` belongs to sub-env ``rows[j]``: its spring schedule ``sched[j] = (before, after,
    change_time)`` (`LoadContext.draw`; with ``ld`` non-empty, `load_constants`, the kernel computes it
    from the uniforms at the start of ``draws[j]`` (`load_draw`) and writes it there), the plant's
    initial state ``init[j]``, the measurement noise
    ``noise[j]``, and its setpoint table: with ``draws`` (shape ``(m, 2 n_max)``), `RandomSteps`' draws
    and ``rs = (n_max, duration, min_hold, max_hold, low, high, min_step)`` (``times`` a scratch buffer
    of ``n_max + 1``); otherwise ``steps[segs[j, 0]:segs[j, 1]]`` and ``step_levels[...]`` (an empty
    segment: a profile evaluated by the env, starting at ``setpoint0[j]``). The outputs of row ``i`` are
    those of a reset: the first observation (error change 0), reward 0, no flags, the ``info`` at
    t = 0 (voltage 0). With ``bitgens`` non-empty (`bitgen_table`, an entry per sub-env) and ``ld``, the
    kernel draws ``draws[j]`` itself from sub-env ``i``'s bit generator, the calls the env would make
    (``rng.random(out=draws[j, :head])``, then two more if the load changes): the same stream.
    """
    width = switch.shape[1]
    half = prm[HALF]
    dt = prm[DT]
    random = draws.shape[0] > 0 and rs[0] > 0.0
    load = ld.shape[0] > 0
    draw_here = load and bitgens.shape[0] > 0
    k0 = int(ld[LD_DOUBLES]) if load else 0
    head = draws.shape[1] - (2 if k0 == 2 else 0)
    for j in range(rows.shape[0]):
        i = rows[j]
        if draw_here:
            bitgen = bitgens[i]
            for w in range(head):
                draws[j, w] = next_double(bitgen)
            if k0 == 2 and draws[j, 1] < ld[LD_P]:
                draws[j, head] = next_double(bitgen)
                draws[j, head + 1] = next_double(bitgen)
        used = load_draw(draws[j], ld, sched[j]) if load else 0
        before, after = sched[j, 0], sched[j, 1]
        plant_reset(z, c, pc, i, before, after, init[j])
        fs[i, SPRING] = before
        fs[i, SPRING_AFTER] = after
        fs[i, CHANGE_STEP] = change_step(before, after, sched[j, 2], dt)
        ks[i, K] = 0
        ks[i, CURSOR] = 0
        if random:
            length = random_steps_row(draws[j, used:], int(rs[0]), rs[1], rs[2], rs[3], rs[4], rs[5], rs[6],
                                      times, levels[i])  # fmt: skip
            for w in range(length):
                switch[i, w] = first_step(times[w], dt)
            last = levels[i, length - 1]
            for w in range(length, width):
                switch[i, w] = math.inf
                levels[i, w] = last
            fs[i, SETPOINT] = levels[i, 0]
        else:
            lo, hi = segs[j, 0], segs[j, 1]
            if hi == lo:
                for w in range(width):
                    switch[i, w] = math.inf
                    levels[i, w] = 0.0
                fs[i, SETPOINT] = setpoint0[j]
            else:
                length = hi - lo
                for w in range(length):
                    switch[i, w] = steps[lo + w]
                    levels[i, w] = step_levels[lo + w]
                last = step_levels[hi - 1]
                for w in range(length, width):
                    switch[i, w] = math.inf
                    levels[i, w] = last
                fs[i, SETPOINT] = step_levels[lo]
        fs[i, NEXT_SWITCH] = switch[i, 1]
        x = z[i, 0]
        xm = x + noise[j] if prm[NOISE] != 0.0 else x
        measured = half if xm > half else (-half if xm < -half else xm)
        setpoint = fs[i, SETPOINT]
        error = setpoint - measured
        fs[i, ERROR] = error
        pp, pn, ok = plant_observe(z, c, pc, i)
        write_observation(obs, i, measured, setpoint, error, 0.0, pp, pn, fs[i, SPRING],
                          prm[OBSERVE_PRESSURES] != 0.0, prm[OBSERVE_SPRING] != 0.0)  # fmt: skip
        rewards[i] = 0.0
        terminated[i] = False
        truncated[i] = False
        valid[i] = ok
        info[INFO_TIME, i] = 0.0
        info[INFO_POSITION, i] = x
        info[INFO_SETPOINT, i] = setpoint
        info[INFO_VOLTAGE, i] = 0.0
        info[INFO_SPRING, i] = fs[i, SPRING]


def single_blocks(n_state: int, n_coef: int, pc: np.ndarray, prm: np.ndarray, width: int) -> tuple:
    """The float block ``fb`` (one row) of `single_step` and the views of its tables (z, c, pc, fs, prm,
    switch, levels): ``fb[0, N_STATE + N_COEF]`` holds ``len(pc)``, so the kernel finds the rest."""
    o_pc = n_state + n_coef
    o_fs = o_pc + 1 + len(pc)
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    fb = np.zeros((1, o_tab + 2 * width))
    fb[0, o_pc] = len(pc)
    fb[0, o_pc + 1 : o_fs] = pc
    fb[0, o_prm:o_tab] = prm
    fb[0, o_tab : o_tab + width] = math.inf
    return fb, block_views(fb, n_state, n_coef)


def block_views(fb: np.ndarray, n_state: int, n_coef: int) -> tuple:
    """The table views of a `single_blocks` block (each a one-row table, C-contiguous as the vector
    env's tables are, so both envs share one compiled `reset_rows`)."""
    o_c = n_state
    o_pc = o_c + n_coef
    o_fs = o_pc + 1 + int(fb[0, o_pc])
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    width = (fb.shape[1] - o_tab) // 2
    return (fb[:, 0:o_c], fb[:, o_c:o_pc], fb[0, o_pc + 1 : o_fs], fb[:, o_fs:o_prm], fb[0, o_prm:o_tab],
            fb[:, o_tab : o_tab + width], fb[:, o_tab + width : o_tab + 2 * width])  # fmt: skip
