"""What a local Ray instance costs here: import, start, tasks, memory, shutdown.

    pneumatic-gym ray-cost              # 3 runs: median and range of each figure
    pneumatic-gym ray-cost --runs 5 --tasks 1000 --round-trips 200

Each run is a fresh interpreter (``sys.executable -c ...``, its own ``RAY_TMPDIR`` in a temporary
folder, usage statistics off, no ``RAY_ADDRESS``) that measures, in this order:

* ``import ray``: the import alone, timed inside the process (the interpreter's start not included; the
  files are in the OS cache after the first run);
* ``ray.init`` of a local instance as the job layer starts one (`local_ray.start_local_ray`: ``--cpus``
  CPUs, 127.0.0.1, ``include_dashboard=False``);
* the driver's memory right after: ``VmRSS`` (and ``Pss``) of its own process. The process has imported
  Ray and nothing of this package: it loads this file and `local_ray` (standard library only) by path,
  so the figures are Ray's, not numpy's or numba's;
* the first task (an empty remote function: a worker process starts), ``--tasks`` tasks submitted at
  once (from the first submission to the last result, over their number) and ``--round-trips`` tasks
  one ``ray.get`` at a time (per task);
* the instance's memory after those tasks: ``VmRSS`` summed over its processes (the process's
  descendants: GCS, raylet, the monitors, the dashboard's head process, which Ray starts without its
  web front end, the agents, the idle workers; each process's shared pages counted in full, so an upper
  bound on what they take together) and ``Pss`` summed (each shared page divided among the processes
  that map it, the driver among them: the instance's share);
* ``ray.shutdown`` with the instance's processes ended (`local_ray.stop_local_ray`).

The pip install's time and size are not measured here (docs/scaling.md has them, timed by hand).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from types import ModuleType
from typing import Any

_HERE = Path(__file__).resolve().parent
GIB = 1024 * 1024  # KiB per GiB

_CHILD = """
import importlib.util, json, sys
spec = importlib.util.spec_from_file_location("ray_cost_child", sys.argv[1])
cost = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cost)
print(json.dumps(cost.measure(*map(int, sys.argv[2:]))))
"""
"""What each timed process runs: this file loaded by its path (not through the package, whose import
would load numpy, numba and gymnasium into the driver), then `measure`."""

TIMEOUT_S = 600.0
"""Longest a run may take before its process and the instance's processes are ended (by pid)."""


