"""Job lists: a study as independent jobs, run in-process, on a local process pool or on Ray, resumable.

A `Job` is a key, a module-level function and its keyword arguments (the job's *description*: plain
JSON values, the whole input of the job). `run_jobs` runs a list of them and returns their results in
the list's order. Each finished job's result is written at once, atomically, to
``<jobs_dir>/<key>.json``; a study started again with the same job list and folder runs only the jobs
that have no result yet (a result file whose description differs is an error, not silently reused).

Backends (the job split is the list's, never the backend's, so every backend gives the same numbers):

* ``local`` with ``workers=1``: one job after the other in this process;
* ``local`` with ``workers=N``: a pool of N spawned processes;
* ``ray``: tasks on a Ray cluster (``address``, else ``RAY_ADDRESS``), or, with neither, on a local Ray
  instance sized to the machine, bound to 127.0.0.1, shut down (its processes ended) before returning.
  A worker or node lost mid-job gets the job re-run by Ray (``retries``), and the study log says so.

What a job prints goes to ``<jobs_dir>/logs/<key>.log``, not to the terminal; the terminal shows one
progress line for the study (jobs done / total, ETA) and the study's log lines, which are also appended
to ``<jobs_dir>/study.log``. A job that raises is reported with its description and traceback
(`JobFailure`) and does not stop the others; it has no result file, so the next run retries it.

A job's function may return `WithFiles` to ship files (model checkpoints) back with its result: they are
written under ``<jobs_dir>/<key>/`` on the machine that runs the study, before the result file, so a
result file always means a complete job (on a cluster the workers need no shared filesystem).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import multiprocessing
import os
import re
import shutil
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pneumatic_gym.evaluation.io import write_atomic, write_atomic_path

__all__ = [
    "BACKENDS",
    "RAY_INSTALL_HINT",
    "Job",
    "WithFiles",
    "JobFailure",
    "JobsFailed",
    "StudyResult",
    "run_jobs",
    "load_result",
    "add_backend_arguments",
    "backend_options",
    "parse_seeds",
    "strip_timings",
]

BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_INSTALL_HINT = 'the ray backend needs Ray: pip install -e ".[ray]"  (or: pip install "ray[default]>=2.9")'
FORMAT = "pneumatic-gym job result"
_KEY = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=+-]*$")


@dataclass(frozen=True)
class Job:
    """One independent unit of a study.

    Attributes
    ----------
    key : str
        Unique within the list; names the result file (letters, digits, ``._=+-``).
    function : callable
        A module-level function (workers import it by name), called as ``function(**description)``.
        It returns plain JSON values (or `WithFiles`), and depends on nothing but its arguments.
    description : mapping
        The keyword arguments, plain JSON values (stored with the result, compared on resume).
    """

    key: str
    function: Callable[..., Any]
    description: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if getattr(self.function, "__module__", None) == "__main__":
            # a study run as ``python -m pneumatic_gym.studies.<name>``: name (and pickle) its function by the
            # module's real name, as every worker imports it, so results match however it was started
            object.__setattr__(self, "function", _importable(self.function))
        if not _KEY.match(self.key):
            raise ValueError(f"job key {self.key!r}: use letters, digits and ._=+- (a file name)")
        try:
            json.dumps(dict(self.description), allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"job {self.key}: the description must be plain JSON values ({exc})") from None

    @property
    def name(self) -> str:
        """``module:function`` of the job's function."""
        return f"{self.function.__module__}:{self.function.__qualname__}"

    def describe(self) -> dict[str, Any]:
        """The job as stored: function name and arguments (JSON round-tripped)."""
        return {"function": self.name, "arguments": _plain(dict(self.description))}


def _importable(function: Callable[..., Any]) -> Callable[..., Any]:
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    if spec is None or not spec.name:
        raise ValueError(f"job function {function.__qualname__} lives in a script: put it in a module")
    import importlib

    module = importlib.import_module(spec.name)
    found = getattr(module, function.__qualname__, None)
    if found is None:
        raise ValueError(f"job function {function.__qualname__} is not a module-level name of {spec.name}")
    return found


