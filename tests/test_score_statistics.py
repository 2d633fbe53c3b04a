"""benchmarks.score's paired statistics: written, printed, the same bytes from the same command."""

from __future__ import annotations

import csv
import json

from pneumatic_gym.evaluation.report import STATISTICS_COLUMNS
from pneumatic_gym.studies import score

ARGS = ["--quick", "--controllers", "zero,pid,fuzzy-pd", "--scenarios", "random-steps,monte-carlo",
        "--seeds", "24", "--no-plots", "--resamples", "999"]  # fmt: skip


def test_statistics_are_written_printed_and_byte_identical(tmp_path, capsys):
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        assert score.main([*ARGS, "--out", str(out)]) == 0
    for name in ("statistics.json", "leaderboard.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes()
    doc = json.loads((outs[0] / "statistics.json").read_text())
    table = doc["scenarios"]["monte-carlo"]
    assert table["reference"] in ("pid", "fuzzy-pd") and table["n_pairs"] == 24
    assert set(table["comparisons"]) == {"zero", "pid", "fuzzy-pd"}
    assert table["comparisons"]["zero"]["median_ratio_ci"][0] > 1.0
    rows = list(csv.DictReader((outs[0] / "leaderboard.csv").open()))
    assert tuple(rows[0]) == STATISTICS_COLUMNS and len(rows) == 6
    prov = json.loads((outs[0] / "results.json").read_text())["provenance"]
    assert prov["statistics_s"] >= 0.0 and prov["all_seeds"] is False
    printed = capsys.readouterr().out
    assert f"IAE / {table['reference']} [95 % CI]" in printed
    assert "paired statistics: 6 comparisons" in printed


def test_all_seeds_adds_every_training_seed():
    from controllers.registry import seed_ids

    args = score.parse_args(["--controllers", "pid,ppo", "--all-seeds"])
    assert args.controllers == ["pid", "ppo", *seed_ids("ppo")] and len(seed_ids("ppo")) >= 4
    assert score.parse_args(["--controllers", "pid,ppo"]).controllers == ["pid", "ppo"]


def test_all_seeds_scores_the_other_seeds_on_the_monte_carlo_only(tmp_path):
    out = tmp_path / "seeds"
    argv = ["--quick", "--controllers", "fuzzy-pd,ppo", "--scenarios", "random-steps,monte-carlo",
            "--seeds", "16", "--no-plots", "--resamples", "99", "--all-seeds", "--out", str(out)]  # fmt: skip
    assert score.main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    where = {(r["controller"], r["scenario"]) for r in doc["records"]}
    others = [c for c in doc["provenance"]["controllers"] if "@" in c]
    assert len(others) >= 4 and ("ppo", "random-steps") in where
    assert all((c, "monte-carlo") in where and (c, "random-steps") not in where for c in others)
    info = doc["provenance"]["training_seeds"]["ppo"]
    assert info["scored"]["ppo"] == info["shipped"] and len(info["available"]) >= 5
