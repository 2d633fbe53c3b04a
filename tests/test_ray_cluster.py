"""A two-node Ray cluster on this machine (a head and a second node by ``ray start`` on loopback ports,
one CPU each): a small rl_study --train and a small tune on it equal the local backend's, also with the
second node stopped mid-run (its jobs retried). Every node's processes are ended by pid at the end.

Marked ``ray_cluster`` and skipped by default (two minutes on this shared two-core machine, more than
the rest of the suite): ``PNEUMATIC_GYM_RAY_CLUSTER=1 python -m pytest -m ray_cluster`` runs them, and
``.ci/run`` does when Ray is installed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pneumatic_gym.studies import tune
from tests import studies
from tests.ray_cluster import RAY_STEP

ROOT = Path(__file__).resolve().parents[1]
PYTHONPATH = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])

pytestmark = RAY_STEP


@pytest.fixture(scope="module")
def local(local_rl_study: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The references: the small rl_study (conftest) and a small tune, on the local backend."""
    out = tmp_path_factory.mktemp("tune_local") / "tuned.json"
    tune.main([*studies.TUNE_ARGS, "--out", str(out)])
    return {**local_rl_study, "tuned": out}


def _study_args(out: Path, local: dict[str, Path]) -> list[str]:
    return studies.rl_study_args(out, local["hp"])


@pytest.fixture()
def cluster(tmp_path_factory: pytest.TempPathFactory):
    """A head and one more node, one CPU each; stopped (every process ended by pid) afterwards."""
    from tests.ray_cluster import LocalCluster

    tmp = tmp_path_factory.mktemp("rc")
    c = LocalCluster(tmp, PYTHONPATH, workers=1, cpus=1)
    try:
        assert (tmp / "ray" / "ray_current_cluster").read_text().startswith("127.0.0.1:")  # loopback only
        for log in ("head.log", "node1.log"):
            assert "Local node IP: 127.0.0.1" in _plain((tmp / log).read_text()), log
        yield c
    finally:
        c.stop()
        assert not c.alive_pids(), "cluster processes left running"


def _plain(text: str) -> str:
    """Without the terminal colour codes of ``ray start``'s output."""
    import re

    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def _driver(args: list[str], cluster, log: Path) -> subprocess.Popen:
    with open(log, "w") as fh:
        cmd = [sys.executable, "-m", *args, "--backend", "ray", "--address", cluster.address]
        return subprocess.Popen(cmd, cwd=ROOT, env=cluster.env, stdout=fh, stderr=subprocess.STDOUT)


def _finish(proc: subprocess.Popen, log: Path, timeout: float = 300.0) -> None:
    try:
        code = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert code == 0, log.read_text()[-4000:]


def _running_a_job(node) -> bool:
    """Whether one of the node's workers is running a job now (Ray titles it after the task)."""
    node.record()
    for pid in node.alive_pids():
        try:
            if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(b"ray::_ray_task"):
                return True
        except OSError:
            continue
    return False


def test_rl_study_and_tune_on_two_nodes_equal_local(local: dict[str, Path], cluster, tmp_path: Path) -> None:
    out = tmp_path / "study"
    proc = _driver(["benchmarks.rl_study", *_study_args(out, local)], cluster, tmp_path / "rl.log")
    _finish(proc, tmp_path / "rl.log")
    studies.assert_same_rl_study(local["study"], out)
    per_job = json.loads(out.with_suffix(".json").read_text())["timings"]["training"]["per_job"]
    assert len({t["node"] for t in per_job.values()}) == 2  # both nodes ran trainings
    proc = _driver(["benchmarks.tune", *studies.TUNE_ARGS, "--out", str(tmp_path / "tuned.json")], cluster,
                   tmp_path / "tune.log")  # fmt: skip
    _finish(proc, tmp_path / "tune.log")
    studies.assert_same_tune(local["tuned"], tmp_path / "tuned.json")


def test_a_node_stopped_mid_run_has_its_jobs_retried(local: dict[str, Path], cluster, tmp_path: Path) -> None:
    out = tmp_path / "study"
    jobs = out.with_name("study.jobs")
    proc = _driver(["benchmarks.rl_study", *_study_args(out, local)], cluster, tmp_path / "rl.log")
    second = cluster.nodes[1]
    deadline = time.monotonic() + 180
    # stop the second node while it runs a training (a worker there titled ray::_ray_task), killing
    # its processes outright, as a lost machine
    while not _running_a_job(second):
        assert proc.poll() is None, (tmp_path / "rl.log").read_text()[-4000:]
        assert time.monotonic() < deadline, "no training started on the second node in time"
        time.sleep(0.1)
    time.sleep(0.5)  # the job has told the driver it started (a training here takes 2 s or more)
    second.stop(hard=True)
    assert not second.alive_pids()
    _finish(proc, tmp_path / "rl.log")
    studies.assert_same_rl_study(local["study"], out)
    log = (jobs / "study.log").read_text()
    timings = json.loads(out.with_suffix(".json").read_text())["timings"]["training"]
    [retried] = timings["retried_jobs"]  # the training that ran on the lost node was run again
    assert f"job {retried} started again (attempt 2" in log, log
