"""The env's step and reset, one source for the single env and the vector env (templates of `env_kernels`).

These functions are templates: they call the plant through the names ``plant_step``, ``plant_observe``,
``plant_load_change`` and ``plant_reset``, which `pneumatic_gym.kernels.env_kernels` binds to a plant's
functions before it compiles them (so they are not compiled here, and cannot be called from this
module). The tables are field-major (`pneumatic_gym.kernels`): row ``r`` of a table holds field ``r``
of every sub-env, contiguous over the sub-envs, the row stride padded (`kernels.table_stride`; the
single env's tables are columns of one block, ``S = 1``):

* ``z`` (plant state, row 0 the position), ``c`` (plant coefficients), ``pc`` (plant constants):
  the plant's (`pneumatic_gym.kernels`);
* ``fs`` float rows `SETPOINT`, `ERROR` (the last error, for the error change), `SPRING` (in force),
  `SPRING_AFTER`, `CHANGE_STEP` (the first sample of the spring after; inf if none), `NEXT_SWITCH` (the
  step of the next setpoint switch);
* ``ks`` int rows `K` (steps into the episode), `CURSOR` (the setpoint segment);
* ``switch``, ``levels``: the setpoint table, shape ``(N, W)``, **a row per sub-env** (only the event
  and reset paths read it, and a reset writes a whole row: field-major, it wrote W cache lines far
  apart, and resets took twice as long): switch steps then inf, levels then the last level repeated
  (a profile that is not piecewise constant has an all-inf table; its setpoint is written into ``fs``
  by the env before each step);
* ``prm``: the env's constants (`HALF` ... `OBSERVE_SPRING`), from ``EnvConfig`` (`env_constants`);
* the vector step's scratch: ``scratch`` (float rows `S_MEASURED`, `S_ERROR_CHANGE`) and
  ``flags`` (uint8, one per sub-env: `DUE`, `ENDS`).

Outputs of a step, per sub-env: the observation row (float32; the kernels write it through the flat
view of the observation array, `write_observation`), reward, terminated, truncated, the pressure
validity and the valve voltage (into a row the env owns: it is known only here). The rest of the
``info`` values (time, position, setpoint, spring) are not written per step: they are in the tables
after the step. The vector env's lazy ``info`` gets them either from `info_rows` (read out in Python
when first read, or before a reset or a setpoint profile changes the tables) or from `vector_step`
itself, given a block ``info`` of shape ``(N_INFO, >= N)`` and ``store``: for a mapping still held
and unread when the env steps on (`STORE_PREV`), its main pass stores the values the tables hold on
entry, the last step's ``info``, into rows `INFO_TIME` ... `INFO_SPRING` before it changes them; when
the last mapping was read (`STORE_EAGER`), it stores this step's values after the step, for the
mapping the step returns (`STORE_NONE`, or a block ``(N_INFO, 0)``: nothing). The operations and
their order are those of the NumPy envs these kernels replaced (tests/test_reference_trajectories.py).
"""

from __future__ import annotations

import ctypes
import math
from typing import Any

import numpy as np
from numba import config, njit, types
from numba.extending import intrinsic

