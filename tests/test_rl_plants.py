"""RL on both plants: nonlinear training, the ``-nl`` ids, the goal metric, the transfer table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pneumatic_gym.studies.rl_goal import (
    GOAL_SCENARIOS,
    HAND_WRITTEN_BASELINES,
    goal_rows,
    goal_verdict,
    index_iae,
    per_seed_ratios,
    read_records,
    seed_medians_rows,
    transfer_rows,
)


# -- the goal metric and the transfer table on hand-made records ----------------------------------------
def _records(plant: str, scenario: str, iae: dict[str, list[float]]) -> list[dict]:
    return [{"plant": plant, "scenario": scenario, "controller": c, "seed": s, "iae": v}
            for c, values in iae.items() for s, v in enumerate(values)]  # fmt: skip


def _baselines(per_seed_best: list[float], worse: float = 2.0) -> dict[str, list[float]]:
    """Six baselines; on seed i the best of them is ``per_seed_best[i]`` (a different one each seed)."""
    n = len(per_seed_best)
    out = {}
    for j, b in enumerate(HAND_WRITTEN_BASELINES):
        out[b] = [per_seed_best[i] if i % len(HAND_WRITTEN_BASELINES) == j else worse * per_seed_best[i]
                  for i in range(n)]  # fmt: skip
    return out


def test_goal_metric_on_hand_made_records() -> None:
    best = [1.0, 2.0, 4.0, 1.0, 2.0]
    agent = [0.8, 1.0, 4.4, 0.5, 3.0]  # ratios by hand: 0.8, 0.5, 1.1, 0.5, 1.5 -> median 0.8
    recs = []
    for scenario in GOAL_SCENARIOS:
        recs += _records("linear", scenario, {**_baselines(best), "ppo": agent, "oracle": [0.1] * 5})
    table = index_iae(recs)
    ratios = per_seed_ratios(table, "linear", "monte-carlo", "ppo")
    assert ratios == pytest.approx({0: 0.8, 1: 0.5, 2: 1.1, 3: 0.5, 4: 1.5})
    rows = goal_rows(recs)
    assert [r["agent"] for r in rows] == ["ppo", "ppo"]  # the oracle is not an agent, nor a baseline
    assert rows[0]["median_ratio"] == pytest.approx(0.8) and rows[0]["met"]
    # ratio of medians: agent median 1.0; each baseline's median is 2 x ... -> best baseline median by hand
    medians = {b: float(np.median(v)) for b, v in _baselines(best).items()}
    assert rows[0]["ratio_of_medians"] == pytest.approx(1.0 / min(medians.values()))
    assert goal_verdict(rows) == {"linear": {"met_by": ["ppo"], "best": {"agent": "ppo",
                                                                           "worst_median_ratio": 0.8}}}
    # one scenario above 0.9: not met
    recs2 = [dict(r, iae=r["iae"] * 1.25)
             if r["controller"] == "ppo" and r["scenario"] == "monte-carlo-heldout" else r
             for r in recs]  # fmt: skip
    verdict = goal_verdict(goal_rows(recs2))["linear"]
    assert verdict["met_by"] == [] and verdict["best"]["worst_median_ratio"] == pytest.approx(1.0)


def test_goal_metric_needs_every_baseline_on_every_seed() -> None:
    recs = _records("nonlinear", "monte-carlo", {**_baselines([1.0, 1.0]), "ppo-nl": [1.0, 1.0]})
    recs = [r for r in recs if not (r["controller"] == "pid" and r["seed"] == 1)]
    with pytest.raises(ValueError, match=r"\['pid'\]"):
        goal_rows(recs)
    with pytest.raises(ValueError, match="two records"):
        index_iae(recs + recs[:1])


def test_second_reading_groups_training_seeds() -> None:
    base = _baselines([1.0, 1.0, 1.0])  # by hand: each baseline is 1 on one seed, 2 on two: median 2
    recs = _records("linear", "monte-carlo", {**base, "ppo@0": [1.0, 1.2, 1.4], "ppo@1": [2.0, 2.0, 2.0],
                                              "ppo@2": [0.9, 0.9, 0.9]})  # fmt: skip
    (row,) = seed_medians_rows(recs)
    assert (row["agent"], row["seeds"]) == ("ppo", 3)
    assert row["per_seed"] == pytest.approx([0.6, 1.0, 0.45])  # medians 1.2, 2.0, 0.9 over 2.0
    assert row["median_over_seeds"] == pytest.approx(0.6)


def test_transfer_table_on_hand_made_records(tmp_path: Path) -> None:
    recs = []
    for scenario in GOAL_SCENARIOS:
        recs += _records("linear", scenario, {**{b: [2.0, 2.0, 2.0] for b in HAND_WRITTEN_BASELINES},
                                              "pid": [1.0, 1.0, 1.0], "ppo": [1.0, 2.0, 3.0]})  # fmt: skip
        nl = {**{b: [4.0, 4.0, 4.0] for b in HAND_WRITTEN_BASELINES}, "fuzzy-pd": [3.0, 3.0, 3.0],
              "ppo": [5.0, 6.0, 7.0]}  # fmt: skip
        recs += _records("nonlinear", scenario, nl)
    rows = transfer_rows(recs)
    assert len(rows) == 2 and rows[0]["agent"] == "ppo"
    r = rows[0]
    assert (r["iae_linear"], r["iae_nonlinear"]) == (2.0, 6.0)
    assert r["nonlinear_over_linear"] == pytest.approx(3.0)
    assert (r["vs_best_linear"], r["best_linear"]) == (2.0, "pid")
    assert (r["vs_best_nonlinear"], r["best_nonlinear"]) == (2.0, "fuzzy-pd")
    # read from results.json files, one per plant; an interrupted one is refused
    lin, nl = tmp_path / "lin.json", tmp_path / "nl.json"
    lin.write_text(json.dumps({"complete": True, "records": [x for x in recs if x["plant"] == "linear"]}))
    nl.write_text(json.dumps({"complete": False, "records": [x for x in recs if x["plant"] == "nonlinear"]}))
    with pytest.raises(ValueError, match="interrupted"):
        read_records([lin, nl])
    nl.write_text(json.dumps({"complete": True, "records": [x for x in recs if x["plant"] == "nonlinear"]}))
    assert transfer_rows(read_records([lin, nl])) == rows


# -- training on the nonlinear plant, and the agents of both plants ------------------------------------
sb3 = pytest.importorskip("stable_baselines3")


def test_train_rl_on_the_nonlinear_plant(tmp_path: Path) -> None:
    from controllers.rl import load_agent
    from pneumatic_gym.envs.nonlinear import PneumaticPositionNonlinearVectorEnv
    from pneumatic_gym.studies.train_rl import load_hyperparams, train

    hp = tmp_path / "ppo.yml"
    hp.write_text(
        "PneumaticPositionNonlinear-v0:\n  n_timesteps: 256\n  policy: 'MlpPolicy'\n"
        "  n_envs: 2\n  n_steps: 64\n"
        "  batch_size: 64\n  n_epochs: 1\n  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        "  env_wrapper:\n    - gymnasium.wrappers.TimeLimit:\n        max_episode_steps: 100\n"
        '  policy_kwargs: "dict(net_arch=[8])"\n'
    )
    out = tmp_path / "run"
    argv = ["--algo", "ppo", "--plant", "nonlinear", "--seed", "1", "--out", str(out),
            "--hyperparams", str(hp), "--eval-freq", "128", "--eval-episodes", "2", "--eval-steps", "100",
            "--threads", "1", "--no-progress", "--verbose", "0"]  # fmt: skip
    meta = train(argv)
    assert meta["env_id"] == "PneumaticPositionNonlinear-v0" and meta["plant"] == "nonlinear"
    assert json.loads((out / "meta.json").read_text())["eval"]["plant"] == "nonlinear"
    assert load_agent(out).predict(np.zeros(4, np.float32))[0].shape == (1,)
    # the linear entry is not the nonlinear one: a file without the env id is refused by name
    with pytest.raises(ValueError, match="PneumaticPosition-v0"):
        load_hyperparams("ppo", hp)
    # the shipped YAML files hold both env ids
    for algo in ("ppo", "sac", "td3"):
        assert load_hyperparams(algo, env_id="PneumaticPositionNonlinear-v0")
    from controllers.rl import make_sb3_vec_env

    assert isinstance(make_sb3_vec_env(2, plant="nonlinear").venv, PneumaticPositionNonlinearVectorEnv)
    with pytest.raises(ValueError, match="plant"):
        make_sb3_vec_env(2, plant="nonlinar")


@pytest.mark.parametrize("cid", ["ppo-nl", "sac-nl", "td3-nl", "ppo"])
@pytest.mark.parametrize("plant", ["linear", "nonlinear"])
def test_agents_of_both_plants_act_on_both_plants(cid: str, plant: str) -> None:
    from controllers.registry import LEARNED, available_controllers, make_controller
    from controllers.rl import CHECKPOINT_DIR, rollout_iae

    assert cid in LEARNED
    if not (CHECKPOINT_DIR / cid / "model.zip").is_file():
        ok, skipped = available_controllers([cid])
        assert ok == [] and "model.zip" in skipped[cid]
        pytest.skip(f"no shipped {cid} checkpoint")
    agent = make_controller(cid)
    trained_on = "nonlinear" if cid.endswith("-nl") else "linear"
    assert agent.meta.get("env_id") == {"linear": "PneumaticPosition-v0",
                                        "nonlinear": "PneumaticPositionNonlinear-v0"}[trained_on]
    iae = rollout_iae(agent, range(1_000_000, 1_000_002), n_steps=400, plant=plant)
    assert np.all(np.isfinite(iae)) and np.all(iae > 0)


def test_candidates_are_chosen_on_tuning_seeds_only(tmp_path: Path, capsys) -> None:
    from pneumatic_gym.studies.rl_goal import main

    recs = _records("linear", "monte-carlo", _baselines([1.0, 1.0]))  # seeds 0 and 1: scored seeds
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"complete": True, "records": recs}))
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "best_model.zip").write_bytes(b"")  # refused before it is loaded
    assert main([str(path), "--candidates", str(tmp_path / "run*")]) == 2
    assert "tuning seeds" in capsys.readouterr().err


def test_goal_says_when_the_monte_carlo_is_short(tmp_path: Path, capsys) -> None:
    """A --quick run's verdicts are printed with a note: they are not the goal's 1000 episodes."""
    from pneumatic_gym.studies.rl_goal import main

    iae = _baselines([1.0, 1.0, 1.0])
    iae["ppo"] = [0.8, 0.8, 0.8]
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"complete": True, "records": _records("linear", "monte-carlo", iae)}))
    assert main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "| linear | ppo | monte-carlo | 0.800 |" in out
    assert "note: monte-carlo has 3 episodes here, not the goal's 1000" in out
