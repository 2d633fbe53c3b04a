"""The harness on either plant: ``--plant`` in the benchmark scripts, the plant in records and provenance."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneumatic_gym import NonlinearParams, PneumaticPositionNonlinearEnv
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.runner import score as score_run
from pneumatic_gym.evaluation.scenarios import get_scenario
from pneumatic_gym.studies import reproduce_paper, score


class Hold:
    """A constant command (batched and single)."""

    def __init__(self, volts: float) -> None:
        self.a = volts / 10.0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):  # noqa: ANN001, ANN201
        return np.full(obs.shape[:-1] + (1,), self.a, dtype=np.float32), state


def test_rollout_runs_the_scenarios_plant() -> None:
    """A nonlinear scenario steps the nonlinear env (single and batched give the same numbers), and
    differs from the linear one; every record names its plant."""
    s = get_scenario("random-steps", quick=True, horizon_scale=0.05)
    nl = s.with_plant("nonlinear")
    single, batched = rollout(Hold(0.5), nl, mode="single"), rollout(Hold(0.5), nl, mode="batched")
    np.testing.assert_array_equal(single.position, batched.position)
    env = PneumaticPositionNonlinearEnv(**{**s.env_kwargs, "episode_duration": s.duration + s.dt})
    env.reset(seed=s.seeds[0], options=s.reset_options or None)
    x = [env.step(np.array([0.05], dtype=np.float32))[4]["position"] for _ in range(s.num_steps)]
    np.testing.assert_array_equal(single.position[0, 1:], x)
    linear = rollout(Hold(0.5), s, mode="single")
    assert np.abs(linear.position - single.position).max() > 1e-4
    assert {r["plant"] for r in score_run(single, nl)} == {"nonlinear"}
    assert {r["plant"] for r in score_run(linear, s)} == {"linear"}
    with pytest.raises(ValueError, match="plant"):
        s.with_plant("quadratic")


@pytest.mark.parametrize("plant", ["linear", "nonlinear"])
def test_score_records_and_provenance_carry_the_plant(tmp_path, plant: str) -> None:
    argv = ["--controllers", "zero,pid,anfc", "--scenarios", "random-steps", "--quick", "--horizon-scale",
            "0.05", "--seeds", "2", "--no-plots", "--out", str(tmp_path), "--plant", plant]  # fmt: skip
    score.main(argv)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["provenance"]["plant"] == plant
    assert data["provenance"]["scenarios"][0]["plant"] == plant
    assert {r["plant"] for r in data["records"]} == {plant}
    assert {r["controller"] for r in data["records"]} == {"zero", "pid", "anfc"}
    fields = set(data["provenance"]["plant_params"])
    assert ("sonic_conductance" in fields) == (plant == "nonlinear")
    assert "plant" in (tmp_path / "results.csv").read_text().splitlines()[0].split(",")


def test_reproduce_paper_on_the_nonlinear_plant(tmp_path) -> None:
    argv = ["--quick", "--horizon-scale", "0.05", "--out", str(tmp_path), "--no-sensitivity", "--no-plots",
            "--params", "defaults", "--plant", "nonlinear"]  # fmt: skip
    assert reproduce_paper.main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["plant"] == "nonlinear" and summary["provenance"]["plant"] == "nonlinear"
    assert summary["scenario"]["plant"] == "nonlinear"
    assert all(m["plant"] == "nonlinear" for m in summary["controllers"].values())
    assert summary["provenance"]["plant_params"] == {
        k: v for k, v in NonlinearParams().__dict__.items() if not k.startswith("row")
    }