from pneumatic_gym.kernels.references import change_step, first_step, random_steps_row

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
# entries of the load-draw constants ``ld`` of `reset_rows` (`load_constants`)
LD_DOUBLES, LD_LO, LD_HI, LD_LOG, LD_P, LD_CT_LO, LD_CT_HI, LD_DEFAULT = range(8)
N_LD = 8
# rows of the vector step's scratch table: the observation's columns that are in no other table and
# cannot be recomputed (the pressures can: `plant_observe` reads the state alone)
S_MEASURED, S_ERROR_CHANGE = range(2)
N_SCRATCH = 2
# bits of the vector step's flags: an event due (load change or setpoint switch); an episode that ends,
# or a pending row (NEXT_STEP autoreset) to unmark
DUE, ENDS = 1, 2
# rows of the block `vector_step` fills with ``info`` values (`STORE_PREV`, `STORE_EAGER`); the order of
# `info_rows`
INFO_TIME, INFO_POSITION, INFO_SETPOINT, INFO_VOLTAGE, INFO_SPRING = range(5)
N_INFO = 5
# what `vector_step` stores into its block ``info``: nothing; the values the tables hold on entry (the last
# step's ``info``, for a mapping held unread); this step's values after the step (for a reader's next
# mapping)
STORE_NONE, STORE_PREV, STORE_EAGER = range(3)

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
def write_observation(obs, base, measured, setpoint, error, error_change, pp, pn, spring, pressures,  # type: ignore[no-untyped-def]
                      observe_spring):  # fmt: skip
    """One observation row into ``obs[base:]`` of the flat (1-D) observation array: the four columns,
    then the pressures and the spring if observed (float32). (Flat, not ``obs[i, j]``: with a 2-D
    array's run-time row stride LLVM cannot prove two sub-envs' rows apart and does not vectorise.)"""
    obs[base] = measured
    obs[base + 1] = setpoint
    obs[base + 2] = error
    obs[base + 3] = error_change
    if pressures:
        obs[base + 4] = pp
        obs[base + 5] = pn
        if observe_spring:
            obs[base + 6] = spring
    elif observe_spring:
        obs[base + 4] = spring


def row_advance(i, a, z, c, pc, ks, vmax, deadband):  # type: ignore[no-untyped-def]
    """Step 1 of sub-env ``i`` with the checked, clipped action ``a``: the plant over one control period
    (dead band, voltage held) and the step count. Returns the voltage and the new step count (float).
    (Branch-free: it is the body of the vectorised loop of `vector_step`.)"""
    u = a * vmax
    u = 0.0 if (deadband > 0.0) & (abs(u) <= deadband) else u
    plant_step(z, c, pc, i, u)
    k = ks[K, i] + 1
    ks[K, i] = k
    return u, float(k)


def row_due(i, kf, fs):  # type: ignore[no-untyped-def]
    """Whether a load change or a setpoint switch is due at step ``kf`` (then `row_events`)."""
    return (kf >= fs[CHANGE_STEP, i]) | (kf >= fs[NEXT_SWITCH, i])


def row_events(i, kf, z, c, pc, fs, ks, switch, levels):  # type: ignore[no-untyped-def]
    """Step 2 (the rare branch, where `row_due`): the load change and the setpoint switches due at
    step ``kf``."""
    if kf >= fs[CHANGE_STEP, i]:  # the load changes (eq. 12's k steps, as at t = 196 s)
        plant_load_change(z, c, pc, i, fs[SPRING, i], fs[SPRING_AFTER, i])
        fs[SPRING, i] = fs[SPRING_AFTER, i]
        fs[CHANGE_STEP, i] = math.inf
    if kf >= fs[NEXT_SWITCH, i]:  # past every switch reached (the table ends in inf)
        cursor = ks[CURSOR, i] + 1
        while kf >= switch[i, cursor + 1]:
            cursor += 1
        ks[CURSOR, i] = cursor
        fs[NEXT_SWITCH, i] = switch[i, cursor + 1]
        fs[SETPOINT, i] = levels[i, cursor]


def row_measure(i, a, noise, z, c, pc, fs, half, dt, error_scale, effort_weight, use_noise,  # type: ignore[no-untyped-def]
                terminate_invalid):  # fmt: skip
    """Step 3's arithmetic: measurement, error, error change (from ``fs[ERROR, i]``), reward, pressures,
    end stops, from the state as it is; writes nothing (branch-free: `vector_step` vectorises it).
    Returns ``(measured, setpoint, error, error_change, reward, terminated, pp, pn, valid, x)``."""
    x = z[0, i]
    xm = x + noise if use_noise else x
    measured = min(max(xm, -half), half)
    setpoint = fs[SETPOINT, i]
    error = setpoint - measured
    error_change = (error - fs[ERROR, i]) / dt
    terminated = (x >= half) | (x <= -half)
    reward = -abs(error) / error_scale - effort_weight * a * a
    pp, pn, valid = plant_observe(z, c, pc, i)
    terminated = terminated | (terminate_invalid & (not valid))
    return measured, setpoint, error, error_change, reward, terminated, pp, pn, valid, x


