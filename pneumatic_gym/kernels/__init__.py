"""Compiled step kernels (numba): one source for the single and the vector env, and the plant plug-in point.

Layout
------
* `pneumatic_gym.kernels.env` holds the env's step and reset as one source (``row_advance``,
  ``row_due``, ``row_events``, ``row_measure``, ``row_outputs``: the per-sub-env step with all its
  bookkeeping; ``vector_step``, the batch, in passes: a vectorised main pass over every sub-env, the
  rare events (and the outputs again) only for the sub-envs that have one due;
  ``single_step``, the same rows as the N = 1 case; ``reset_rows``, everything of a reset, the
  autoreset's uniform draws included (`kernels.env.next_double`, from each sub-env's bit generator)).
* `pneumatic_gym.kernels.linear` is the linear plant of eqs. 12-22 (`plant.motion_step`'s reduced
  coordinates; the closed-form ZOH `motion_zoh`).
* `pneumatic_gym.kernels.references` is the arithmetic of `RandomSteps` after its one draw, and the
  time grid of both envs (`first_step`, `change_step`).

Every kernel is ``@njit(cache=True)`` without ``fastmath`` (the env kernels with numpy's error model:
no zero-division branch before each division; their divisors are validated positive; the numbers are
those of the NumPy code they replaced, bit for bit on one machine: tests/test_reference_trajectories.py
compares with trajectories recorded on one, within a stated tolerance on others), takes plain
arrays and scalars, and runs as
plain Python under ``NUMBA_DISABLE_JIT=1`` (tests/test_kernels.py runs both ways in subprocesses).

The plant plug-in point
-----------------------
The env kernels do not know the plant: they call four plant functions by name, and `env_kernels`
compiles the env kernels once per plant with those names bound to that plant's functions (the source of
`kernels.env` is shared; each plant gets its own machine code, with the plant inlined, cached under its
own name). A plant is a `PlantModel`:

* ``functions``: four ``@njit(inline="always")`` functions over the tables below, for sub-env ``i``:

  - ``plant_step(z, c, pc, i, u)``: advance the state ``z[:, i]`` over one control period with the
    valve voltage ``u`` (V) held;
  - ``plant_observe(z, c, pc, i) -> (p_p, p_n, valid)``: the observed absolute chamber pressures (Pa)
    and whether the state is physical (``info["pressure_valid"]``);
  - ``plant_load_change(z, c, pc, i, spring_before, spring_after)``: the load spring steps (N/m) at
    the start of the current sample (the env's load schedule);
  - ``plant_reset(z, c, pc, i, spring_before, spring_after, init)``: a new episode: set up the
    sub-env's coefficients ``c[:, i]`` for its spring schedule (the linear plant computes the
    coefficients of the spring in force here and those of ``spring_after`` in ``plant_load_change``)
    and set ``z[:, i]`` to ``init`` (``n_state`` floats).

* the tables, **field-major**: ``z`` is the plant state, shape ``(n_state, S)`` (row ``r`` is field
  ``r`` of every sub-env, ``z[r, i]`` that of sub-env ``i``; the columns past the number of sub-envs
  are padding), with **row 0 the piston position** (m from mid-stroke: the env measures it, clips it to
  the stroke and ends the episode at the end stops); ``c`` the per-sub-env coefficients or parameters,
  ``(n_coef, S)``; ``pc`` the plant's constants, a 1-D float array from ``constants(config)``. Each row
  is contiguous over the sub-envs, so that the step's loop over the sub-envs reads and writes every
  field as a contiguous stream and LLVM vectorises it (the linear plant: four sub-envs per
  instruction). The row stride ``S`` is padded (`table_stride`): rows a power of two apart fight over
  the same cache sets (an unpadded field-major layout made a step 25x slower). The single env is the
  case of one sub-env (``S = 1``: every table a column of one block). A plant function reads and
  writes only column ``i`` of ``z`` and ``c`` (the vectorised loop steps several sub-envs at once).
* ``constants(config) -> np.ndarray`` (Python): ``pc`` from the env's `EnvConfig`;
  ``initial_state(config, episode) -> tuple`` (Python): the ``init`` row of a reset from the drawn
  `core.Episode` (the ``initial_state`` reset option); ``rest_state(config) -> tuple`` (Python,
  optional): the ``init`` row of a reset without that option (default zeros), what the vector env's
  autoresets use;
* ``name`` and ``sources``: the cache name and the files whose text is hashed into it (a plant file
  that changes gets newly compiled env kernels; numba itself only watches the file of the kernel).

The linear plant is `kernels.linear.LINEAR`: ``z = [dx, dxdot, q, sigma]``, ``c`` the 9 ZOH coefficients
and the two spring-dependent pressure coefficients for the spring in force (a load change computes
the new ones: what a step reads stays 88 bytes a sub-env). The nonlinear plant plugs in as
``kernels.nonlinear`` with ``z = [x, v, p_p, p_n, ...]`` (position first), ``c`` its parameters, a
column per sub-env (the spring, and what else varies per episode), ``plant_step`` its RK4 substeps
(scalar code: its loop does not vectorise). The env classes take the plant model as the class
attribute ``_plant`` (`PneumaticPositionEnv`, `PneumaticPositionVectorEnv`) and call only
`env_kernels`: a nonlinear env is a subclass that sets ``_plant`` (and its own ``params`` type and the
Python properties that read the state: ``PneumaticPositionEnv.params``, ``chamber_pressures`` and
``state`` use the linear model's `pneumatic_gym.plant` functions).

Rules for plant functions: ``@njit(inline="always")``, no allocation (the env kernels run without
NRT: `KERNEL_OPTIONS`), no ``fastmath``, the same operations in the same order in every path that must
agree (native == sync is checked bit for bit); for a plant whose step LLVM can vectorise (the linear
one), no branch other than selects (``a if cond else b``, ``min``/``max``), no conditional store (store
the old value instead: a store under a branch gave LLVM a run-time overlap check of a row with itself
that always failed, and the scalar loop ran) and no call that is not inlined.

No aliasing
-----------
The env kernels are compiled with every array argument marked ``noalias`` (`NoAliasCompiler`; without
it LLVM would not vectorise a loop over a dozen arrays: it refuses for "too many memory checks"). The
contract of a kernel call: **no array the kernel writes overlaps another array argument** (distinct
arrays, or disjoint views of one buffer, as the single env's block is; read-only arguments may be the
same array). The envs keep it: the tables are their own; the output arrays come from `_outputs`,
which writes only arrays nothing outside the env holds (so not an action array a user made from an
earlier output: holding it keeps the output from being reused); the action array is the caller's
(or a copy), read only. A call that broke the contract could compute wrong numbers without any error.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numba
import numba.core.compiler

__all__ = ["PlantModel", "EnvKernels", "env_kernels", "HoldsKernels", "PLANT_FUNCTIONS", "KERNEL_OPTIONS",
           "NoAliasCompiler", "table_stride"]

PLANT_FUNCTIONS = ("plant_step", "plant_observe", "plant_load_change", "plant_reset")
"""The names the env kernels call; a `PlantModel` supplies one function for each."""


@dataclass(frozen=True, eq=False)
class PlantModel:
    """A plant the env kernels can step (see the module docstring for the contract)."""

    name: str
    n_state: int
    n_coef: int
    functions: dict[str, Callable[..., Any]]
    constants: Callable[[Any], Any]
    initial_state: Callable[[Any, Any], tuple[float, ...]]
    sources: tuple[str, ...] = field(default=())
    rest_state: Callable[[Any], tuple[float, ...]] | None = None

    def __post_init__(self) -> None:
        missing = sorted(set(PLANT_FUNCTIONS) - set(self.functions))
        if missing:
            raise ValueError(f"PlantModel {self.name!r} lacks the plant function(s) {missing}")
        if not self.name.isidentifier():
            raise ValueError(f"PlantModel.name must be an identifier, got {self.name!r}")

    def digest(self) -> str:
        """Hash of the plant's source files, of the kernels the env templates call from other files
        (`kernels.references`) and of the compile options: part of the env kernels' cache name (numba's
        cache is keyed on the template file alone)."""
        h = hashlib.sha256((self.name + repr(KERNEL_OPTIONS) + repr(NOALIAS)).encode())
        for source in (*self.sources, Path(__file__).with_name("references.py")):
            h.update(Path(source).read_bytes())
        return h.hexdigest()[:12]


@dataclass(frozen=True)
class EnvKernels:
    """The env kernels compiled for one plant (``kernels.env``'s templates with the plant bound)."""

    plant: PlantModel
    vector_step: Callable[..., Any]
    single_step: Callable[..., Any]
    reset_rows: Callable[..., Any]


class NoAliasCompiler(numba.core.compiler.Compiler):
    """numba's default pipeline, with every array argument of the compiled function marked ``noalias``
    (numba's ``noalias`` flag, otherwise set only for its parallel loops): LLVM may then assume that
    a store through one argument changes no other, and vectorises the env's step without run-time
    overlap checks between arrays (see "No aliasing" above for the contract of a call)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.state.flags = self.state.flags.copy()  # (the dispatcher's flags are shared: not changed)
        self.state.flags.noalias = True


def _has_noalias_flag() -> bool:
    try:
        flags = numba.core.compiler.Flags()
        flags.noalias = True
        return flags.noalias is True
    except Exception:  # noqa: BLE001 - any numba without the flag
        return False


NOALIAS = _has_noalias_flag()
"""Whether this numba has the ``noalias`` flag (numba 0.68 has). Without it the env kernels compile with
numba's default pipeline: the same numbers, but the step's main pass stays scalar (LLVM refuses to
vectorise it for "too many memory checks"), some 2x slower."""

# the env templates: the public kernels are cached; the row steps are inlined into both callers.
# No NRT: they allocate nothing, and its reference counting of the array arguments of the inlined
# plant functions and of row views cost ~100 ns per sub-env and step (measured: 113 -> 17 us at 1024)
KERNEL_OPTIONS: dict[str, Any] = {"cache": True, "_nrt": False, "error_model": "numpy"}
if NOALIAS:
    KERNEL_OPTIONS["pipeline_class"] = NoAliasCompiler


def table_stride(n: int) -> int:
    """The row stride of the field-major tables of ``n`` sub-envs: ``n`` rounded up to a cache line
    (8 doubles), plus one cache line (so rows are never a power of two apart: see the module docstring)."""
    return -(-n // 8) * 8 + 8


_TEMPLATES = ("row_advance", "row_due", "row_events", "row_measure", "row_outputs", "main_pass",
              "vector_step", "single_step", "reset_rows")  # fmt: skip
_INLINED = ("row_advance", "row_due", "row_events", "row_measure", "row_outputs", "main_pass")


@cache
def env_kernels(plant: PlantModel) -> EnvKernels:
    """The env kernels for ``plant``: one source (`kernels.env`), compiled (and cached) per plant.

    Each template is rebound to a globals dict of its own in which the four plant function names are the
    plant's functions and the template names are the other rebound templates, then compiled under a name
    of its own (``vector_step__linear_<digest>``), so two plants never share a cache entry. With
    ``NUMBA_DISABLE_JIT=1`` the rebound templates are the plain Python functions.
    """
    from pneumatic_gym.kernels import env as template_module

    _defer_scipy_linalg()

    scope = dict(vars(template_module))
    scope.update(plant.functions)
    scope.update({"N_STATE": plant.n_state, "N_COEF": plant.n_coef})
    tag = f"{plant.name}_{plant.digest()}"
    for name in _TEMPLATES:
        template = getattr(template_module, name)
        py = template.py_func if hasattr(template, "py_func") else template
        fn = types.FunctionType(py.__code__, scope, f"{name}__{tag}", py.__defaults__, py.__closure__)
        fn.__qualname__ = fn.__name__
        fn.__module__ = py.__module__
        fn.__doc__ = py.__doc__
        if name in _INLINED:
            scope[name] = numba.njit(inline="always")(fn)
        else:
            scope[name] = numba.njit(**KERNEL_OPTIONS)(fn)
    return EnvKernels(plant, scope["vector_step"], scope["single_step"], scope["reset_rows"])


def _defer_scipy_linalg() -> None:
    """Let numba's CPU target start without importing ``scipy.linalg`` (0.15-0.2 s of a fresh process).

    When numba's target starts (the first kernel call or cache load), it imports
    ``numba.np.arraymath``, which asks ``numba.np.linalg.ensure_blas()`` whether BLAS is there, and
    that imports ``scipy.linalg.cython_blas`` (and with it most of scipy), whatever the kernels use:
    ours call no ``np.dot``, ``@`` or ``np.linalg``. Here, before our first kernel, ``arraymath`` is
    imported with that check answered "yes" when scipy is installed (``find_spec``: the answer numba's
    check gives, without the import); numba's own ``ensure_blas`` is back in place right after, and
    every BLAS or LAPACK kernel calls it when it compiles, so scipy is imported, and its integer width
    checked, when a kernel first needs it. Without scipy nothing is changed (numba's check then
    imports nothing either). Nothing is done if numba's target has started already, or if this numba
    has no such check.
    """
    if "numba.np.arraymath" in sys.modules or importlib.util.find_spec("scipy") is None:
        return
    try:
        from numba.np import linalg

        real = linalg.ensure_blas
    except (ImportError, AttributeError):  # another numba layout: leave its start-up as it is
        return
    linalg.ensure_blas = _blas_later
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        linalg.ensure_blas = real


def _blas_later() -> None:
    """Stands in for ``numba.np.linalg.ensure_blas`` while `_defer_scipy_linalg` imports ``arraymath``."""


class HoldsKernels:
    """Pickling and copying of an env that holds ``env_kernels(self._plant)`` as ``self._kernels``
    (compiled code is not copied: it is looked up again from the plant)."""

    _plant: PlantModel

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_kernels"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._kernels = env_kernels(self._plant)
