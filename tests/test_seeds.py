"""Every training seed of the learned settings shipped and loadable (controllers/checkpoints/<id>/seeds/)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from controllers.registry import (
    LEARNED,
    make_controller,
    seed_ids,
    shipped_seed,
    split_seed_id,
    training_seeds,
)
from controllers.rl import CHECKPOINT_DIR

pytest.importorskip("stable_baselines3")

SHIPPED = [s for s in LEARNED if training_seeds(s)]


def test_seed_ids():
    assert split_seed_id("ppo@3") == ("ppo", 3) and split_seed_id("ppo") == ("ppo", None)
    assert split_seed_id("pid@3") == ("pid@3", None)


@pytest.mark.parametrize("setting", LEARNED)
def test_every_shipped_setting_has_at_least_five_training_seeds(setting):
    """Every RL setting shipped (a checkpoint in the package) comes with >= 5 training seeds, which
    `score --all-seeds` scores; an id the registry knows but the package does not ship is skipped."""
    if not (CHECKPOINT_DIR / setting / "model.zip").is_file():
        pytest.skip(f"{setting} is not shipped (no checkpoint)")
    seeds = training_seeds(setting)
    assert len(seeds) >= 5, f"{setting}: {len(seeds)} training seed(s) shipped ({sorted(seeds)}), not 5"
    assert shipped_seed(setting) in seeds


@pytest.mark.parametrize("setting", SHIPPED)
def test_every_seed_is_shipped_with_the_default_marked(setting):
    seeds = training_seeds(setting)
    shipped = shipped_seed(setting)
    assert len(seeds) >= 2 and shipped in seeds
    assert seed_ids(setting) == [f"{setting}@{k}" for k in seeds if k != shipped]
    top = json.loads((CHECKPOINT_DIR / setting / "meta.json").read_text())
    assert top["shipped"] is True and top["seed"] == shipped
    for k, folder in seeds.items():
        meta = json.loads((folder / "meta.json").read_text())
        assert meta["seed"] == k and meta["shipped"] == (k == shipped)
        text = json.dumps(meta)
        # commands recorded with relative paths: no absolute path (a "/" opening a path) anywhere
        assert not re.search(r"(?<![\w.~-])/[A-Za-z]", text), text
        assert meta.get("deploy_action_repeat") == top.get("deploy_action_repeat")


@pytest.mark.parametrize("setting", SHIPPED)
def test_the_shipped_seeds_compact_copy_acts_as_the_shipped_agent(setting):
    from controllers.rl import rollout_iae

    plant = "nonlinear" if setting.endswith("-nl") else "linear"

    def iaes(cid: str) -> np.ndarray:
        return rollout_iae(make_controller(cid), range(2), n_steps=200, plant=plant)

    shipped = iaes(setting)
    np.testing.assert_array_equal(iaes(f"{setting}@{shipped_seed(setting)}"), shipped)
    assert all(not np.array_equal(iaes(cid), shipped) for cid in seed_ids(setting))


@pytest.mark.parametrize("algo", ["ppo", "recurrent-ppo"])
def test_compact_model_drops_the_optimizer_and_predicts_the_same(tmp_path, algo):
    """`ship_seeds.compact_model` loads any algorithm `load_agent` loads (sb3-contrib's RecurrentPPO
    too: it once knew only PPO, SAC and TD3), clears the optimizers' state and saves a zip that predicts
    as the original, bit for bit."""
    pytest.importorskip("stable_baselines3")
    if algo == "recurrent-ppo":
        pytest.importorskip("sb3_contrib")
    from controllers.rl import algo_class, make_sb3_vec_env
    from pneumatic_gym.studies.ship_seeds import compact_model

    env = make_sb3_vec_env(2, max_episode_steps=32, seed=0)
    kwargs = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}}
    policy = "MlpLstmPolicy" if algo == "recurrent-ppo" else "MlpPolicy"
    if algo == "recurrent-ppo":
        kwargs["policy_kwargs"]["lstm_hidden_size"] = 8
    model = algo_class(algo)(policy, env, seed=0, device="cpu", **kwargs)
    model.learn(64)  # the optimizer has state now
    model.save(tmp_path / "full.zip")
    compact_model(tmp_path / "full.zip", tmp_path / "compact.zip", algo)
    small = algo_class(algo).load(tmp_path / "compact.zip", device="cpu")
    assert not small.policy.optimizer.state_dict()["state"]
    assert (tmp_path / "compact.zip").stat().st_size < (tmp_path / "full.zip").stat().st_size
    obs = np.random.default_rng(0).normal(0.0, [0.05, 0.05, 0.05, 2.0], (5, 4)).astype(np.float32)
    np.testing.assert_array_equal(small.predict(obs, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])  # fmt: skip