def row_outputs(i, a, noise, z, c, pc, fs, obs, base, half, dt, error_scale, effort_weight, use_noise,  # type: ignore[no-untyped-def]
                terminate_invalid, pressures, observe_spring):  # fmt: skip
    """Step 3 of one sub-env (`row_measure`): the error kept for the next error change and the
    observation row into ``obs[base:]`` (flat). The env's constants come as arguments (read once per
    call of the kernel). Returns ``(reward, terminated, pressure_valid, position, setpoint)``."""
    measured, setpoint, error, error_change, reward, terminated, pp, pn, valid, x = row_measure(
        i, a, noise, z, c, pc, fs, half, dt, error_scale, effort_weight, use_noise, terminate_invalid
    )
    fs[ERROR, i] = error
    write_observation(obs, base, measured, setpoint, error, error_change, pp, pn, fs[SPRING, i], pressures,
                      observe_spring)  # fmt: skip
    return reward, terminated, valid, x, setpoint


def main_pass(n, store, actions, pending, noise, z, c, pc, fs, ks, rewards, terminated, truncated,  # type: ignore[no-untyped-def]
              voltage, valid, flags, scratch, info, vmax, deadband, dt, max_steps, limit, half, error_scale,
              effort_weight, use_noise, terminate_invalid):  # fmt: skip
    """Pass 1 of `vector_step` over sub-envs ``0 .. n-1`` (branch-free: LLVM vectorises it); returns
    the OR of the ``flags``. ``store`` is a constant at each call (inlined, each copy has its own loop):
    with `STORE_PREV`, first the ``info`` values of the step before, as the tables hold them on entry,
    into ``info``'s rows `INFO_TIME` ... `INFO_SPRING` (the time ``float(k) * dt``, as the step computed
    it); with `STORE_EAGER`, this step's values after the plant step (time, position, setpoint, voltage,
    spring: what `info_rows` would read out were there no event; pass 3 rewrites the rows with one)."""
    flagged = np.uint8(0)
    for i in range(n):
        if store == STORE_PREV:
            info[INFO_TIME, i] = float(ks[K, i]) * dt
            info[INFO_POSITION, i] = z[0, i]
            info[INFO_SETPOINT, i] = fs[SETPOINT, i]
            info[INFO_VOLTAGE, i] = voltage[i]
            info[INFO_SPRING, i] = fs[SPRING, i]
        a = min(max(float(actions[i]), -1.0), 1.0)
        u, kf = row_advance(i, a, z, c, pc, ks, vmax, deadband)
        tr = limit & (kf >= max_steps)
        due = row_due(i, kf, fs)
        last = fs[ERROR, i]
        # (the noise read whatever use_noise: a load under a mask of zeros faulted, on every call, where
        # the array's pages had never been touched (the env's zeros from calloc): half the kernel's time)
        measured, setpoint, error, error_change, r, te, _, _, ok, x = row_measure(
            i, a, noise[i], z, c, pc, fs, half, dt, error_scale, effort_weight, use_noise, terminate_invalid
        )
        fs[ERROR, i] = last if due else error
        scratch[S_MEASURED, i] = measured
        scratch[S_ERROR_CHANGE, i] = error_change
        rewards[i] = r
        terminated[i] = te
        truncated[i] = tr
        valid[i] = ok
        voltage[i] = u
        if store == STORE_EAGER:
            info[INFO_TIME, i] = kf * dt
            info[INFO_POSITION, i] = x
            info[INFO_SETPOINT, i] = setpoint
            info[INFO_VOLTAGE, i] = u
            info[INFO_SPRING, i] = fs[SPRING, i]
        f = np.uint8(due) | (np.uint8(te | tr | pending[i]) << np.uint8(1))
        flags[i] = f
        flagged |= f
    return flagged


