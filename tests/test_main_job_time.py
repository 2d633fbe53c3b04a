"""`benchmarks.main_job_time`: pairs of runs back to back, the median ratio, records compared on the
controllers both commits score. The runs are stand-ins (`timed_score` and git are replaced): what is
tested is the script's bookkeeping, not the benchmark (tests/test_score.py runs that)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from pneumatic_gym.studies import main_job_time as mjt


def _records(controllers: list[str], iae: float = 0.1) -> list[dict[str, Any]]:
    return [
        {"controller": c, "scenario": "monte-carlo", "seed": s, "iae": iae}
        for c in controllers
        for s in (0, 1)
    ]


@pytest.fixture
def fake_runs(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Path, Path]]:
    """`timed_score` replaced: the baseline scores a and b in 10 s, this checkout a, b and c in 4, 5, 6 s
    (pair 1, 2, 3); each call's (cwd, out) is recorded."""
    calls: list[tuple[Path, Path]] = []
    walls = iter([10.0, 4.0, 10.0, 6.0, 10.0, 5.0])

    def timed_score(cwd: Path, out: Path, extra: Any = ()) -> dict[str, Any]:
        calls.append((Path(cwd), Path(out)))
        baseline = Path(cwd).name == "baseline"
        if not baseline:  # this checkout writes its progress log
            log = Path(list(extra)[list(extra).index("--progress-log") + 1])
            log.write_text(json.dumps({"t": 1.0, "done": 0.5, "left": 1.0}) + "\n"
                           + json.dumps({"t": 2.0, "end": True, "complete": True}) + "\n")  # fmt: skip
        records = _records(["a", "b"] if baseline else ["a", "b", "c"])
        return {"wall_s": next(walls), "cpu_s": 1.0, "load_before": "0", "load_after": "0",
                "results": {"records": records, "provenance": {"jobs": 2}}}  # fmt: skip

    monkeypatch.setattr(mjt, "timed_score", timed_score)
    monkeypatch.setattr(mjt.subprocess, "run", lambda *a, **k: None)  # no git worktree
    return calls


def test_pairs_run_in_fresh_folders_and_print_the_median_ratio(
    fake_runs: list[tuple[Path, Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    assert mjt.main(["--pairs", "3"]) == 0
    out = capsys.readouterr().out
    assert "wall ratio over 3 pairs: median 0.500 (from 0.400 to 0.600)" in out
    folders = [o for _, o in fake_runs]
    assert len(folders) == 6 and len(set(folders)) == 6  # a reused folder would be resumed, not run
    assert [c.name == "baseline" for c, _ in fake_runs] == [True, False] * 3
    assert "controllers the baseline does not score: c (2 records, not compared)" in out
    assert "records against the baseline: 4 records, identical, field for field" in out
    assert out.count("progress bar after 10 % of the run") == 3


def test_a_difference_on_a_common_controller_fails(
    fake_runs: list[tuple[Path, Path]], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    inner = mjt.timed_score

    def changed(cwd: Path, out: Path, extra: Any = ()) -> dict[str, Any]:
        doc = inner(cwd, out, extra)
        if Path(cwd).name != "baseline":
            doc["results"]["records"][0]["iae"] = 0.2
        return doc

    monkeypatch.setattr(mjt, "timed_score", changed)
    assert mjt.main([]) == 1
    assert "a/monte-carlo/0.iae: 0.1 != 0.2" in capsys.readouterr().out


def test_pairs_must_be_positive(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        mjt.main(["--pairs", "0"])
    assert "--pairs must be at least 1, got 0" in capsys.readouterr().err