@dataclass
class WithFiles:
    """A job's result with files to store beside it: ``files`` maps relative paths to their bytes."""

    result: Any
    files: dict[str, bytes] = field(default_factory=dict)


@dataclass(frozen=True)
class JobFailure:
    """A job that raised (or whose worker was lost more often than Ray retries)."""

    key: str
    description: dict[str, Any]
    error: str
    traceback: str

    def __str__(self) -> str:
        args = json.dumps(self.description.get("arguments", {}), sort_keys=True)
        return f"job {self.key} ({self.description.get('function')} {args}) failed: {self.error}\n" + (
            self.traceback.rstrip()
        )


class JobsFailed(RuntimeError):
    """Raised by `StudyResult.raise_on_failure` when some jobs failed."""

    def __init__(self, failures: Sequence[JobFailure]) -> None:
        self.failures = list(failures)
        super().__init__(
            f"{len(self.failures)} job(s) failed (the others' results are kept; the same command "
            "runs the failed ones again):\n\n" + "\n\n".join(str(f) for f in self.failures)
        )


@dataclass
class StudyResult:
    """What `run_jobs` returns.

    ``results[i]`` is job ``i``'s result (as read back from its file), None where it failed;
    ``timings`` holds the backend-dependent numbers (per job and for the study).
    """

    jobs: list[Job]
    results: list[Any]
    failures: list[JobFailure]
    timings: dict[str, Any]
    jobs_dir: Path

    @property
    def ok(self) -> bool:
        """True when every job has a result."""
        return not self.failures

    def raise_on_failure(self) -> StudyResult:
        """Raise `JobsFailed` (with every failure's description and traceback) if any job failed."""
        if self.failures:
            raise JobsFailed(self.failures)
        return self

    def exit_on_failure(self) -> StudyResult:
        """For command lines: exit with status 1 and every failure's description and traceback."""
        if self.failures:
            raise SystemExit(str(JobsFailed(self.failures)))
        return self

    def files_dir(self, key: str) -> Path:
        """Where job ``key``'s files (`WithFiles`) are stored."""
        return self.jobs_dir / key


# -- helpers for entry points ----------------------------------------------------------------------


def add_backend_arguments(parser: argparse.ArgumentParser, jobs_help: str | None = None) -> None:
    """``--backend``, ``--jobs`` and ``--address`` for an entry point that runs a job list."""
    group = parser.add_argument_group("where the jobs run (docs/scaling.md)")
    group.add_argument("--backend", choices=BACKENDS, default="local",
                       help="local (this process, or a process pool with --jobs N) or ray")  # fmt: skip
    group.add_argument("--jobs", type=int, default=None, metavar="N",
                       help=jobs_help or "local: N worker processes (default 1: in this process); "
                       "ray without an address: the local instance's CPUs (default: all)")  # fmt: skip
    group.add_argument("--address", default=None,
                       help="ray: an existing cluster's address (default: RAY_ADDRESS, else a local "
                       "instance started and stopped by this command)")  # fmt: skip


def backend_options(
    args: argparse.Namespace, parser: argparse.ArgumentParser | None = None
) -> dict[str, Any]:
    """`run_jobs` keywords from `add_backend_arguments`'s options (checked)."""
    jobs = getattr(args, "jobs", None)
    if jobs is not None and jobs < 1:
        msg = f"--jobs must be at least 1, got {jobs}"
        if parser is not None:
            parser.error(msg)
        raise ValueError(msg)
    if args.address and args.backend != "ray":
        msg = "--address needs --backend ray"
        if parser is not None:
            parser.error(msg)
        raise ValueError(msg)
    return {"backend": args.backend, "workers": jobs, "address": args.address}


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> ``[0, 1, 2, 3, 4]``; ``"0,3,7-9"`` -> ``[0, 3, 7, 8, 9]`` (duplicates dropped)."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            lo, sep, hi = part[1:].partition("-")  # a leading minus is a sign
            if sep:
                a, b = int(part[0] + lo), int(hi)
                if b < a:
                    raise ValueError
                seeds += range(a, b + 1)
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"seeds must look like 0-4 or 0,3,7-9, got {text!r}") from None
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    return list(dict.fromkeys(seeds))