def _load_sibling(name: str) -> ModuleType:
    """A module of this folder loaded by its path, without importing the package."""
    spec = importlib.util.spec_from_file_location(f"ray_cost_{name}", _HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _process_name(pid: int) -> str:
    """A short name for a process: ``raylet``, ``ray::IDLE``, ``log_monitor.py`` (a Python script's)."""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    words = [a.decode(errors="replace") for a in args if a]
    if not words:
        return "?"
    first = words[0].split()[0]
    if Path(first).name.startswith("python"):
        script = next((w for w in words[1:] if not w.startswith("-")), first)
        return Path(script).name
    return first if first.startswith("ray::") else Path(first).name


def measure(cpus: int, tasks: int, round_trips: int) -> dict[str, Any]:
    """One run's figures, in a fresh process that has not imported Ray (see the module's docstring).

    Returns
    -------
    dict
        Seconds (``import_s``, ``init_s``, ``first_task_s``, ``task_at_once_s``, ``task_round_trip_s``,
        ``shutdown_s``), the driver's memory (``driver_kib``: ``[VmRSS, Pss]``) and the instance's
        (``instance``: ``[name, VmRSS, Pss]`` per process, KiB), ``killed`` (processes still running
        10 s after the shutdown), ``ray_version``.
    """
    t0 = time.perf_counter()
    import ray

    out: dict[str, Any] = {"import_s": time.perf_counter() - t0, "ray_version": ray.__version__}
    local_ray = _load_sibling("local_ray")
    before = local_ray.descendants(os.getpid())
    t0 = time.perf_counter()
    local_ray.start_local_ray(ray, cpus)
    try:
        out["init_s"] = time.perf_counter() - t0
        out["driver_kib"] = list(local_ray.memory_kib(os.getpid()))

        @ray.remote
        def noop() -> None:
            return None

        t0 = time.perf_counter()
        ray.get(noop.remote())
        out["first_task_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ray.get([noop.remote() for _ in range(tasks)])
        out["task_at_once_s"] = (time.perf_counter() - t0) / tasks
        t0 = time.perf_counter()
        for _ in range(round_trips):
            ray.get(noop.remote())
        out["task_round_trip_s"] = (time.perf_counter() - t0) / round_trips
        procs = [p for p in local_ray.descendants(os.getpid()) if p not in before]
        out["instance"] = [[_process_name(p), *local_ray.memory_kib(p)] for p in procs]
    finally:
        t0 = time.perf_counter()
        out["killed"] = len(local_ray.stop_local_ray(ray, before))
        out["shutdown_s"] = time.perf_counter() - t0
    return out


def run_once(cpus: int, tasks: int, round_trips: int, timeout: float = TIMEOUT_S) -> dict[str, Any]:
    """`measure` in a fresh interpreter; if it runs past ``timeout`` s, it and the instance's processes are
    ended by pid."""
    from pneumatic_gym.studies.local_ray import descendants, end_processes

    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    with tempfile.TemporaryDirectory(prefix="ray-cost-") as tmp:  # short: Ray's socket paths have a limit
        env["RAY_TMPDIR"] = tmp
        cmd = [sys.executable, "-c", _CHILD, __file__, str(cpus), str(tasks), str(round_trips)]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            ours = descendants(proc.pid)
            proc.kill()
            proc.communicate()
            end_processes(ours, timeout=5)
            raise RuntimeError(f"a run took more than {timeout:g} s; its processes were ended") from None
    if proc.returncode != 0:
        raise RuntimeError(f"a run failed (exit status {proc.returncode}):\n{stderr.strip()}")
    return json.loads(stdout.strip().splitlines()[-1])


def _loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def _spread(values: list[float], unit: str, scale: float, digits: int) -> str:
    """``median unit (min-max over n runs)``, values multiplied by ``scale``."""
    v = [x * scale for x in values]
    med = f"{statistics.median(v):.{digits}f} {unit}"
    if len(v) == 1:
        return med
    return f"{med}  ({min(v):.{digits}f}-{max(v):.{digits}f} over {len(v)} runs)"


def _processes(instance: list[list[Any]]) -> str:
    """``gcs_server, raylet, ..., 2 x ray::IDLE`` (names in the order seen, repeats counted)."""
    counts = Counter(name for name, *_ in instance)
    return ", ".join(name if n == 1 else f"{n} x {name}" for name, n in counts.items())


def report(runs: list[dict[str, Any]], tasks: int, round_trips: int) -> list[tuple[str, str]]:
    """The printed rows: ``(what, figure)``."""

    def col(key: str) -> list[float]:
        return [r[key] for r in runs]

    sizes = [len(r["instance"]) for r in runs]
    count = str(sizes[0]) if min(sizes) == max(sizes) else f"{min(sizes)}-{max(sizes)}"
    rss = [sum(p[1] for p in r["instance"]) for r in runs]
    pss = [sum(p[2] or 0 for p in r["instance"]) for r in runs]
    return [
        ("import ray", _spread(col("import_s"), "s", 1, 2)),
        ("ray.init of a local instance", _spread(col("init_s"), "s", 1, 1)),
        ("the first task (a worker starts)", _spread(col("first_task_s"), "s", 1, 2)),
        (f"a task, {tasks} submitted at once", _spread(col("task_at_once_s"), "ms each", 1e3, 2)),
        (f"a task, one round trip at a time ({round_trips} in a row)",
         _spread(col("task_round_trip_s"), "ms", 1e3, 2)),
        (f"memory of the local instance ({count} processes), VmRSS summed",
         _spread(rss, "GiB", 1 / GIB, 2)),
        ("  the same, Pss summed", _spread(pss, "GiB", 1 / GIB, 2)),
        ("the driver after import ray and ray.init, VmRSS", _spread([r["driver_kib"][0] for r in runs],
                                                                    "GiB", 1 / GIB, 2)),
        ("ray.shutdown (the instance's processes ended)", _spread(col("shutdown_s"), "s", 1, 1)),
    ]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="fresh processes, one instance each (default 3)")
    parser.add_argument("--cpus", type=int, default=2, help="the local instance's CPUs (default 2)")
    parser.add_argument("--tasks", type=int, default=1000, help="tasks submitted at once (default 1000)")
    parser.add_argument("--round-trips", type=int, default=200,
                        help="tasks run one ray.get at a time (default 200)")
    parser.add_argument("--out", type=Path, default=None, help="also write every run's figures as JSON here")
    args = parser.parse_args(argv)
    for name in ("runs", "cpus", "tasks", "round_trips"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    if importlib.util.find_spec("ray") is None:
        from pneumatic_gym.studies.jobs import RAY_INSTALL

        print(f"{parser.prog}: error: Ray is not installed ({RAY_INSTALL})", file=sys.stderr)
        return 2
    load_before = _loadavg()
    runs = []
    for i in range(args.runs):
        runs.append(run_once(args.cpus, args.tasks, args.round_trips))
        print(f"run {i + 1} of {args.runs} done", file=sys.stderr)
    load_after = _loadavg()
    print(f"Ray {runs[0]['ray_version']}, a local instance of {args.cpus} CPUs (127.0.0.1, "
          f"include_dashboard=False), {args.runs} run(s), each a fresh process; load average {load_before} "
          f"before, {load_after} after")  # fmt: skip
    rows = report(runs, args.tasks, args.round_trips)
    width = max(len(what) for what, _ in rows)
    for what, figure in rows:
        print(f"  {what:<{width}}  {figure}")
    print(f"  (processes of the instance: {_processes(runs[-1]['instance'])})")
    left = sum(r["killed"] for r in runs)
    if left:
        print(f"  ({left} process(es) outlived ray.shutdown and were ended by pid)")
    if args.out is not None:
        from pneumatic_gym.evaluation.io import write_json_atomic

        write_json_atomic(args.out, {"cpus": args.cpus, "tasks": args.tasks, "round_trips": args.round_trips,
                                     "loadavg": [load_before, load_after], "runs": runs})  # fmt: skip
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
