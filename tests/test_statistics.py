"""Paired statistics (pneumatic_gym.evaluation.statistics) against scipy and brute-force definitions."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from pneumatic_gym.evaluation import compare, holm, iqm_interval, paired_comparison, share_interval
from pneumatic_gym.evaluation import statistics as st


def _ratio(x, y, axis=-1):
    return np.median(np.where(x == y, 1.0, x / y), axis=axis)


def _rom(x, y, axis=-1):
    return x.mean(axis=axis) / y.mean(axis=axis)


def _pb(x, y, axis=-1):
    return np.where(x < y, 1.0, np.where(x == y, 0.5, 0.0)).mean(axis=axis)


def _data(n, seed=5, shift=-0.02):
    rng = np.random.default_rng(seed)
    b = rng.lognormal(0.0, 0.3, n)
    return b * rng.lognormal(shift, 0.1, n), b


@pytest.mark.parametrize("n", [40, 41, 300])
def test_intervals_are_scipy_bootstrap_bca(n):
    """The same draw as scipy.stats.bootstrap(paired=True, method="BCa"): the same intervals."""
    a, b = _data(n)
    a[:3] = b[:3]  # ties
    c = paired_comparison(a, b, n_resamples=1999, seed=3)
    for stat, ci in ((_ratio, c.median_ratio_ci), (_rom, c.ratio_of_means_ci), (_pb, c.p_better_ci)):
        ref = stats.bootstrap((a, b), stat, paired=True, vectorized=True, n_resamples=1999, method="BCa",
                              rng=np.random.default_rng(3)).confidence_interval  # fmt: skip
        np.testing.assert_allclose(ci, (ref.low, ref.high), rtol=1e-12)
    assert c.median_ratio == _ratio(a, b) and c.p_better == _pb(a, b)
    assert c.wilcoxon_p == stats.wilcoxon(a, b).pvalue


@pytest.mark.parametrize("n", [7, 8, 500, 501])
def test_resampled_medians_are_numpy_medians(n):
    values = np.round(np.random.default_rng(n).normal(size=n), 1)  # many ties
    counts = st._resample_counts(n, 257, 11)
    index = np.random.default_rng(11).integers(0, n, (257, n))
    np.testing.assert_array_equal(st._median_of_resamples(values, counts), np.median(values[index], axis=1))


def test_resampled_medians_outside_the_window():
    """A resample whose median falls outside the cumulative-count window is done over all positions."""
    n = 400
    values = np.arange(n, dtype=float)
    counts = np.zeros((n, 3))
    counts[0, 0] = n  # every draw the smallest value
    counts[-1, 1] = n  # every draw the largest
    counts[:, 2] = 1.0
    np.testing.assert_array_equal(st._median_of_resamples(values, counts), [0.0, n - 1.0, np.median(values)])


@pytest.mark.parametrize("n", [5, 6])
def test_median_jackknife(n):
    values = np.array([3.0, 1.0, 2.0, 2.0, 7.0, 5.0][:n])
    expected = [np.median(np.delete(values, i)) for i in range(n)]
    np.testing.assert_array_equal(st._median_jackknife(values), expected)


def _records(values: dict[str, np.ndarray], scenario="monte-carlo"):
    return [{"controller": c, "scenario": scenario, "plant": "linear", "seed": i, "iae": float(v)}
            for c, vals in values.items() for i, v in enumerate(vals)]  # fmt: skip


def test_two_copies_are_not_resolved_and_five_percent_is():
    a, _ = _data(1000)
    records = _records({"copy-1": a, "copy-2": a.copy()})
    c = compare(records, "copy-1", "copy-2", scenario="monte-carlo")
    for lo, hi in (c.median_ratio_ci, c.ratio_of_means_ci):
        assert lo <= 1.0 <= hi
    assert c.p_better_ci[0] <= c.p_better == 0.5 <= c.p_better_ci[1]
    assert c.wilcoxon_p == 1.0 and not c.resolved and c.n_pairs == 1000
    worse = _records({"copy-1": a * 1.05, "copy-2": a})
    c = compare(worse, "copy-1", "copy-2", scenario="monte-carlo")
    assert c.median_ratio_ci[0] > 1.0 and c.ratio_of_means_ci[0] > 1.0 and c.resolved
    assert c.p_better_ci[1] < 0.5 and c.wilcoxon_p < 1e-6
    # noisy copies: an estimate near 1, whose interval holds it
    rng = np.random.default_rng(0)
    noisy = _records({"x": a * rng.lognormal(0, 0.05, a.size), "y": a * rng.lognormal(0, 0.05, a.size)})
    c = compare(noisy, "x", "y", scenario="monte-carlo")
    assert c.median_ratio_ci[0] <= 1.0 <= c.median_ratio_ci[1]
    assert c.p_better_ci[0] <= 0.5 <= c.p_better_ci[1]


def test_degenerate_data():
    c = paired_comparison([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert (c.median_ratio_ci, c.ratio_of_means_ci, c.p_better_ci) == ((1.0, 1.0), (1.0, 1.0), (0.5, 0.5))
    assert (c.median_ratio, c.p_better, c.wilcoxon_p) == (1.0, 0.5, 1.0)
    c = paired_comparison([0.0, 2.0, 3.0], [0.0, 1.0, 1.5])  # one tie at 0 / 0, ratios 1, 2, 2
    assert not any(math.isnan(v) for v in (*c.median_ratio_ci, *c.ratio_of_means_ci, *c.p_better_ci))


def test_pairs_by_seed_and_names_a_missing_one():
    recs = _records({"x": np.arange(1.0, 6.0), "y": np.arange(2.0, 7.0)})
    shuffled = recs[::-1]
    same = compare(recs, "x", "y", scenario="monte-carlo")
    assert compare(shuffled, "x", "y", scenario="monte-carlo") == same
    broken = [r for r in recs if not (r["controller"] == "y" and r["seed"] == 3)]
    with pytest.raises(ValueError, match=r"'y'.*'monte-carlo'.*seed 3"):
        compare(broken, "x", "y", scenario="monte-carlo")
    with pytest.raises(ValueError, match="no records of controller 'z'"):
        compare(recs, "x", "z", scenario="monte-carlo")


def test_reproducible_for_a_seed():
    a, b = _data(200)
    first = paired_comparison(a, b, seed=4)
    assert paired_comparison(a, b, seed=4) == first
    assert paired_comparison(a, b, seed=5).median_ratio_ci != first.median_ratio_ci


def test_holm_against_its_definition():
    rng = np.random.default_rng(1)
    for m in (1, 2, 5, 9):
        p = rng.uniform(0, 0.2, m)
        order = np.argsort(p)
        expected = np.empty(m)
        for k, i in enumerate(order):  # max over the smaller ones of (m - j) p_(j), capped at 1
            expected[i] = min(1.0, max((m - j) * p[order[j]] for j in range(k + 1)))
        np.testing.assert_allclose(holm(p), expected, rtol=1e-15)
    # Holm (1979)'s rule: reject p_(k) while p_(k) <= alpha / (m - k)
    assert [q <= 0.05 for q in holm([0.01, 0.011, 0.02, 0.5])] == [True, True, True, False]
    with pytest.raises(ValueError, match="p-values"):
        holm([0.1, float("nan")])


def test_iqm_interval_is_a_stratified_bootstrap():
    scores = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0], [50.0, 500.0]])
    value, (lo, hi) = iqm_interval(scores, n_resamples=500, seed=2)
    assert value == pytest.approx(stats.trim_mean(scores.ravel(), 0.25))
    rng = np.random.default_rng(2)
    draws = rng.integers(0, 5, (500, 5, 2))
    boot = [stats.trim_mean(np.concatenate([scores[draws[k, :, t], t] for t in range(2)]), 0.25)
            for k in range(500)]  # fmt: skip
    np.testing.assert_allclose((lo, hi), np.quantile(boot, [0.025, 0.975]), rtol=1e-12)


def test_share_interval_is_clopper_pearson():
    for k, n in itertools.product((0, 3, 10), (10, 32)):
        lo, hi = share_interval(k, n)
        exp_lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
        exp_hi = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
        assert lo == pytest.approx(exp_lo, abs=1e-9) and hi == pytest.approx(exp_hi, abs=1e-9)


def test_compare_to_best_picks_the_lowest_median_and_holm_adjusts():
    rng = np.random.default_rng(3)
    base = rng.lognormal(0, 0.3, 64)
    recs = _records({"pid": base * 1.2, "fuzzy-pd": base, "ppo": base * rng.lognormal(-0.05, 0.1, 64),
                     "zero": base * 10})  # fmt: skip
    table = st.compare_to_best(recs, "monte-carlo", ["pid", "fuzzy-pd"], n_resamples=999)
    assert table["reference"] == "fuzzy-pd" and table["n_pairs"] == 64
    comps = table["comparisons"]
    assert comps["fuzzy-pd"]["median_ratio_ci"] == [1.0, 1.0]
    raw = [comps[c]["wilcoxon_p"] for c in ("pid", "ppo", "zero")]
    assert [comps[c]["wilcoxon_p_holm"] for c in ("pid", "ppo", "zero")] == holm(raw)
    assert comps["pid"]["median_ratio"] == pytest.approx(1.2)