def strip_timings(doc: Any) -> Any:
    """``doc`` without its top-level ``timings`` and ``provenance`` keys (what must match everywhere)."""
    if isinstance(doc, Mapping):
        return {k: v for k, v in doc.items() if k not in ("timings", "provenance")}
    return doc


def load_result(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A result file as written by `run_jobs`."""
    return json.loads(Path(path).read_text())


# -- running one job (in any process) --------------------------------------------------------------


def _plain(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples become lists), so every backend returns the same."""
    return json.loads(json.dumps(value, allow_nan=True))


@contextlib.contextmanager
def _captured(log: io.TextIOBase) -> Iterator[None]:
    with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        yield


BLAS_THREADS = 1
"""BLAS threads of every job, on every backend: a batched product's last bit depends on the thread count
(measured here: one ulp in a tuning objective between 1 and 2 OpenBLAS threads, and Ray's workers run with
one, its default ``OMP_NUM_THREADS``); OpenBLAS defaults to the machine's core count otherwise."""


def _one_blas_thread() -> Any:
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=BLAS_THREADS, user_api="blas")


def _execute(job: Job, log_path: str | None = None) -> dict[str, Any]:
    """Run ``job``; never raises for the job's own errors. Returns an outcome dict."""
    wall, cpu, started = time.perf_counter(), time.process_time(), time.time()
    buffer = io.StringIO()
    log: Any = buffer
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        log = open(log_path, "w", buffering=1)  # noqa: SIM115 - closed below
    outcome: dict[str, Any]
    try:
        with _captured(log), _one_blas_thread():
            try:
                value = job.function(**dict(job.description))
                files: dict[str, bytes] = {}
                if isinstance(value, WithFiles):
                    value, files = value.result, dict(value.files)
                outcome = {"ok": True, "result": _plain(value), "files": files}
            except (Exception, SystemExit) as exc:  # a job's failure is data, not the study's end
                tb = traceback.format_exc()
                print(tb, file=log)
                outcome = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "traceback": tb}
    finally:
        if log is not buffer:
            log.close()
    outcome["log"] = buffer.getvalue() if log is buffer else None
    outcome["timings"] = {
        "wall_s": round(time.perf_counter() - wall, 4),
        "cpu_s": round(time.process_time() - cpu, 4),
        "started_unix": round(started, 3),
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }
    return outcome


def _execute_in_worker(job: Job, log_path: str) -> dict[str, Any]:
    # pool workers: the parent handles Ctrl-C; a worker dies with its pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return _execute(job, log_path)


# -- progress and the study log --------------------------------------------------------------------


