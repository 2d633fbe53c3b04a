"""The tuning protocol (benchmarks/tune.py, docs/tuning.md): same search for every controller."""

from __future__ import annotations

import functools
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pneumatic_gym.evaluation.metrics import iae
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.scenarios import SCENARIOS, TUNING_SEEDS, get_scenario
from pneumatic_gym.studies import tune
from pneumatic_gym.studies.registry import LEAKY_DEFAULT, TUNED_FORMAT, load_overrides, make_controller


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One end-to-end `--quick` run with a tiny budget (default + 2 global + 1 local per controller)."""
    out = tmp_path_factory.mktemp("tune") / "tuned.json"
    retired = {"benchmarks.tune_leakage": {"command": "python -m benchmarks.tune_leakage"}, "other": {}}
    out.write_text(json.dumps({"format": TUNED_FORMAT, "linear": {"oracle": {"r_weight": 2.0}},
                               "provenance": {"linear": retired}}))  # fmt: skip
    record = tune.main(["--quick", "--budget", "4", "--out", str(out), "--quiet"])
    doc = json.loads(out.read_text())
    # the file's layout: chosen keywords per plant (other entries kept), the record as provenance
    assert doc["linear"] == {"oracle": {"r_weight": 2.0},
                             **{cid: e["params"] for cid, e in record["controllers"].items()}}  # fmt: skip
    assert doc["provenance"]["linear"]["benchmarks.tune"] == json.loads(json.dumps(record))
    # the one-parameter leakage step is folded into the protocol: its record goes, others stay
    assert set(doc["provenance"]["linear"]) == {"benchmarks.tune", "other"}
    assert load_overrides(out) == doc["linear"]  # what --params FILE reads
    return doc["provenance"]["linear"]["benchmarks.tune"]


def test_quick_run_writes_valid_json_with_every_controller(quick_run: dict) -> None:
    assert set(quick_run["controllers"]) == set(tune.TUNED_IDS)
    for cid, entry in quick_run["controllers"].items():
        assert math.isfinite(entry["objective"]) and math.isfinite(entry["default_objective"])
        assert entry["objective"] <= entry["default_objective"]  # the default is a candidate
        make_controller(cid, overrides={cid: entry["params"]})  # the chosen kwargs build the controller
        assert set(entry["params"]) == set(tune.SEARCH_PARAMETERS[cid])
    assert quick_run["protocol"]["quick"] is True


def test_same_budget_and_parameter_count_for_every_controller(quick_run: dict) -> None:
    entries = quick_run["controllers"].values()
    assert {e["budget"] for e in entries} == {4}
    assert {e["evaluations"] for e in entries} == {4}
    assert {len(e["candidates"]) for e in entries} == {4}
    assert {e["num_parameters"] for e in entries} == {3}
    assert {len(e["params"]) for e in entries} == {3}
    assert {tuple(c["stage"] for c in e["candidates"]) for e in entries} == {("global",) * 3 + ("local",)}


def test_default_point_is_always_evaluated_first(quick_run: dict) -> None:
    for entry in quick_run["controllers"].values():
        first = entry["candidates"][0]
        assert first["params"] == entry["default_params"]
        assert first["objective"] == entry["default_objective"]
    only = tune.tune_controller("pid", budget=1, quick=True, verbose=False)
    assert only["evaluations"] == 1 and only["params"] == only["default_params"]


def test_global_points_are_the_same_unit_points_for_every_controller(quick_run: dict) -> None:
    """Fairness: the Sobol points sit at the same relative place in each controller's box."""
    units = []
    for cid, entry in quick_run["controllers"].items():
        space = tune.search_space(cid)
        lo, hi = space.log_bounds()
        pts = [c["params"] for c in entry["candidates"] if c["stage"] == "global"][1:]
        units.append([(np.log([p[n] for n in space.names]) - lo) / (hi - lo) for p in pts])
    for u in units[1:]:
        np.testing.assert_allclose(u, units[0], atol=1e-9)


def test_tuning_seeds_and_loads_are_not_the_scoring_ones(quick_run: dict) -> None:
    seeds = set(quick_run["protocol"]["tuning_seeds"])
    assert seeds <= set(TUNING_SEEDS)
    for scenario in SCENARIOS.values():
        assert not seeds & set(scenario.seeds)
    for scenario in tune.tuning_scenarios():
        assert scenario.env_kwargs["load"].split == "train"
        assert scenario.learn_from_scratch and scenario.learning


