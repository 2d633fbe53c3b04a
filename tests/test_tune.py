"""The tuning protocol (benchmarks/tune.py, docs/tuning.md): same search for every controller."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from benchmarks import tune
from benchmarks.registry import TUNED_FORMAT, load_overrides, make_controller
from pneumatic_gym.evaluation.metrics import iae
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.scenarios import SCENARIOS, TUNING_SEEDS, get_scenario


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One end-to-end `--quick` run with a tiny budget (default + 2 global + 1 local per controller)."""
    out = tmp_path_factory.mktemp("tune") / "tuned.json"
    out.write_text(json.dumps({"format": TUNED_FORMAT, "linear": {"anfc-leaky": {"leakage": 0.3}}}))
    record = tune.main(["--quick", "--budget", "4", "--out", str(out), "--quiet"])
    doc = json.loads(out.read_text())
    # the file's layout: chosen keywords per plant (other entries kept), the record as provenance
    assert doc["linear"] == {"anfc-leaky": {"leakage": 0.3},
                             **{cid: e["params"] for cid, e in record["controllers"].items()}}  # fmt: skip
    assert doc["provenance"]["linear"]["benchmarks.tune"] == json.loads(json.dumps(record))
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
