"""The one rule for comparing numbers computed now with numbers stored on some other machine.

The runs are deterministic: on one machine, the same code and seeds give the same numbers bit for bit,
and the tests that compare two runs of one session keep ``==``. Numbers *stored* on one machine and
computed again on another differ in their last bits: NumPy picks its SIMD loops for ``exp``, ``sin``,
``tanh``, ... at run time from the CPU's instruction sets (``np.show_runtime()``), numba compiles for the
host CPU, and libm and BLAS builds differ. So every pin (``tests/data/regression_reference.json``, the
recorded trajectories of ``tests/data/reference_trajectories.npz``, a shipped file's contents) is
compared with a stated tolerance, as NumPy's and SciPy's own cross-platform tests compare with
``assert_allclose``:

- continuous values: ``|got - want| <= ATOL + RTOL * |want|`` (`RTOL` relative, `ATOL` an absolute floor
  for values near zero, such as an overshoot of 0 % or a steady-state error of micrometres);
  float32 arrays get one float32 rounding (`RTOL_FLOAT32`), since a float64 result that moved in its
  last bit may round to the neighbouring float32;
- times that are multiples of the sample time (rise, settling and recovery times): within one sample,
  ``|got - want| <= dt + ATOL + RTOL * |want|`` (a threshold crossed one sample earlier or later);
- booleans, verdicts, counts, strings, ``None`` and NaN: exactly.

The tolerance is about a million times the last-bit differences seen between instruction sets (about
1e-15 relative) and a thousand times smaller than the smallest change the pins exist to catch (a
flipped claim margin, a moved scoring window, a changed trajectory: tests/test_pins.py measures each).
`deviations` reports each value's distance in units of its tolerance (1 is the edge).
"""

from __future__ import annotations

import math
import platform
from collections.abc import Collection, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

RTOL = 1e-9
"""Relative tolerance of a continuous value (float64)."""

ATOL = 1e-12
"""Absolute floor of the tolerance, for values at or near zero (in the value's SI unit)."""

RTOL_FLOAT32 = float(np.finfo(np.float32).eps)
"""Relative tolerance of a float32 value: one float32 rounding (about 1.2e-7)."""

TIME_SAMPLES = 1
"""Times that are multiples of the sample time agree to within this many samples."""


def tolerance(want: float, *, rtol: float = RTOL, time_step: float | None = None) -> float:
    """The allowed ``|got - want|`` for a stored value ``want``.

    Parameters
    ----------
    want : float
        The stored value.
    rtol : float
        The relative tolerance (`RTOL`; `RTOL_FLOAT32` for float32 values).
    time_step : float or None
        The sample time (s) when ``want`` is a time on the sample grid: `TIME_SAMPLES` samples more.

    Returns
    -------
    float
    """
    return ATOL + rtol * abs(want) + (0.0 if time_step is None else TIME_SAMPLES * time_step)


def _leaf(got: Any, want: Any, time_step: float | None) -> float:
    exact = (bool, str, type(None))
    if isinstance(want, exact) or isinstance(got, exact):
        return 0.0 if type(got) is type(want) and got == want else math.inf
    if isinstance(want, int) and isinstance(got, int):  # counts
        return 0.0 if got == want else math.inf
    if not (isinstance(want, (int, float)) and isinstance(got, (int, float))):
        raise TypeError(f"cannot compare {type(got).__name__} with stored {type(want).__name__}")
    got, want = float(got), float(want)
    if math.isnan(want) or math.isnan(got) or math.isinf(want) or math.isinf(got):
        return 0.0 if got == want or (math.isnan(got) and math.isnan(want)) else math.inf
    return abs(got - want) / tolerance(want, time_step=time_step)


def _array(got: np.ndarray, want: np.ndarray) -> float:
    if got.dtype != want.dtype or got.shape != want.shape:
        return math.inf
    if not np.issubdtype(want.dtype, np.floating):  # bool, integer, string arrays: exactly
        return 0.0 if np.array_equal(got, want) else math.inf
    g, w = got.astype(np.float64), want.astype(np.float64)
    if not np.array_equal(np.isnan(g), np.isnan(w)) or not np.array_equal(g[np.isinf(w)], w[np.isinf(w)]):
        return math.inf
    finite = np.isfinite(w)
    if not finite.any():
        return 0.0
    rtol = RTOL_FLOAT32 if want.dtype == np.float32 else RTOL
    return float(np.max(np.abs(g[finite] - w[finite]) / (ATOL + rtol * np.abs(w[finite]))))


