"""Job functions for tests/test_jobs.py (module level, so spawned and Ray workers import them)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from pneumatic_gym.studies.jobs import WithFiles


def square(x: int, delay: float = 0.0, marks: str | None = None) -> dict:
    """``x`` squared; leaves a file in ``marks`` per call (to count runs), sleeps ``delay`` s first."""
    if marks is not None:
        Path(marks).mkdir(parents=True, exist_ok=True)
        with open(Path(marks) / f"{x}", "a") as fh:
            fh.write(f"{os.getpid()}\n")
    time.sleep(delay)
    print(f"squaring {x}")
    return {"x": x, "square": x * x, "pair": (x, 0.1 * x)}


def fail_on(x: int, bad: int) -> dict:
    """Raises for ``x == bad``."""
    if x == bad:
        raise ValueError(f"refusing x = {x}")
    return {"x": x}


def with_files(x: int) -> WithFiles:
    """A result and two files."""
    return WithFiles({"x": x}, {"model.bin": bytes([x, 1, 2]), "sub/curve.csv": f"t,x\n0,{x}\n".encode()})


def die_once(x: int, marks: str) -> dict:
    """The first call for ``x`` kills its own process (a lost worker); later calls return."""
    marker = Path(marks) / f"died-{x}"
    if not marker.exists():
        Path(marks).mkdir(parents=True, exist_ok=True)
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return {"x": x, "pid": os.getpid()}


def where() -> dict:
    """Where this worker imports the project's packages from."""
    import benchmarks
    import controllers
    import pneumatic_gym

    return {m.__name__: str(Path(m.__file__).resolve().parent.parent)
            for m in (benchmarks, controllers, pneumatic_gym)}


def blas_threads() -> list[int]:
    """The thread count of every BLAS library loaded here (numpy's OpenBLAS)."""
    import numpy  # noqa: F401 - loads the BLAS
    from threadpoolctl import threadpool_info

    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def node_ip() -> str:
    """The address of the Ray node this job runs on."""
    import ray

    return ray.util.get_node_ip_address()