def test_search_is_deterministic() -> None:
    np.testing.assert_array_equal(tune.unit_points(7, 3, 1), tune.unit_points(7, 3, 1))
    assert not np.array_equal(tune.unit_points(7, 3, 1), tune.unit_points(7, 3, 2))
    a = tune.tune_controller("pid", budget=4, quick=True, verbose=False)
    b = tune.tune_controller("pid", budget=4, quick=True, verbose=False)
    assert a["candidates"] == b["candidates"] and a["params"] == b["params"]


def test_search_space_is_a_factor_box_around_the_default() -> None:
    for cid in tune.TUNED_IDS:
        space = tune.search_space(cid)
        assert space.dim == 3
        for k, n in enumerate(space.names):
            assert space.low[k] == pytest.approx(space.centre[k] / tune.BOX_FACTOR)
            assert space.high[k] == pytest.approx(space.centre[k] * tune.BOX_FACTOR)
            if space.default[n] > 0:
                assert space.centre[k] == space.default[n]
    assert tune.search_space("pid").default["td"] == 0.0  # evaluated as the default point
    assert tune.split_budget(49) == (32, 16)
    with pytest.raises(ValueError):
        tune.split_budget(0)
    with pytest.raises(KeyError):
        tune.search_space("oracle")
    leaky = tune.search_space("anfc-leaky")  # the leakage is a searched parameter, centred on 0.2
    assert "leakage" in leaky.names and leaky.default["leakage"] == LEAKY_DEFAULT > 0.0


def test_candidate_stack_equals_separate_rollouts() -> None:
    scenario = replace(get_scenario("random-steps"), duration=2.0).with_seeds(TUNING_SEEDS[:3])
    params = [{"kp": 18.7}, {"kp": 30.0}]
    stack = tune.CandidateStack([make_controller("pid", overrides={"pid": p}) for p in params], 3)
    together = rollout(stack, scenario, seeds=list(scenario.seeds) * 2, mode="batched")
    for c, p in enumerate(params):
        alone = rollout(make_controller("pid", overrides={"pid": p}), scenario, mode="batched")
        np.testing.assert_allclose(together.position[3 * c : 3 * c + 3], alone.position, rtol=0, atol=1e-12)
    result = tune.evaluate_candidates([lambda p=p: make_controller("pid", overrides={"pid": p})
                                       for p in params], [scenario])  # fmt: skip
    error = alone.setpoint - alone.position
    assert result[1]["objective"] == pytest.approx(np.mean([iae(alone.time, e) for e in error]))


class _FullValve:
    """Drives the piston into the end stop."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """Full valve, every row."""
        return np.ones((np.shape(obs)[0], 1), dtype=np.float32), state


def test_end_stop_fails_the_candidate() -> None:
    scenario = replace(get_scenario("random-steps"), duration=2.0).with_seeds(TUNING_SEEDS[:2])
    result = tune.evaluate_candidates([_FullValve, lambda: make_controller("pid")], [scenario])
    assert result[0]["objective"] == tune.FAILURE_PENALTY and result[0]["terminated"] == 2
    assert result[1]["terminated"] == 0 and result[1]["objective"] < 1.0


def test_bad_command_line() -> None:
    with pytest.raises(SystemExit):
        tune.main(["--controllers", "oracle", "--quiet"])
    with pytest.raises(SystemExit):
        tune.main(["--budget", "0", "--quiet"])


# -- the long-horizon guard ------------------------------------------------------------------------


def _iae_per_period_by_hand(controller, scenario) -> list[float]:
    """IAE of each 16 s period from the raw trajectory: sum of |e| dt over the period's samples."""
    traj = rollout(controller, scenario)
    error = np.abs(traj.setpoint[0] - traj.position[0])
    n = int(round(scenario.env_kwargs["reference"].period / scenario.dt))  # samples per period
    return [float(error[k * n : (k + 1) * n - 1].sum() * scenario.dt) for k in range(len(scenario.windows))]