def deviations(got: Any, want: Any, *, times: Collection[str] = (), time_step: float | None = None,
               where: str = "") -> list[tuple[str, float]]:  # fmt: skip
    """Each stored value's deviation in units of its tolerance, ``(path, ratio)``; ``<= 1`` passes.

    Parameters
    ----------
    got, want : Any
        The values computed now and the stored ones: numbers, booleans, strings, ``None``, NumPy
        arrays, and dicts and lists of them (JSON as loaded). A missing or extra key, a list of another
        length, an array of another dtype or shape, or a changed exact value is ``inf``.
    times : collection of str
        Dict keys whose values are times on the sample grid (compared within `TIME_SAMPLES` samples).
    time_step : float or None
        The sample time (s); required when ``times`` is given.
    where : str
        A prefix for the paths.

    Returns
    -------
    list of (str, float)
        One entry per compared leaf (an array is one leaf: its largest element deviation).

    Raises
    ------
    ValueError
        When ``times`` is given without ``time_step``.

    Examples
    --------
    >>> deviations({"iae": 0.25, "holds": True}, {"iae": 0.25 + 2.5e-10, "holds": False})
    [('iae', 0.996...), ('holds', inf)]
    >>> [(p, r <= 1.0) for p, r in deviations({"settling_time": 0.505}, {"settling_time": 0.5},
    ...                                        times={"settling_time"}, time_step=0.005)]  # one sample late
    [('settling_time', True)]
    """
    if times and time_step is None:
        raise ValueError("deviations: times given without time_step")
    out: list[tuple[str, float]] = []

    def walk(g: Any, w: Any, path: str, step: float | None) -> None:
        if isinstance(w, Mapping):
            if not isinstance(g, Mapping) or set(g) != set(w):
                out.append((path, math.inf))
                return
            for key, value in w.items():
                walk(
                    g[key], value, f"{path}/{key}" if path else str(key), time_step if key in times else None
                )
        elif isinstance(w, np.ndarray) or isinstance(g, np.ndarray):
            same_kind = isinstance(g, np.ndarray) and isinstance(w, np.ndarray)
            out.append((path, _array(g, w) if same_kind else math.inf))
        elif isinstance(w, Sequence) and not isinstance(w, str):
            if not isinstance(g, Sequence) or isinstance(g, str) or len(g) != len(w):
                out.append((path, math.inf))
                return
            for i, (a, b) in enumerate(zip(g, w, strict=True)):
                walk(a, b, f"{path}[{i}]", step)
        else:
            out.append((path, _leaf(g, w, step)))

    walk(got, want, where, None)
    return out


def worst(got: Any, want: Any, **kwargs: Any) -> tuple[float, str]:
    """The largest deviation (in tolerances) of `deviations` and where it is; ``(0.0, "")`` for none."""
    return max(((r, p) for p, r in deviations(got, want, **kwargs)), default=(0.0, ""))


def assert_pinned(got: Any, want: Any, **kwargs: Any) -> None:
    """Assert every value of ``got`` is within its tolerance of the stored ``want`` (`deviations`).

    Raises
    ------
    AssertionError
        Listing each value outside its tolerance with the deviation in tolerances.
    """
    bad = [(p, r) for p, r in deviations(got, want, **kwargs) if not r <= 1.0]
    if bad:
        lines = [f"{p or '(value)'}: {r:.3g} x its tolerance" for p, r in bad[:20]]
        more = f"\n... and {len(bad) - 20} more" if len(bad) > 20 else ""
        raise AssertionError(f"{len(bad)} pinned values differ:\n" + "\n".join(lines) + more)


# -- the machine a pin was written on --------------------------------------------------------------


def numpy_simd() -> dict[str, list[str]]:
    """NumPy's SIMD extensions as ``np.show_runtime()`` reports them: the build's baseline, and the
    run-time dispatch targets this CPU has (``found``, those NumPy uses) and has not (``not_found``).

    Returns
    -------
    dict
        ``{"baseline": [...], "found": [...], "not_found": [...]}`` (feature names of this NumPy version:
        ``X86_V3``, ``X86_V4`` from NumPy 2.4 on; ``AVX2``, ``AVX512F``, ... before).
    """
    try:
        from numpy._core import _multiarray_umath as umath  # NumPy >= 2
    except ImportError:  # pragma: no cover - NumPy 1.x
        from numpy.core import _multiarray_umath as umath  # type: ignore[no-redef]
    enabled = umath.__cpu_features__
    dispatch = list(umath.__cpu_dispatch__)
    return {
        "baseline": list(umath.__cpu_baseline__),
        "found": [f for f in dispatch if enabled.get(f)],
        "not_found": [f for f in dispatch if not enabled.get(f)],
    }


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else `platform.processor`)."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """What a pin file records about the machine that wrote it: CPU, NumPy's SIMD, BLAS, versions."""
    versions = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "numba", "llvmlite"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        blas_name = f"{blas.get('name')} {blas.get('version')}"
    except (TypeError, KeyError):  # NumPy < 1.26: no dict form
        blas_name = None
    return {
        "cpu": cpu_model(),
        "architecture": platform.machine(),
        "system": f"{platform.system()} {platform.release()}",
        "numpy_simd": numpy_simd(),
        "numpy_blas": blas_name,
        "versions": versions,
    }