class _Progress:
    """One bar for the study: jobs done / total and the ETA (tqdm if installed, else printed lines)."""

    def __init__(self, total: int, done: int, log_file: Path, enabled: bool) -> None:
        self.total, self.done, self.started_with = total, done, done
        self.t0 = time.perf_counter()
        self.log_file = log_file
        self.enabled = enabled
        self.bar = None
        if enabled and total > done:
            try:
                from tqdm import tqdm
            except ImportError:
                pass
            else:
                self.bar = tqdm(total=total, initial=done, unit="job", file=sys.stderr, dynamic_ncols=True,
                                mininterval=0.5, smoothing=0.0)  # fmt: skip

    def eta(self) -> str:
        ran = self.done - self.started_with
        if ran <= 0:
            return "?"
        left = (time.perf_counter() - self.t0) / ran * (self.total - self.done)
        return time.strftime("%H:%M:%S", time.gmtime(left)) if left < 86400 else f"{left / 3600:.0f} h"

    def say(self, text: str) -> None:
        """A line for the study log (and the terminal)."""
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        self.log_file.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_file, "a") as fh:
            fh.write(f"{stamp} {text}\n")
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def advance(self, text: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            self.say(text)
        else:
            self.say(f"[{self.done}/{self.total} jobs, ETA {self.eta()}] {text}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# -- the study -------------------------------------------------------------------------------------


def run_jobs(
    jobs: Sequence[Job],
    jobs_dir: str | os.PathLike[str],
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    retries: int = 3,
    progress: bool = True,
    name: str = "study",
) -> StudyResult:
    """Run the jobs that have no result in ``jobs_dir`` yet; return every job's result, in order.

    Parameters
    ----------
    jobs : sequence of Job
        The study; keys unique.
    jobs_dir : path
        The run's job folder: ``<key>.json`` per finished job, ``<key>/`` its files, ``logs/<key>.log``
        its output, ``study.log`` the study's log lines.
    backend : {"local", "ray"}
    workers : int, optional
        ``local``: processes (None or 1: this process). ``ray`` on a local instance: its CPUs
        (default: all of the machine's); ignored with an address.
    address : str, optional
        ``ray``: the cluster to join (default ``RAY_ADDRESS``; neither: a local instance).
    retries : int
        ``ray``: re-runs of a job whose worker or node was lost (a job that raises is not re-run).
    progress : bool
        Show the progress bar and log lines on stderr (the study log file is written either way).
    """
    jobs = list(jobs)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"job keys must be unique, repeated: {', '.join(dup)}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; backends are {', '.join(BACKENDS)}")
    folder = Path(jobs_dir)
    folder.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    stored: dict[str, dict[str, Any]] = {}
    for job in jobs:
        path = folder / f"{job.key}.json"
        if path.is_file():
            doc = load_result(path)
            if doc.get("description") != job.describe():
                raise ValueError(
                    f"{path} holds the result of a different job ({doc.get('description')}, now "
                    f"{job.describe()}): give this study another output folder, or delete that one"
                )
            stored[job.key] = doc
    todo = [j for j in jobs if j.key not in stored]
    bar = _Progress(len(jobs), len(jobs) - len(todo), folder / "study.log", progress)
    failures: list[JobFailure] = []
    backend_info: dict[str, Any] = {"backend": backend}

    def finish(job: Job, outcome: dict[str, Any], extra: Mapping[str, Any] | None = None) -> None:
        timings = {**outcome.get("timings", {}), **(extra or {})}
        if outcome.get("log") is not None:
            write_atomic(folder / "logs" / f"{job.key}.log", lambda f: f.write(outcome["log"]))
        if not outcome["ok"]:
            failure = JobFailure(job.key, job.describe(), outcome["error"], outcome.get("traceback", ""))
            failures.append(failure)
            bar.advance(f"FAILED {job.key}: {outcome['error']} (traceback in "
                        f"{folder / 'logs' / (job.key + '.log')})")  # fmt: skip
            return
        files = outcome.get("files") or {}
        if files:
            target = folder / job.key
            if target.exists():
                shutil.rmtree(target)  # a half-written earlier attempt
            for rel, data in files.items():
                write_atomic_path(target / rel, lambda tmp, data=data: Path(tmp).write_bytes(data))
        doc = {"format": FORMAT, "key": job.key, "description": job.describe(), "result": outcome["result"],
               "files": sorted(files), "timings": timings}  # fmt: skip
        text = json.dumps(doc, indent=1, allow_nan=True)
        write_atomic(folder / f"{job.key}.json", lambda f: f.write(text + "\n"))
        stored[job.key] = json.loads(text)
        bar.advance(f"done {job.key} in {timings.get('wall_s', 0.0):.1f} s")

    try:
        if todo:
            bar.say(f"{name}: {len(todo)} of {len(jobs)} jobs to run ({len(jobs) - len(todo)} have results "
                    f"in {folder}), backend {backend}")  # fmt: skip
        if not todo:
            pass
        elif backend == "ray":
            backend_info.update(_run_ray(todo, folder, finish, bar, workers, address, retries))
        elif (workers or 1) > 1 and len(todo) > 1:
            backend_info.update(_run_pool(todo, folder, finish, bar, int(workers or 1)))
        else:
            backend_info["workers"] = 1
            for job in todo:
                finish(job, _execute(job, str(folder / "logs" / f"{job.key}.log")))
    except KeyboardInterrupt:
        bar.say(f"{name}: interrupted; {len(stored)} of {len(jobs)} jobs have results, the same command "
                "runs the rest")  # fmt: skip
        raise
    finally:
        bar.close()
    failed = {f.key for f in failures}
    results = [stored[j.key]["result"] if j.key in stored else None for j in jobs]
    if failures:
        bar.say(f"{name}: {len(failures)} job(s) failed: {', '.join(sorted(failed))}")
    timings = {
        **backend_info,
        "wall_s": round(time.perf_counter() - wall, 3),
        "jobs_run": len(todo),
        "jobs_reused": len(jobs) - len(todo),
        "per_job": {k: stored[k].get("timings", {}) for k in keys if k in stored},
    }
    return StudyResult(jobs, results, failures, timings, folder)


def _run_pool(todo: list[Job], folder: Path, finish: Callable[..., None], bar: _Progress, workers: int
              ) -> dict[str, Any]:  # fmt: skip
    workers = min(workers, len(todo))
    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold torch threads
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    pending: dict[Future[Any], Job] = {}
    try:
        for job in todo:
            pending[pool.submit(_execute_in_worker, job, str(folder / "logs" / f"{job.key}.log"))] = job
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                try:
                    outcome = fut.result()
                except Exception as exc:  # the worker process died (BrokenProcessPool)
                    outcome = {"ok": False, "error": f"worker lost: {type(exc).__name__}: {exc}",
                               "traceback": traceback.format_exc(), "timings": {}}  # fmt: skip
                finish(job, outcome)
    finally:
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
    return {"workers": workers}


# -- Ray -------------------------------------------------------------------------------------------


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SystemExit(RAY_INSTALL_HINT) from None
    return ray


def _descendants(pid: int) -> list[int]:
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


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _end_processes(pids: Sequence[int], timeout: float = 10.0) -> list[int]:
    """Wait for ``pids`` to end, then SIGKILL the survivors (by pid); returns those that were killed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    killed = []
    for p in pids:
        if _alive(p):
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)
                killed.append(p)
    return killed


@contextlib.contextmanager
def _loopback(ray: Any) -> Iterator[None]:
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


def _start_tracker(ray: Any) -> Any:
    """An actor on the driver's node that records each job's starts (a second start is a retry)."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    @ray.remote(num_cpus=0, max_restarts=0)
    class Tracker:
        def __init__(self) -> None:
            self.events: list[tuple[str, str, int]] = []

        def started(self, key: str, node: str, pid: int) -> None:
            self.events.append((key, node, pid))

        def drain(self) -> list[tuple[str, str, int]]:
            events, self.events = self.events, []
            return events

    node = ray.get_runtime_context().get_node_id()
    return Tracker.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote()


def _ray_task(job: Job, tracker: Any) -> dict[str, Any]:
    import ray

    ctx = ray.get_runtime_context()
    node = ctx.get_node_id()
    with contextlib.suppress(Exception):  # bookkeeping only: never the job's failure
        ray.get(tracker.started.remote(job.key, node, os.getpid()), timeout=30)
    outcome = _execute(job)
    outcome["timings"]["node"] = node
    return outcome


def _defer_sigint(stack: contextlib.ExitStack) -> list[int]:
    """While ``stack`` is open, Ctrl-C (SIGINT) only appends to the returned list (the caller raises
    KeyboardInterrupt where it is safe); a no-op outside the main thread, where no handler can be set."""
    interrupted: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        return interrupted
    previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.append(signum))
    stack.callback(signal.signal, signal.SIGINT, previous)
    return interrupted


