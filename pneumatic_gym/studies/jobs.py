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
progress line for the study and the study's log lines, which are also appended to
``<jobs_dir>/study.log``. The progress is weighted by each job's expected ``cost`` (`Job.cost`, default
1: jobs counted) and by the fraction a running job reports of itself (`report_progress`, from the job's
function, in this process or on a local pool), so the time left it shows is the time taken so far
scaled by the expected cost left over the cost done (`CostProgress`). A local pool starts the costliest
jobs first. A job that raises is reported with its description and traceback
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
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pneumatic_gym.evaluation.io import write_atomic, write_atomic_path
from pneumatic_gym.studies.local_ray import descendants, loopback, start_local_ray, stop_local_ray

__all__ = [
    "BACKENDS",
    "CostProgress",
    "RAY_INSTALL",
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
    "progress_log_check",
    "report_progress",
    "strip_timings",
    "usable_cpus",
]

BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_INSTALL = 'pip install -e ".[ray]"  (or: pip install "ray[default]>=2.9")'
"""How to install Ray for the studies (the ``ray`` extra)."""
RAY_INSTALL_HINT = f"the ray backend needs Ray: {RAY_INSTALL}"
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
    cost : float
        The job's expected cost in any unit common to the list (e.g. seconds on some machine): weights
        the progress bar and its time left, and orders a local pool's submissions (costliest first).
        Not part of the description: it changes no result.
    """

    key: str
    function: Callable[..., Any]
    description: Mapping[str, Any] = field(default_factory=dict)
    cost: float = 1.0

    def __post_init__(self) -> None:
        if getattr(self.function, "__module__", None) == "__main__":
            # a study run as ``python -m pneumatic_gym.studies.<name>``: name (and pickle) its function by the
            # module's real name, as every worker imports it, so results match however it was started
            object.__setattr__(self, "function", _importable(self.function))
        if not _KEY.match(self.key):
            raise ValueError(f"job key {self.key!r}: use letters, digits and ._=+- (a file name)")
        if not (isinstance(self.cost, (int, float)) and 0.0 < float(self.cost) < float("inf")):
            raise ValueError(f"job {self.key}: cost must be a positive finite number, got {self.cost!r}")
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


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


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


def _blas_threads(n: int) -> Any:
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=int(n), user_api="blas")


def blas_threads_now() -> int:
    """The BLAS thread count this process runs with now (the largest over its BLAS libraries; 1 if none)."""
    from threadpoolctl import threadpool_info

    counts = [int(lib.get("num_threads", 1)) for lib in threadpool_info() if lib.get("user_api") == "blas"]
    return max(counts, default=1)


_REPORT: Callable[[str, float], None] | None = None
"""Where `report_progress` sends ``(job key, fraction)`` in this process (None: nowhere)."""
_CURRENT: str | None = None
"""The key of the job running in this process."""


def report_progress(fraction: float) -> None:
    """From inside a job's function: the fraction of the job done so far (0 to 1).

    The study's progress bar counts that fraction of the job's `Job.cost` as done. Jobs run in the
    study's process or on a local pool report; elsewhere (Ray, a function called outside a study) this
    is a no-op. Reports are thinned to steps of at least 1 % (and the last).
    """
    if _REPORT is not None and _CURRENT is not None:
        _REPORT(_CURRENT, min(1.0, max(0.0, float(fraction))))


def _queue_reporter(queue: Any) -> Callable[[str, float], None]:
    last: dict[str, float] = {}

    def put(key: str, fraction: float) -> None:
        if fraction >= 1.0 or fraction - last.get(key, 0.0) >= 0.01:
            last[key] = fraction
            with contextlib.suppress(Exception):  # progress is bookkeeping: never the job's failure
                queue.put_nowait((key, fraction))

    return put


def _init_pool_worker(queue: Any) -> None:
    global _REPORT
    _REPORT = _queue_reporter(queue)
    _watch_parent(os.getppid())


def _watch_parent(parent: int, every: float = 1.0) -> None:
    """End this pool worker when the study's process is gone (killed, say, with SIGKILL, which the pool
    cannot see): a daemon thread checks once a second whether this process was handed to another parent.
    Without it the worker would wait for work for ever, holding its memory."""

    def watch() -> None:
        while True:
            time.sleep(every)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _execute(job: Job, log_path: str | None = None, blas_threads: int = BLAS_THREADS) -> dict[str, Any]:
    """Run ``job`` on ``blas_threads`` BLAS threads; never raises for the job's own errors. Returns an
    outcome dict."""
    global _CURRENT
    wall, cpu, started = time.perf_counter(), time.process_time(), time.time()
    buffer = io.StringIO()
    log: Any = buffer
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        log = open(log_path, "w", buffering=1)  # noqa: SIM115 - closed below
    outcome: dict[str, Any]
    try:
        with _captured(log), _blas_threads(blas_threads):
            try:
                _CURRENT = job.key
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
        _CURRENT = None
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


def _execute_in_worker(job: Job, log_path: str, blas_threads: int = BLAS_THREADS) -> dict[str, Any]:
    # pool workers: the parent handles Ctrl-C; a worker dies with its pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return _execute(job, log_path, blas_threads)


# -- progress and the study log --------------------------------------------------------------------


def _clock_text(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    if seconds >= 86400:
        return f"{seconds / 3600:.0f} h"
    return time.strftime("%H:%M:%S", time.gmtime(seconds)).removeprefix("00:")


class CostProgress:
    """One progress bar for a list of items of known expected cost (tqdm if installed, else lines).

    Each item (a job, a benchmark cell) has an expected cost (`Job.cost`: any unit common to the list);
    an item is done in parts (`partial`, the fraction it reports of itself) or at once (`finish`). The
    time left is the time taken so far times the expected cost left over the cost done since the bar
    started: exact when the costs are right in proportion, whatever the machine's speed; counting items
    where every cost is 1. With several workers it is at least the costliest unfinished item's cost left
    at one worker's rate (the run cannot end before its longest item, however many workers idle then).

    Parameters
    ----------
    costs : mapping of str to float
        Each item's expected cost, by key (positive).
    done : iterable of str
        Items already done before the bar starts (a resumed study): counted done, not in the rate.
    enabled : bool
        Show the bar and lines on stderr (the log files are written either way).
    log_file : path, optional
        Append `say`'s lines to this file (a study's ``study.log``), with a time stamp.
    progress_log : path, optional
        Write one JSON line ``{"t": seconds, "done": cost fraction, "left": predicted seconds}`` at most
        every ``log_every`` seconds and a last ``{"t": seconds, "end": true, "complete": bool}``, to
        check the prediction against the time the run really took (`progress_log_check`).
    unit : str
        What an item is called in the bar (``"jobs"``, ``"cells"``).
    workers : int
        How many items run at once (the attribute may be set once the backend knows it).
    clock : callable
        Seconds, monotonic (tests pass a fake one).
    """

    def __init__(self, costs: Mapping[str, float], done: Iterable[str] = (), *, enabled: bool = True,
                 log_file: Path | None = None, progress_log: Path | None = None, unit: str = "jobs",
                 workers: int = 1, clock: Callable[[], float] = time.perf_counter,
                 log_every: float = 0.5) -> None:  # fmt: skip
        self.costs = {str(k): float(v) for k, v in costs.items()}
        bad = [k for k, v in self.costs.items() if not 0.0 < v < float("inf")]
        if bad:
            raise ValueError(f"costs must be positive and finite: {', '.join(bad)}")
        self.fraction = dict.fromkeys(self.costs, 0.0)
        for key in done:
            self.fraction[key] = 1.0
        self.total = sum(self.costs.values())
        self.initial = self.done = sum(self.costs[k] for k, f in self.fraction.items() if f >= 1.0)
        self.finished = {k for k, f in self.fraction.items() if f >= 1.0}
        self.unit, self.clock, self.log_every = unit, clock, log_every
        self.workers = max(1, int(workers))
        self.t0 = clock()
        self.log_file, self.enabled = log_file, enabled
        self.label = ""
        self._log = None
        self._last_log = -float("inf")
        if progress_log is not None:
            Path(progress_log).parent.mkdir(parents=True, exist_ok=True)
            self._log = open(progress_log, "w", buffering=1)  # noqa: SIM115 - closed in close()
        self.bar = None
        if enabled and self.items_done < len(self.costs):
            try:
                from tqdm import tqdm
            except ImportError:
                pass
            else:
                scale = 1000.0 / self.total  # the bar counts thousandths of the total cost
                self._scale = scale
                self.bar = tqdm(total=1000, initial=round(self.initial * scale), file=sys.stderr,
                                dynamic_ncols=True, mininterval=0.5,
                                bar_format="{percentage:3.0f}%|{bar}| {desc}")  # fmt: skip
                self.bar.set_description_str(self._status(), refresh=False)

    @property
    def items_done(self) -> int:
        """How many items are finished."""
        return len(self.finished)

    def left(self) -> float | None:
        """Seconds left by the expected costs: elapsed x (cost left / cost done since the start), and at
        least the costliest unfinished item's cost left at one worker's rate (elapsed x workers / cost
        done); None before anything was done."""
        ran = self.done - self.initial
        if ran <= 0.0:
            return None
        elapsed = self.clock() - self.t0
        spread = elapsed * max(0.0, self.total - self.done) / ran  # no rounding below 0
        if self.workers == 1:
            return spread
        longest = max((self.costs[k] * (1.0 - f) for k, f in self.fraction.items()
                       if k not in self.finished), default=0.0)  # fmt: skip
        return max(spread, elapsed * self.workers * longest / ran)

    def _status(self) -> str:
        elapsed = self.clock() - self.t0
        return (f"{self.items_done}/{len(self.costs)} {self.unit}, {_clock_text(elapsed)} elapsed, "
                f"{_clock_text(self.left())} left (by expected cost){self.label}")  # fmt: skip

    def partial(self, key: str, fraction: float) -> None:
        """Item ``key`` is ``fraction`` (0 to 1) done; a fraction below an earlier one is ignored."""
        old = self.fraction.get(key)
        if old is None or fraction <= old:
            return
        fraction = min(1.0, float(fraction))
        self.fraction[key] = fraction
        self.done += self.costs[key] * (fraction - old)
        if self.bar is not None:
            self.bar.set_description_str(self._status(), refresh=False)
            self.bar.n = round(self.done * self._scale)
            self.bar.update(0)
        now = self.clock()
        if self._log is not None and now - self._last_log >= self.log_every:
            self._last_log = now
            left = self.left()
            line = {"t": round(now - self.t0, 3), "done": round(self.done / self.total, 6),
                    "left": None if left is None else round(left, 3)}  # fmt: skip
            self._log.write(json.dumps(line) + "\n")

    def say(self, text: str) -> None:
        """A line for the log file (and the terminal)."""
        if self.log_file is not None:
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

    def finish(self, key: str, text: str | None = None) -> None:
        """Item ``key`` is done; ``text`` (optional) a line saying so."""
        self.finished.add(key)
        self.partial(key, 1.0)
        if self.bar is not None:  # the count changed even where its progress reports had reached 1
            self.bar.set_description_str(self._status(), refresh=False)
            self.bar.update(0)
        if text is None:
            return
        if self.bar is not None:
            self.say(text)
        else:
            pct = 100.0 * self.done / self.total if self.total else 100.0
            self.say(f"[{self.items_done}/{len(self.costs)} {self.unit}, {pct:.0f} %, "
                     f"{_clock_text(self.left())} left] {text}")  # fmt: skip

    def close(self) -> None:
        """Close the bar (and the progress log, with its last line)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        if self._log is not None:
            complete = self.items_done == len(self.costs)
            self._log.write(json.dumps({"t": round(self.clock() - self.t0, 3), "end": True,
                                        "complete": complete}) + "\n")  # fmt: skip
            self._log.close()
            self._log = None


