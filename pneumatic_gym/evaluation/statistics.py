"""Paired statistics of scored episodes: ratios with bootstrap intervals, a paired test, Holm's correction,
the interquartile mean over training seeds.

Every controller of a scenario sees the same loads and setpoints on the same seed (common random numbers),
so two controllers are compared *per episode*: the ratio ``a_i / b_i`` of a metric on seed ``i``.

`compare` (benchmark records) and `paired_comparison` (two arrays) give a `Comparison`:

* ``median_ratio``: the median over episodes of ``a_i / b_i`` (``0 / 0`` counts as 1);
* ``ratio_of_means``: ``mean(a) / mean(b)``;
* ``p_better``: the probability of improvement, the share of episodes where ``a`` is lower (ties count
  1/2);
* each with a two-sided bootstrap interval over the paired episodes, **BCa** (bias-corrected and
  accelerated, Efron and Tibshirani 1993, ch. 14; the computation of ``scipy.stats.bootstrap(...,
  paired=True, method="BCa")``, vectorised: one draw of ``n_resamples x n`` episode indices from
  ``numpy.random.default_rng(seed)``, the same draw scipy makes, reused for all three statistics, with
  the jackknife in closed form). Where the BCa correction is undefined (every resample on one side of the
  estimate, or a bootstrap distribution of one value) the percentile interval of the same resamples is
  given; all pairs equal give the interval ``[1, 1]`` (``[0.5, 0.5]`` for ``p_better``);
* ``wilcoxon_p``: the two-sided Wilcoxon signed-rank test of the paired differences
  (`scipy.stats.wilcoxon`, zero differences dropped; 1 when every difference is zero).

`holm` adjusts the p-values of a family (one table's comparisons, one run's claims) for multiple testing.
`iqm_interval` is the interquartile mean over training seeds with a stratified bootstrap interval (the
computation of rliable's ``get_interval_estimates`` with ``metrics.aggregate_iqm``, percentile method).
`best_reference` picks the reference of a table (the lowest median metric among given candidates) and
`compare_to_best` compares every controller of a scenario with it, Holm-adjusted over the table.

The same inputs and seed give the same numbers, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy import special, stats

__all__ = [
    "Comparison",
    "INTERVAL_METHOD",
    "best_reference",
    "compare",
    "compare_to_best",
    "holm",
    "iqm",
    "iqm_interval",
    "leaderboard_statistics",
    "paired_comparison",
    "paired_values",
    "seed_summary",
    "share_interval",
]

INTERVAL_METHOD = "BCa bootstrap over paired episodes (percentile where BCa is undefined)"
"""How `Comparison` intervals are computed (recorded in results files)."""


@dataclass(frozen=True)
class Comparison:
    """Controller ``a`` against controller ``b`` on paired episodes (see the module docstring).

    Attributes
    ----------
    a, b : str
        The two controllers (ratios are ``a / b``: below 1, ``a`` is better for a lower-is-better metric).
    scenario, metric : str
        What was compared.
    n_pairs : int
        Number of paired episodes (seeds scored for both).
    median_ratio, median_ratio_ci : float, (float, float)
        Median of the per-episode ratios and its interval.
    ratio_of_means, ratio_of_means_ci : float, (float, float)
        ``mean(a) / mean(b)`` and its interval.
    p_better, p_better_ci : float, (float, float)
        Share of episodes where ``a`` is lower (ties 1/2) and its interval.
    wilcoxon_p : float
        Two-sided paired signed-rank p-value (1 when all pairs are equal).
    confidence : float
        Confidence level of the intervals.
    n_resamples, seed : int
        The bootstrap's resamples and seed.
    """

    a: str
    b: str
    scenario: str
    metric: str
    n_pairs: int
    median_ratio: float
    median_ratio_ci: tuple[float, float]
    ratio_of_means: float
    ratio_of_means_ci: tuple[float, float]
    p_better: float
    p_better_ci: tuple[float, float]
    wilcoxon_p: float
    confidence: float
    n_resamples: int
    seed: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (intervals as two-element lists)."""
        out = asdict(self)
        for key in ("median_ratio_ci", "ratio_of_means_ci", "p_better_ci"):
            out[key] = list(out[key])
        return out

    @property
    def resolved(self) -> bool:
        """Whether the median ratio's interval excludes 1."""
        lo, hi = self.median_ratio_ci
        return hi < 1.0 or lo > 1.0