def _run_ray(todo: list[Job], folder: Path, finish: Callable[..., None], bar: _Progress,
             workers: int | None, address: str | None, retries: int) -> dict[str, Any]:  # fmt: skip
    address = address or os.environ.get("RAY_ADDRESS") or None
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray = _import_ray()
    info: dict[str, Any] = {"address": address or "local instance", "retries": retries}
    before = set(_descendants(os.getpid()))
    # the workers import the code this driver runs: Ray hands them the driver's sys.path (on a cluster the
    # nodes need the checkout at the same path, or the package installed)
    if ray.is_initialized():
        started = False  # a caller's session (tests, notebooks): use it, leave it running
    elif address:
        host = address.split("://")[-1].rsplit(":", 1)[0]
        if host in ("127.0.0.1", "localhost"):  # a cluster on this machine's loopback address
            with _loopback(ray):
                ray.init(address=address, log_to_driver=False, logging_level="warning",
                         _node_ip_address="127.0.0.1")  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False, logging_level="warning")
        started = True
    else:
        cpus = int(workers or os.cpu_count() or 1)
        with _loopback(ray):
            ray.init(num_cpus=cpus, include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False, logging_level="warning")  # fmt: skip
        started = True
    local_instance = started and not address
    stack = contextlib.ExitStack()
    try:
        resources = ray.cluster_resources()
        info["cluster_cpus"] = resources.get("CPU", 0)
        info["nodes"] = sum(1 for n in ray.nodes() if n.get("Alive"))
        bar.say(f"ray: {info['nodes']} node(s), {info['cluster_cpus']:g} CPUs "
                f"({'a local instance' if local_instance else address or 'the session in use'})")  # fmt: skip
        tracker = _start_tracker(ray)
        remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(_ray_task)
        refs = {remote.remote(job, tracker): job for job in todo}
        starts: dict[str, int] = {}
        alive_nodes = {n["NodeID"] for n in ray.nodes() if n.get("Alive")}
        last_poll = 0.0
        # on Ctrl-C no ray.cancel: the shutdown below ends a local instance's workers, and a cluster ends
        # the tasks of a driver that has gone (a forced cancel here crashed Ray 2.61's driver). Ctrl-C is
        # taken as a flag and raised here, between Ray's calls: a KeyboardInterrupt raised inside
        # ray.get/ray.wait can come back as a Ray error, which would count as a failed job, not a stop.
        interrupted = _defer_sigint(stack)
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            if interrupted:
                raise KeyboardInterrupt
            if time.monotonic() - last_poll > 1.0 or ready:
                last_poll = time.monotonic()
                for key, node, pid in ray.get(tracker.drain.remote()):
                    starts[key] = starts.get(key, 0) + 1
                    if starts[key] > 1:
                        bar.say(f"ray: job {key} started again (attempt {starts[key]}, node {node[:8]}, "
                                f"pid {pid}): its worker or node was lost, Ray retries it")  # fmt: skip
                now = {n["NodeID"] for n in ray.nodes() if n.get("Alive")}
                for lost in alive_nodes - now:
                    bar.say(f"ray: node {lost[:8]} lost; jobs that ran there are retried "
                            f"(up to {retries} times each)")  # fmt: skip
                alive_nodes = now
            for ref in ready:
                job = refs.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # lost more often than retried, or unschedulable
                    outcome = {"ok": False, "error": f"{type(exc).__name__}: {exc}",
                               "traceback": traceback.format_exc(), "timings": {}}  # fmt: skip
                finish(job, outcome, {"attempts": starts.get(job.key, 1)})
        info["retried_jobs"] = sorted(k for k, n in starts.items() if n > 1)
    finally:
        stack.close()  # the SIGINT handler as it was
        # the local instance's processes (and its workers, children of its raylet), taken before the shutdown
        ours = [p for p in _descendants(os.getpid()) if p not in before] if local_instance else []
        if started:
            ray.shutdown()
        if local_instance:
            killed = _end_processes(ours)
            if killed:
                bar.say(f"ray: ended {len(killed)} process(es) left by the local instance: {killed}")
    return info

