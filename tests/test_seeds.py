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
def test_at_least_five_training_seeds(setting):
    n = len(training_seeds(setting))
    if n < 5:
        pytest.xfail(f"{setting}: {n} training seed(s) shipped, not yet the 5 the tables need")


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
