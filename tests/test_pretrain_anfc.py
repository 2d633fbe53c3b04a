"""The pre-trained ANFC: its shipped file is what its command produces, and it starts from it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneumatic_gym.studies.pretrain_anfc import pretrain
from pneumatic_gym.studies.registry import PRETRAINED_ANFC, make_controller
from tests import pins


@pytest.mark.pinned
def test_shipped_pretrained_anfc_is_what_its_command_produces() -> None:
    meta = json.loads(PRETRAINED_ANFC.with_suffix(".json").read_text())
    assert meta["command"].startswith("python -m benchmarks.pretrain_anfc")
    learned, summary = pretrain(meta["seconds"], meta["seed"])
    shipped = make_controller("anfc-pretrained")
    pins.assert_pinned(learned.weights, shipped.weights)  # the shipped file was written on some machine
    assert shipped.config() == learned.config()
    assert shipped.k_e == meta["params"]["k_e"] and shipped.eta == meta["params"]["eta"]
    assert summary["weights_abs_max"] > 0.5  # it learned something: zero weights do nothing


def test_pretrained_anfc_starts_every_episode_from_its_learned_weights() -> None:
    c = make_controller("anfc-pretrained")
    start = c.weights
    assert np.abs(start).max() > 0.0
    c.weights = np.zeros((7, 7))
    c.forget()  # the harness calls this before every episode
    np.testing.assert_array_equal(c.weights, start)


def test_pretraining_is_deterministic_and_validated() -> None:
    a, _ = pretrain(3.0, 10001)
    b, _ = pretrain(3.0, 10001)
    np.testing.assert_array_equal(a.weights, b.weights)
    with pytest.raises(ValueError, match="seconds"):
        pretrain(0.0)
    with pytest.raises(ValueError, match="anfc-pretrained"):
        make_controller("anfc-pretrained", overrides={"anfc-pretrained": {"eta": 0.1}})