def vector_step(actions, pending, noise, z, c, pc, fs, ks, switch, levels, prm,  # type: ignore[no-untyped-def]
                obs, rewards, terminated, truncated, voltage, valid, ended, flags, scratch, store,
                info):  # fmt: skip
    """The vector env's step over the batch; returns the number of episodes ended (their rows in ``ended``).

    ``actions`` (float32 or float64, shape ``(N,)``) are checked first: if one is NaN or infinite,
    nothing changes and the return value is ``-1 - i`` for the first such sub-env ``i``. ``noise``
    (``(N,)``, read whether or not the env has sensor noise) is this step's measurement noise;
    ``flags`` has ``N`` rounded up to a multiple of 8 entries, those past ``N`` zero. Then, in passes
    over the batch:

    1. the main pass (`main_pass`), branch-free so that LLVM vectorises it (no array argument overlaps
       another: `pneumatic_gym.kernels`): action clip, plant and step count (`row_advance`), time limit, the
       event test (`row_due`), the outputs from the state after the plant step (`row_measure`: reward,
       flags, validity, the valve voltage, and the measurement and error change into ``scratch``), and per
       sub-env ``flags`` (`DUE`; `ENDS`: terminated, truncated or pending), OR-reduced. For a sub-env
       with an event due the last error is kept (a select): its outputs are made again in pass 3.
       If ``info`` has at least ``N`` columns, per ``store``: with `STORE_PREV`, first, per sub-env, the
       ``info`` values of the step before as the tables hold them (time ``float(k) * dt``, position,
       setpoint, the ``voltage`` row, spring; a NEXT_STEP pending row holds its reset's) into its rows
       `INFO_TIME` ... `INFO_SPRING`; with `STORE_EAGER`, at the end, this step's (time, the position
       after the plant step, setpoint, voltage, spring; pass 3 rewrites position, setpoint and spring of
       a row with an event due, and the env those of the rows it resets); with `STORE_NONE`, or fewer
       columns, nothing (each a copy of the loop of its own: `main_pass`);
    2. the observation rows from ``scratch``, ``fs`` and the plant's pressures (`write_observation`,
       through the flat view: in the main pass its stores kept LLVM from vectorising);
    3. only if a flag is set anywhere, the flagged sub-envs in order (``flags`` scanned eight at a
       time), scalar: the events due
       (`row_events`) and then the outputs again from the updated state (`row_outputs`), the same
       order of operations as one sub-env's step (plant and count, events, outputs); then the episode
       ends. Sub-envs with ``pending`` set (NEXT_STEP: their episode ended in the last step) are
       stepped too, harmlessly: the env resets them next (`reset_rows` overwrites their whole state
       and outputs); they are unmarked, and with ``prm[MARK_PENDING]`` the sub-envs ending now are
       marked.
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
    half, error_scale, effort_weight = prm[HALF], prm[ERROR_SCALE], prm[EFFORT_WEIGHT]
    use_noise = prm[NOISE] != 0.0
    terminate_invalid = prm[TERMINATE_INVALID] != 0.0
    pressures, observe_spring = prm[OBSERVE_PRESSURES] != 0.0, prm[OBSERVE_SPRING] != 0.0
    mark = prm[MARK_PENDING] != 0.0
    # 1. the main pass, in three copies (``store`` a constant in each: LLVM unswitched a loop-invariant
    # test only partly and if-converted the stores into masked ones, which a target without them would
    # not vectorise)
    if info.shape[1] < n:
        store = STORE_NONE
    if store == STORE_PREV:
        flagged = main_pass(n, STORE_PREV, actions, pending, noise, z, c, pc, fs, ks, rewards, terminated,
                            truncated, voltage, valid, flags, scratch, info, vmax, deadband, dt,
                            max_steps, limit, half, error_scale, effort_weight, use_noise,
                            terminate_invalid)  # fmt: skip
    elif store == STORE_EAGER:
        flagged = main_pass(n, STORE_EAGER, actions, pending, noise, z, c, pc, fs, ks, rewards, terminated,
                            truncated, voltage, valid, flags, scratch, info, vmax, deadband, dt,
                            max_steps, limit, half, error_scale, effort_weight, use_noise,
                            terminate_invalid)  # fmt: skip
    else:
        flagged = main_pass(n, STORE_NONE, actions, pending, noise, z, c, pc, fs, ks, rewards, terminated,
                            truncated, voltage, valid, flags, scratch, info, vmax, deadband, dt,
                            max_steps, limit, half, error_scale, effort_weight, use_noise,
                            terminate_invalid)  # fmt: skip
    eager = store == STORE_EAGER
    # 2. the observation rows. The error from fs: that of a row with an event due is the last one, but
    # pass 3 writes its row again; the pressures again from the state, as the main pass had them
    flat = obs.reshape(-1)
    d = obs.shape[1]
    if d == 4:  # the default observation: a loop of its own, the row length a constant
        for i in range(n):
            write_observation(flat, 4 * i, scratch[S_MEASURED, i], fs[SETPOINT, i], fs[ERROR, i],
                              scratch[S_ERROR_CHANGE, i], 0.0, 0.0, 0.0, False, False)  # fmt: skip
    else:
        for i in range(n):
            pp, pn, _ = plant_observe(z, c, pc, i)
            write_observation(flat, d * i, scratch[S_MEASURED, i], fs[SETPOINT, i], fs[ERROR, i],
                              scratch[S_ERROR_CHANGE, i], pp, pn, fs[SPRING, i], pressures,
                              observe_spring)  # fmt: skip
    if flagged == 0:
        return 0
    count = 0
    words = flags.view(np.uint64)  # 3. the flagged rows, scalar; eight flags at a time: most are zero
    for w in range(words.shape[0]):
        if words[w] == 0:
            continue
        for i in range(8 * w, min(8 * w + 8, n)):
            f = flags[i]
            if f == 0:
                continue
            if f & DUE:
                row_events(i, float(ks[K, i]), z, c, pc, fs, ks, switch, levels)
                if eager:  # (the values the events changed)
                    info[INFO_POSITION, i] = z[0, i]
                    info[INFO_SETPOINT, i] = fs[SETPOINT, i]
                    info[INFO_SPRING, i] = fs[SPRING, i]
                a = min(max(float(actions[i]), -1.0), 1.0)
                r, te, ok, _, _ = row_outputs(
                    i, a, noise[i], z, c, pc, fs, flat, d * i, half, dt, error_scale, effort_weight,
                    use_noise, terminate_invalid, pressures, observe_spring,
                )  # fmt: skip
                rewards[i] = r
                terminated[i] = te
                valid[i] = ok
            if pending[i]:
                pending[i] = False
            elif terminated[i] or truncated[i]:
                ended[count] = i
                count += 1
                if mark:
                    pending[i] = True
    return count


def single_step(a, noise, fb, kb, obs):  # type: ignore[no-untyped-def]
    """The single env's step: the vector env's row steps for its one sub-env, the tables packed in
    two blocks.

    ``fb`` (float64, ``(R, 1)``: a column block) holds ``z``, ``c``, ``pc``, ``fs``, ``prm``, ``switch``
    and ``levels`` one after the other (`single_blocks`; the setpoint table's row as a column, its
    transpose the ``(1, W)`` table), ``kb`` is ``ks``; ``obs`` the observation
    (1-D). Returns ``(ok, reward, terminated, voltage, pressure_valid, time, position, setpoint,
    spring)``; ``ok`` False (nothing changed) if ``a`` is NaN or infinite. ``a`` outside [-1, 1] is
    clipped.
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
    dt = prm[DT]
    u, kf = row_advance(0, a, z, c, pc, kb, prm[VMAX], prm[DEADBAND])
    if row_due(0, kf, fs):  # (no time limit here: gym.make's TimeLimit)
        switch = fb[o_tab : o_tab + width].T  # the setpoint table's one row (1, W)
        levels = fb[o_tab + width : o_tab + 2 * width].T
        row_events(0, kf, z, c, pc, fs, kb, switch, levels)
    r, te, ok, x, setpoint = row_outputs(
        0, a, noise, z, c, pc, fs, obs, 0, prm[HALF], dt, prm[ERROR_SCALE],
        prm[EFFORT_WEIGHT], prm[NOISE] != 0.0, prm[TERMINATE_INVALID] != 0.0, prm[OBSERVE_PRESSURES] != 0.0,
        prm[OBSERVE_SPRING] != 0.0,
    )  # fmt: skip
    return (True, r, te, u, ok, kf * dt, x, setpoint, fs[SPRING, 0])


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
               obs, rewards, terminated, truncated, voltage, valid):  # fmt: skip
    """Start new episodes in sub-envs ``rows`` from their draws, and write their first outputs.

    Entry ``j`` belongs to sub-env ``rows[j]``: its spring schedule ``sched[j] = (before, after,
    change_time)`` (`LoadContext.draw`; with ``ld`` non-empty, `load_constants`, the kernel computes it
    from the uniforms at the start of ``draws[j]`` (`load_draw`) and writes it there), the plant's
    initial state ``init[j]``, the measurement noise
    ``noise[j]``, and its setpoint table: with ``draws`` (shape ``(m, 2 n_max)``), `RandomSteps`' draws
    and ``rs = (n_max, duration, min_hold, max_hold, low, high, min_step)`` (``times`` a scratch buffer
    of ``n_max + 1``); otherwise ``steps[segs[j, 0]:segs[j, 1]]`` and ``step_levels[...]`` (an empty
    segment: a profile evaluated by the env, starting at ``setpoint0[j]``). The outputs of row ``i`` are
    those of a reset: the first observation (error change 0), reward 0, no flags, voltage 0 (the rest
    of the ``info`` at t = 0 is in the tables: `info_rows`). With ``bitgens`` non-empty
    (`bitgen_table`, an entry per sub-env) and ``ld``, the kernel draws ``draws[j]`` itself from
    sub-env ``i``'s bit generator, the calls the env would make (``rng.random(out=draws[j, :head])``,
    then two more if the load changes): the same stream.
    """
    width = switch.shape[1]
    half = prm[HALF]
    dt = prm[DT]
    random = draws.shape[0] > 0 and rs[0] > 0.0
    load = ld.shape[0] > 0
    draw_here = load and bitgens.shape[0] > 0
    k0 = int(ld[LD_DOUBLES]) if load else 0
    head = draws.shape[1] - (2 if k0 == 2 else 0)
    flat = obs.reshape(-1)
    d = obs.shape[1]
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
        fs[SPRING, i] = before
        fs[SPRING_AFTER, i] = after
        fs[CHANGE_STEP, i] = change_step(before, after, sched[j, 2], dt)
        ks[K, i] = 0
        ks[CURSOR, i] = 0
        if random:
            length = random_steps_row(draws[j, used:], int(rs[0]), rs[1], rs[2], rs[3], rs[4], rs[5], rs[6],
                                      times, levels[i])  # fmt: skip
            for w in range(length):
                switch[i, w] = first_step(times[w], dt)
            last = levels[i, length - 1]
            for w in range(length, width):
                switch[i, w] = math.inf
                levels[i, w] = last
            fs[SETPOINT, i] = levels[i, 0]
        else:
            lo, hi = segs[j, 0], segs[j, 1]
            if hi == lo:
                for w in range(width):
                    switch[i, w] = math.inf
                    levels[i, w] = 0.0
                fs[SETPOINT, i] = setpoint0[j]
            else:
                length = hi - lo
                for w in range(length):
                    switch[i, w] = steps[lo + w]
                    levels[i, w] = step_levels[lo + w]
                last = step_levels[hi - 1]
                for w in range(length, width):
                    switch[i, w] = math.inf
                    levels[i, w] = last
                fs[SETPOINT, i] = step_levels[lo]
        fs[NEXT_SWITCH, i] = switch[i, 1]
        x = z[0, i]
        xm = x + noise[j] if prm[NOISE] != 0.0 else x
        measured = half if xm > half else (-half if xm < -half else xm)
        setpoint = fs[SETPOINT, i]
        error = setpoint - measured
        fs[ERROR, i] = error
        pp, pn, ok = plant_observe(z, c, pc, i)
        write_observation(flat, d * i, measured, setpoint, error, 0.0, pp, pn, fs[SPRING, i],
                          prm[OBSERVE_PRESSURES] != 0.0, prm[OBSERVE_SPRING] != 0.0)  # fmt: skip
        rewards[i] = 0.0
        terminated[i] = False
        truncated[i] = False
        valid[i] = ok
        voltage[i] = 0.0


