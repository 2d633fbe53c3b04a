"""`PneumaticPositionVectorEnv`: N independent cylinders stepped as one batch.

Same physics and bookkeeping as the single env (the compiled kernels of `pneumatic_gym.kernels.env`: the
single env steps the same per-sub-env row), same episode draws (`core.draw_episode`, or for autoresets
the same calls of `LoadContext.draw` and `RandomSteps`' one draw); sub-environment ``i`` has its own
generator, seeded with ``seed + i`` as Gymnasium's ``SyncVectorEnv`` seeds its sub-envs, so a native
vector env and ``gym.make_vec(..., vectorization_mode="sync")`` give the same trajectories, bit for bit.
It handles the time limit and autoreset itself (``AutoresetMode.NEXT_STEP``: the step after an episode
ends returns the reset observation, reward 0; or ``SAME_STEP``).

A step is one compiled call over the batch (`kernels.env.vector_step`: action check and clip, plant,
load changes, setpoint switches, time limits, measurement, reward, pressure validity, observation and
the valve voltage), plus, for the sub-envs due for an autoreset, their draws from their own generators
in Python and one compiled call for the rest of their reset (`kernels.env.reset_rows`). docs/performance.md
has the figures.

``info`` is a `LazyInfo`: a dict with all of today's keys from the start, whose arrays of time,
position, setpoint, voltage and spring constant stay in the env's tables until they are needed:

* read (any value, through any path) while the env has not stepped on: read out of the tables in
  Python (`kernels.env.info_rows`, fresh arrays);
* still held, unread, when the env steps on (the ordinary ``obs, r, te, tr, info = env.step(a)``
  loop: the variable holds the last mapping during the next call): the next step's kernel stores the
  values the tables hold on entry, the last step's, into a fresh block before it changes them
  (`kernels.env.vector_step`'s ``info``), and the mapping's arrays become that block's rows, when
  read. What this costs is what writing the ``info`` rows every step cost before (5 stores a
  sub-env); a gather in Python here made such loops 35 % slower (docs/performance.md);
* still held, unread, when the tables change before the kernel (a `reset`, or a setpoint profile
  evaluated in Python before the step: `_generic_setpoints`): read out in Python there, first;
* held by nobody (its reference count, `_last_info_store`): dropped unread, at no cost beyond its making.

A loop that reads its ``info`` every step would pay the Python read-out every step; so when the last
mapping was read (by an access, not filled by a kernel's store) before the env steps on, the step
predicts that its own will be read too: its kernel stores this step's values after the step into a
fresh block (``STORE_EAGER``; its rare pass rewrites the columns of rows with an event), the env sets
the columns of the rows it resets after the kernel (NEXT_STEP's pending rows, SAME_STEP's ended ones,
whose ``final_info`` is copied from the block first) to their reset values, and the mapping returned
is made holding the block's rows (views over the first ``num_envs`` columns; marked read when first
read, so that the next step knows). With a
setpoint profile evaluated in Python (`_generic_setpoints`) the mapping is read out as above. The three
are exclusive: last read, this step's stored after the step; last held unread, the last one's stored
on entry; last dropped (or held, its values already in a block), nothing.

Arrays handed out never change afterwards: each read-out or block is fresh, and nothing writes it
again once the step has returned it.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium.spaces import Box
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pneumatic_gym.envs.core import (
    EnvConfig,
    check_observed_spring,
    check_options,
    draw_episode,
    exact_motion,
    first_step_at,
    state_convention,
)
from pneumatic_gym.kernels import HoldsKernels, env_kernels, table_stride
from pneumatic_gym.kernels import env as ke
from pneumatic_gym.kernels.linear import LINEAR
from pneumatic_gym.plants.linear import PlantParams, paper_state_from_motion
from pneumatic_gym.references import RandomSteps, _Deterministic
from pneumatic_gym.validation import check_real_dtype


def _reference_counts(arrays: tuple[np.ndarray, ...]) -> list[int]:
    return [sys.getrefcount(a) for a in arrays]


_UNHELD = _reference_counts((np.empty(0),))[0]
"""What `_reference_counts` gives for an array that nothing but its tuple holds (measured, not assumed:
the count of the same code differs between Python versions)."""

INFO_KEYS = ("time", "position", "setpoint", "voltage", "spring_constant", "pressure_valid")
"""The ``info`` keys of every step and reset (each with its ``_key`` mask)."""

_STORE_NONE, _STORE_PREV, _STORE_EAGER = ke.STORE_NONE, ke.STORE_PREV, ke.STORE_EAGER  # (read by every step)

_LAZY_KEYS = INFO_KEYS[:5]  # in the order of kernels.env.info_rows; pressure_valid is written by the kernel


class _Pending:
    """The stored value of a `LazyInfo` key not yet read out (seen only through ``dict``'s own methods
    called on the mapping, e.g. ``dict.__getitem__(info, key)``)."""

    def __repr__(self) -> str:
        return "<not yet read out>"


_PENDING = _Pending()

_FILLED = object()
"""`LazyInfo._tables` of a mapping made holding its values (a step's eager block) and not yet read."""


class LazyInfo(dict):  # type: ignore[type-arg]
    """The vector env's ``info``: a ``dict`` whose float arrays are read out of the env's tables on first use.

    Every key is in the dict from the start (``len``, ``in``, ``keys()`` need no values). The first
    access to any value, through any path (``[]``, ``get``, ``items``, ``values``, ``copy``, ``pop``,
    ``setdefault``, ``==``, ``repr``, pickling and copying, and the copies that iterate:
    ``dict(info)``, ``info.copy()``, ``{**info}``, ``d.update(info)``, ``f(**info)``, ``|``), reads
    all of them out (`materialise`); if the mapping is still held unread when the env steps on, the
    step kernel stores them (see the module docstring). Overriding ``__iter__`` is what makes
    CPython's dict merge (and ``dict.copy``) take its generic path (``keys()``, then ``[]``) instead
    of copying the stored values; only ``dict``'s own methods called explicitly on the mapping
    (``dict.__getitem__(info, k)``, ``dict.values(info)``) and C code that reads a dict's storage
    directly see the placeholders (a mapping made holding its values, the eager mode of the module
    docstring, has none). Setting a new key (Gymnasium's wrappers add theirs) reads nothing
    out; setting or deleting one of the lazy keys reads them out first. Pickled or copied, it becomes a
    plain ``dict`` of its values.
    """

    # ``_tables``: the arguments of `kernels.env.info_rows` (z, fs, ks, voltage, prm, n) while the values
    # are in the env's tables; a (5, n) float array (views of the block the step kernel stored them in,
    # `INFO_TIME` ... rows) once the env has stepped on; `_FILLED` for a mapping made holding its values
    # (the rows of its step's eager block), unread; None once read (any access); unset: nothing pending
    __slots__ = ("_tables",)
    # (no __init__ of its own: dict's, in C, is what a step pays for)

    def materialise(self) -> None:
        """Set the lazy values: read out of the tables, or the rows of the block the step kernel stored
        them in (once; later calls do nothing; a mapping made holding them is only marked read)."""
        tables = getattr(self, "_tables", None)
        if tables is not None:
            self._tables = None
            if tables is _FILLED:
                return
            rows = tables if type(tables) is np.ndarray else ke.info_rows(*tables)
            for key, value in zip(_LAZY_KEYS, rows, strict=True):
                dict.__setitem__(self, key, value)

    @property
    def materialised(self) -> bool:
        """Whether the values have been read (by an access: read out, or taken from the stored block;
        a mapping made holding them, unread, is not)."""
        return getattr(self, "_tables", None) is None

    def __getitem__(self, key: Any) -> Any:
        if getattr(self, "_tables", None) is not None:  # (the test first: a reader's loop calls this)
            self.materialise()
        return dict.__getitem__(self, key)

    def __iter__(self) -> Any:  # (keys only; overridden so that dict merges call __getitem__)
        return dict.__iter__(self)

    def __setitem__(self, key: Any, value: Any) -> None:
        if key in _LAZY_KEYS:
            self.materialise()
        dict.__setitem__(self, key, value)

    def __delitem__(self, key: Any) -> None:
        if key in _LAZY_KEYS:
            self.materialise()
        dict.__delitem__(self, key)

    def get(self, key: Any, default: Any = None) -> Any:
        self.materialise()
        return dict.get(self, key, default)

    def items(self) -> Any:
        self.materialise()
        return dict.items(self)

    def values(self) -> Any:
        self.materialise()
        return dict.values(self)

    def pop(self, *args: Any) -> Any:
        self.materialise()
        return dict.pop(self, *args)

    def popitem(self) -> Any:
        self.materialise()
        return dict.popitem(self)

    def setdefault(self, key: Any, default: Any = None) -> Any:
        self.materialise()
        return dict.setdefault(self, key, default)

    def clear(self) -> None:
        self._tables = None
        dict.clear(self)

    def update(self, *args: Any, **kwargs: Any) -> None:
        self.materialise()
        dict.update(self, *args, **kwargs)

    def __ior__(self, other: Any) -> LazyInfo:
        self.update(other)
        return self

    def __eq__(self, other: object) -> bool:
        self.materialise()
        if isinstance(other, LazyInfo):
            other.materialise()
        return dict.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        self.materialise()
        if isinstance(other, LazyInfo):
            other.materialise()
        return dict.__ne__(self, other)

    def __repr__(self) -> str:
        self.materialise()
        return dict.__repr__(self)

    def __reduce__(self) -> tuple[Any, ...]:  # (pickle, copy.copy, copy.deepcopy: a plain dict)
        return (dict, (dict(self),))


class PneumaticPositionVectorEnv(HoldsKernels, VectorEnv):
    """A batch of `PneumaticPositionEnv` episodes; each sub-env draws its own load and setpoints.

    Takes the single env's keyword arguments (``**env_kwargs``, see ``help(PneumaticPositionEnv)``)
    plus ``num_envs`` and ``max_episode_steps`` (the time limit, applied per sub-env; ``None`` for
    none); it does not render. ``autoreset_mode`` is Gymnasium's ``NEXT_STEP`` (default: the step after
    an episode ends returns the reset observation with reward 0) or ``SAME_STEP`` (the step that ends an
    episode returns the new episode's first observation, and ``info["final_obs"]`` /
    ``info["final_info"]`` hold the last ones, as ``SyncVectorEnv`` does; SB3's convention). Observations have
    shape ``(num_envs, d)``, actions ``(num_envs, 1)``; ``info`` holds the single env's keys as arrays,
    each with its ``_key`` mask, as ``SyncVectorEnv`` stacks them (a `LazyInfo`: a ``dict`` whose
    arrays are made when first read). Reset options apply to every
    sub-env; ``initial_state`` may also give one row per sub-env (shape ``(num_envs, k)``, the layout of
    `state`), so ``reset(options={"initial_state": env.state})`` chains every sub-env's episode. The
    plant parameters in force per sub-env are in `spring_constants` (only the spring differs between
    sub-envs).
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
        plant = self._plant
        self._kernels = env_kernels(plant)
        self._rngs: list[np.random.Generator | None] = [None] * n
        # the tables of pneumatic_gym.kernels.env, field-major: a row per field, a column per sub-env
        # (then padding, `table_stride`); the setpoint tables a row per sub-env
        stride = table_stride(n)
        self._z = np.zeros((plant.n_state, stride))
        self._c = np.zeros((plant.n_coef, stride))
        self._pc = plant.constants(c)
        self._fs = np.zeros((ke.N_FLOAT, stride))
        self._fs[ke.CHANGE_STEP] = self._fs[ke.NEXT_SWITCH] = np.inf
        self._ks = np.zeros((ke.N_INT, stride), dtype=np.int64)
        self._switch = np.full((n, 2), np.inf)  # (the setpoint tables: a row per sub-env)
        self._levels = np.zeros((n, 2))
        self._prm = ke.env_constants(c, self.max_episode_steps, mark_pending=not self._same_step)
        # NEXT_STEP autoreset: sub-envs whose episode ended in the last step (reset in this one)
        self._pending = np.zeros(n, dtype=bool)
        self._pending_rows = np.zeros(0, dtype=np.int64)
        self._ended = np.empty(n, dtype=np.int64)
        # vector_step's scratch (the flags padded with zeros to whole 8-byte words: it scans them so)
        self._flags = np.zeros(-(-n // 8) * 8, dtype=np.uint8)
        self._scratch = np.zeros((ke.N_SCRATCH, stride))
        self._no_noise = np.zeros(n)
        self._noise_std = c.sensor_noise_std
        self._obs_dim = len(c.observation_fields)
        # setpoint profiles that are not piecewise constant are evaluated in Python before each step
        self._profiles: list[Any] = [None] * n
        self._generic: set[int] = set()
        self._started = False
        self._last_outputs: tuple[np.ndarray, ...] | None = None  # reused by _outputs once unheld
        self._last_info: tuple[LazyInfo] | None = None  # the last info (`_last_info_store`)
        self._state_read: list[tuple[Any, ...]] | None = None  # per sub-env (state, motion, spring) read
        self._no_capture = np.zeros((ke.N_INFO, 0))  # vector_step's block when no info is to be stored
        self._voltage = np.zeros(n)  # the valve voltage of the last step (written by the kernels)
        # inputs of reset_rows that stay the same between autoresets (read only)
        self._fast = self._fast_reset_draws()
        self._zeros = np.zeros(n)
        rest = np.zeros(plant.n_state) if plant.rest_state is None else np.array(plant.rest_state(c), float)
        self._rest_init = np.tile(rest, (n, 1))  # the init rows of a reset without initial_state
        self._zero_segs = np.zeros((n, 2), dtype=np.int64)
        self._no_draws = np.zeros((0, 0))
        self._no_steps = np.zeros(0)
        self._rs = np.zeros(7)
        self._times = np.zeros(1)
        self._draws_per_episode = 0
        kind, ref = self._fast or (None, None)
        if kind == "random":
            self._draws_per_episode = ref.draws_per_episode(c.episode_duration)
            n_max = self._draws_per_episode // 2
            self._rs = np.array([n_max, c.episode_duration, ref.min_hold, ref.max_hold, ref.low, ref.high,
                                 ref.min_step], dtype=float)  # fmt: skip
            self._times = np.zeros(n_max + 1)
            self._ensure_width(n_max + 1)
        elif kind == "steps":
            self._fixed_segs = np.zeros((n, 2), dtype=np.int64)
            self._fixed_segs[:, 1] = len(ref[0])
            self._ensure_width(len(ref[0]) + 1)
        elif kind == "generic":
            self._fixed_setpoint0 = np.full(n, float(ref(0.0)))
        # the compiled load draws of an autoreset (None: LoadContext.draw, where an observed spring
        # could leave the observation box and must be checked before the reset)
        self._ld = None
        if self._fast is not None:
            load = c.load
            hi = load.spring_range[1]
            largest = hi if load.randomize else c.params.spring
            if not c.observe_spring or largest * (1.0 + 1e-6) < float(c.observation_bounds()[1][-1]):
                self._ld = ke.load_constants(load, c.params.spring)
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
        return self._fs[ke.SPRING, : self.num_envs].copy()

    @property
    def state(self) -> np.ndarray:
        """The plant state of every sub-env, shape ``(num_envs, 4)``: row ``i`` is sub-env ``i``'s
        ``env.unwrapped.state`` of the single env (the paper's ``[dPp, dPn, dx, dxdot]``, Pa, Pa, m,
        m/s), what the ``initial_state`` reset option takes: ``reset(options={"initial_state":
        env.state})`` restores every sub-env's state (bit for bit while the springs in force are kept, as
        for the single env)."""
        n = self.num_envs
        x, v, q, sigma = (self._z[r, :n].copy() for r in range(4))
        springs = self._fs[ke.SPRING, :n].copy()
        cols = paper_state_from_motion(self.config.params, x, v, q, sigma, spring=springs)
        state = np.column_stack([np.broadcast_to(c, (n,)) for c in cols]).astype(float)
        rows = [tuple(float(a) for a in row) for row in state]
        self._state_read = [(rows[i], (float(x[i]), float(v[i]), float(q[i]), float(sigma[i])),
                             float(springs[i])) for i in range(n)]  # fmt: skip
        return state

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
        self._bitgens = ke.bitgen_table(self._rngs)
        _, held = self._last_info_store()
        if held is not None:  # (the reset changes the tables)
            held.materialise()
            del held
        out = self._outputs()
        self._reset_rows(np.arange(n, dtype=np.int64), options, out)
        self._pending[:] = False
        self._pending_rows = np.zeros(0, dtype=np.int64)
        self._started = True
        return out[0], self._info(out[4])

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        arr = self._action_array(actions)
        noise = self._draw_noise(arr) if self._noise_std else self._no_noise
        store, held = self._last_info_store()
        if self._generic:  # the profile changes setpoints before the kernel: read the last info out first
            if held is not None:
                held.materialise()
                held = None
            store = _STORE_NONE  # (and this step's is read out in Python, if read)
            self._generic_setpoints()
        out = self._outputs()
        obs, rewards, terminated, truncated, valid = out
        # the kernel stores the values of a held mapping not yet read out, from the tables on entry
        # (STORE_PREV), or, the last mapping read, this step's values for the mapping it returns (STORE_EAGER)
        block = self._no_capture if store == _STORE_NONE else np.empty((ke.N_INFO, self._fs.shape[1]))
        count = self._kernels.vector_step(
            arr, self._pending, noise, self._z, self._c, self._pc, self._fs, self._ks, self._switch,
            self._levels, self._prm, obs, rewards, terminated, truncated, self._voltage, valid, self._ended,
            self._flags, self._scratch, store, block,
        )  # fmt: skip
        if count < 0:  # (nothing changed: the held mapping is still to be read out of the tables)
            self._last_info = None if held is None else (held,)
            self._raise_bad_actions(arr)
        if held is not None:
            held._tables = block[:, : self.num_envs]
            del held
        eager = block if store == _STORE_EAGER else None
        rows = self._pending_rows
        if rows.size:  # NEXT_STEP: these return their reset observation, reward 0
            self._reset_rows(rows, None, out)
            if eager is not None:  # (their block columns: the reset's values)
                ke.info_columns(self._z, self._fs, self._ks, self._voltage, self._prm, rows, eager)
        ended = self._ended[:count].copy()
        if self._same_step:
            return self._same_step_reset(ended, out, eager)
        self._pending_rows = ended
        return obs, rewards, terminated, truncated, self._info(valid, eager)

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state.pop("_bitgens", None)  # addresses: made again from the copied generators
        state["_last_outputs"] = None  # (a copy's outputs are its own)
        state["_last_info"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        if self._started:
            self._bitgens = ke.bitgen_table(self._rngs)
        self._mask.flags.writeable = False  # a copied array comes back writeable

    # -- internals -------------------------------------------------------------------------------
    _plant = LINEAR

    def _outputs(self) -> tuple[np.ndarray, ...]:
        """The output arrays of a step or reset: obs, rewards, terminated, truncated, validity (called
        after `_last_info_store`: an ``info`` nobody holds no longer holds ``valid``).

        Nothing handed out changes afterwards. Each of the last step's arrays is written anew only
        if nothing but this env refers to it any more (a caller's variable, a view of it, the
        ``info`` holding it, a wrapper keeping it, a buffer exported from it all count), else it is
        left to its holder and a fresh one is made. Dropped arrays are thus reused, still in the cache
        (at 8192 sub-envs a step writes 0.5 MB of outputs). The env kernels rely on this: no array
        they write may overlap another of their arguments (they are compiled ``noalias``,
        `pneumatic_gym.kernels`), and an action array made from an earlier output is held by the
        caller, so it is never one of the arrays the kernel writes.
        """
        n = self.num_envs
        last = self._last_outputs
        if last is None:
            out: list[np.ndarray | None] = [None] * 5
        else:
            counts = _reference_counts(last)
            out = [a if count == _UNHELD else None for a, count in zip(last, counts, strict=True)]
        if out[0] is None:
            out[0] = np.empty((n, self._obs_dim), dtype=np.float32)
        if out[1] is None:
            out[1] = np.empty(n)
        for j in (2, 3, 4):
            if out[j] is None:
                out[j] = np.empty(n, dtype=bool)
        result = tuple(out)
        self._last_outputs = result
        return result

    def _last_info_store(self) -> tuple[int, LazyInfo | None]:
        """What the step kernel is to store (`kernels.env.vector_step`'s ``store``: `kernels.env.STORE_NONE`
        ...), from the last ``info``, and that mapping if the kernel is to store its values. The env's own
        reference to it goes either way (a mapping nobody holds is dropped, and with it its hold on
        ``valid``). Called before anything changes the tables:

        * read (its values set by an access, not by a kernel's store): `STORE_EAGER`, None (a reader,
          predicted to read this step's mapping too);
        * still held, its values still to be read out of the tables: `STORE_PREV` and the mapping (the
          caller has them stored by the step kernel, or read out, `LazyInfo.materialise`, if the tables
          change first);
        * else (dropped unread; or held, its values in a kernel's block): `STORE_NONE`, None.

        Held: its reference count, measured as `_outputs` measures the arrays' (a caller's variable,
        ``_`` included, a wrapper, a view of its keys all count)."""
        last = self._last_info
        if last is None:
            return _STORE_NONE, None
        self._last_info = None
        tables = getattr(last[0], "_tables", None)
        if tables is None:  # (read: not made holding its values, `_FILLED`, nor only stored)
            return _STORE_EAGER, None
        if type(tables) is not tuple or _reference_counts(last)[0] == _UNHELD:  # type: ignore[arg-type]
            return _STORE_NONE, None
        return _STORE_PREV, last[0]

    def _same_step_reset(
        self, ended: np.ndarray, out: tuple[np.ndarray, ...], eager: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """SAME_STEP autoreset: ended rows start their next episode now; the last step goes to info
        (``eager``: the step's block of `kernels.env.STORE_EAGER`, or None)."""
        obs, rewards, terminated, truncated, valid = out
        if not ended.size:
            return obs, rewards, terminated, truncated, self._info(valid, eager)
        done = terminated | truncated
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in ended.tolist():
            final_obs[i] = obs[i].copy()
        # read out now (the reset changes the tables), or copied from the kernel's block (the reset
        # rows' columns are set to their reset values below)
        rows = ke.info_rows(*self._info_tables()) if eager is None else eager[:, : self.num_envs].copy()
        final_info = dict(zip(_LAZY_KEYS, rows, strict=True), pressure_valid=valid.copy())
        for key in list(final_info):
            final_info[f"_{key}"] = done
        # the ending step keeps its reward and flags: the reset writes those into scratch arrays
        scratch = (obs, np.empty_like(rewards), np.empty_like(terminated), np.empty_like(truncated), valid)
        self._reset_rows(ended, None, scratch)
        if eager is not None:
            ke.info_columns(self._z, self._fs, self._ks, self._voltage, self._prm, ended, eager)
        result = self._info(valid, eager)
        dict.update(result, final_obs=final_obs, _final_obs=done, final_info=final_info, _final_info=done)
        return obs, rewards, terminated, truncated, result

    def _action_array(self, actions: Any) -> np.ndarray:
        """The actions as a contiguous float32 or float64 array of shape ``(N,)`` (checked in the kernel)."""
        n = self.num_envs
        if type(actions) is np.ndarray and (actions.dtype == np.float32 or actions.dtype == np.float64):
            arr = actions
        else:
            arr = np.asarray(actions)
            if arr.dtype.kind != "f":  # bools, strings, complex: an error, not a conversion
                check_real_dtype("actions (voltage / max_voltage)", arr)
            arr = np.asarray(arr, dtype=float)
        if arr.shape == (n, 1):
            arr = arr.reshape(n)
        elif arr.shape != (n,):
            raise ValueError(f"actions must have shape ({n}, 1), got shape {arr.shape}")
        if not arr.flags.c_contiguous:
            arr = np.ascontiguousarray(arr)
        return arr

    @staticmethod
    def _raise_bad_actions(arr: np.ndarray) -> None:
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"actions must be finite; sub-env(s) {bad[:10]} got NaN or infinity")

    def _draw_noise(self, arr: np.ndarray) -> np.ndarray:
        """Sensor noise of this step from each stepping sub-env's generator (after the action check)."""
        if not np.isfinite(arr).all():
            self._raise_bad_actions(arr)
        noise = np.zeros(self.num_envs)
        std = self._noise_std
        pending = self._pending
        for i, rng in enumerate(self._rngs):
            if not pending[i]:
                noise[i] = std * float(rng.standard_normal())
        return noise

    def _generic_setpoints(self) -> None:
        """The setpoint of the next step for profiles that are not piecewise constant."""
        dt = self.config.dt
        fs, ks, pending = self._fs, self._ks, self._pending
        for i in self._generic:
            if not pending[i]:
                fs[ke.SETPOINT, i] = float(self._profiles[i](int(ks[ke.K, i] + 1) * dt))

    def _fast_reset_draws(self) -> tuple[str, Any] | None:
        """How an autoreset draws (no reset options): from `LoadContext.draw` and, for the reference,
        ``("random", RandomSteps)``, ``("steps", (steps, levels))`` for a fixed piecewise-constant profile,
        ``("generic", profile)`` for another fixed profile; None: through `core.draw_episode`."""
        c = self.config
        ref = c.reference
        if type(ref) is RandomSteps:
            return ("random", ref)
        if not isinstance(ref, _Deterministic):
            return None  # a user's generator: its own sample()
        steps = ref.as_steps(c.episode_duration)
        if steps is None:
            return ("generic", ref)
        table = (np.asarray(first_step_at(steps[0], c.dt), dtype=float), np.asarray(steps[1], dtype=float))
        return ("steps", table)

    def _reset_rows(
        self, rows: np.ndarray, options: dict[str, Any] | None, out: tuple[np.ndarray, ...]
    ) -> None:
        """New episodes in sub-envs ``rows``: the draws from each one's generator here, the rest compiled."""
        c = self.config
        plant = self._plant
        m = len(rows)
        index = rows.tolist()
        rngs = self._rngs
        init, setpoint0, noise, segs = self._rest_init, self._zeros, self._zeros, self._zero_segs
        bitgens = ke.NO_BITGENS
        draws, steps, levels = self._no_draws, self._no_steps, self._no_steps
        fast = self._fast if options is None else None
        generic: list[tuple[int, Any]] = []
        ld = self._no_steps
        if fast is not None:
            kind, ref = fast
            if kind == "steps":
                steps, levels = ref
                segs = self._fixed_segs
            elif kind == "generic":
                setpoint0 = self._fixed_setpoint0
                generic = [(i, ref) for i in index]
            if self._ld is not None:
                # LoadContext.draw's then RandomSteps.sample's uniforms, per sub-env, in one call of
                # rng.random (two more if the load changes: they come before the setpoint draws);
                # reset_rows turns them into the schedule and the setpoints (kernels.env.load_draw)
                ld = self._ld
                k0, p = int(ld[ke.LD_DOUBLES]), ld[ke.LD_P]
                head = k0 + self._draws_per_episode
                draws = np.empty((m, head + (2 if k0 == 2 else 0)))
                sched = np.empty((m, 3))
                if head and not self._noise_std:
                    bitgens = self._bitgens  # reset_rows draws them itself, the same calls
                elif head:  # (the noise draws below come after these from the same generators)
                    for j, i in enumerate(index):
                        rng = rngs[i]
                        row = draws[j]
                        rng.random(out=row[:head])
                        if k0 == 2 and row[1] < p:
                            rng.random(out=row[head:])
            else:  # the spring may leave the observation box: LoadContext.draw and the check
                draw, spring0 = c.load.draw, c.params.spring
                if kind == "random":
                    draws = np.empty((m, self._draws_per_episode))
                    schedules = []
                    for j, i in enumerate(index):
                        rng = rngs[i]
                        schedules.append(draw(rng, spring0))
                        rng.random(out=draws[j])
                else:
                    schedules = [draw(rngs[i], spring0) for i in index]
                sched = np.array(schedules, dtype=float)
                if c.observe_spring:
                    check_observed_spring(c, float(sched[:, :2].max()))
        else:
            episodes = [draw_episode(c, rngs[i], o) for i, o in zip(index, self._row_options(options, index),
                                                                   strict=True)]  # fmt: skip
            read = getattr(self, "_state_read", None)
            if read is not None and isinstance(c.params, PlantParams):  # states this env handed out
                for j, (i, ep) in enumerate(zip(index, episodes, strict=True)):
                    if ep.start is not None:
                        exact = exact_motion(c.params.replace(spring=ep.schedule.before), ep.start, read[i])
                        if exact is not None:
                            episodes[j] = replace(ep, motion=exact)
            sched = np.array([(ep.schedule.before, ep.schedule.after, ep.schedule.change_time)
                              for ep in episodes], dtype=float)  # fmt: skip
            init = np.array([plant.initial_state(c, ep) for ep in episodes], dtype=float)
            setpoint0 = np.zeros(m)
            segs = np.zeros((m, 2), dtype=np.int64)
            tables_steps, tables_levels = [], []
            pos = 0
            for j, (i, ep) in enumerate(zip(index, episodes, strict=True)):
                if ep.steps is None:
                    setpoint0[j] = float(ep.profile(0.0))
                    generic.append((i, ep.profile))
                else:
                    tables_steps.append(ep.steps[0])
                    tables_levels.append(ep.steps[1])
                    segs[j, 0] = pos
                    pos += len(ep.steps[0])
                segs[j, 1] = pos
            self._ensure_width(max((len(t) for t in tables_steps), default=0) + 1)
            if tables_steps:
                steps = np.concatenate(tables_steps).astype(float)
                levels = np.concatenate(tables_levels).astype(float)
        if self._noise_std:
            std = self._noise_std
            noise = np.array([std * float(rngs[i].standard_normal()) for i in index])
        if self._generic or generic:
            self._generic.difference_update(index)
            for i, profile in generic:
                self._generic.add(i)
                self._profiles[i] = profile
        obs, rewards, terminated, truncated, valid = out
        self._kernels.reset_rows(
            rows, ld, sched, init, bitgens, draws, self._rs, self._times, steps, levels, segs, setpoint0,
            noise, self._z, self._c, self._pc, self._fs, self._ks, self._switch, self._levels, self._prm,
            obs, rewards, terminated, truncated, self._voltage, valid,
        )  # fmt: skip

    def _row_options(self, options: dict[str, Any] | None, index: list[int]) -> list[Any]:
        """The reset options of each of the sub-envs ``index``: an ``initial_state`` of shape
        ``(num_envs, k)`` gives each sub-env its row (shape ``(k,)``: the same state for every one)."""
        options = check_options(options)  # (a mapping, or the error that says it must be one)
        if "initial_state" not in options:
            return [options] * len(index)
        state = np.asarray(options["initial_state"])
        if state.ndim != 2:
            return [options] * len(index)
        if state.shape[0] != self.num_envs:
            raise ValueError(
                f"reset option initial_state of the vector env is one state for every sub-env, or one row "
                f"per sub-env (shape ({self.num_envs}, k)), each {state_convention(self.config.params)}; "
                f"got shape {state.shape}"
            )
        return [{**options, "initial_state": state[i]} for i in index]

    def _ensure_width(self, width: int) -> None:
        """Widen the setpoint tables to at least ``width`` entries (inf switches, the last level)."""
        have = self._switch.shape[1]
        if width > have:
            grow = width - have
            self._switch = np.pad(self._switch, ((0, 0), (0, grow)), constant_values=np.inf)
            self._levels = np.pad(self._levels, ((0, 0), (0, grow)), mode="edge")

    def _info(self, valid: np.ndarray, eager: np.ndarray | None = None) -> LazyInfo:
        """The ``info`` of the state the tables hold now (its float values read out when first used, or
        stored by the next step's kernel, or read out before the tables change: `_last_info_store`), or,
        given ``eager``, the step's block of `kernels.env.STORE_EAGER`, holding its values (the rows, views
        over the first ``num_envs`` columns); ``valid`` is the step's validity array."""
        mask = self._mask
        if eager is None:
            t = x = sp = u = k = _PENDING
            tables = self._info_tables()
        else:
            rows = eager[:, : self.num_envs]
            t, x, sp, u, k, tables = rows[0], rows[1], rows[2], rows[3], rows[4], _FILLED
        info = LazyInfo(
            time=t, _time=mask, position=x, _position=mask, setpoint=sp, _setpoint=mask, voltage=u,
            _voltage=mask, spring_constant=k, _spring_constant=mask, pressure_valid=valid,
            _pressure_valid=mask,
        )  # fmt: skip
        info._tables = tables
        self._last_info = (info,)
        return info

    def _info_tables(self) -> tuple[Any, ...]:
        """The arguments of `kernels.env.info_rows`: where the ``info`` values of the last step are."""
        return (self._z, self._fs, self._ks, self._voltage, self._prm, self.num_envs)
