"""AFPDC: Table II as printed, Ma from the meta rules, both readings, closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import AFPDC, FuzzyPD
from controllers.afpdc import META_RULES
from controllers.fuzzy import DEFAULT_SINGLETONS, RULES

# Table II of the paper, typed again from the printed page (B = MaB, M = MaM, S = MaS)
TABLE_II = """
B B B B B B B
B B B B B B B
B M M M M M B
S S S S S S S
B M M M M M B
B B B B B B B
B B B B B B B
"""


def test_meta_rules_equal_table_ii_as_printed():
    typed = [["Ma" + x for x in line.split()] for line in TABLE_II.strip().splitlines()]
    assert [list(r) for r in META_RULES] == typed


def _peak_obs(c: AFPDC, i: int, j: int) -> np.ndarray:
    return np.array([0.0, 0.0, (-1.0 + i / 3.0) / c.k_e, (-1.0 + j / 3.0) / c.k_de])


def test_at_peaks_ma_and_output_follow_both_tables():
    ma_sing = {"MaS": 0.2, "MaM": 0.6, "MaB": 0.9}
    c = AFPDC(ma_max=0.3, ma_singletons=ma_sing)
    for i in range(7):
        for j in range(7):
            u = c.predict(_peak_obs(c, i, j))[0][0]
            ma = 0.3 * ma_sing[META_RULES[i][j]]
            assert c.ma == pytest.approx(ma)
            label = RULES[i][j]
            want = {"NVS": -ma, "PVS": ma}.get(label, DEFAULT_SINGLETONS[label])
            assert u == pytest.approx(want, abs=1e-6), (i, j)


def test_ma_between_peaks_is_the_weighted_average():
    c = AFPDC(k_e=1.0, k_de=1.0)
    e, de = 0.1, 0.2  # between Z and PS in both inputs
    c.predict(np.array([0.0, 0.0, e, de]))
    a = [1 - 3 * e, 3 * e]  # Z, PS grades of e
    b = [1 - 3 * de, 3 * de]
    meta = [["MaS", "MaS"], ["MaM", "MaM"]]  # Table II rows Z, PS at columns Z, PS
    mu = np.minimum.outer(a, b)
    vals = np.array([[c.ma_max * c.ma_singletons[m] for m in row] for row in meta])
    assert c.ma == pytest.approx(np.sum(mu * vals) / mu.sum())


def test_state_reading_starts_at_zero_and_moves_towards_meta_output():
    c = AFPDC(ma_mode="state", ma_rate=0.25)
    assert c.ma == 0.0
    obs = _peak_obs(c, 0, 3)  # NB row: MaB
    target = c.ma_max * c.ma_singletons["MaB"]
    expected = 0.0
    for _ in range(5):
        c.predict(obs)
        expected += 0.25 * (target - expected)
        assert c.ma == pytest.approx(expected)
    c.reset()
    assert c.ma == 0.0
    b = AFPDC(ma_mode="state", ma_rate=0.25)
    out = b.predict(np.stack([obs, obs]))[0]
    b.predict(np.stack([obs, obs]), episode_start=np.array([True, False]))
    np.testing.assert_allclose(b.ma, [0.25 * target, 0.25 * target + 0.25 * 0.75 * target])
    assert out.shape == (2, 1)


def test_fixed_ma_equal_to_nvs_reduces_to_fuzzy_pd():
    fixed = {k: 1.0 for k in ("MaS", "MaM", "MaB")}
    c = AFPDC(ma_max=DEFAULT_SINGLETONS["PVS"], ma_singletons=fixed)
    rng = np.random.default_rng(0)
    obs = np.zeros((200, 4))
    obs[:, 2:] = rng.normal(0, [0.03, 0.3], (200, 2))
    np.testing.assert_allclose(c.predict(obs)[0], FuzzyPD().predict(obs)[0], atol=1e-6)


def test_batched_equals_single():
    rng = np.random.default_rng(1)
    for mode in ("afresh", "state"):
        obs = np.zeros((50, 3, 4))
        obs[..., 2:] = rng.normal(0, [0.03, 0.3], (50, 3, 2))
        batch = AFPDC(ma_mode=mode)
        singles = [AFPDC(ma_mode=mode) for _ in range(3)]
        for k in range(50):
            a = batch.predict(obs[k])[0]
            for i in range(3):
                assert singles[i].predict(obs[k, i])[0][0] == pytest.approx(a[i, 0], abs=1e-6)


@pytest.mark.parametrize(
    "kwargs, culprit",
    [
        ({"meta_rules": [["MaX"] * 7] * 7}, "MaX"),
        ({"meta_rules": [["MaS"] * 7] * 6}, "7x7"),
        ({"ma_singletons": {"MaL": 1.0}}, "MaL"),
        ({"ma_max": 0.0}, "ma_max"),
        ({"ma_mode": "sometimes"}, "ma_mode"),
        ({"ma_rate": 1.5}, "ma_rate"),
        ({"k_de": 0.0}, "k_de"),
    ],
)
def test_bad_config_raises(kwargs, culprit):
    with pytest.raises(ValueError, match=culprit):
        AFPDC(**kwargs)
