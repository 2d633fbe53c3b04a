"""Fuzzy core: Table I as printed, membership functions, inference against a second implementation."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import FuzzyPD
from controllers.fuzzy import (
    DEFAULT_SINGLETONS,
    OUTPUT_LABELS,
    RULES,
    RULES_CORRECTED,
    fire_batch,
    fire_scalar,
    infer,
    memberships,
)

# Table I of the paper, typed again from the printed page (rows error NB..PB, columns error change)
TABLE_I = """
NB NB NB NB NM NS NVS
NM NM NM NM NS NVS Z
NS NS NVS NVS NVS Z PVS
NS NVS Z Z Z PVS PS
NVS Z PVS PVS PVS PS PS
Z PS PVS PM PM PM PM
PVS PS PM PB PB PB PB
"""


def _table(text: str) -> list[list[str]]:
    return [line.split() for line in text.strip().splitlines()]


def test_rules_equal_table_i_as_printed():
    assert [list(r) for r in RULES] == _table(TABLE_I)


def test_corrected_rules_differ_only_in_row_pm_and_mirror_row_nm():
    assert [list(r) for r in RULES_CORRECTED[:5]] == _table(TABLE_I)[:5]
    assert list(RULES_CORRECTED[6]) == _table(TABLE_I)[6]
    mirror = {"N" + s[1:]: "P" + s[1:] for s in ("NB", "NM", "NS", "NVS")} | {"Z": "Z"}
    assert list(RULES_CORRECTED[5]) == [mirror[x] for x in reversed(RULES[1])]
    assert list(RULES_CORRECTED[5]) == ["Z", "PVS", "PS", "PM", "PM", "PM", "PM"]


def _triangle(x: float, peak: float, half: float = 1.0 / 3.0) -> float:
    return max(0.0, 1.0 - abs(x - peak) / half)


def _reference_membership(x: float) -> list[float]:
    """Seven sets on [-1, 1], typed independently: triangles, shoulders at both ends."""
    xs = min(1.0, max(-1.0, x))
    return [_triangle(xs, -1.0 + k / 3.0) for k in range(7)]


def test_membership_partition_of_unity_and_saturation():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, 500)
    mu = memberships(x)
    np.testing.assert_allclose(mu.sum(axis=1), 1.0, atol=1e-12)
    assert np.all((mu > 0).sum(axis=1) <= 2)
    for xi, row in zip(x[:50], mu[:50], strict=True):
        np.testing.assert_allclose(row, _reference_membership(xi), atol=1e-12)
    outside = memberships(np.array([-5.0, -1.0001, 1.0001, 7.0]))
    np.testing.assert_array_equal(outside[:, 0], [1, 1, 0, 0])
    np.testing.assert_array_equal(outside[:, 6], [0, 0, 1, 1])
    np.testing.assert_array_equal(outside[:, 1:6], 0)


def _reference_inference(e: float, de: float, table, product: bool) -> float:
    """Eq. 6 over all 49 rules, the straightforward way."""
    me, md = _reference_membership(e), _reference_membership(de)
    num = den = 0.0
    for i in range(7):
        for j in range(7):
            mu = me[i] * md[j] if product else min(me[i], md[j])
            num += mu * DEFAULT_SINGLETONS[table[i][j]]
            den += mu
    return num / den


@pytest.mark.parametrize("premise", ["min", "product"])
def test_inference_equals_reference_at_random_points(premise):
    rng = np.random.default_rng(1)
    e = rng.uniform(-1.3, 1.3, 300)
    de = rng.uniform(-1.3, 1.3, 300)
    cons = np.array([[DEFAULT_SINGLETONS[x] for x in row] for row in RULES])
    got = infer(e, de, cons, product=premise == "product")
    want = [_reference_inference(a, b, RULES, premise == "product") for a, b in zip(e, de, strict=True)]
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the controller (scalar and batched paths) on observations with k_e = k_de = k_o = 1
    c = FuzzyPD(k_e=1.0, k_de=1.0, premise=premise)
    obs = np.zeros((300, 4))
    obs[:, 2], obs[:, 3] = e, de
    batched = c.predict(obs)[0][:, 0]
    np.testing.assert_allclose(batched, np.clip(want, -1, 1), atol=1e-6)
    single = [c.predict(o)[0][0] for o in obs[:40]]
    np.testing.assert_allclose(single, batched[:40], atol=1e-6)


def test_inference_equals_simpful_sugeno():
    simpful = pytest.importorskip("simpful")
    fs = simpful.FuzzySystem(show_banner=False)
    names = ["NB", "NM", "NS", "Z", "PS", "PM", "PB"]
    for var in ("e", "de"):
        sets = []
        for k, n in enumerate(names):
            p = -1.0 + k / 3.0
            sets.append(simpful.FuzzySet(function=simpful.Triangular_MF(p - 1 / 3, p, p + 1 / 3), term=n))
        fs.add_linguistic_variable(var, simpful.LinguisticVariable(sets, universe_of_discourse=[-1, 1]))
    for label in OUTPUT_LABELS:
        fs.set_crisp_output_value(label, DEFAULT_SINGLETONS[label])
    fs.add_rules([f"IF (e IS {names[i]}) AND (de IS {names[j]}) THEN (u IS {RULES[i][j]})"
                  for i in range(7) for j in range(7)])  # fmt: skip
    rng = np.random.default_rng(2)
    c = FuzzyPD(k_e=1.0, k_de=1.0)
    for e, de in rng.uniform(-0.99, 0.99, (25, 2)):
        fs.set_variable("e", e)
        fs.set_variable("de", de)
        want = fs.Sugeno_inference(["u"])["u"]
        got = c.predict(np.array([0.0, 0.0, e, de]))[0][0]
        assert got == pytest.approx(want, abs=1e-6)


def test_peaks_give_the_rule_singleton():
    c = FuzzyPD(k_e=20.0, k_de=0.5)
    for i in range(7):
        for j in range(7):
            e = (-1.0 + i / 3.0) / c.k_e
            de = (-1.0 + j / 3.0) / c.k_de
            u = c.predict(np.array([0.0, 0.0, e, de]))[0][0]
            assert u == pytest.approx(DEFAULT_SINGLETONS[RULES[i][j]], abs=1e-6), (i, j)


def test_fire_scalar_matches_batch():
    rng = np.random.default_rng(3)
    for e, de in rng.uniform(-1.5, 1.5, (50, 2)):
        s = fire_scalar(e, de)
        r, mu = fire_batch(np.array([e]), np.array([de]))
        assert list(s[:4]) == list(r[0])
        np.testing.assert_allclose(s[4:], mu[0], atol=1e-12)
        assert sum(s[4:]) == pytest.approx(1.0)


def test_output_scaling_and_clipping():
    obs = np.array([0.0, 0.0, 0.02, 0.0])
    u1 = FuzzyPD(k_o=1.0).predict(obs)[0][0]
    u2 = FuzzyPD(k_o=0.5).predict(obs)[0][0]
    assert u2 == pytest.approx(0.5 * u1)
    big = FuzzyPD(k_o=3.0).predict(np.array([[0.0, 0.0, 0.1, 0.0]]))[0]
    assert big.shape == (1, 1) and big.dtype == np.float32 and big[0, 0] == 1.0


@pytest.mark.parametrize(
    "kwargs, culprit",
    [
        ({"k_e": 0.0}, "k_e"),
        ({"k_de": -1.0}, "k_de"),
        ({"k_o": float("nan")}, "k_o"),
        ({"rules": RULES[:6]}, "7x7"),
        ({"rules": [list(r) for r in RULES[:6]] + [["PB"] * 6]}, "7x7"),
        ({"rules": [["PX"] * 7] + [list(r) for r in RULES[1:]]}, "PX"),
        ({"singletons": {"PXL": 1.0}}, "PXL"),
        ({"premise": "max"}, "premise"),
    ],
)
def test_bad_config_raises(kwargs, culprit):
    with pytest.raises(ValueError, match=culprit):
        FuzzyPD(**kwargs)


def test_nan_observation_is_a_clear_error_single_and_batched() -> None:
    from controllers import AFPDC, ANFC, FuzzyPD

    for controller in (ANFC(), AFPDC(), FuzzyPD()):
        with pytest.raises(ValueError, match="NaN|finite"):
            controller.predict(np.array([0.0, 0.0, np.nan, 0.0]))
        with pytest.raises(ValueError, match="finite"):
            controller.predict(np.array([[0.0, 0.0, 0.01, 0.0], [0.0, 0.0, 0.0, np.inf]]))
