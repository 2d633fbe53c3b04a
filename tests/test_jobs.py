"""The job-list layer (benchmarks/jobs.py): order, atomic results, resume, faults, backends."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from pneumatic_gym.studies import jobs, local_ray
from pneumatic_gym.studies.jobs import Job, JobsFailed, parse_seeds, run_jobs, strip_timings
from tests import job_functions as jf
from tests.ray_cluster import ray_step

ROOT = Path(__file__).resolve().parents[1]


def _squares(n: int, **kw) -> list[Job]:
    return [Job(f"sq-{x}", jf.square, {"x": x, **kw}) for x in range(n)]


def _files(folder: Path) -> dict[str, object]:
    """Every result file of a job folder, without its timings."""
    return {p.name: strip_timings(json.loads(p.read_text())) for p in sorted(folder.glob("*.json"))}


def _expected(n: int) -> list[dict]:
    return [{"x": x, "square": x * x, "pair": [x, 0.1 * x]} for x in range(n)]


def test_results_in_list_order_as_json_gives_them_back(tmp_path: Path, capsys) -> None:
    # reversed keys: the order is the list's, not the keys' or the finishing order
    job_list = list(reversed(_squares(4)))
    study = run_jobs(job_list, tmp_path / "j", progress=False)
    assert study.ok
    assert study.results == list(reversed(_expected(4)))  # the tuple comes back as a list, every backend
    doc = json.loads((tmp_path / "j" / "sq-2.json").read_text())
    assert doc["description"] == {"function": "tests.job_functions:square", "arguments": {"x": 2}}
    assert doc["result"] == _expected(4)[2]
    assert set(doc["timings"]) >= {"wall_s", "cpu_s", "host", "pid"}
    # what the job printed is in its log file, not on the terminal
    assert (tmp_path / "j" / "logs" / "sq-2.log").read_text() == "squaring 2\n"
    assert "squaring" not in capsys.readouterr().out


def test_no_temporary_files_left_and_files_shipped(tmp_path: Path) -> None:
    study = run_jobs([Job("f-7", jf.with_files, {"x": 7})], tmp_path, progress=False)
    assert study.results == [{"x": 7}]
    assert (tmp_path / "f-7" / "model.bin").read_bytes() == bytes([7, 1, 2])
    assert (tmp_path / "f-7" / "sub" / "curve.csv").read_text() == "t,x\n0,7\n"
    assert json.loads((tmp_path / "f-7.json").read_text())["files"] == ["model.bin", "sub/curve.csv"]
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()]  # atomic writes leave no temporaries


def test_process_pool_gives_the_in_process_files(tmp_path: Path) -> None:
    one = run_jobs(_squares(5), tmp_path / "one", progress=False)
    two = run_jobs(_squares(5), tmp_path / "two", workers=2, progress=False)
    assert one.results == two.results == _expected(5)
    assert _files(tmp_path / "one") == _files(tmp_path / "two")
    assert two.timings["workers"] == 2
    pids = {json.loads((tmp_path / "two" / f"sq-{x}.json").read_text())["timings"]["pid"] for x in range(5)}
    assert os.getpid() not in pids  # really ran elsewhere


def test_resume_runs_only_the_missing_jobs(tmp_path: Path) -> None:
    marks = tmp_path / "marks"
    run_jobs(_squares(4, marks=str(marks)), tmp_path / "j", progress=False)
    (tmp_path / "j" / "sq-1.json").unlink()
    before = _files(tmp_path / "j")
    study = run_jobs(_squares(4, marks=str(marks)), tmp_path / "j", progress=False)
    runs = {x: len((marks / str(x)).read_text().split()) for x in range(4)}
    assert runs == {0: 1, 1: 2, 2: 1, 3: 1}
    assert study.timings["jobs_run"] == 1 and study.timings["jobs_reused"] == 3
    assert study.results == [{"x": x, "square": x * x, "pair": [x, 0.1 * x]} for x in range(4)]
    assert {k: v for k, v in _files(tmp_path / "j").items() if k != "sq-1.json"} == before


def test_a_result_of_another_job_is_not_reused(tmp_path: Path) -> None:
    run_jobs([Job("a", jf.square, {"x": 2})], tmp_path, progress=False)
    with pytest.raises(ValueError, match="different job"):
        run_jobs([Job("a", jf.square, {"x": 3})], tmp_path, progress=False)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_job_is_reported_and_the_others_finish(tmp_path: Path, workers: int) -> None:
    job_list = [Job(f"f-{x}", jf.fail_on, {"x": x, "bad": 2}) for x in range(4)]
    study = run_jobs(job_list, tmp_path, workers=workers, progress=False)
    assert study.results == [{"x": 0}, {"x": 1}, None, {"x": 3}]
    [failure] = study.failures
    assert failure.key == "f-2" and failure.description["arguments"] == {"x": 2, "bad": 2}
    assert failure.error == "ValueError: refusing x = 2"
    assert "job_functions.py" in failure.traceback and "raise ValueError" in failure.traceback
    assert not (tmp_path / "f-2.json").exists() and (tmp_path / "f-3.json").exists()
    assert "refusing x = 2" in (tmp_path / "logs" / "f-2.log").read_text()
    assert "FAILED f-2" in (tmp_path / "study.log").read_text()
    with pytest.raises(JobsFailed, match=r"f-2 \(tests.job_functions:fail_on"):
        study.raise_on_failure()


def test_a_lost_pool_worker_is_a_failure_not_a_hang(tmp_path: Path) -> None:
    job_list = [Job("d-0", jf.die_once, {"x": 0, "marks": str(tmp_path / "m")}), *_squares(1)]
    study = run_jobs(job_list, tmp_path / "j", workers=2, progress=False)
    assert study.results[0] is None and "worker lost" in study.failures[0].error
    assert run_jobs(job_list, tmp_path / "j", workers=2, progress=False).ok  # resumed: runs it again


@pytest.mark.parametrize("workers", [1, 2])
def test_every_job_runs_on_one_blas_thread(tmp_path: Path, workers: int) -> None:
    """A batched product's last bit depends on the BLAS thread count: one thread in every job, every
    backend (Ray's workers have one too), whatever the machine's default."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):  # a two-core default, as on this machine
        outside = jf.blas_threads()
        study = run_jobs([Job(f"b-{i}", jf.blas_threads) for i in range(2)], tmp_path, workers=workers,
                         progress=False)  # fmt: skip
        assert jf.blas_threads() == outside  # the driver's own setting is left as it was
    # (numpy's OpenBLAS, and any other BLAS loaded by then: scipy's, torch's)
    assert [set(r) for r in study.results] == [{1}, {1}] and set(outside) == {2}


def test_keys_and_descriptions_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unique"):
        run_jobs([Job("a", jf.square, {"x": 1}), Job("a", jf.square, {"x": 2})], tmp_path, progress=False)
    with pytest.raises(ValueError, match="file name"):
        Job("a/b", jf.square, {"x": 1})
    with pytest.raises(ValueError, match="plain JSON"):
        Job("a", jf.square, {"x": object()})
    with pytest.raises(ValueError, match="backend"):
        run_jobs([], tmp_path, backend="dask")


def test_parse_seeds() -> None:
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3,0,7-9,3") == [3, 0, 7, 8, 9]
    assert parse_seeds("5") == [5]
    for bad in ("", "4-2", "a", "1-"):
        with pytest.raises(ValueError):
            parse_seeds(bad)


def test_missing_ray_says_how_to_install_it(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(SystemExit, match=r'pip install -e "\.\[ray\]"'):
        run_jobs(_squares(1), tmp_path, backend="ray", progress=False)


_DRIVER = textwrap.dedent(
    """
    import sys
    from pneumatic_gym.studies.jobs import Job, run_jobs
    from tests.job_functions import square
    backend, folder, marks, delay = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    jobs = [Job(f"sq-{x}", square, {"x": x, "delay": delay, "marks": marks}) for x in range(6)]
    run_jobs(jobs, folder, backend=backend, workers=2 if backend == "local" else 1, progress=False)
    """
)


def _driver(backend: str, folder: Path, marks: Path, delay: float, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _DRIVER, backend, str(folder), str(marks), str(delay)],
                            cwd=ROOT, env=env, start_new_session=True)  # fmt: skip


def _wait_for_results(folder: Path, n: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while len(list(folder.glob("sq-*.json"))) < n:
        assert proc.poll() is None, "the study ended before it could be killed"
        assert time.monotonic() < deadline, "no results in time"
        time.sleep(0.05)


def _env(**extra: str) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
            **extra}  # fmt: skip


def _resume_and_check(backend: str, tmp_path: Path, delay: float, at_least: int, expected: list) -> None:
    """Start the stopped study again with the same command: the jobs with a result are not run again,
    and the final results are the uninterrupted study's."""
    finished = {p.stem for p in (tmp_path / "j").glob("sq-*.json")}
    assert at_least <= len(finished) < 6
    again = _driver(backend, tmp_path / "j", tmp_path / "marks", delay, _env())  # the same command
    assert again.wait(timeout=180) == 0
    for key in finished:  # each ran once: no result came from a second run of it
        assert len((tmp_path / "marks" / key.split("-")[1]).read_text().split()) == 1
    got = {k: v["result"] for k, v in _files(tmp_path / "j").items()}
    assert got == {f"sq-{x}.json": r for x, r in enumerate(expected)}


def test_resume_after_a_killed_local_study(tmp_path: Path) -> None:
    """SIGKILL the driver (and its pool) part-way; the same command runs only the rest."""
    proc = _driver("local", tmp_path / "j", tmp_path / "marks", 0.4, _env())
    _wait_for_results(tmp_path / "j", 2, proc)
    os.killpg(proc.pid, signal.SIGKILL)  # the session this test started: the driver and its workers
    proc.wait()
    ref = run_jobs(_squares(6, delay=0.4, marks=str(tmp_path / "m2")), tmp_path / "ref", progress=False)
    _resume_and_check("local", tmp_path, 0.4, 2, ref.results)


def test_pool_workers_end_when_the_driver_is_killed_alone(tmp_path: Path) -> None:
    """SIGKILL of the driver only (not its session), which its pool cannot see: its workers end by
    themselves within seconds instead of waiting for work for ever."""
    proc = _driver("local", tmp_path / "j", tmp_path / "marks", 0.4, _env())
    _wait_for_results(tmp_path / "j", 1, proc)
    workers = [p for p in local_ray.descendants(proc.pid) if local_ray.alive(p)]
    assert workers, "the study runs no pool worker"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 15.0
    while any(local_ray.alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [p for p in workers if local_ray.alive(p)]
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # whatever is left of the session (nothing, if it passes)
    assert not left, f"pool workers left running after their driver was killed: {left}"


# -- Ray --------------------------------------------------------------------------------------------


@pytest.fixture()
def ray_env(tmp_path_factory: pytest.TempPathFactory, monkeypatch) -> Path:
    """Ray's temporary folders inside the test's, loopback only, no usage statistics."""
    tmp = tmp_path_factory.mktemp("ray")
    monkeypatch.setenv("RAY_TMPDIR", str(tmp))
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")  # loopback only; no token file in ~/.ray
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return tmp


def _no_new_processes(before: set[int]) -> None:
    left = [p for p in local_ray.descendants(os.getpid()) if p not in before and local_ray.alive(p)]
    assert not left, f"processes left running: {left}"


@ray_step  # starts a local Ray instance (tens of seconds): .ci/run's Ray step, not the default run
def test_ray_gives_the_local_files_and_ends_its_instance(tmp_path: Path, ray_env: Path, monkeypatch) -> None:
    """One local Ray instance (its start costs seconds) for: the local backend's files; a worker killed
    mid-job and the job re-run; a failing job reported; one BLAS thread; the driver's code imported."""
    # without PYTHONPATH the workers still import the driver's checkout (Ray gives them its sys.path),
    # not another installed copy (this venv's editable install points at another checkout)
    monkeypatch.delenv("PYTHONPATH")
    before = set(local_ray.descendants(os.getpid()))
    local = run_jobs(_squares(5), tmp_path / "local", progress=False)
    marks = tmp_path / "marks"
    extra = [Job("d-9", jf.die_once, {"x": 9, "marks": str(marks)}), Job("blas", jf.blas_threads),
             Job("where", jf.where), Job("f-1", jf.fail_on, {"x": 1, "bad": 1}),
             Job("ip", jf.node_ip)]  # fmt: skip
    study = run_jobs(_squares(5) + extra, tmp_path / "ray", backend="ray", workers=2, progress=False)
    import ray

    assert not ray.is_initialized()
    _no_new_processes(before)
    assert study.results[:5] == local.results
    ray_files = {k: v for k, v in _files(tmp_path / "ray").items() if k.startswith("sq-")}
    assert ray_files == _files(tmp_path / "local")
    assert (tmp_path / "ray" / "logs" / "sq-3.log").read_text() == "squaring 3\n"
    # the job whose worker died was re-run by Ray, and the study log says so
    assert study.results[5]["pid"] != int((marks / "died-9").read_text())
    assert "job d-9 started again (attempt 2" in (tmp_path / "ray" / "study.log").read_text()
    assert study.timings["retried_jobs"] == ["d-9"]
    assert json.loads((tmp_path / "ray" / "d-9.json").read_text())["timings"]["attempts"] == 2
    assert set(study.results[6]) == {1}
    assert study.results[7] == dict.fromkeys(("benchmarks", "controllers", "pneumatic_gym"), str(ROOT))
    # the job that raised: reported with its traceback, the others done, not retried
    [failure] = study.failures
    assert failure.key == "f-1" and failure.error == "ValueError: refusing x = 1"
    assert "raise ValueError" in failure.traceback and study.results[8] is None
    assert study.results[9] == "127.0.0.1"  # loopback only (Ray 2.61 would take the network's address)


@ray_step  # starts a local Ray instance (tens of seconds): .ci/run's Ray step, not the default run
def test_resume_after_an_interrupted_ray_study(tmp_path: Path, ray_env: Path) -> None:
    """Ctrl-C (SIGINT) part-way: the local instance ends; the same command runs only the rest."""
    proc = _driver("ray", tmp_path / "j", tmp_path / "marks", 1.0, _env())
    _wait_for_results(tmp_path / "j", 1, proc, timeout=180)
    children = local_ray.descendants(proc.pid)
    os.kill(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) != 0
    left = [p for p in children if local_ray.alive(p)]
    local_ray.end_processes(left, timeout=5)  # ends by pid whatever Ray left (none expected)
    assert not left, f"the interrupted study left Ray processes: {left}"
    _resume_and_check("ray", tmp_path, 1.0, 1, _expected(6))


class _FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_cost_weighted_time_left_is_within_two_of_the_truth_after_a_tenth() -> None:
    """Cells of very different costs (a benchmark's: costly Monte Carlo cells, cheap short ones), run in
    an order unrelated to cost, each reporting its progress as it goes: with costs right to within
    +-30 % (a stored table measured on another run), the predicted time left stays within a factor of
    two of the true time left from 10 % of the run on. Counting steps instead (every cell of the same
    cost per step: the bar this replaces) is off by far more."""
    import numpy as np

    rng = np.random.default_rng(0)
    true = np.concatenate([rng.uniform(0.05, 0.5, 80), rng.uniform(5.0, 20.0, 10), rng.uniform(1.0, 3.0, 12)])
    rng.shuffle(true)
    expected = true * rng.uniform(0.7, 1.3, true.size)  # the table's error
    steps = rng.integers(100, 10_000, true.size).astype(float)  # unrelated to cost
    total = float(true.sum())

    def worst_ratio(costs: np.ndarray) -> float:
        clock = _FakeClock()
        bar = jobs.CostProgress({f"c{i}": c for i, c in enumerate(costs)}, enabled=False, clock=clock)
        worst = 1.0
        for i, t in enumerate(true):
            for part in range(1, 11):  # ten progress reports per cell
                clock.now += t / 10
                bar.partial(f"c{i}", part / 10)
                left = bar.left()
                actual = total - clock.now
                if clock.now >= 0.1 * total and actual > 1e-9 and left is not None:
                    worst = max(worst, left / actual, actual / max(left, 1e-12))
            bar.finish(f"c{i}")
        return worst

    assert worst_ratio(expected) < 2.0
    assert worst_ratio(steps) > 4.0  # the test can fail: step counts are not costs


def _two_worker_worst_ratio(true: Any, expected: Any, bar_workers: int, after: float = 0.1) -> float:
    """Two workers take the items costliest-expected first (as `_run_pool` submits them), each reporting
    ten parts of itself; the worst of predicted / true time left and its inverse from ``after`` of the
    run to its last 1 %."""
    import heapq

    clock = _FakeClock()
    bar = jobs.CostProgress({f"c{i}": c for i, c in enumerate(expected)}, enabled=False, clock=clock,
                            workers=bar_workers)  # fmt: skip
    order = sorted(range(len(true)), key=lambda i: -expected[i])
    events: list[tuple[float, int, int]] = []  # (time, item, part) of every progress report
    free = [0.0, 0.0]
    for i in order:  # a worker takes the next item when it is free
        start = heapq.heappop(free)
        for part in range(1, 11):
            events.append((start + true[i] * part / 10, i, part))
        heapq.heappush(free, start + true[i])
    end = max(free)
    worst = 1.0
    for t, i, part in sorted(events):
        clock.now = t
        if part == 10:
            bar.finish(f"c{i}")
        else:
            bar.partial(f"c{i}", part / 10)
        left, actual = bar.left(), end - t
        if t >= after * end and actual > 0.01 * end and left is not None:
            worst = max(worst, left / actual, actual / max(left, 1e-12))
    return worst


def test_time_left_with_two_workers_holds_at_the_tail_where_one_long_cell_runs_alone() -> None:
    """A benchmark on two workers: many cheap cells and three long ones, costs right to +-20 %. The third
    long cell runs alone at the end while the other worker idles: the time left is that cell's cost left
    at one worker's rate, not the cost left shared by two (which predicted half the truth and less: 0.2 s
    of a true 6.5 s in a measured run). Within a factor of two from 10 % of the run to its last 1 %; the
    bar that ignores the workers is off by more."""
    import numpy as np

    rng = np.random.default_rng(0)
    true = np.concatenate([rng.uniform(0.05, 0.3, 40), rng.uniform(15.0, 20.0, 3)])
    expected = true * rng.uniform(0.8, 1.2, true.size)
    assert _two_worker_worst_ratio(true, expected, bar_workers=2) < 2.0
    assert _two_worker_worst_ratio(true, expected, bar_workers=1) > 2.0  # the bound matters


def test_the_bar_counts_an_item_finished_after_its_progress_reached_one(capsys) -> None:
    """A job's progress reports reach 1.0 before its result is in: its finish still counts on the bar
    (the default run's bar had ended at 94/95 jobs)."""
    pytest.importorskip("tqdm")
    clock = _FakeClock()
    bar = jobs.CostProgress({"a": 3.0, "b": 1.0}, clock=clock)
    for key in ("a", "b"):
        clock.now += 1.0
        bar.partial(key, 1.0)
        bar.finish(key)
        assert bar.bar is not None and f"{bar.items_done}/2 jobs" in bar.bar.desc
    bar.close()
    assert "2/2 jobs" in capsys.readouterr().err.replace("\r", "\n").splitlines()[-1]


def test_progress_log_records_predictions_and_the_check_reads_them(tmp_path: Path) -> None:
    clock = _FakeClock()
    log = tmp_path / "progress.jsonl"
    bar = jobs.CostProgress({"a": 3.0, "b": 1.0}, enabled=False, clock=clock, progress_log=log, log_every=0.0)
    for k in range(1, 4):
        clock.now = float(k)
        bar.partial("a", k / 3)
    bar.finish("a")
    clock.now = 8.0  # "b" takes five times its expected share
    bar.finish("b")
    bar.close()
    rows = jobs.progress_log_check(log, after=0.0)
    assert [r["t"] for r in rows] == [1.0, 2.0, 3.0]
    assert rows[0]["predicted"] == pytest.approx(3.0) and rows[0]["actual"] == pytest.approx(7.0)
    assert rows[-1]["ratio"] == pytest.approx(1.0 / 5.0)
    log.write_text(log.read_text().rsplit("\n", 2)[0] + "\n")  # without its end line
    with pytest.raises(ValueError, match="no end line"):
        jobs.progress_log_check(log)


@pytest.mark.parametrize("workers", [1, 2])
def test_jobs_report_their_progress_and_the_costliest_start_first(tmp_path: Path, workers: int) -> None:
    """A job's `report_progress` reaches the bar (in this process and from pool workers) before the job
    ends; a pool starts the costliest jobs first; the results keep the list's order."""
    job_list = [Job(f"s-{x}", jf.in_steps, {"x": x, "steps": 4, "delay": 0.3}, cost=1.0 + x)
                for x in range(3)]  # fmt: skip
    log = tmp_path / "progress.jsonl"
    study = run_jobs(job_list, tmp_path / "j", workers=workers, progress=False, progress_log=log)
    assert [r["x"] for r in study.results] == [0, 1, 2]
    fractions = [json.loads(line)["done"] for line in log.read_text().splitlines()[:-1]]
    assert any(0.0 < f < 1.0 for f in fractions) and len(fractions) >= 3
    # cost 1 + x: parts of a job are counted by its cost (quarters of 3/6 = 0.125 for the last job)
    assert set(fractions) & {0.125, 0.25, 0.375}
    if workers == 2:
        started = {k: v["started_unix"] for k, v in study.timings["per_job"].items()}
        assert started["s-2"] <= started["s-0"] and started["s-1"] <= started["s-0"]


def test_job_cost_must_be_positive() -> None:
    with pytest.raises(ValueError, match="cost"):
        Job("a", jf.square, {"x": 1}, cost=0.0)