def _info_values(z: np.ndarray, fs: np.ndarray, ks: np.ndarray, voltage: np.ndarray, prm: np.ndarray,
                 index: slice | np.ndarray) -> tuple:
    """The float ``info`` values of sub-envs ``index`` read from the tables, in the order of the
    ``INFO_*`` rows (the time a new array, the others views for a slice and copies for row numbers)."""
    return (ks[K, index].astype(np.float64) * prm[DT], z[0, index], fs[SETPOINT, index], voltage[index],
            fs[SPRING, index])  # fmt: skip


def info_rows(z: np.ndarray, fs: np.ndarray, ks: np.ndarray, voltage: np.ndarray, prm: np.ndarray,
              n: int) -> tuple:
    """The float ``info`` values of the last step or reset of sub-envs ``0 .. n-1``, read from the
    tables (fresh arrays, shape ``(n,)``): time, position, setpoint, voltage, spring constant. The
    numbers the step computed: the time is ``float(k) * dt`` as the kernels compute it (``k`` int64
    converted to float64, then one multiplication), the position the plant state's row 0 (`row_measure`
    measures it there after the step), setpoint and spring the ``fs`` rows after the step's events;
    ``voltage`` is the row `vector_step` and `reset_rows` write. (Field-major: each is a contiguous
    row, copied.)"""
    time, *rest = _info_values(z, fs, ks, voltage, prm, slice(0, n))
    return (time, *(row.copy() for row in rest))