def progress_log_check(path: str | os.PathLike[str], after: float = 0.1) -> list[dict[str, float]]:
    """The predictions of a `CostProgress` progress log against the truth, from ``after`` of the run on.

    Returns one dict per logged prediction made at or after ``after`` x the run's wall time:
    ``t`` (seconds into the run), ``predicted`` and ``actual`` (seconds left) and ``ratio``
    (predicted / actual). Raises ``ValueError`` if the log has no end line (the run did not finish).
    """
    lines = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    ends = [x for x in lines if x.get("end")]
    if not ends:
        raise ValueError(f"{path}: no end line (the run did not finish)")
    total = float(ends[-1]["t"])
    rows = []
    for x in lines:
        if x.get("end") or x.get("left") is None or x["t"] < after * total:
            continue
        actual = total - float(x["t"])
        if actual <= 0.0:
            continue
        rows.append({"t": float(x["t"]), "predicted": float(x["left"]), "actual": actual,
                     "ratio": float(x["left"]) / actual})  # fmt: skip
    return rows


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
    blas_threads: int = BLAS_THREADS,
    progress_log: str | os.PathLike[str] | None = None,
    on_result: Callable[[Job, Any], None] | None = None,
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
    name : str
        The study's name in its log lines.
    blas_threads : int
        BLAS threads of every job, on every backend (default `BLAS_THREADS`, one).
    progress_log : path, optional
        Log the progress bar's predictions of the time left (`CostProgress`'s ``progress_log``).
    on_result : callable, optional
        Called in this process as ``on_result(job, result)`` when a job run now has its result stored
        (to write partial summaries as the study goes).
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
    bar = CostProgress({j.key: j.cost for j in jobs}, done=stored, enabled=progress,
                       log_file=folder / "study.log",
                       progress_log=None if progress_log is None else Path(progress_log))  # fmt: skip
    failures: list[JobFailure] = []
    backend_info: dict[str, Any] = {"backend": backend}

    def finish(job: Job, outcome: dict[str, Any], extra: Mapping[str, Any] | None = None) -> None:
        timings = {**outcome.get("timings", {}), **(extra or {})}
        if outcome.get("log") is not None:
            write_atomic(folder / "logs" / f"{job.key}.log", lambda f: f.write(outcome["log"]))
        if not outcome["ok"]:
            failure = JobFailure(job.key, job.describe(), outcome["error"], outcome.get("traceback", ""))
            failures.append(failure)
            bar.finish(job.key, f"FAILED {job.key}: {outcome['error']} (traceback in "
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
        if on_result is not None:
            on_result(job, stored[job.key]["result"])
        bar.finish(job.key, f"done {job.key} in {timings.get('wall_s', 0.0):.1f} s")

    try:
        if todo:
            bar.say(f"{name}: {len(todo)} of {len(jobs)} jobs to run ({len(jobs) - len(todo)} have results "
                    f"in {folder}), backend {backend}")  # fmt: skip
        if not todo:
            pass
        elif backend == "ray":
            backend_info.update(_run_ray(todo, folder, finish, bar, workers, address, retries, blas_threads))
        elif (workers or 1) > 1 and len(todo) > 1:
            backend_info.update(_run_pool(todo, folder, finish, bar, int(workers or 1), blas_threads))
        else:
            backend_info["workers"] = 1
            global _REPORT
            _REPORT = bar.partial
            try:
                for job in todo:
                    finish(job, _execute(job, str(folder / "logs" / f"{job.key}.log"), blas_threads))
            finally:
                _REPORT = None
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


def _drain(queue: Any, bar: CostProgress) -> None:
    """Pass the pool workers' progress reports on to the bar."""
    import queue as queue_module

    while True:
        try:
            key, fraction = queue.get_nowait()
        except (queue_module.Empty, OSError, EOFError, ValueError):
            return
        bar.partial(key, fraction)


def _run_pool(todo: list[Job], folder: Path, finish: Callable[..., None], bar: CostProgress, workers: int,
              blas_threads: int = BLAS_THREADS) -> dict[str, Any]:  # fmt: skip
    workers = min(workers, len(todo))
    bar.workers = workers
    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold torch threads
    reports = ctx.Queue()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker,
                               initargs=(reports,))  # fmt: skip
    pending: dict[Future[Any], Job] = {}
    clean = False
    try:
        # the costliest first (a stable sort: equal costs keep the list's order), so that no long job
        # starts last while the other workers idle; the results are the list's, in its order
        for job in sorted(todo, key=lambda j: -j.cost):
            log = str(folder / "logs" / f"{job.key}.log")
            pending[pool.submit(_execute_in_worker, job, log, blas_threads)] = job
        while pending:
            done, _ = wait(list(pending), timeout=0.25, return_when=FIRST_COMPLETED)
            _drain(reports, bar)
            for fut in done:
                job = pending.pop(fut)
                try:
                    outcome = fut.result()
                except Exception as exc:  # the worker process died (BrokenProcessPool)
                    outcome = {"ok": False, "error": f"worker lost: {type(exc).__name__}: {exc}",
                               "traceback": traceback.format_exc(), "timings": {}}  # fmt: skip
                finish(job, outcome)
        clean = True
    finally:
        for fut in pending:
            fut.cancel()
        # after the last job the idle workers are told to stop and not waited for (a worker with torch
        # loaded takes a second or more to exit, seconds on a busy machine); the interpreter joins them
        # at its exit, and a study stopped part-way waits for them here
        pool.shutdown(wait=not clean, cancel_futures=True)
    return {"workers": workers}


