"""The entry points' job lists: tune, train_rl --seeds and rl_study --train give the same files on
every backend, resumed or not, and the same numbers as the single-run commands."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from pneumatic_gym.studies import rl_study, train_rl, tune
from tests import studies
from tests.ray_cluster import ray_step

ROOT = Path(__file__).resolve().parents[1]

def test_tune_gives_one_file_in_process_on_a_pool_and_resumed(tmp_path: Path) -> None:
    one, two = tmp_path / "one" / "tuned.json", tmp_path / "two" / "tuned.json"
    tune.main([*studies.TUNE_ARGS, "--out", str(one)])
    tune.main([*studies.TUNE_ARGS, "--out", str(two), "--jobs", "2"])
    studies.assert_same_tune(one, two)
    doc = studies.tune_record(two)
    assert doc["timings"]["tuning"]["workers"] == 2 and "wall_time" not in doc["controllers"]["pid"]
    assert json.loads(two.read_text())["linear"]["pid"] == doc["controllers"]["pid"]["params"]
    # the same numbers as tuning the controller directly (the command before job lists)
    direct = tune.tune_controller("pid", budget=3, quick=True, verbose=False)
    assert doc["controllers"]["pid"]["candidates"] == direct["candidates"]
    # a run stopped after one controller: the same command tunes only the other
    (tune.jobs_dir(two) / "fuzzy-pd.json").unlink()
    two.unlink()
    again = tune.main([*studies.TUNE_ARGS, "--out", str(two)])
    assert again["timings"]["tuning"]["jobs_run"] == 1 and again["timings"]["tuning"]["jobs_reused"] == 1
    studies.assert_same_tune(one, two)


def test_train_rl_seeds_are_the_single_run_commands(tmp_path: Path) -> None:
    hp = studies.hyperparams_dir(tmp_path / "hp") / "ppo.yml"
    common = ["--hyperparams", str(hp), "--eval-freq", "128", "--eval-episodes", "2", "--verbose", "0"]
    train_rl.main(["--algo", "ppo", "--seeds", "0-1", "--out", str(tmp_path / "study"), *common])
    for seed in (0, 1):
        train_rl.main(["--algo", "ppo", "--seed", str(seed), "--out", str(tmp_path / f"single-{seed}"),
                       "--threads", "1", "--no-progress", *common])  # fmt: skip
        studies.assert_same_run(tmp_path / "study" / f"ppo-{seed}", tmp_path / f"single-{seed}")
    meta = json.loads((tmp_path / "study" / "ppo-1.json").read_text())["result"]
    assert meta["seed"] == 1 and "timings" not in meta and meta["torch_threads"] == 1
    with pytest.raises(SystemExit):
        train_rl.main(["--algo", "ppo", "--seeds", "0-1", "--out", str(tmp_path / "x"), "--max-minutes", "1"])


def _ray_env(tmp: Path) -> dict[str, str]:
    from tests.ray_cluster import ray_env

    return ray_env(tmp, os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))


def test_rl_study_resumes_to_the_same_files(local_rl_study: dict[str, Path], tmp_path: Path) -> None:
    """A study with one training missing (killed before it finished) ends as the uninterrupted one."""
    out = tmp_path / "study"
    shutil.copytree(local_rl_study["study"].with_name("study.jobs"), tmp_path / "study.jobs")
    (tmp_path / "study.jobs" / "ppo-1.json").unlink()  # as a kill leaves it: files maybe, no result
    assert rl_study.main(studies.rl_study_args(out, local_rl_study["hp"])) == 0
    studies.assert_same_rl_study(local_rl_study["study"], out)
    assert json.loads(out.with_suffix(".json").read_text())["timings"]["training"]["jobs_run"] == 1


@ray_step  # starts a local Ray instance (tens of seconds): .ci/run's Ray step, not the default run
def test_rl_study_on_a_local_ray_instance_equals_local(
    local_rl_study: dict[str, Path], tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    import subprocess
    import sys

    from pneumatic_gym.studies.local_ray import alive, descendants, end_processes

    out = tmp_path / "study"
    hp = local_rl_study["hp"]
    env = _ray_env(tmp_path_factory.mktemp("ray"))  # short: Ray's socket paths have a 107-byte limit
    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.rl_study", *studies.rl_study_args(out, hp),
                             "--backend", "ray", "--jobs", "2"], cwd=ROOT, env=env,
                            start_new_session=True)  # fmt: skip
    seen: set[int] = set()
    while proc.poll() is None:  # the local instance's processes, to check they end with the command
        seen |= set(descendants(proc.pid))
        try:
            proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            pass
    left = [p for p in seen if alive(p)]
    end_processes(left, timeout=5)  # by pid, so that a failure leaves nothing behind either
    assert proc.returncode == 0
    assert seen and not left, f"the command left Ray processes running: {left}"
    studies.assert_same_rl_study(local_rl_study["study"], out)
    timings = json.loads(out.with_suffix(".json").read_text())["timings"]["training"]
    assert timings["backend"] == "ray" and timings["cluster_cpus"] == 2


def test_reproduce_paper_jobs_are_the_direct_runs(tmp_path: Path) -> None:
    from pneumatic_gym import PlantParams
    from pneumatic_gym.evaluation.scenarios import get_scenario
    from pneumatic_gym.studies import reproduce_paper
    from pneumatic_gym.studies.registry import load_overrides

    argv = ["--quick", "--horizon-scale", "0.25", "--long-run", "2", "--long-run-springs", "600,1000",
            "--no-plots", "--params", "tuned"]  # fmt: skip
    assert reproduce_paper.main([*argv, "--out", str(tmp_path / "a"), "--jobs", "2"]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    overrides = load_overrides("tuned")
    scenario = get_scenario("paper-load-change", quick=True, horizon_scale=0.25)
    assert summary["sensitivity"] == reproduce_paper.sensitivity(scenario, PlantParams(), overrides)
    for spring in (600.0, 1000.0):
        direct = reproduce_paper.long_run(2, PlantParams(), overrides, 0.25, spring=spring)
        assert summary["long_run"]["iae_per_period"][f"{spring:g}"] == direct
    assert "wall_time_s" not in summary["controllers"]["anfc"] and summary["timings"]["jobs"]["workers"] == 2


def test_score_jobs_score_paper_static_from_the_paper_load_change_run(tmp_path: Path, capsys) -> None:
    """With both paper runs in a run, one job per controller runs ``paper-load-change`` and scores
    ``paper-static`` from its first samples (`is_prefix_of`): the records, the leaderboard and the CSV
    are those of ``--jobs 1``, which runs each scenario on its own; ``paper-static`` has no job (and no
    time of its own in ``timings_s.cells``)."""
    from threadpoolctl import threadpool_limits

    from pneumatic_gym.studies import score

    argv = ["--horizon-scale", "0.02", "--controllers", "pid,anfc,zero", "--no-plots",
            "--scenarios", "paper-static,paper-load-change,random-steps", "--seeds", "2"]  # fmt: skip
    with threadpool_limits(limits=1, user_api="blas"):
        assert score.main([*argv, "--out", str(tmp_path / "one"), "--jobs", "1"]) == 0
        capsys.readouterr()
        assert score.main([*argv, "--out", str(tmp_path / "jobs"), "--jobs", "2"]) == 0
    assert "running 9 cells" in (printed := capsys.readouterr().out)
    assert "6 jobs: paper-static scored from paper-load-change" in printed
    one, jobs = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("one", "jobs"))
    assert one["records"] == jobs["records"] and len(one["records"]) == 3 * 3 * 2
    for name in ("results.csv", "leaderboard.csv"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "jobs" / name).read_bytes()
    cells = sorted(p.name for p in (tmp_path / "jobs" / "jobs").glob("*.json"))
    assert cells == sorted([f"paper-load-change+paper-static--{c}.json" for c in ("pid", "anfc", "zero")]
                           + [f"random-steps--{c}.json" for c in ("pid", "anfc", "zero")])  # fmt: skip
    timings = jobs["provenance"]["timings_s"]
    assert timings["scored_from"] == {"paper-static": "paper-load-change"}
    assert set(timings["cells"]["paper-static"].values()) == {None}


def test_job_cells_score_a_prefix_in_the_longer_job_only_where_that_job_runs(monkeypatch) -> None:
    """`score.job_cells`: each cell is scored by exactly one job; a short scenario's cell rides on the
    longer scenario's job of the same controller, and runs as its own job where that controller does
    not run the longer one (a training-seed id runs only `SEED_SCENARIOS`: here made to hold
    ``paper-static``, so that ``ppo@2`` runs it and not ``paper-load-change``)."""
    from pneumatic_gym.evaluation.scenarios import get_scenario
    from pneumatic_gym.studies import score

    monkeypatch.setattr(score, "SEED_SCENARIOS", ("paper-static",))
    scenarios = [get_scenario(n) for n in ("paper-static", "paper-load-change", "random-steps")]
    jobs = score.job_cells(scenarios, ["pid", "ppo@2"])
    assert jobs == [("paper-static", "ppo@2", []), ("paper-load-change", "pid", ["paper-static"]),
                    ("random-steps", "pid", [])]  # fmt: skip
    scored = sorted((name, cid) for long, cid, also in jobs for name in (long, *also))
    expected = sorted((s.name, cid) for s in scenarios for cid in ("pid", "ppo@2")
                      if score._scored(s.name, cid))  # fmt: skip
    assert scored == expected


def test_score_jobs_line_counts_the_processes_that_run(tmp_path: Path, capsys) -> None:
    """The jobs line names no more processes than jobs: one job runs in this process (as `run_jobs`
    runs it), whatever ``--jobs`` asks."""
    from pneumatic_gym.studies import score

    argv = ["--horizon-scale", "0.02", "--controllers", "zero", "--no-plots", "--jobs", "4",
            "--scenarios", "paper-static,paper-load-change", "--out", str(tmp_path / "r")]  # fmt: skip
    assert score.main(argv) == 0
    printed = capsys.readouterr().out
    assert "running 2 cells (1 controllers x 2 scenarios) as jobs in this process" in printed, printed
    assert "1 jobs: paper-static scored from paper-load-change" in printed


def test_score_cells_as_jobs_are_the_single_process_run_on_one_blas_thread(tmp_path: Path) -> None:
    """``score --jobs 2`` (a job per controller x scenario, resumable) gives the single-process run's
    records and leaderboard, bit for bit: the jobs compute on the BLAS thread count of the process that
    started them (here one, as the single-process run)."""
    from threadpoolctl import threadpool_limits

    from pneumatic_gym.studies import score

    argv = ["--quick", "--horizon-scale", "0.25", "--controllers", "pid,zero,fuzzy-pd", "--no-plots",
            "--scenarios", "paper-static,random-steps", "--seeds", "3"]  # fmt: skip (3 batched seeds)
    with threadpool_limits(limits=1, user_api="blas"):
        assert score.main([*argv, "--out", str(tmp_path / "one"), "--jobs", "1"]) == 0
        assert score.main([*argv, "--out", str(tmp_path / "jobs"), "--jobs", "2"]) == 0
    one, jobs = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("one", "jobs"))
    assert one["records"] == jobs["records"] and len(one["records"]) == 3 * 2 * 3
    assert (tmp_path / "one" / "results.csv").read_bytes() == (tmp_path / "jobs" / "results.csv").read_bytes()
    assert jobs["provenance"]["timings_s"]["jobs"]["workers"] == 2
    cells = sorted(p.name for p in (tmp_path / "jobs" / "jobs").glob("*.json"))
    assert cells[0] == "paper-static--fuzzy-pd.json" and len(cells) == 6


def test_cell_costs_price_a_prefix_scored_cell_at_its_covering_scenarios_rate(tmp_path: Path) -> None:
    """A cost table written from a jobs run has no ``paper-static`` cells (scored from
    ``paper-load-change``'s jobs, no time of their own): `cost_table` leaves them out, and `cell_costs`
    prices them at the same controller's rate on ``paper-load-change`` (not the table-wide median)."""
    from pneumatic_gym.evaluation import get_scenario
    from pneumatic_gym.studies.score import cell_costs, cost_table

    static, change, mc = (get_scenario(n) for n in ("paper-static", "paper-load-change", "monte-carlo"))
    work = {s.name: s.num_steps * len(s.seeds) for s in (static, change, mc)}
    results = {"provenance": {
        "command_line": ["score", "--out", "/some/machine/path"], "jobs": 2,
        "scenarios": [{"name": s.name, "duration": s.duration, "dt": s.dt, "seeds": list(s.seeds)}
                      for s in (static, change, mc)],
        "timings_s": {"cells": {"paper-static": {"pid": None, "ppo": None},
                                "paper-load-change": {"pid": 2.0, "ppo": 10.0},
                                "monte-carlo": {"pid": 1.0, "ppo": 1.0}}}}}  # fmt: skip
    table = cost_table(results)
    assert table["cells"]["paper-static"] == {} and table["command"] == ["score", "--out", "DIR"]
    assert table["cells"]["paper-load-change"]["ppo"] == {"seconds": 10.0, "work": work["paper-load-change"]}
    path = tmp_path / "costs.json"
    path.write_text(json.dumps(table))
    costs = cell_costs([static, change, mc], ["pid", "ppo"], table=path)
    for cid, seconds in (("pid", 2.0), ("ppo", 10.0)):
        rate = seconds / work["paper-load-change"]
        assert costs[("paper-static", cid)] == pytest.approx(rate * work["paper-static"])
        assert costs[("paper-load-change", cid)] == pytest.approx(seconds)
