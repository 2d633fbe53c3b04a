"""A local Ray instance on this machine, bound to 127.0.0.1: start it, find its processes, end them.

`start_local_ray` is how the studies start a local instance (the job layer's ``ray`` backend,
`pneumatic_gym.studies.jobs`, and `pneumatic_gym.studies.ray_cost`); `stop_local_ray` shuts it down
and ends, by pid, whatever of its processes outlive the shutdown. The instance's processes are the
descendants of the process that started it (Linux ``/proc``).

Standard library only (no import of the package's own modules, nor of Ray at import time): the timed
processes of `pneumatic_gym.studies.ray_cost` load this file by its path, so that their ``import ray``
and ``ray.init`` are measured without the package's imports (numpy, numba, gymnasium) in the driver.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = ["alive", "descendants", "end_processes", "loopback", "memory_kib", "start_local_ray",
           "stop_local_ray"]  # fmt: skip


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (Linux /proc; empty elsewhere)."""
    children: dict[int, list[int]] = {}
    proc = Path("/proc")
    if not proc.is_dir():
        return []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    out, stack = [], [pid]
    while stack:
        for child in children.get(stack.pop(), []):
            out.append(child)
            stack.append(child)
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` is a running process (not ended, not a zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def end_processes(pids: Sequence[int], timeout: float = 10.0) -> list[int]:
    """Wait for ``pids`` to end, then SIGKILL the survivors (by pid); returns those that were killed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    killed = []
    for p in pids:
        if alive(p):
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)
                killed.append(p)
    return killed


def memory_kib(pid: int) -> tuple[int, int | None]:
    """``(resident, proportional)`` memory of a process in KiB: ``VmRSS`` of ``/proc/<pid>/status`` (every
    page it maps that is in memory, shared ones included) and ``Pss`` of ``/proc/<pid>/smaps_rollup``
    (each shared page divided among the processes that map it; None where the kernel has no rollup).
    ``(0, None)`` for a process that has ended."""
    rss, pss = 0, None
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1])
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                pss = int(line.split()[1])
    return rss, pss


@contextlib.contextmanager
def loopback(ray: Any) -> Iterator[None]:
    """Let ``_node_ip_address="127.0.0.1"`` mean the loopback address.

    Ray 2.61 replaces 127.0.0.1 by the network interface's address on Linux (``resolve_ip_for_localhost``,
    unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` was set before ``import ray``), so a local instance
    would listen on the network; a single-node instance needs no other address.
    """
    from ray._private import ray_constants

    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved


def start_local_ray(ray: Any, cpus: int) -> None:
    """Start a local Ray instance of ``cpus`` CPUs for this process: bound to 127.0.0.1 (`loopback`),
    ``include_dashboard=False`` (the dashboard's head process still runs, without its web front end), the
    workers' output not echoed to the driver, Ray's own log at warnings.

    Parameters
    ----------
    ray : module
        The imported ``ray``.
    cpus : int
        The CPUs the instance offers its tasks.
    """
    with loopback(ray):
        ray.init(num_cpus=int(cpus), include_dashboard=False, _node_ip_address="127.0.0.1",
                 log_to_driver=False, logging_level="warning")  # fmt: skip


def stop_local_ray(ray: Any, before: Iterable[int]) -> list[int]:
    """Shut down the local instance this process started and end its processes.

    Parameters
    ----------
    ray : module
        The imported ``ray``.
    before : iterable of int
        This process's descendants before the instance started (`descendants`): the others are the
        instance's (its workers are children of its raylet).

    Returns
    -------
    list of int
        The pids still running 10 s after ``ray.shutdown()``, which were killed.
    """
    known = set(before)
    ours = [p for p in descendants(os.getpid()) if p not in known]
    ray.shutdown()
    return end_processes(ours)
