"""Regression references: the paper verdicts, the paper windows' IAEs and quick-benchmark records, pinned.

The runs are deterministic (fixed springs, fixed seeds, no learned agents): on one machine they repeat
bit for bit. The reference was written on some machine (its ``machine`` block: CPU, the instruction
sets NumPy found, library versions) and is compared with the tolerance of `tests.pins`: verdicts and
flags exactly, continuous values to a relative 1e-9, rise, settling and recovery times to within one
sample. A changed claim margin, a moved scoring window or a changed trajectory fails here by far more
than that tolerance (tests/test_pins.py measures by how much). Only a fixed, named set of fields is
compared (`CLAIM_FIELDS`, `PHASE_FIELDS`, `RECORD_FIELDS`, `WINDOW_FIELDS`): a new field in the records
does not break the references, a changed value does.

After an intended change of the numbers, regenerate the reference and commit it with the reason::

    PYTHONPATH=. python tests/test_regression.py --write

(``tests/data/regression_reference.json``; the file records the command lines it ran and the machine.)
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

from tests import pins

pytestmark = pytest.mark.pinned

REFERENCE = Path(__file__).with_name("data") / "regression_reference.json"

PAPER_ARGS = ["--no-sensitivity", "--no-plots"]
"""``benchmarks.reproduce_paper`` as pinned: the full paper-load-change run, tuned parameters."""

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
TIME_FIELDS = frozenset({"rise_time", "settling_time", "recovery_time", "settling_time_after_change"})
"""The pinned fields that are times on the sample grid (compared to within one sample)."""


def record_entry(r: dict[str, Any]) -> dict[str, Any]:
    """The pinned fields of one ``benchmarks.score`` record."""
    entry = {f: r[f] for f in RECORD_FIELDS}
    entry["windows"] = {w: {f: m[f] for f in WINDOW_FIELDS} for w, m in r["windows"].items()}
    return entry


def record_key(r: dict[str, Any]) -> str:
    return f"{r['controller']} / {r['scenario']} / seed {r['seed']}"


def time_step(key: str) -> float:
    """The sample time (s) of a pinned record (``record_key``) or of the paper run (``"paper"``)."""
    from pneumatic_gym.evaluation import get_scenario

    if key == "paper":
        return get_scenario("paper-load-change").dt
    return get_scenario(key.split(" / ")[1], quick=True).dt


def assert_records_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    """`pins.assert_pinned` over records keyed by `record_key`, each with its scenario's sample time."""
    assert sorted(current) == sorted(reference)
    for key, rec in reference.items():
        pins.assert_pinned(current[key], rec, times=TIME_FIELDS, time_step=time_step(key), where=key)


def compute() -> dict[str, Any]:
    """The pinned values, computed now by the benchmark entry points (about 10 s)."""
    from pneumatic_gym.studies import reproduce_paper, score

    with tempfile.TemporaryDirectory() as tmp:
        assert reproduce_paper.main([*PAPER_ARGS, "--out", f"{tmp}/paper"]) == 0
        summary = json.loads(Path(f"{tmp}/paper/summary.json").read_text())
        records: dict[str, Any] = {}
        for i, argv in enumerate(SCORE_RUNS):
            assert score.main([*argv, "--out", f"{tmp}/score{i}"]) == 0
            for r in json.loads(Path(f"{tmp}/score{i}/results.json").read_text())["records"]:
                records[record_key(r)] = record_entry(r)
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
    assert REFERENCE.is_file(), (
        f"{REFERENCE} is missing: run PYTHONPATH=. python tests/test_regression.py --write"
    )
    return json.loads(REFERENCE.read_text())


def test_paper_claim_verdicts_are_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    pins.assert_pinned(current["claims"], reference["claims"])  # strings and verdicts: exactly
    # the reference itself is not vacuous: both verdicts occur
    assert {c["holds"] for c in reference["claims"]} >= {True, False}


def test_paper_phase_iaes_are_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    assert sorted(current["paper_phases"]) == sorted(reference["paper_phases"])
    for cid, phases in reference["paper_phases"].items():
        step = time_step("paper")
        pins.assert_pinned(current["paper_phases"][cid], phases, times=TIME_FIELDS, time_step=step, where=cid)


def test_quick_benchmark_records_are_pinned(current: dict[str, Any], reference: dict[str, Any]) -> None:
    records = reference["records"]
    assert any("paper-static" in k and "after_learning" in v["windows"] for k, v in records.items())
    assert_records_pinned(current["records"], records)


def test_reference_records_its_machine(reference: dict[str, Any]) -> None:
    machine = reference["machine"]
    assert machine["cpu"] and machine["numpy_simd"]["baseline"] is not None
    assert {"python", "numpy", "scipy", "numba", "llvmlite"} <= set(machine["versions"])


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit(f"usage: PYTHONPATH=. python {sys.argv[0]} --write")
    from pneumatic_gym.files import write_atomic

    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({**compute(), "machine": pins.machine()}, indent=1, sort_keys=True) + "\n"
    write_atomic(REFERENCE, lambda f: f.write(text))  # whole or not at all
    print(f"wrote {REFERENCE}")
