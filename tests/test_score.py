"""The benchmark scripts end to end on a short horizon: files, schema, interruption, name errors."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pneumatic_gym import PlantParams
from pneumatic_gym.evaluation import METRIC_KEYS, SCENARIO_NAMES, get_scenario

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmarks/ is a folder of scripts, not an installed package
    sys.path.insert(0, str(ROOT))

pytest.importorskip("controllers")
pytest.importorskip("matplotlib")

from pneumatic_gym.studies import reproduce_paper, score  # noqa: E402
from pneumatic_gym.studies.registry import (  # noqa: E402
    HAND_WRITTEN,
    TUNED_PARAMS,
    available_controllers,
    make_controller,
    trained_plant,
)


def test_score_quick_end_to_end(tmp_path, capsys):
    out = tmp_path / "results"
    argv = ["--quick", "--horizon-scale", "0.2", "--seeds", "3", "--out", str(out)]
    assert score.main(argv) == 0
    printed = capsys.readouterr().out
    assert "paper-load-change" in printed and "IAE" in printed

    data = json.loads((out / "results.json").read_text())
    assert data["complete"] is True
    prov = data["provenance"]
    for key in ("packages", "git", "plant_params", "dt", "command_line"):
        assert key in prov
    assert prov["packages"]["numpy"] and prov["plant_params"]["mass"] == 1.0 and prov["dt"] == 0.005

    controllers, _ = available_controllers()
    # --quick without --controllers: every hand-written controller and the agents of the plant it runs
    other = [c for c in controllers if trained_plant(c) == "nonlinear"]
    note = f"leaves out the agents trained on the nonlinear plant ({', '.join(other)})"
    assert not other or note in printed
    assert set(other) <= set(prov["skipped_controllers"])
    records = data["records"]
    expected = {
        (c, s, seed)
        for c in controllers
        if c not in other
        for s in SCENARIO_NAMES
        for seed in get_scenario(s, quick=True).with_seeds(3).seeds
    }
    assert {(r["controller"], r["scenario"], r["seed"]) for r in records} == expected
    assert len(records) == len(expected)
    for r in records:
        assert set(METRIC_KEYS) <= set(r)
        assert all(r[k] is None or isinstance(r[k], float) for k in METRIC_KEYS)
    # the recovery time after the load change is measured (the oracle: not tuned, so not moved by a re-tune;
    # at this horizon scale the re-tuned ANFC has barely learned and does not return to the band in time)
    load_change = [r for r in records if r["scenario"] == "paper-load-change" and r["controller"] == "oracle"]
    around = load_change[0]["windows"]["around_change"]
    assert isinstance(around["recovery_time"], float) and around["recovery_time"] > 0.0

    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(records) and "after_learning.iae" in rows[0]
    pngs = {p.name for p in out.glob("*.png")}
    assert "metrics.png" in pngs and {f"trajectories_{s}.png" for s in SCENARIO_NAMES} <= pngs
    # the atomic writer's temporary files (".results.json.XXXX.json", ...) are all gone
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_score_loads_each_checkpoint_once(tmp_path, monkeypatch):
    """A learned agent is loaded once per run and reused on every scenario, with the records a fresh
    load per scenario gives (the agent here holds its actions: episode state must not carry over)."""
    pytest.importorskip("stable_baselines3")
    from controllers import rl
    from pneumatic_gym.evaluation.runner import rollout
    from pneumatic_gym.evaluation.runner import score as score_rollout

    if not available_controllers(["sac"])[0]:
        pytest.skip("no shipped sac checkpoint")
    real_load = rl.load_agent
    loads = []

    def load_holding(controller_id, action_repeat=None):
        loads.append(controller_id)
        return real_load(controller_id, action_repeat=3)

    monkeypatch.setattr(rl, "load_agent", load_holding)
    names = ["paper-static", "random-steps", "paper-load-change"]
    argv = ["--controllers", "zero,sac", "--scenarios", ",".join(names), "--horizon-scale", "0.05",
            "--seeds", "2", "--no-plots", "--out", str(tmp_path), "--jobs", "1"]  # fmt: skip
    records = score.run(score.parse_args(argv))["records"]  # in this process: the patched loader runs
    assert loads == ["sac"]
    for name in names:
        s = get_scenario(name, horizon_scale=0.05).with_seeds(2)
        expected = score_rollout(rollout(real_load("sac", action_repeat=3), s), s)
        got = [r for r in records if r["controller"] == "sac" and r["scenario"] == name]
        assert {r["tuned_on"] for r in got} == {None}  # a learned agent takes no tuned set
        assert [{k: v for k, v in r.items() if k not in ("controller", "scenario", "tuned_on")}
                for r in got] == expected  # fmt: skip


def test_zero_policy_is_the_floor():
    s = get_scenario("paper-static", quick=True)  # 16 s: four 4 s periods
    from pneumatic_gym.evaluation import evaluate

    _, zero = evaluate(make_controller("zero"), s)
    _, anfc = evaluate(make_controller("anfc"), s)
    assert zero[0]["control_effort"] == 0.0 and anfc[0]["iae"] < zero[0]["iae"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--controllers", "anfc,nope"], "valid controllers: zero, anfc"),
        (["--scenarios", "paper-static,moon-landing"], "valid scenarios: paper-static"),
        (["--seeds", "zero"], "--seeds"),
    ],
)
def test_unknown_names_are_argparse_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        score.parse_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_unknown_name_exit_code_from_the_command_line():
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.score", "--controllers", "hal9000"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "valid controllers" in done.stderr


def test_registry_skips_missing_learned_agents():
    ok, skipped = available_controllers()
    assert set(HAND_WRITTEN) <= set(ok)
    assert set(ok) | set(skipped) == {
        "zero",
        "anfc",
        "anfc-pretrained",
        "anfc-leaky",
        "afpdc",
        "pid",
        "fuzzy-pd",
        "oracle",
        "mpc",
        "ppo",
        "sac",
        "td3",
        "ppo-nl",
        "sac-nl",
        "td3-nl",
        "ppo-res",
        "ppo-res-nl",
        "recurrent-ppo-res",
        "recurrent-ppo-res-nl",
        "ppo-spring-res",
        "ppo-spring-res-nl",
    }
    with pytest.raises(KeyError, match="valid controllers"):
        make_controller("nope")


def test_killed_run_leaves_no_half_written_results(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.score", "--no-plots", "--out", str(out), "--horizon-scale", "0.2",
         "--controllers", "zero,anfc,afpdc", "--scenarios", "paper-static,random-steps,monte-carlo"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    results, csv_path = out / "results.json", out / "results.csv"
    try:
        deadline = time.monotonic() + 60
        # kill once the first scenario's files are written (the run has more to do), or at its end
        while not csv_path.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL if hasattr(signal, "SIGKILL") else signal.SIGTERM)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert results.exists() and csv_path.exists(), "the run wrote no results before it was killed"
    data = json.loads(results.read_text())  # whatever finished, written whole
    assert isinstance(data["records"], list) and data["records"] and "provenance" in data
    if not data["complete"]:  # a partial file holds whole scenarios (the pool finishes them in any order)
        assert {r["scenario"] for r in data["records"]} < {"paper-static", "random-steps", "monte-carlo"}
        for name in {r["scenario"] for r in data["records"]}:
            controllers = {r["controller"] for r in data["records"] if r["scenario"] == name}
            assert controllers == {"zero", "anfc", "afpdc"}
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    # whole: every row complete (the CSV follows the JSON, so it may hold one scenario fewer)
    assert rows and all(r["controller"] in ("zero", "anfc", "afpdc") and r["iae"] for r in rows)


def test_reproduce_paper_end_to_end(tmp_path, capsys):
    out = tmp_path / "paper"
    argv = ["--quick", "--horizon-scale", "0.25", "--out", str(out),
            "--long-run", "3", "--long-run-springs", "600,1000"]
    assert reproduce_paper.main(argv) == 0
    for name in ("fig6a.png", "fig6b.png", "fig7a.png", "fig7b.png", "long_run.png"):
        assert (out / name).stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    for cid in ("anfc", "afpdc"):
        metrics = summary["controllers"][cid]
        phases = ("after_learning", "after_change")
        keys = [f"{m}_{p}" for m in ("iae", "overshoot", "settling_time") for p in phases]
        for key in [*keys, "iae_during_learning", "recovery_time"]:
            assert key in metrics
        assert metrics["iae_after_learning"] > 0 and len(metrics["iae_per_period"]) == 6
    assert summary["claims"] and all("holds" in c for c in summary["claims"])
    assert len(summary["sensitivity"]) >= 5
    long = summary["long_run"]
    assert long["periods"] == 3 and set(long["iae_per_period"]) == {"600", "1000"}
    assert len(long["iae_per_period"]["600"]["anfc"]) == 3
    printed = capsys.readouterr().out
    verdicts = {True: "holds", False: "does NOT hold", None: "undecided"}
    for c in summary["claims"]:  # every claim is printed with the verdict summary.json records
        assert f"- {c['claim']}: {verdicts[c['holds']]} (" in printed


def test_reproduce_paper_takes_the_plants_own_tuned_set(tmp_path):
    out = tmp_path / "paper"
    argv = ["--quick", "--horizon-scale", "0.05", "--plant", "nonlinear", "--no-sensitivity", "--no-plots",
            "--out", str(out)]  # fmt: skip
    assert reproduce_paper.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    nonlinear = json.loads(TUNED_PARAMS.read_text())["nonlinear"]
    assert summary["plant"] == "nonlinear" and summary["controller_params_plant"] == "nonlinear"
    for cid in ("fuzzy-pd", "anfc", "anfc-leaky"):
        config = summary["controllers"][cid]["config"]
        assert all(config[k] == pytest.approx(v) for k, v in nonlinear[cid].items()), cid


def test_reproduce_paper_phase_metrics_are_the_harness_window_scores():
    from pneumatic_gym.evaluation import compute_metrics, rollout
    from pneumatic_gym.evaluation import score as score_windows

    scenario = get_scenario("paper-load-change", quick=True)  # 24 s, the square wave of 4 s periods
    traj = rollout(make_controller("anfc", dt=scenario.dt), scenario)
    m = reproduce_paper.phase_metrics(traj, scenario)

    period = scenario.env_kwargs["reference"].period
    before, around, after = scenario.windows
    phases = {
        "during_learning": (0.0, period, None),
        "after_learning": (before.start, before.stop, None),
        "around_change": (around.start, around.stop, scenario.load_change_time),
        "after_change": (after.start, after.stop, None),
    }
    for phase, (start, stop, change) in phases.items():  # the reference: compute_metrics on the window
        part = traj.window(start, stop)
        ref = compute_metrics(part.time, part.position[0], part.setpoint[0], part.voltage[0],
                              load_change_time=change)  # fmt: skip
        for key in ("iae", "overshoot", "settling_time", "rise_time", "steady_state_error"):
            assert m[f"{key}_{phase}"] == ref[key], (key, phase)
        assert len(ref["segments"]) == 2
        assert m[f"max_overshoot_{phase}"] == max(s["overshoot"] for s in ref["segments"])
        if change is not None:
            assert m["recovery_time"] == ref["recovery_time"] is not None
    assert m["peak_error_after_change"] > 0.0
    assert m["iae_per_period"] == [
        compute_metrics(w.time, w.position[0], w.setpoint[0], w.voltage[0])["iae"]
        for w in (traj.window(k * period, (k + 1) * period) for k in range(6))
    ]
    assert m["iae_per_period"][-1] == m["iae_after_change"]

    # score's segments option only adds the per-step breakdown
    plain, detailed = score_windows(traj, scenario)[0], score_windows(traj, scenario, segments=True)[0]
    assert "segments" not in plain and all("segments" not in w for w in plain["windows"].values())
    assert len(detailed["segments"]) == plain["num_steps"]
    for name, window in detailed["windows"].items():
        assert {k: v for k, v in window.items() if k != "segments"} == plain["windows"][name]
        assert window["segments"] and all("overshoot" in s for s in window["segments"])


def test_long_run_per_period_iae():
    """The paper's square wave run on: a fixed controller settles into a periodic steady state (equal
    period IAEs), and the ANFC at its defaults joins a run with tuned overrides."""
    overrides = {"anfc": {"eta": 0.2}}
    runs = reproduce_paper.long_run(6, PlantParams(), overrides, horizon_scale=0.25)
    expected = {*reproduce_paper.LONG_RUN_CONTROLLERS, *reproduce_paper.TUNED_ONLY, "anfc (defaults)"}
    assert set(runs) == expected
    assert all(len(v) == 6 and all(x > 0 for x in v) for v in runs.values())
    fixed = np.array(runs["fuzzy-pd"][2:])  # no adaptation: the same every period once settled
    np.testing.assert_allclose(fixed, fixed[0], rtol=1e-6)
    assert runs["anfc"] != runs["anfc (defaults)"]
    assert "anfc (defaults)" not in reproduce_paper.long_run(2, PlantParams(), {}, horizon_scale=0.25)
    soft = reproduce_paper.long_run(2, PlantParams(), {}, horizon_scale=0.25, spring=600.0)
    assert soft["fuzzy-pd"] != reproduce_paper.long_run(2, PlantParams(), {}, horizon_scale=0.25)["fuzzy-pd"]


def test_defaults_run_leaves_out_the_tuned_variants(tmp_path, capsys):
    argv = ["--controllers", "zero,anfc-leaky,anfc-pretrained", "--params", "defaults", "--scenarios",
            "paper-static", "--horizon-scale", "0.01", "--no-plots", "--out", str(tmp_path)]  # fmt: skip
    records = score.run(score.parse_args(argv))["records"]
    # anfc-leaky is a regular tuned controller now (its defaults: the ANFC's, leakage 0.2)
    assert {r["controller"] for r in records} == {"zero", "anfc-leaky"}
    assert {r["tuned_on"] for r in records} == {None}  # no tuned set in a run at the defaults
    assert "anfc-pretrained: a tuned variant" in capsys.readouterr().out  # skip notes go to stdout


def test_registry_gives_each_plant_its_own_tuned_set():
    doc = json.loads(TUNED_PARAMS.read_text())
    assert {"linear", "nonlinear"} <= set(doc) and set(doc["provenance"]) >= {"linear", "nonlinear"}
    for plant in ("linear", "nonlinear"):
        for cid, kwargs in doc[plant].items():
            config = make_controller(cid, plant=plant).config()
            assert all(config[k] == pytest.approx(v) for k, v in kwargs.items()), (plant, cid)
    assert doc["linear"]["fuzzy-pd"] != doc["nonlinear"]["fuzzy-pd"]  # two tunings, not one copied
    assert make_controller("fuzzy-pd").config()["k_o"] == doc["linear"]["fuzzy-pd"]["k_o"]  # default plant


def test_score_records_say_whose_tuned_set(tmp_path):
    """--plant nonlinear takes the nonlinear set; --tuned-on linear the transfer of the linear one."""
    doc = json.loads(TUNED_PARAMS.read_text())
    common = ["--controllers", "zero,fuzzy-pd", "--scenarios", "random-steps", "--seeds", "1",
              "--horizon-scale", "0.1", "--plant", "nonlinear", "--no-plots"]  # fmt: skip
    own = score.run(score.parse_args([*common, "--out", str(tmp_path / "own")]))
    cross = score.run(score.parse_args([*common, "--tuned-on", "linear", "--out", str(tmp_path / "cross")]))
    for run, tuned_on in ((own, "nonlinear"), (cross, "linear")):
        by = {r["controller"]: r for r in run["records"]}
        assert by["fuzzy-pd"]["tuned_on"] == tuned_on and by["zero"]["tuned_on"] is None
        assert by["fuzzy-pd"]["plant"] == "nonlinear"  # the plant scored on, whatever the set
        assert run["provenance"]["controller_params_plant"] == tuned_on
        assert run["provenance"]["controller_overrides"]["fuzzy-pd"] == doc[tuned_on]["fuzzy-pd"]
    saved = json.loads((tmp_path / "cross" / "results.json").read_text())
    assert {r["tuned_on"] for r in saved["records"] if r["controller"] == "fuzzy-pd"} == {"linear"}
    iae = {n: {r["controller"]: r["iae"] for r in run["records"]} for n, run in (("own", own), ("x", cross))}
    assert iae["own"]["fuzzy-pd"] != iae["x"]["fuzzy-pd"] and iae["own"]["zero"] == iae["x"]["zero"]
    with pytest.raises(SystemExit):
        score.parse_args(["--params", "defaults", "--tuned-on", "linear"])


def test_jobs_default_to_the_usable_cpus_and_give_the_records_of_jobs_1(tmp_path, capsys):
    """``--jobs`` defaults to the usable CPUs and the output says how many processes run the cells; the
    cells on a pool of two give the records (and CSV) of ``--jobs 1`` in this process bit for bit, on a
    subset with a paper run long enough for a multi-threaded BLAS dot product (12,801 samples), a
    learned agent that stacks frames and the MPC on Monte Carlo seeds. A second run into the same folder
    recomputes every cell; ``--resume`` reuses them."""
    import os

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert score.parse_args([]).jobs == usable
    assert score.parse_args(["--jobs", "1"]).jobs == 1
    controllers = "zero,pid,mpc,ppo-nl" if available_controllers(["ppo-nl"])[0] else "zero,pid,mpc"
    argv = ["--quick", "--controllers", controllers, "--no-plots", "--scenarios", "paper-static,monte-carlo",
            "--seeds", "20"]  # fmt: skip
    assert score.main([*argv, "--out", str(tmp_path / "one"), "--jobs", "1"]) == 0
    assert "in this process (--jobs 1)" in capsys.readouterr().out
    assert score.main([*argv, "--out", str(tmp_path / "pool"), "--jobs", "2"]) == 0
    assert "as jobs on 2 local processes" in capsys.readouterr().out
    one, pool = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("one", "pool"))
    assert one["records"] == pool["records"] and len(one["records"]) > 20
    assert (tmp_path / "one" / "results.csv").read_bytes() == (tmp_path / "pool" / "results.csv").read_bytes()
    assert pool["provenance"]["jobs"] == 2 and one["provenance"]["jobs"] == 1
    log = tmp_path / "pool" / "jobs" / "study.log"
    n = len(controllers.split(",")) * 2
    (tmp_path / "pool" / "jobs" / "monte-carlo--zero.json").unlink()
    assert score.main([*argv, "--out", str(tmp_path / "pool"), "--jobs", "2", "--resume"]) == 0
    assert [x for x in log.read_text().splitlines() if "jobs to run" in x][-1].endswith(
        f"score: 1 of {n} jobs to run ({n - 1} have results in {tmp_path / 'pool' / 'jobs'}), backend local")
    again = json.loads((tmp_path / "pool" / "results.json").read_text())
    assert again["records"] == one["records"]
    fresh = [*argv, "--out", str(tmp_path / "pool"), "--jobs", "2", "--scenarios", "paper-static"]
    assert score.main(fresh) == 0  # without --resume the cells there are run again
    last = [x for x in log.read_text().splitlines() if "jobs to run" in x][-1]
    assert f"score: {n // 2} of {n // 2} jobs to run (0 have results" in last


def test_every_controller_id_has_a_colour_of_its_own_in_the_plots() -> None:
    """The bar chart and the trajectory plots tell controllers apart by colour: every id the registry
    knows (hand-written, shipped agents, their nonlinear variants) has a style with a colour no other id
    shares (without one, matplotlib's ten-colour cycle gave two ids each colour once 19 were plotted)."""
    from controllers.registry import CONTROLLER_IDS
    from controllers.rl import AGENT_IDS
    from pneumatic_gym.evaluation.report import style

    ids = sorted({*CONTROLLER_IDS, *AGENT_IDS})
    colours = {cid: style(cid).get("color") for cid in ids}
    assert not [cid for cid, c in colours.items() if c is None], "ids without a colour"
    assert len(set(colours.values())) == len(ids), colours


def test_trajectory_plot_draws_the_other_plants_agents_faint_and_keeps_its_titles(monkeypatch, tmp_path):
    """`plot_trajectories(faint=...)`: those controllers' lines are thin, translucent, under the others
    and labelled with their note; the others keep their style; each panel keeps its span's title; a
    faint name without trajectories is an error naming it. The benchmark passes the agents of the other
    plant (`trained_plant`)."""
    pytest.importorskip("matplotlib")
    from pneumatic_gym.evaluation import report
    from pneumatic_gym.evaluation.runner import rollout

    figures = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig) or Path(path))
    scenario = get_scenario("paper-load-change", quick=True).scaled(0.25)
    runs = {cid: rollout(make_controller(cid), scenario) for cid in ("pid", "zero")}
    report.plot_trajectories(tmp_path / "t.png", runs, scenario, faint={"zero": "trained elsewhere"})
    top = [ax for ax in figures[0].axes if ax.get_ylabel() == "position [mm]" or ax.get_title()]
    titles = [ax.get_title() for ax in figures[0].axes if ax.get_title()]
    assert titles[0].startswith("whole run") and all(not t.startswith(("pid", "zero")) for t in titles)
    lines = {line.get_label(): line for line in top[0].get_lines()}
    assert lines["zero (trained elsewhere)"].get_alpha() == pytest.approx(0.35)
    assert lines["zero (trained elsewhere)"].get_linewidth() == pytest.approx(0.6)
    faint = lines["zero (trained elsewhere)"]
    assert lines["pid"].get_alpha() is None and lines["pid"].get_zorder() > faint.get_zorder()
    with pytest.raises(ValueError, match="ppo"):
        report.plot_trajectories(tmp_path / "t.png", runs, scenario, faint={"ppo": "x"})


def test_partial_results_are_rewritten_at_most_every_so_many_seconds(tmp_path):
    """The partial results.json (complete: false) is written at the first complete scenario, then only
    once `PARTIAL_EVERY_S` has passed since the last write: calls sooner are skipped, not queued."""
    clock = [0.0]
    partial = score.PartialResults(tmp_path, {"command_line": "x"}, every=30.0, clock=lambda: clock[0])
    record = {"controller": "zero", "scenario": "monte-carlo", "seed": 0, "iae": 1.0}
    for t, n in [(0.0, 1), (10.0, 2), (29.9, 3), (31.0, 4), (45.0, 5)]:
        clock[0] = t
        partial([record] * n)
    data = json.loads((tmp_path / "results.json").read_text())
    assert partial.writes == 2 and data["complete"] is False and len(data["records"]) == 4
    assert score.PARTIAL_EVERY_S > 0