def info_columns(z: np.ndarray, fs: np.ndarray, ks: np.ndarray, voltage: np.ndarray, prm: np.ndarray,
                 rows: np.ndarray, block: np.ndarray) -> None:
    """Columns ``rows`` of a `vector_step` ``info`` block set to what `info_rows` reads out of the
    tables now (the same read-out): for the rows reset after an eager step (`STORE_EAGER`)."""
    for row, values in enumerate(_info_values(z, fs, ks, voltage, prm, rows)):
        block[row, rows] = values


def single_blocks(n_state: int, n_coef: int, pc: np.ndarray, prm: np.ndarray, width: int) -> tuple:
    """The float block ``fb`` (one column) of `single_step` and the views of its tables (z, c, pc, fs,
    prm, switch, levels): ``fb[N_STATE + N_COEF, 0]`` holds ``len(pc)``, so the kernel finds the rest."""
    o_pc = n_state + n_coef
    o_fs = o_pc + 1 + len(pc)
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    fb = np.zeros((o_tab + 2 * width, 1))
    fb[o_pc, 0] = len(pc)
    fb[o_pc + 1 : o_fs, 0] = pc
    fb[o_prm:o_tab, 0] = prm
    fb[o_tab : o_tab + width, 0] = math.inf
    return fb, block_views(fb, n_state, n_coef)


def block_views(fb: np.ndarray, n_state: int, n_coef: int) -> tuple:
    """The table views of a `single_blocks` block: field-major tables of one sub-env (``(rows, 1)``
    slices of the column; ``pc``, ``prm`` 1-D; the setpoint tables ``(1, W)``, the transposes of their
    slices), all C-contiguous as the vector env's tables are, so that both envs share one compiled
    `reset_rows`."""
    o_c = n_state
    o_pc = o_c + n_coef
    o_fs = o_pc + 1 + int(fb[o_pc, 0])
    o_prm = o_fs + N_FLOAT
    o_tab = o_prm + N_PRM
    width = (fb.shape[0] - o_tab) // 2
    return (fb[0:o_c], fb[o_c:o_pc], fb[o_pc + 1 : o_fs, 0], fb[o_fs:o_prm], fb[o_prm:o_tab, 0],
            fb[o_tab : o_tab + width].T, fb[o_tab + width : o_tab + 2 * width].T)  # fmt: skip