# -- the bootstrap ----------------------------------------------------------------------------------


@lru_cache(maxsize=4)
def _resample_counts(n: int, n_resamples: int, seed: int) -> np.ndarray:
    """How often each of ``n`` episodes is drawn in each resample: shape ``(n, n_resamples)``, float64.

    The draw is ``default_rng(seed).integers(0, n, (n_resamples, n))``, that of ``scipy.stats.bootstrap``
    with ``paired=True`` and ``rng=default_rng(seed)``. Episode-major (a row per episode, so that the rows
    of sorted episodes are gathered whole); read-only (cached: every comparison of a table with the same
    number of episodes reuses it).
    """
    rng = np.random.default_rng(seed)
    index = rng.integers(0, n, (n_resamples, n))
    index += (n * np.arange(n_resamples, dtype=index.dtype))[:, None]
    counts = np.bincount(index.ravel(), minlength=n_resamples * n).reshape(n_resamples, n)
    out = np.ascontiguousarray(counts.T, dtype=np.float64)
    out.flags.writeable = False
    return out


def _order_statistics(sorted_values: np.ndarray, counts: np.ndarray, order: np.ndarray,
                      ks: Sequence[int]) -> np.ndarray:  # fmt: skip
    """The ``k``-th smallest (0-based) of every resample, for each ``k`` in ``ks``: shape (len(ks), B).

    ``counts[order[j], b]`` is how often the ``j``-th smallest value is drawn in resample ``b``. The
    cumulative counts are formed only over a window of sorted positions around ``ks`` (the draws below
    it summed in one product): a resample's middle order statistic lies within a few ``sqrt(n) / 2`` (its
    spread in rank) of the middle; a resample whose does not is done over all positions.
    """
    n = sorted_values.size
    half = int(5 * math.sqrt(n)) + 2
    start, stop = max(0, min(ks) - half), min(n, max(ks) + half + 1)
    below = np.zeros(n)
    below[order[:start]] = 1.0
    base = below @ counts
    cum = np.cumsum(counts[order[start:stop]], axis=0)
    cum += base
    ok = (base <= min(ks)) & (cum[-1] > max(ks))
    picks = np.stack([sorted_values[start + (cum <= k).sum(axis=0)] for k in ks])
    if not ok.all():
        full = np.cumsum(counts[order][:, ~ok], axis=0)
        picks[:, ~ok] = np.stack([sorted_values[(full <= k).sum(axis=0)] for k in ks])
    return picks


