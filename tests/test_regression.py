"""Regression references: the paper verdicts, the paper windows' IAEs and quick-benchmark records, pinned.

The runs are deterministic (fixed springs, fixed seeds, no learned agents), so the comparison is
bit-identical: a changed claim margin, a moved scoring window or any change of a trajectory fails here.
Only a fixed, named set of fields is compared (`CLAIM_FIELDS`, `PHASE_FIELDS`, `RECORD_FIELDS`,
`WINDOW_FIELDS`): a new field in the records does not break the references, a changed value does.

After an intended change of the numbers, regenerate the reference and commit it with the reason::

    PYTHONPATH=. python tests/test_regression.py --write

(``tests/data/regression_reference.json``; the file records the command lines it ran.)
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

REFERENCE = Path(__file__).with_name("data") / "regression_reference.json"

PAPER_ARGS = ["--no-sensitivity", "--no-plots", "--conditions", "0"]
"""``benchmarks.reproduce_paper`` as pinned: the full paper-load-change run, tuned parameters, the claims on
that single run (``--conditions 0``)."""

SCORE_RUNS: tuple[tuple[str, ...], ...] = (
    ("--quick", "--controllers", "zero,anfc,anfc-leaky,anfc-pretrained,afpdc,fuzzy-pd,pid,oracle",
     "--scenarios", "paper-static,paper-load-change,random-steps", "--no-plots"),
    ("--quick", "--controllers", "anfc,afpdc,fuzzy-pd,pid", "--scenarios", "monte-carlo-heldout",
     "--seeds", "0-7", "--no-plots"),
)  # fmt: skip
"""``benchmarks.score`` runs as pinned (hand-written controllers only: deterministic to the bit)."""

CLAIM_FIELDS = ("claim", "holds")
PHASE_FIELDS = (
    "iae_during_learning", "iae_after_learning", "iae_around_change", "iae_after_change",
    "max_overshoot_after_change", "settling_time_after_change", "recovery_time", "iae_per_period",
)  # fmt: skip
RECORD_FIELDS = (
    "terminated", "iae", "ise", "rmse", "overshoot", "rise_time", "settling_time", "steady_state_error",
    "control_effort", "recovery_time",
)  # fmt: skip
WINDOW_FIELDS = ("iae", "overshoot", "settling_time", "recovery_time")


def compute() -> dict[str, Any]:
    """The pinned values, computed now by the benchmark entry points (about 10 s)."""
    from benchmarks import reproduce_paper, score

    with tempfile.TemporaryDirectory() as tmp:
        assert reproduce_paper.main([*PAPER_ARGS, "--out", f"{tmp}/paper"]) == 0
        summary = json.loads(Path(f"{tmp}/paper/summary.json").read_text())
        records: dict[str, Any] = {}
        for i, argv in enumerate(SCORE_RUNS):
            assert score.main([*argv, "--out", f"{tmp}/score{i}"]) == 0
            for r in json.loads(Path(f"{tmp}/score{i}/results.json").read_text())["records"]:
                entry = {f: r[f] for f in RECORD_FIELDS}
                entry["windows"] = {w: {f: m[f] for f in WINDOW_FIELDS} for w, m in r["windows"].items()}
                records[f"{r['controller']} / {r['scenario']} / seed {r['seed']}"] = entry
    return {
        "commands": {
            "paper": " ".join(["python -m benchmarks.reproduce_paper", *PAPER_ARGS]),
            "score": [" ".join(["python -m benchmarks.score", *argv]) for argv in SCORE_RUNS],
        },
        "claims": [{f: c[f] for f in CLAIM_FIELDS} for c in summary["claims"]],
        "paper_phases": {cid: {f: m[f] for f in PHASE_FIELDS} for cid, m in summary["controllers"].items()},
        "records": records,
    }


@pytest.fixture(scope="module")
def current() -> dict[str, Any]:
    return compute()


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    assert REFERENCE.is_file(), f"{REFERENCE} is missing: run PYTHONPATH=. python {__file__} --write"
    return json.loads(REFERENCE.read_text())


def test_paper_claim_verdicts_are_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    assert current["claims"] == reference["claims"]
    # the reference itself is not vacuous: both verdicts occur
    assert {c["holds"] for c in reference["claims"]} >= {True, False}


def test_paper_phase_iaes_are_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    assert sorted(current["paper_phases"]) == sorted(reference["paper_phases"])
    for cid, phases in reference["paper_phases"].items():
        assert current["paper_phases"][cid] == phases, cid  # bit-identical: the run is deterministic


def test_quick_benchmark_records_are_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    assert sorted(current["records"]) == sorted(reference["records"])
    records = reference["records"]
    assert any("paper-static" in k and "after_learning" in v["windows"] for k, v in records.items())
    for key, rec in reference["records"].items():
        assert current["records"][key] == rec, key


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit(f"usage: PYTHONPATH=. python {sys.argv[0]} --write")
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(json.dumps(compute(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE}")