def test_guard_rejects_the_drifting_anfc_and_accepts_fuzzy_pd() -> None:
    """At 600 N/m, the ANFC at a high learning rate (the previous tuned point, eta 0.34) drifts into a
    limit cycle (docs/results.md, "Long runs"); FuzzyPD does not adapt and holds."""
    scenario = tune.guard_scenario(periods=20)  # 320 s at the guard's spring
    assert scenario.reset_options["spring_constant"] == tune.GUARD_SPRING == 600.0
    assert scenario.seeds == (tune.GUARD_SEED,) and tune.GUARD_SEED in TUNING_SEEDS
    fast = {"k_e": 11.97, "k_de": 0.16, "eta": 0.344}
    for cid, params, drifts in (("anfc", fast, True), ("fuzzy-pd", {}, False)):
        build = functools.partial(make_controller, cid, overrides={cid: params}, tuned=False)
        verdict = tune.run_guard(build, scenario)
        by_hand = _iae_per_period_by_hand(build(), scenario)
        np.testing.assert_allclose(verdict["iae_per_period"], by_hand, rtol=1e-9)
        ratio = max(by_hand[12:]) / min(by_hand[1:12])  # later periods against the best of 2-12
        assert (ratio > 1.1) is drifts and verdict["passed"] is (not drifts)
        assert verdict["ratio_to_best"] == pytest.approx(ratio)
        assert verdict["ratio"] == pytest.approx(max(by_hand[12:]) / by_hand[11])  # against period 12
    assert ratio == pytest.approx(1.0, abs=1e-3)  # FuzzyPD: the same IAE every period


def test_guard_verdict_rule() -> None:
    flat = [0.05] * 11 + [0.03] * 5
    assert tune.guard_verdict(flat, False)["passed"]
    assert tune.guard_verdict(flat[:12] + [0.0331, 0.03, 0.03], False)["passed"] is False  # > 10 % worse
    assert tune.guard_verdict(flat[:12] + [0.0329, 0.03, 0.03], False)["passed"]
    assert tune.guard_verdict(flat, True)["passed"] is False  # an end stop fails
    assert tune.guard_verdict(flat[:13] + [float("nan")] * 3, False)["passed"] is False
    # drift that began before 192 s: period 12 already far above periods 1-11, the later ones no worse
    # than period 12 (the rule alone passes it), fails against the best of periods 2-12
    early = [0.01] + [0.03] * 7 + [0.06, 0.1, 0.14, 0.148] + [0.15] * 4  # period 1: a half move
    verdict = tune.guard_verdict(early, False)
    assert verdict["ratio"] == pytest.approx(0.15 / 0.148) and verdict["ratio_to_best"] == pytest.approx(5.0)
    assert verdict["passed"] is False and verdict["worst_later_period_number"] == 13
    with pytest.raises(ValueError, match="more than 12 periods"):
        tune.guard_verdict(flat[:12], False)
    with pytest.raises(ValueError, match="more than 12 periods"):
        tune.guard_scenario(periods=12)


def test_guard_goes_down_the_ranking_until_one_passes(monkeypatch: pytest.MonkeyPatch) -> None:
    """The best objective first; failed candidates (end stops) are never guarded; the first that passes
    wins; the ones ranked above it that drifted are counted as rejected."""
    objectives = [0.20, 0.10, tune.FAILURE_PENALTY, 0.15, 0.12]
    drifting = {1, 4}
    candidates = [{"objective": o} for o in objectives]
    order: list[int] = []

    def fake_guard(factory, scenario):
        i = factory()
        order.append(i)
        return {"passed": i not in drifting, "ratio_to_best": 2.0 if i in drifting else 1.0}

    monkeypatch.setattr(tune, "run_guard", fake_guard)
    chosen, summary = tune._guarded_choice(candidates, lambda i: (lambda: i), None, lambda text: None)
    assert order == [1, 4, 3] and chosen == 3
    assert summary == {"tested": 3, "rejected": 2, "passed": True}
    assert "guard" not in candidates[0] and "guard" not in candidates[2]
    drifting = {0, 1, 3, 4}  # none passes: the least drifting wins, flagged
    for c in candidates:
        c.pop("guard", None)
    order.clear()
    chosen, summary = tune._guarded_choice(candidates, lambda i: (lambda: i), None, lambda text: None)
    assert summary["passed"] is False and summary["tested"] == 4 and chosen == 1


