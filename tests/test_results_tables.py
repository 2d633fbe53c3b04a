"""docs/results.md's tables, computed from hand-made records and summaries (numbers worked out by hand)."""

from __future__ import annotations

import json

import pytest

from pneumatic_gym.studies import results_tables as rt


def _rec(controller, scenario, seed, iae, plant="linear", tuned_on="linear", **extra):
    base = {"controller": controller, "scenario": scenario, "plant": plant, "seed": seed, "iae": iae,
            "tuned_on": tuned_on, "overshoot": 1.0, "settling_time": 0.5, "steady_state_error": 0.001,
            "control_effort": 10.0, "terminated": False}  # fmt: skip
    base.update(extra)
    return base


def _write(tmp_path, name, records, complete=True):
    folder = tmp_path / name
    folder.mkdir()
    (folder / "results.json").write_text(
        json.dumps({"provenance": {}, "complete": complete, "records": records})
    )
    return folder


def test_leaderboard_means_and_the_best_contender():
    recs = [_rec("pid", "monte-carlo", 0, 0.040), _rec("pid", "monte-carlo", 1, 0.060),
            _rec("fuzzy-pd", "monte-carlo", 0, 0.045), _rec("fuzzy-pd", "monte-carlo", 1, 0.047),
            _rec("oracle", "monte-carlo", 0, 0.010), _rec("oracle", "monte-carlo", 1, 0.012)]  # fmt: skip
    table = rt.leaderboard(rt.group(recs), "linear")
    header, _, row = table.splitlines()
    assert header == "| scenario | oracle | fuzzy-pd | pid |"  # references first, then by Monte-Carlo IAE
    # pid: mean 50.0, sample std 14.142...; fuzzy-pd 46.0 (std 1.414); the oracle is not a contender
    assert row == "| monte-carlo (2) | 11.0 ± 1.4 | **46.0 ± 1.4** | 50.0 ± 14.1 |"


def test_metrics_table_counts_end_stops_and_missing_settling():
    recs = [_rec("pid", "monte-carlo", 0, 0.04, settling_time=None, terminated=True),
            _rec("pid", "monte-carlo", 1, 0.06, settling_time=0.3)]  # fmt: skip
    row = rt.metrics_table(rt.group(recs), "linear").splitlines()[-1]
    assert row == "| pid | 50.0 | 1.0 | 0.30 (1 n/a) | 1.00 | 10 | 1 |"


def test_tuning_transfer_ratio_and_checks():
    own = rt.group(
        [_rec("pid", "monte-carlo", s, 0.05, plant="nonlinear", tuned_on="nonlinear") for s in (0, 1)]
    )
    other = rt.group([_rec("pid", "monte-carlo", s, 0.06, plant="nonlinear") for s in (0, 1)])
    table = rt.tuning_transfer(own, other, scenarios=("monte-carlo",))
    assert table.splitlines()[-1] == "| pid | 50.0 / 60.0 (1.20x) |"
    mislabelled = rt.group([_rec("pid", "monte-carlo", s, 0.06, plant="nonlinear", tuned_on="nonlinear")
                            for s in (0, 1)])  # fmt: skip
    with pytest.raises(ValueError, match="tuned_on"):
        rt.tuning_transfer(own, mislabelled, scenarios=("monte-carlo",))
    other_seeds = rt.group([_rec("pid", "monte-carlo", s, 0.06, plant="nonlinear") for s in (0, 2)])
    with pytest.raises(ValueError, match="different seeds"):
        rt.tuning_transfer(own, other_seeds, scenarios=("monte-carlo",))


def test_claims_side_by_side_and_mismatch():
    def summary(plant, holds):
        return {"plant": plant, "controllers": {"anfc": {k: 0.03 for k, _ in rt.PHASES}},
                "claims": [{"claim": "c1", "holds": holds, "evidence": "e"}]}  # fmt: skip

    table = rt.claims_table([summary("linear", True), summary("nonlinear", False)])
    assert table.splitlines()[-1] == "| c1 | holds (e) | **does not hold** (e) |"
    assert (
        rt.paper_phases([summary("linear", True)]).splitlines()[-1] == "| anfc | 30.0 / 30.0 / 30.0 / 30.0 |"
    )
    bad = summary("nonlinear", True)
    bad["claims"][0]["claim"] = "c2"
    with pytest.raises(ValueError, match="different claims"):
        rt.claims_table([summary("linear", True), bad])


def test_files_refused_with_reasons(tmp_path):
    with pytest.raises(FileNotFoundError, match="results.json"):
        rt.load_results(tmp_path)
    with pytest.raises(ValueError, match="did not complete"):
        rt.load_results(_write(tmp_path, "partial", [], complete=False))
    folder = _write(tmp_path, "ok", [_rec("pid", "monte-carlo", 0, 0.05)])
    assert "| monte-carlo (1) | **50.0** |" in rt.main(["--scores", str(folder)])


def test_long_runs_pick_the_periods_and_sensitivity_rows():
    series = [0.001 * (n + 1) for n in range(120)]  # period n (1-based) scores n mm s
    summary = {"plant": "linear", "controllers": {}, "claims": [],
               "long_run": {"periods": 120, "iae_per_period": {"600": {"anfc": series}}},
               "sensitivity": [{"variant": "v", "iae_after_learning": 0.02,
                                "iae_after_change": 0.03}]}  # fmt: skip
    assert rt.long_runs([summary]).splitlines()[-1] == "| linear, 600 N/m | 12.0 / 46.0 / 120.0 |"
    assert rt.sensitivity([summary]).splitlines()[-1] == "| v | 20.0 / 30.0 |"


def test_scores_refuse_a_transfer_run_and_a_cell_given_twice(tmp_path, capsys):
    # a --tuned-on run passed as --scores would be printed as the plant's own leaderboard
    rec = _rec("pid", "monte-carlo", 0, 0.05, plant="nonlinear", tuned_on="linear")
    moved = _write(tmp_path, "moved", [rec])
    with pytest.raises(SystemExit):
        rt.main(["--scores", str(moved)])
    assert "--tuning-transfer" in capsys.readouterr().err
    a = _write(tmp_path, "a", [_rec("pid", "monte-carlo", 0, 0.05)])
    b = _write(tmp_path, "b", [_rec("pid", "monte-carlo", 0, 0.06)])
    with pytest.raises(SystemExit):
        rt.main(["--scores", str(a), str(b)])
    assert "also in an earlier" in capsys.readouterr().err
    nl = [_rec("pid", "monte-carlo", 0, 0.05, plant="nonlinear", tuned_on="nonlinear"),
          _rec("ppo", "monte-carlo", 0, 0.04, plant="nonlinear", tuned_on=None)]
    own = _write(tmp_path, "own", nl)
    assert "nonlinear plant" in rt.main(["--scores", str(a), str(own)])


def test_markdown_table_is_markdown():
    """The one table writer of results_tables and rl_goal: header, separator, a line per row (a
    hand-written table, what GitHub renders)."""
    text = rt.markdown_table(["a", "b c"], [["1", "x"], ["2", ""]])
    assert text == "| a | b c |\n|---|---|\n| 1 | x |\n| 2 |  |"
    assert rt.markdown_table(["only"], []) == "| only |\n|---|"