# -- Ray -------------------------------------------------------------------------------------------


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SystemExit(RAY_INSTALL_HINT) from None
    return ray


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


def _ray_task(job: Job, tracker: Any, blas_threads: int = BLAS_THREADS) -> dict[str, Any]:
    import ray

    ctx = ray.get_runtime_context()
    node = ctx.get_node_id()
    with contextlib.suppress(Exception):  # bookkeeping only: never the job's failure
        ray.get(tracker.started.remote(job.key, node, os.getpid()), timeout=30)
    outcome = _execute(job, blas_threads=blas_threads)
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


def _run_ray(todo: list[Job], folder: Path, finish: Callable[..., None], bar: CostProgress,
             workers: int | None, address: str | None, retries: int,
             blas_threads: int = BLAS_THREADS) -> dict[str, Any]:  # fmt: skip
    address = address or os.environ.get("RAY_ADDRESS") or None
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray = _import_ray()
    info: dict[str, Any] = {"address": address or "local instance", "retries": retries}
    before = set(descendants(os.getpid()))
    # the workers import the code this driver runs: Ray hands them the driver's sys.path (on a cluster the
    # nodes need the checkout at the same path, or the package installed)
    if ray.is_initialized():
        started = False  # a caller's session (tests, notebooks): use it, leave it running
    elif address:
        host = address.split("://")[-1].rsplit(":", 1)[0]
        if host in ("127.0.0.1", "localhost"):  # a cluster on this machine's loopback address
            with loopback(ray):
                ray.init(address=address, log_to_driver=False, logging_level="warning",
                         _node_ip_address="127.0.0.1")  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False, logging_level="warning")
        started = True
    else:
        start_local_ray(ray, int(workers or os.cpu_count() or 1))
        started = True
    local_instance = started and not address
    stack = contextlib.ExitStack()
    try:
        resources = ray.cluster_resources()
        info["cluster_cpus"] = resources.get("CPU", 0)
        info["nodes"] = sum(1 for n in ray.nodes() if n.get("Alive"))
        bar.workers = max(1, min(len(todo), int(info["cluster_cpus"] or 1)))
        bar.say(f"ray: {info['nodes']} node(s), {info['cluster_cpus']:g} CPUs "
                f"({'a local instance' if local_instance else address or 'the session in use'})")  # fmt: skip
        tracker = _start_tracker(ray)
        remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(_ray_task)
        refs = {remote.remote(job, tracker, blas_threads): job for job in todo}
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
        if local_instance:  # its processes (and its workers, children of its raylet) ended too
            killed = stop_local_ray(ray, before)
            if killed:
                bar.say(f"ray: ended {len(killed)} process(es) left by the local instance: {killed}")
        elif started:
            ray.shutdown()
    return info

