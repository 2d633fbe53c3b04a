"""The paper's claims judged over paired conditions (benchmarks.reproduce_paper)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import ZeroPolicy
from pneumatic_gym.evaluation import get_scenario, rollout
from pneumatic_gym.studies import reproduce_paper as rp

KEYS = ("iae_after_learning", "iae_after_change", "recovery_time", "settling_time_after_change",
        "iae_during_learning", "max_overshoot_after_change")  # fmt: skip


def _conditions(n=32, seed=0):
    rng = np.random.default_rng(seed)
    return [{k: float(rng.lognormal(-3.5 if k.startswith("iae") else -1.0, 0.2)) for k in KEYS}
            for _ in range(n)]  # fmt: skip


def test_two_copies_hold_no_claim_and_five_percent_resolves():
    rows = _conditions()
    per = {cid: [dict(r) for r in rows] for cid in ("anfc", "afpdc", "anfc-leaky")}
    claims = rp.claims_over_conditions(per, hold=8.0, n_resamples=999)
    ratio_claims = [c for c in claims if c["kind"] == "ratio"]  # the bound is about ANFC alone
    assert len(claims) == 7 and len(ratio_claims) == 6 and not any(c["holds"] is True for c in ratio_claims)
    for c in claims:
        for comp in c.get("comparisons", []):
            lo, hi = comp["median_ratio_ci"]
            assert lo <= 1.0 <= hi
            assert comp["p_better_ci"][0] <= 0.5 <= comp["p_better_ci"][1]
    worse = {**per, "anfc": [{**r, "iae_after_learning": 1.05 * r["iae_after_learning"]} for r in rows]}
    first = rp.claims_over_conditions(worse, hold=8.0, n_resamples=999)[0]
    assert first["comparisons"][0]["median_ratio_ci"][0] > 1.0 and first["verdict"] == "does not hold"
    better = {**per, "anfc": [{**r, "iae_after_learning": 0.95 * r["iae_after_learning"]} for r in rows]}
    assert rp.claims_over_conditions(better, hold=8.0, n_resamples=999)[0]["verdict"] == "holds"


def test_verdicts_against_one_minus_the_margin():
    cut = 1.0 - rp.MARGIN
    assert rp._ratio_verdict((cut - 0.02, cut - 0.001)) is True
    assert rp._ratio_verdict((cut + 0.001, 1.2)) is False
    assert rp._ratio_verdict((cut - 0.01, cut + 0.01)) is None


def test_bound_claim_by_its_share_of_conditions():
    rows = _conditions()
    per = {cid: [dict(r) for r in rows] for cid in ("anfc", "afpdc")}
    for share, verdict in ((32, "holds"), (30, "undecided"), (20, "does not hold")):
        anfc = [{**r, "max_overshoot_after_change": 0.5 if i < share else 3.0} for i, r in enumerate(rows)]
        bound = rp.claims_over_conditions({**per, "anfc": anfc}, hold=8.0, n_resamples=99)[4]
        assert bound["kind"] == "bound" and bound["share"] == share / 32 and bound["verdict"] == verdict


def test_conditions_draw_springs_and_amplitudes_per_seed():
    base = get_scenario("paper-load-change", quick=True, horizon_scale=0.05)
    scenario = rp.condition_scenario(base, 20)
    traj = rollout(ZeroPolicy(), scenario)
    change = int(round(base.load_change_time / base.dt))
    before, after = traj.spring[:, 0], traj.spring[:, change + 1]
    assert np.all((before >= 500) & (before <= 3000)) and np.all((after >= 500) & (after <= 3000))
    assert len(set(before)) == 20 and np.all(traj.spring[:, change - 1] == before)
    amplitude = np.abs(traj.setpoint[:, 0])
    assert np.all((amplitude >= 0.04) & (amplitude <= 0.06)) and len(set(amplitude)) == 20
    again = rollout(ZeroPolicy(), scenario, mode="single")  # the same conditions one env at a time
    np.testing.assert_array_equal(again.spring, traj.spring)
    np.testing.assert_array_equal(again.setpoint, traj.setpoint)


@pytest.mark.parametrize("conditions", [0, 4])
def test_reproduce_paper_judges_over_conditions_or_the_single_run(tmp_path, conditions):
    import json

    out = tmp_path / "paper"
    argv = ["--quick", "--horizon-scale", "0.05", "--no-sensitivity", "--no-plots", "--out", str(out),
            "--conditions", str(conditions), "--resamples", "199"]  # fmt: skip
    assert rp.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    claims = summary["claims"]
    assert all(c["verdict"] in ("holds", "does not hold", "undecided") for c in claims)
    if conditions:
        assert summary["conditions"]["n"] == 4 and all("single_run" in c for c in claims)
        assert all(c["n_conditions"] == 4 and "p_value_holm" in c for c in claims)
        assert len(summary["conditions"]["metrics"]["anfc"]["iae_after_change"]) == 4
    else:
        assert "conditions" not in summary and all(c["n_conditions"] == 1 for c in claims)