def test_quick_run_records_the_guard_per_plant(quick_run: dict, tmp_path: Path) -> None:
    guard = quick_run["protocol"]["guard"]
    assert guard["spring"] == 600.0 and guard["reference_period"] == 12 and guard["tolerance"] == 0.1
    assert guard["periods"] == 16 and guard["duration_s"] == pytest.approx(64.0)  # the --quick guard
    for entry in quick_run["controllers"].values():
        assert 0 <= entry["guard_rejected"] < entry["guard_tested"] and entry["guard_passed"]
        chosen = entry["candidates"][entry["chosen_index"]]
        assert chosen["guard"]["passed"] and chosen["params"] == entry["params"]
        rejected = [c for c in entry["candidates"] if "guard" in c and not c["guard"]["passed"]]
        assert len(rejected) == entry["guard_rejected"]
        assert all(c["objective"] <= entry["objective"] for c in rejected)  # ranked above the chosen


def test_quick_nonlinear_run_adds_its_plant_to_the_file(quick_run: dict, tmp_path: Path) -> None:
    """``tune --quick --plant nonlinear`` on a file with a linear set: both plants' sets and records."""
    out = tmp_path / "tuned.json"
    linear = {"fuzzy-pd": {"k_e": 21.0, "k_de": 0.27, "k_o": 2.7}}
    out.write_text(json.dumps({"format": TUNED_FORMAT, "linear": linear,
                               "provenance": {"linear": {"benchmarks.tune": {"x": 1}}}}))  # fmt: skip
    ids = ["fuzzy-pd", "anfc-leaky"]
    record = tune.main(["--quick", "--budget", "2", "--controllers", ",".join(ids), "--plant", "nonlinear",
                        "--out", str(out), "--quiet"])  # fmt: skip
    doc = json.loads(out.read_text())
    assert doc["format"] == TUNED_FORMAT and doc["linear"] == linear  # the other plant's set is kept
    assert doc["nonlinear"] == {cid: record["controllers"][cid]["params"] for cid in ids}
    assert doc["provenance"]["linear"] == {"benchmarks.tune": {"x": 1}}
    nl = doc["provenance"]["nonlinear"]["benchmarks.tune"]
    assert nl["protocol"]["plant"] == "nonlinear" and nl["protocol"]["guard"]["plant"] == "nonlinear"
    assert {s["plant"] for s in nl["protocol"]["scenarios"]} == {"nonlinear"}
    # it ran on the nonlinear plant: the same default point scores otherwise than on the linear one
    lin = quick_run["controllers"]["fuzzy-pd"]
    assert nl["controllers"]["fuzzy-pd"]["default_params"] == lin["default_params"]
    other = nl["controllers"]["fuzzy-pd"]["default_objective"]
    assert other != pytest.approx(lin["default_objective"], rel=1e-3)
    assert tune.jobs_dir(out, "nonlinear").is_dir() and not tune.jobs_dir(out, "linear").exists()


def test_quick_without_out_never_writes_the_package_file() -> None:
    # a smoke run (`tune --quick`) must not replace the shipped tuned set with short-episode parameters
    from pneumatic_gym.studies.registry import TUNED_PARAMS

    assert Path(tune._parse(["--quick"]).out) == Path(tune.QUICK_OUT)
    assert Path(tune._parse(["--quick"]).out).resolve() != Path(TUNED_PARAMS).resolve()
    assert Path(tune._parse(["--quick", "--plant", "nonlinear"]).out) == Path(tune.QUICK_OUT)
    assert Path(tune._parse([]).out) == Path("tuned_params.json")  # the working directory, not the package
    assert Path(tune._parse(["--write-package"]).out) == Path(TUNED_PARAMS)  # the package's file, asked for
    assert tune._parse(["--quick", "--out", "results/x.json"]).out == "results/x.json"


def test_guard_scenario_describes_its_own_spring_and_periods() -> None:
    # the record's description (provenance of tuned_params.json) said the paper's 1000 N/m and 12 periods
    g = tune.guard_scenario(quick=True)
    assert g.reset_options["spring_constant"] == tune.GUARD_SPRING
    assert f"k = {tune.GUARD_SPRING:g} N/m" in g.description
    assert f"({tune.QUICK_GUARD['periods']} periods)" in g.description
    assert f"({tune.GUARD_PERIODS} periods)" in tune.guard_scenario().description


def test_an_empty_controller_list_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        tune._parse(["--controllers", ","])
    assert "names no controller" in capsys.readouterr().err