def _median_of_resamples(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``np.median`` of every resample (``counts`` columns), without building the resamples."""
    n = values.size
    order = np.argsort(values, kind="stable")
    lo, hi = (n - 1) // 2, n // 2
    picks = _order_statistics(values[order], counts, order, (lo,) if lo == hi else (lo, hi))
    return picks[0] if lo == hi else 0.5 * (picks[0] + picks[1])


def _median_jackknife(values: np.ndarray) -> np.ndarray:
    """The median of ``values`` without each one in turn (the jackknife), in closed form."""
    n = values.size
    order = np.argsort(values, kind="stable")
    s = values[order]
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    m = n - 1  # the remaining count

    def kth(k: int) -> np.ndarray:  # k-th smallest of the remaining, for each left-out element
        return np.where(rank > k, s[k], s[k + 1])

    lo, hi = (m - 1) // 2, m // 2
    return kth(lo) if lo == hi else 0.5 * (kth(lo) + kth(hi))


def _bca(theta: float, theta_b: np.ndarray, theta_jack: np.ndarray, confidence: float) -> tuple[float, float]:
    """The BCa interval (scipy.stats.bootstrap's computation); the percentile interval where BCa is
    undefined; ``[theta, theta]`` for a distribution of one value."""
    lo_b, hi_b = float(theta_b.min()), float(theta_b.max())
    if lo_b == hi_b:
        return (lo_b, hi_b) if lo_b == theta else (theta, theta)
    alpha = 0.5 * (1.0 - confidence)
    share = (np.count_nonzero(theta_b < theta) + np.count_nonzero(theta_b <= theta)) / (2.0 * theta_b.size)
    z0 = special.ndtri(share)
    u = theta_jack.mean() - theta_jack
    den = float(np.sum(u**2))
    with np.errstate(invalid="ignore", divide="ignore"):
        a = float(np.sum(u**3)) / (6.0 * den**1.5) if den > 0.0 else 0.0
        z = special.ndtri(np.array([alpha, 1.0 - alpha]))
        levels = special.ndtr(z0 + (z0 + z) / (1.0 - a * (z0 + z)))
    if not np.all(np.isfinite(levels)):
        levels = np.array([alpha, 1.0 - alpha])
    ci = np.quantile(theta_b, levels)
    return float(ci[0]), float(ci[1])


def _check_values(name: str, values: Any) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one value per episode (1-D), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr) | (arr < 0.0))
    if bad.size:
        raise ValueError(
            f"{name}: episode {int(bad[0])} has {arr[bad[0]]!r}; the metric must be finite and >= 0"
        )
    return arr


def _ratios(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a / b`` per episode; ``0 / 0`` is 1, ``x / 0`` infinite."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = a / b
    r[(a == b)] = 1.0
    return r


def _wilcoxon(a: np.ndarray, b: np.ndarray) -> float:
    d = a - b
    if not np.any(d != 0.0):
        return 1.0
    return float(stats.wilcoxon(a, b).pvalue)


def paired_comparison(
    a_values: Any,
    b_values: Any,
    *,
    a: str = "a",
    b: str = "b",
    scenario: str = "",
    metric: str = "iae",
    confidence: float = 0.95,
    n_resamples: int = 9999,
    seed: int = 0,
) -> Comparison:
    """Compare two paired arrays (episode ``i`` of ``a_values`` with episode ``i`` of ``b_values``).

    Parameters
    ----------
    a_values, b_values : array_like, shape (n,)
        The metric per episode (finite, >= 0; lower is better), paired by position.
    a, b, scenario, metric : str
        Labels carried into the `Comparison`.
    confidence : float
        Two-sided confidence level of the intervals, in (0, 1).
    n_resamples : int
        Bootstrap resamples.
    seed : int
        Seed of the bootstrap's generator (``numpy.random.default_rng``).

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        Arrays of different lengths, fewer than two pairs, a negative or non-finite value, a confidence
        outside (0, 1), fewer than one resample.

    Examples
    --------
    >>> c = paired_comparison([1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 4.0, 8.0], n_resamples=999)
    >>> c.median_ratio, c.p_better, c.n_pairs
    (0.625, 0.625, 4)
    """
    x, y = _check_values(f"{a} ({metric})", a_values), _check_values(f"{b} ({metric})", b_values)
    if x.size != y.size:
        raise ValueError(f"{a} has {x.size} episodes, {b} {y.size}: the values must be paired")
    n = int(x.size)
    if n < 2:
        where = scenario or "the data"
        raise ValueError(f"{a} vs {b} on {where}: a bootstrap needs at least 2 pairs, got {n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if int(n_resamples) < 1:
        raise ValueError(f"n_resamples must be a positive integer, got {n_resamples!r}")
    n_resamples, seed = int(n_resamples), int(seed)
    common = {"a": a, "b": b, "scenario": scenario, "metric": metric, "n_pairs": n,
              "confidence": float(confidence), "n_resamples": n_resamples, "seed": seed}  # fmt: skip
    if np.array_equal(x, y):  # degenerate: every pair equal
        return Comparison(median_ratio=1.0, median_ratio_ci=(1.0, 1.0), ratio_of_means=1.0,
                          ratio_of_means_ci=(1.0, 1.0), p_better=0.5, p_better_ci=(0.5, 0.5),
                          wilcoxon_p=1.0, **common)  # fmt: skip
    counts = _resample_counts(n, n_resamples, seed)
    r = _ratios(x, y)
    better = np.where(x < y, 1.0, np.where(x == y, 0.5, 0.0))
    # the means of every resample in one product: columns a, b, better
    sums = counts.T @ np.column_stack([x, y, better])
    rom_b = _ratios(sums[:, 0], sums[:, 1])
    p_b = sums[:, 2] / n
    med_b = _median_of_resamples(r, counts)
    sx, sy, sp = float(x.sum()), float(y.sum()), float(better.sum())
    rom_j = _ratios(sx - x, sy - y)
    p_j = (sp - better) / (n - 1)
    med, rom, pb = float(np.median(r)), sx / sy if sy > 0 else math.inf, sp / n
    return Comparison(
        median_ratio=med, median_ratio_ci=_bca(med, med_b, _median_jackknife(r), confidence),
        ratio_of_means=rom, ratio_of_means_ci=_bca(rom, rom_b, rom_j, confidence),
        p_better=pb, p_better_ci=_bca(pb, p_b, p_j, confidence),
        wilcoxon_p=_wilcoxon(x, y), **common,
    )  # fmt: skip


# -- records ------------------------------------------------------------------------------------------


def _metric_of(record: Mapping[str, Any], metric: str, window: str | None) -> Any:
    source = record if window is None else record.get("windows", {}).get(window, {})
    return source.get(metric)


def paired_values(
    records: Iterable[Mapping[str, Any]],
    controllers: Sequence[str],
    *,
    scenario: str,
    metric: str = "iae",
    window: str | None = None,
) -> tuple[tuple[int, ...], dict[str, np.ndarray]]:
    """The metric of each controller on the seeds of ``scenario``, paired by seed.

    Returns
    -------
    (tuple of int, dict of str to numpy.ndarray)
        The seeds (sorted) and, per controller, its value on each.

    Raises
    ------
    ValueError
        A controller with no records on the scenario, a seed scored for one controller and not another
        (the message names the controller, scenario and seed), a seed scored twice, a missing (None)
        value, records of several plants.
    """
    by: dict[str, dict[int, Any]] = {c: {} for c in controllers}
    plants: set[str] = set()
    for rec in records:
        cid = rec.get("controller")
        if rec.get("scenario") != scenario or cid not in by:
            continue
        plants.add(str(rec.get("plant", "linear")))
        seed = int(rec["seed"])
        if seed in by[cid]:
            raise ValueError(f"{cid!r} on scenario {scenario!r} has two records for seed {seed}")
        by[cid][seed] = _metric_of(rec, metric, window)
    if len(plants) > 1:
        raise ValueError(f"scenario {scenario!r} has records of several plants {sorted(plants)}: "
                         "compare one plant's records")  # fmt: skip
    for cid, cell in by.items():
        if not cell:
            raise ValueError(f"no records of controller {cid!r} on scenario {scenario!r}")
    seeds = sorted(set().union(*(set(cell) for cell in by.values())))
    out: dict[str, np.ndarray] = {}
    what = metric if window is None else f"{window}.{metric}"
    for cid, cell in by.items():
        missing = [s for s in seeds if s not in cell]
        if missing:
            other = next(c for c, v in by.items() if missing[0] in v)
            raise ValueError(f"controller {cid!r} has no record on scenario {scenario!r}, seed {missing[0]} "
                             f"(scored for {other!r}): episodes are paired by seed")  # fmt: skip
        nones = [s for s in seeds if cell[s] is None]
        if nones:
            raise ValueError(f"controller {cid!r} on scenario {scenario!r}, seed {nones[0]}: {what} is None "
                             "(does not apply); compare a metric every episode has")  # fmt: skip
        out[cid] = np.array([float(cell[s]) for s in seeds])
    return tuple(seeds), out


def compare(
    records: Iterable[Mapping[str, Any]],
    a: str,
    b: str,
    *,
    scenario: str,
    metric: str = "iae",
    confidence: float = 0.95,
    n_resamples: int = 9999,
    seed: int = 0,
    window: str | None = None,
) -> Comparison:
    """Controller ``a`` against ``b`` on one scenario, episodes paired by seed.

    Parameters
    ----------
    records : iterable of mapping
        Benchmark records (``controller``, ``scenario``, ``seed``, the metric; as `benchmarks.score`
        writes them into ``results.json``).
    a, b : str
        Controller ids.
    scenario : str
        The scenario whose episodes are compared.
    metric : str
        A metric key of the records (lower is better), default ``"iae"``.
    confidence, n_resamples, seed
        As `paired_comparison`.
    window : str, optional
        Compare the metric of this scoring window (``record["windows"][window]``) instead.

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        As `paired_values` (a missing pair names controller, scenario and seed) and `paired_comparison`.

    Examples
    --------
    >>> recs = [{"controller": c, "scenario": "s", "seed": i, "iae": v * (1 + i)}
    ...         for c, v in (("x", 1.0), ("y", 2.0)) for i in range(8)]
    >>> c = compare(recs, "x", "y", scenario="s", n_resamples=999)
    >>> c.median_ratio, c.median_ratio_ci, c.p_better
    (0.5, (0.5, 0.5), 1.0)
    """
    _, values = paired_values(records, [a, b], scenario=scenario, metric=metric, window=window)
    name = metric if window is None else f"{window}.{metric}"
    return paired_comparison(values[a], values[b], a=a, b=b, scenario=scenario, metric=name,
                             confidence=confidence, n_resamples=n_resamples, seed=seed)  # fmt: skip


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values (controls the family-wise error rate).

    The ``k``-th smallest of ``m`` p-values is multiplied by ``m - k`` (``k`` from 0), made
    non-decreasing in that order and capped at 1; reject where the adjusted p-value is below the level.

    Examples
    --------
    >>> holm([0.01, 0.04, 0.03])
    [0.03, 0.06, 0.06]
    """
    p = np.asarray(pvalues, dtype=float)
    if p.ndim != 1 or np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError(f"p-values must be a sequence of numbers in [0, 1], got {list(pvalues)!r}")
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return [float(v) for v in out]


def best_reference(
    records: Iterable[Mapping[str, Any]], scenario: str, candidates: Sequence[str], metric: str = "iae"
) -> str:
    """The candidate with the lowest median ``metric`` on ``scenario`` (ties: the first in ``candidates``).

    Raises ``ValueError`` if no candidate was scored on the scenario.
    """
    values: dict[str, list[float]] = {c: [] for c in candidates}
    for rec in records:
        cid = rec.get("controller")
        if rec.get("scenario") == scenario and cid in values and rec.get(metric) is not None:
            values[cid].append(float(rec[metric]))
    medians = {c: float(np.median(v)) for c, v in values.items() if v}
    if not medians:
        raise ValueError(f"none of {list(candidates)} was scored on scenario {scenario!r}")
    return min(medians, key=lambda c: (medians[c], list(candidates).index(c)))


def compare_to_best(
    records: Sequence[Mapping[str, Any]],
    scenario: str,
    candidates: Sequence[str],
    *,
    metric: str = "iae",
    confidence: float = 0.95,
    n_resamples: int = 9999,
    seed: int = 0,
) -> dict[str, Any]:
    """Every controller of ``scenario`` against the best of ``candidates`` (`best_reference`).

    One table is one family: the Wilcoxon p-values of its comparisons are Holm-adjusted together
    (`holm`; the reference against itself is left out of the family).

    Returns
    -------
    dict
        ``{"scenario", "metric", "reference", "n_pairs", "comparisons": {controller: Comparison.to_dict()
        plus "wilcoxon_p_holm"}}``, controllers in record order; ``n_pairs`` 1 means one episode (no
        interval: ``comparisons`` then hold the plain ratio under ``median_ratio``, intervals None).
    """
    reference = best_reference(records, scenario, candidates, metric)
    names = list(dict.fromkeys(r["controller"] for r in records if r.get("scenario") == scenario))
    seeds, values = paired_values(records, names, scenario=scenario, metric=metric)
    out: dict[str, Any] = {"scenario": scenario, "metric": metric, "reference": reference,
                           "n_pairs": len(seeds), "comparisons": {}}  # fmt: skip
    if len(seeds) < 2:
        for cid in names:
            ratio = float(_ratios(values[cid], values[reference])[0])
            out["comparisons"][cid] = {"a": cid, "b": reference, "n_pairs": 1, "median_ratio": ratio,
                                       "median_ratio_ci": None, "wilcoxon_p": None, "wilcoxon_p_holm": None}
        return out
    comps = {cid: paired_comparison(values[cid], values[reference], a=cid, b=reference, scenario=scenario,
                                    metric=metric, confidence=confidence, n_resamples=n_resamples, seed=seed)
             for cid in names}  # fmt: skip
    family = [cid for cid in names if cid != reference]
    adjusted = dict(zip(family, holm([comps[c].wilcoxon_p for c in family]), strict=True))
    for cid in names:
        out["comparisons"][cid] = {**comps[cid].to_dict(), "wilcoxon_p_holm": adjusted.get(cid, 1.0)}
    return out


def leaderboard_statistics(
    records: Sequence[Mapping[str, Any]],
    scenarios: Sequence[str],
    candidates: Sequence[str],
    *,
    metric: str = "iae",
    confidence: float = 0.95,
    n_resamples: int = 9999,
    seed: int = 0,
) -> dict[str, Any]:
    """`compare_to_best` on each scenario: the statistics of a benchmark's leaderboards.

    Returns
    -------
    dict
        ``{"method", "metric", "confidence", "n_resamples", "seed", "candidates", "scenarios": {name:
        compare_to_best(...)}, "skipped": {name: reason}}`` (a scenario none of ``candidates`` was scored
        on is skipped, with the reason). JSON-ready; the same records give the same document, bit for bit.
    """
    out: dict[str, Any] = {"method": INTERVAL_METHOD, "metric": metric, "confidence": confidence,
                           "n_resamples": int(n_resamples), "seed": int(seed), "candidates": list(candidates),
                           "scenarios": {}, "skipped": {}}  # fmt: skip
    for name in scenarios:
        try:
            out["scenarios"][name] = compare_to_best(records, name, candidates, metric=metric,
                                                     confidence=confidence, n_resamples=n_resamples,
                                                     seed=seed)  # fmt: skip
        except ValueError as exc:
            out["skipped"][name] = str(exc)
    return out


# -- over training seeds ----------------------------------------------------------------------------------


def iqm(scores: Any) -> float:
    """The interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)`` of all
    values, as rliable's ``aggregate_iqm``)."""
    return float(stats.trim_mean(np.asarray(scores, dtype=float).ravel(), 0.25))


def iqm_interval(
    scores: Any, *, confidence: float = 0.95, n_resamples: int = 9999, seed: int = 0
) -> tuple[float, tuple[float, float]]:
    """The IQM of ``scores`` over runs (training seeds) with a stratified bootstrap interval.

    Parameters
    ----------
    scores : array_like, shape (runs,) or (runs, tasks)
        One score per training seed (and task).
    confidence : float
        Two-sided confidence level.
    n_resamples : int
        Bootstrap resamples.
    seed : int
        Seed of the generator.

    Returns
    -------
    (float, (float, float))
        The IQM and its percentile interval: each resample draws the runs with replacement independently
        within each task (stratified), as rliable's ``StratifiedBootstrap``.

    Examples
    --------
    >>> value, (lo, hi) = iqm_interval([1.0, 2.0, 3.0, 4.0, 100.0], n_resamples=999)
    >>> value, lo <= value <= hi
    (3.0, True)
    """
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1 or not np.all(np.isfinite(x)):
        raise ValueError(f"scores must be finite, shape (runs,) or (runs, tasks), got shape {x.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    runs, tasks = x.shape
    rng = np.random.default_rng(int(seed))
    index = rng.integers(0, runs, (int(n_resamples), runs, tasks))
    resampled = x[index, np.arange(tasks)]  # (B, runs, tasks): column t drawn from task t's runs
    boot = stats.trim_mean(resampled.reshape(int(n_resamples), -1), 0.25, axis=1)
    alpha = 0.5 * (1.0 - confidence)
    lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
    return iqm(x), (float(lo), float(hi))


def seed_summary(
    per_seed: Mapping[int, float],
    shipped: int | None = None,
    *,
    confidence: float = 0.95,
    n_resamples: int = 9999,
    seed: int = 0,
) -> dict[str, Any]:
    """One learned setting's score over its training seeds (one value per seed, e.g. its median ratio to
    the best hand-written controller): ``n_seeds``, ``min``, ``median``, ``max``, ``iqm`` and ``iqm_ci``
    (`iqm_interval`), ``per_seed`` (``{seed: value}``, sorted), ``shipped`` and ``shipped_value``."""
    items = dict(sorted((int(k), float(v)) for k, v in per_seed.items()))
    if not items:
        raise ValueError("seed_summary needs at least one training seed")
    values = np.array(list(items.values()))
    value, ci = iqm_interval(values, confidence=confidence, n_resamples=n_resamples, seed=seed)
    return {"n_seeds": len(items), "min": float(values.min()), "median": float(np.median(values)),
            "max": float(values.max()), "iqm": value, "iqm_ci": list(ci),
            "per_seed": {str(k): v for k, v in items.items()}, "shipped": shipped,
            "shipped_value": items.get(shipped) if shipped is not None else None}  # fmt: skip


def share_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Clopper-Pearson (exact binomial) interval of a share ``successes / n``.

    Examples
    --------
    >>> lo, hi = share_interval(32, 32)
    >>> round(lo, 3), hi
    (0.891, 1.0)
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"a share needs 0 <= successes <= n and n >= 1, got {successes} of {n}")
    ci = stats.binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)
