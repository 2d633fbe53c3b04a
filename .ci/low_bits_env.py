"""Print the environment of CI's second configuration: the same code, other low bits.

    env $(python .ci/low_bits_env.py CACHE_DIR) python -m pytest -m pinned

- ``NPY_DISABLE_CPU_FEATURES``: every run-time SIMD dispatch target NumPy found on this CPU (the names of
  the running NumPy version, as ``np.show_runtime()`` lists them: ``X86_V3`` and ``X86_V4`` from NumPy 2.4
  on, ``AVX2``, ``AVX512F``, ... before), so NumPy runs its baseline loops (``np.tanh`` and others then
  round differently). Left out when NumPy found none (nothing to disable).
- ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA`` (with glibc only; the names of glibc before 2.33 end in
  ``_Usable``): glibc's libm then takes its SSE2 ``exp``, ``log``, ``pow``, ``sin``, ``cos``, ... instead of
  the FMA ones, which round some results differently (NumPy calls them for float64 where it has no
  SIMD loop of its own for this CPU, numba's compiled kernels call them too).
- ``NUMBA_CPU_NAME=generic`` (numba then also leaves out the host's CPU features): the kernels compiled
  for a generic CPU of the architecture, cached in ``CACHE_DIR`` apart from the host build.

tests/test_pins.py reports which knob changed bits on the machine it runs on.
"""

from __future__ import annotations

import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.pins import numpy_simd  # noqa: E402


def assignments(cache_dir: str) -> list[str]:
    """``NAME=value`` strings (no spaces in values) for ``env``."""
    out = []
    found = numpy_simd()["found"]
    if found:
        out.append("NPY_DISABLE_CPU_FEATURES=" + ",".join(found))
    libc, version = platform.libc_ver()
    if libc == "glibc" and platform.machine() in ("x86_64", "AMD64"):
        old = tuple(int(v) for v in version.split(".")[:2]) < (2, 33)
        out.append(
            "GLIBC_TUNABLES=glibc.cpu.hwcaps="
            + ",".join(f"-{f}{'_Usable' if old else ''}" for f in ("AVX2", "FMA"))
        )
    out += ["NUMBA_CPU_NAME=generic", f"NUMBA_CACHE_DIR={cache_dir}"]
    return out


if __name__ == "__main__":
    if len(sys.argv) != 2 or " " in sys.argv[1]:
        raise SystemExit(f"usage: python {sys.argv[0]} CACHE_DIR (a folder without spaces)")
    print(" ".join(assignments(sys.argv[1])))
