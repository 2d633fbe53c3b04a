"""The paper's experiment, reproduced: Fig. 6 (learning), Fig. 7 (the load change at 196 s).

Run from the repository root::

    pneumatic-gym reproduce --out docs/figures

One run of the ``paper-load-change`` scenario per controller (the square-wave setpoint, the spring
1000 N/m stepping to 3000 N/m at t = 196 s, ANFC from zero weights with learning on throughout); up to
196 s it is the ``paper-static`` run. Writes into ``--out``:

* ``fig6a.png``: ANFC vs AFPDC during learning (the first two periods, with zooms on the first steps);
* ``fig6b.png``: after learning (the last period before the change);
* ``fig7a.png``: around the load change (the period holding t = 196 s, with a zoom on the change);
* ``fig7b.png``: after it (the last period);
* ``summary.json``: per controller ``iae_during_learning``, ``iae_after_learning``, ``iae_around_change``,
  ``iae_after_change`` (m s), overshoot (%) and settling time (s, mean over the window's two steps) in
  each phase, the recovery time after the change (s), the IAE of every period; the paper's claims
  checked; (unless ``--no-sensitivity``) the sensitivity of the ANFC/AFPDC comparison to the
  choices in docs/reproduction-controllers.md; and with ``--long-run N`` the IAE of every period of
  the paper's square wave (no load change) run for N periods (``long_run``);
* ``long_run.png`` (with ``--long-run``): that per-period IAE, where an adaptation that drifts shows.

The claims (``summary.json``'s ``claims``) are judged over ``--conditions`` (default 32) repetitions of
the experiment, one per seed, each drawing the springs before and after the change from the training
range and the square wave's amplitude from 40-60 mm (`condition_scenario`), paired per condition
(`claims_over_conditions`: holds / does not hold / undecided by the interval of the paired ratio against
``1 - MARGIN``; the overshoot bound by its share of conditions); each claim keeps the verdict of the
single run at the paper's exact conditions as ``single_run`` (``--conditions 0``: that run alone).

PID and the model-based oracle are drawn thinly for scale. ``--params FILE`` takes tuned constructor
arguments ``{id: {keyword: value}}`` (as ``pneumatic_gym.studies.score``; ``tuned``, the default, is the
tuned set of the ``--plant`` run on, from ``controllers/tuned_params.json``); ``--params defaults`` runs
every controller with its constructor defaults. ``--horizon-scale`` shrinks every time (for tests);
``--quick`` runs the quick suite's variant (6 periods of the 4 s square wave, the change at 13 s).
``--plant-params FILE`` runs it all on your own cylinder
(`pneumatic_gym.studies.plant_file`: a NonlinearParams file implies ``--plant nonlinear``; the summary, each
controller's metrics and the provenance carry the file's name and content hash, the jobs its content).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym import PlantParams
from pneumatic_gym.evaluation import report
from pneumatic_gym.evaluation.io import write_atomic_path
from pneumatic_gym.evaluation.runner import Trajectories, rollout, score
from pneumatic_gym.evaluation.scenarios import (
    PLANTS,
    Scenario,
    ScoringWindow,
    describe_scenario,
    get_scenario,
)
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.jobs import Job, add_backend_arguments, backend_options, run_jobs
from pneumatic_gym.studies.plant_file import (
    add_plant_params_argument,
    check_tuned_for,
    job_plant_params,
    resolve_plant_params,
)
from pneumatic_gym.studies.registry import load_overrides, make_controller, overrides_plant
from pneumatic_gym.studies.registry import plant_params as plant_params_of
from pneumatic_gym.studies.score import BenchmarkError, check_out_dir

__all__ = ["claims_over_conditions", "condition_scenario", "main", "phase_metrics", "phase_metrics_rows",
           "summarize", "sensitivity"]

CONTROLLERS: tuple[str, ...] = ("anfc", "afpdc", "pid", "oracle", "fuzzy-pd")
"""Controllers run (the figures show the first four)."""

FIGURE_CONTROLLERS: tuple[str, ...] = ("anfc", "afpdc", "pid", "oracle")

OVERSHOOT_FREE = 1.0
"""Overshoot (%) below which a response counts as "without overshoot" in the claim checks."""

MARGIN = 0.02
"""A comparison "holds" only when the better value is at least 2 % better; closer is a tie, which does
not support a claim that one controller is better."""


_PHASE_NAMES = {"before_change": "after_learning"}
"""Scenario window names that the paper's phases call otherwise."""

_PHASE_KEYS: tuple[str, ...] = ("iae", "overshoot", "settling_time", "rise_time", "steady_state_error")
"""The window metrics reported per phase (``iae_after_learning``, ...)."""


def _period(scenario: Scenario) -> float:
    return scenario.env_kwargs["reference"].period


def _phases(scenario: Scenario) -> tuple[ScoringWindow, ...]:
    """The phases as scoring windows: ``during_learning`` (the first period), then the scenario's windows
    (``before_change`` renamed ``after_learning``)."""
    renamed = (replace(w, name=_PHASE_NAMES.get(w.name, w.name)) for w in scenario.windows)
    return (ScoringWindow("during_learning", 0.0, _period(scenario)), *renamed)


def _periods(scenario: Scenario) -> tuple[ScoringWindow, ...]:
    """One scoring window per setpoint period, ``period k`` over ``[k T, (k + 1) T)``."""
    period = _period(scenario)
    n = int(round(scenario.duration / period))
    return tuple(ScoringWindow(f"period {k}", k * period, (k + 1) * period) for k in range(n))


def phase_metrics(traj: Trajectories, scenario: Scenario) -> dict[str, Any]:
    """Metrics of one paper run, per phase, flattened (``iae_after_learning``, ...) plus per-period IAE.

    Every window is scored by the harness (`runner.score` on ``scenario`` with the phases and periods as
    its windows); only the first episode (row) of ``traj`` is reported (`phase_metrics_rows`: all).
    """
    return phase_metrics_rows(traj, scenario, rows=1)[0]


def phase_metrics_rows(
    traj: Trajectories, scenario: Scenario, rows: int | None = None
) -> list[dict[str, Any]]:
    """`phase_metrics` of each of the first ``rows`` episodes of ``traj`` (default all)."""
    phases, periods = _phases(scenario), _periods(scenario)
    n = traj.num_episodes if rows is None else rows
    part = traj if n == traj.num_episodes else Trajectories(
        traj.time, traj.position[:n], traj.setpoint[:n], traj.voltage[:n], traj.spring[:n], traj.seeds[:n],
        traj.terminated[:n], traj.wall_time)  # fmt: skip
    scored = score(part, replace(scenario, windows=(*phases, *periods)), segments=True)
    outs = []
    for i, rec in enumerate(scored):
        windows = rec["windows"]
        out: dict[str, Any] = {}
        for w in phases:
            m = windows[w.name]
            for key in _PHASE_KEYS:
                out[f"{key}_{w.name}"] = m[key]
            out[f"max_overshoot_{w.name}"] = max((s["overshoot"] for s in m["segments"]), default=None)
            if w.load_change_time is not None:
                out["recovery_time"] = m["recovery_time"]
                # the largest deviation after the change, before the next setpoint jump (m)
                after = part.window(w.load_change_time, w.load_change_time + 0.25 * _period(scenario))
                out["peak_error_after_change"] = float(np.abs(after.setpoint[i] - after.position[i]).max())
        out["iae_per_period"] = [windows[w.name]["iae"] for w in periods]
        outs.append(out)
    return outs


def _s(seconds: float | None) -> str:
    return "never (n/a)" if seconds is None else f"{seconds:.3f} s"


def _pct(percent: float | None) -> str:
    return "n/a (no step)" if percent is None else f"{percent:.2f} %"


def _claim(holds: bool | None, text: str, evidence: str) -> dict[str, Any]:
    return {"claim": text, "holds": holds, "evidence": evidence, "margin": MARGIN}


def summarize(metrics: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The paper's claims, checked on the phase metrics of ``anfc`` and ``afpdc``."""
    a, b = metrics["anfc"], metrics["afpdc"]

    def ratio(key: str) -> str:
        return (
            f"ANFC {a[key] * 1e3:.1f} vs AFPDC {b[key] * 1e3:.1f} mm s ({100 * (a[key] / b[key] - 1):+.0f} %)"
        )

    def lt(x: float | None, y: float | None) -> bool | None:
        return None if x is None or y is None else bool(x < (1.0 - MARGIN) * y)

    claims = [
        _claim(lt(a["iae_after_learning"], b["iae_after_learning"]),
               "after learning ANFC tracks better than AFPDC (lower IAE)", ratio("iae_after_learning")),
        _claim(lt(a["iae_after_change"], b["iae_after_change"]),
               "after the load change ANFC tracks better than AFPDC (lower IAE)", ratio("iae_after_change")),
        _claim(lt(a["recovery_time"], b["recovery_time"]),
               "at the load change ANFC returns to the setpoint faster (recovery time)",
               f"ANFC {_s(a['recovery_time'])} vs AFPDC {_s(b['recovery_time'])} (2 % band of the step)"),
        _claim(lt(a["settling_time_after_change"], b["settling_time_after_change"]),
               "after the change ANFC reaches the setpoint faster (settling time of the steps)",
               f"ANFC {_s(a['settling_time_after_change'])} vs AFPDC {_s(b['settling_time_after_change'])}"),
        _claim(None if a["max_overshoot_after_change"] is None
               else bool(a["max_overshoot_after_change"] < OVERSHOOT_FREE),
               f"after the change ANFC tracks without overshoot (< {OVERSHOOT_FREE:g} % on every step)",
               f"max overshoot ANFC {_pct(a['max_overshoot_after_change'])}, "
               f"AFPDC {_pct(b['max_overshoot_after_change'])}"),
        _claim(lt(b["iae_during_learning"], a["iae_during_learning"]),
               "(context, not a paper claim) in the first period, still learning, ANFC is worse than AFPDC",
               ratio("iae_during_learning")),
    ]  # fmt: skip
    if "anfc-leaky" in metrics:  # the ANFC with sigma-modification (tuned by benchmarks.tune), where scored
        c = metrics["anfc-leaky"]
        learned, changed = c["iae_after_learning"], c["iae_after_change"]
        evidence = (f"after learning {learned * 1e3:.1f} vs AFPDC {b['iae_after_learning'] * 1e3:.1f} mm s, "
                    f"after the change {changed * 1e3:.1f} vs {b['iae_after_change'] * 1e3:.1f}")  # fmt: skip
        both = lt(learned, b["iae_after_learning"]), lt(changed, b["iae_after_change"])
        text = ("(context, not a paper claim) with sigma-modification (anfc-leaky) ANFC tracks better "
                "than AFPDC after learning and after the change")  # fmt: skip
        claims.append(_claim(None if None in both else all(both), text, evidence))
    return claims


# -- the claims over a set of conditions ---------------------------------------------------------------

CONDITIONS = 32
"""Conditions (episodes) the claims are judged on by default (``--conditions``)."""

CONDITION_AMPLITUDES: tuple[float, float] = (0.04, 0.06)
"""Square-wave amplitudes (m) of the conditions: uniform about the paper's 50 mm."""

CLAIM_CONTROLLERS: tuple[str, ...] = ("anfc", "afpdc", "anfc-leaky")
"""The controllers the claims name (``anfc-leaky`` where the run has tuned parameters)."""

BOUND_SHARE = 0.8
"""A bound claim (no overshoot above 1 %) holds when, at the confidence level, it holds in at least this
share of the conditions (the lower end of the share's Clopper-Pearson interval at or above it), does not
hold when the upper end is below it, and is undecided otherwise."""

CONFIDENCE = 0.95
"""Two-sided confidence level of the claims' intervals."""


def condition_scenario(scenario: Scenario, n: int = CONDITIONS) -> Scenario:
    """The paper's experiment (``paper-load-change``, any length) over ``n`` conditions, one per seed 0..n-1.

    Each condition draws, from its seed, a spring constant before and one after the change, both uniform
    over the training range of `LoadContext` (500-3000 N/m; the change at the scenario's time, 196 s at
    full length), then the square wave's amplitude, uniform over `CONDITION_AMPLITUDES` (the period is the
    paper's). Everything else (windows, learning from zero weights) is the paper's run. Every controller
    sees the same conditions: the comparisons are paired per condition.
    """
    from pneumatic_gym.loads import LoadContext
    from pneumatic_gym.references import RandomSquareWave

    change = scenario.load_change_time
    lo, hi = CONDITION_AMPLITUDES
    load = LoadContext(change_probability=1.0, change_time_range=(change, change))
    env_kwargs = {**scenario.env_kwargs, "load": load,
                  "reference": RandomSquareWave(CONDITION_AMPLITUDES, _period(scenario))}  # fmt: skip
    return replace(scenario, seeds=tuple(range(n)), env_kwargs=env_kwargs, reset_options={},
                   description=f"{scenario.description}, over {n} conditions: springs before and after the "
                   f"change uniform over 500-3000 N/m, amplitude uniform over {1e3 * lo:g}-{1e3 * hi:g} mm")


def _hold(scenario: Scenario) -> float:
    """Half a period: what a never-settled step or never-recovered change counts as (s)."""
    return 0.5 * _period(scenario)


def _verdict(holds: bool | None) -> str:
    return {True: "holds", False: "does not hold", None: "undecided"}[holds]


def _ratio_verdict(ci: Sequence[float]) -> bool | None:
    """Holds when the paired ratio's interval lies below 1 - MARGIN, does not when above, else undecided."""
    if ci[1] < 1.0 - MARGIN:
        return True
    if ci[0] > 1.0 - MARGIN:
        return False
    return None


def claims_over_conditions(
    per_condition: Mapping[str, Sequence[Mapping[str, Any]]],
    hold: float,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = 9999,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """The paper's claims (those of `summarize`, in its order) judged over paired conditions.

    ``per_condition[cid][i]`` is `phase_metrics` of controller ``cid`` on condition ``i``. A ratio claim
    "A is better than B" compares the per-condition ratio A / B (`statistics.paired_comparison`): it holds
    when the interval of the median ratio lies below ``1 - MARGIN``, does not hold when it lies above,
    and is undecided when it contains ``1 - MARGIN``. A time that does not exist (a step that never
    settles, a change never recovered from) counts as ``hold`` seconds (the rest of the hold). The bound
    claim (no overshoot above `OVERSHOOT_FREE` % on any step after the change) is judged by the share of
    conditions where it holds and its Clopper-Pearson interval against `BOUND_SHARE`. The Wilcoxon
    p-values of the claims (a binomial test against `BOUND_SHARE` for the bound) form one family,
    Holm-adjusted (``wilcoxon_p_holm``).
    """
    from scipy import stats as _stats

    from pneumatic_gym.evaluation.statistics import holm, paired_comparison, share_interval

    def values(cid: str, key: str) -> np.ndarray:
        return np.array([hold if m[key] is None else float(m[key]) for m in per_condition[cid]])

    def ratio_claim(text: str, a: str, b: str, keys: Sequence[str]) -> dict[str, Any]:
        comps = [paired_comparison(values(a, k), values(b, k), a=a, b=b, metric=k, confidence=confidence,
                                   n_resamples=n_resamples, seed=seed) for k in keys]  # fmt: skip
        verdicts = [_ratio_verdict(c.median_ratio_ci) for c in comps]
        holds = False if False in verdicts else (None if None in verdicts else True)
        evidence = "; ".join(
            f"{c.metric}: median ratio {a}/{b} {c.median_ratio:.3f} [{c.median_ratio_ci[0]:.3f}, "
            f"{c.median_ratio_ci[1]:.3f}], P({a} better) {c.p_better:.2f}" for c in comps)  # fmt: skip
        return {"claim": text, "kind": "ratio", "holds": holds, "verdict": _verdict(holds),
                "evidence": f"{evidence} (n = {comps[0].n_pairs} conditions)", "margin": MARGIN,
                "n_conditions": comps[0].n_pairs, "comparisons": [c.to_dict() for c in comps],
                "p_value": max(c.wilcoxon_p for c in comps)}  # fmt: skip

    texts = [c["claim"] for c in summarize({cid: _PLACEHOLDER for cid in ("anfc", "afpdc")})]
    claims = [
        ratio_claim(texts[0], "anfc", "afpdc", ["iae_after_learning"]),
        ratio_claim(texts[1], "anfc", "afpdc", ["iae_after_change"]),
        ratio_claim(texts[2], "anfc", "afpdc", ["recovery_time"]),
        ratio_claim(texts[3], "anfc", "afpdc", ["settling_time_after_change"]),
    ]
    over = np.array([0.0 if m["max_overshoot_after_change"] is None else m["max_overshoot_after_change"]
                     for m in per_condition["anfc"]])  # fmt: skip
    k, n = int(np.sum(over < OVERSHOOT_FREE)), int(over.size)
    lo, hi = share_interval(k, n, confidence)
    holds = True if lo >= BOUND_SHARE else (False if hi < BOUND_SHARE else None)
    claims.append({
        "claim": texts[4], "kind": "bound", "holds": holds, "verdict": _verdict(holds),
        "evidence": f"holds in {k} of {n} conditions, share {k / n:.2f} [{lo:.2f}, {hi:.2f}] against "
                    f"{BOUND_SHARE:g}; max overshoot ANFC median {np.median(over):.2f} %, "
                    f"max {over.max():.2f} %",
        "margin": MARGIN, "n_conditions": n, "share": k / n, "share_ci": [lo, hi],
        "bound_share": BOUND_SHARE,
        "p_value": float(_stats.binomtest(k, n, BOUND_SHARE, alternative="greater").pvalue),
    })  # fmt: skip
    claims.append(ratio_claim(texts[5], "afpdc", "anfc", ["iae_during_learning"]))
    if "anfc-leaky" in per_condition:
        text = summarize({c: _PLACEHOLDER for c in ("anfc", "afpdc", "anfc-leaky")})[6]["claim"]
        claims.append(ratio_claim(text, "anfc-leaky", "afpdc", ["iae_after_learning", "iae_after_change"]))
    for claim, p in zip(claims, holm([c["p_value"] for c in claims]), strict=True):
        claim["p_value_holm"] = p
    return claims


_PLACEHOLDER: dict[str, Any] = {key: 1.0 for key in (
    "iae_after_learning", "iae_after_change", "recovery_time", "settling_time_after_change",
    "max_overshoot_after_change", "iae_during_learning")}  # fmt: skip
"""Phase metrics that let `summarize` be called for its claim texts alone."""


def conditions_job(controller: str, conditions: int, quick: bool, horizon_scale: float,
                   overrides: dict[str, Any], plant: str = "linear",
                   plant_params: dict[str, Any] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """One controller on the run's `condition_scenario`, batched through the vector env: its
    `phase_metrics` per condition (without the per-period IAEs); ``plant_params`` as in `sensitivity_job`."""
    own = job_plant_params(plant_params)
    base = get_scenario("paper-load-change", quick=quick, horizon_scale=horizon_scale).with_plant(plant, own)
    scenario = condition_scenario(base, conditions)
    policy = make_controller(controller, params=plant_params_of(plant, own)[1], dt=scenario.dt,
                             overrides=overrides, tuned=False)  # fmt: skip
    rows = phase_metrics_rows(rollout(policy, scenario), scenario)
    return [{k: v for k, v in m.items() if k != "iae_per_period"} for m in rows]


def _variants() -> list[tuple[str, str, dict[str, Any], dict[str, Any]]]:
    """(name, controller, constructor overrides, env overrides) of the sensitivity runs."""
    from controllers.fuzzy import RULES_CORRECTED

    corrected = [list(r) for r in RULES_CORRECTED]
    return [
        ("anfc: learning_signal=feedback", "anfc", {"learning_signal": "feedback"}, {}),
        ("anfc: eta=0.05", "anfc", {"eta": 0.05}, {}),
        ("anfc: eta=0.2", "anfc", {"eta": 0.2}, {}),
        ("afpdc: Table I corrected", "afpdc", {"rules": corrected}, {}),
        ("afpdc: ma_mode=state", "afpdc", {"ma_mode": "state"}, {}),
        ("afpdc: ma_max=1/2", "afpdc", {"ma_max": 0.5}, {}),
        (
            "afpdc: Fig. 5 uniform (MaS at 0)",
            "afpdc",
            {"ma_singletons": {"MaS": 0.0, "MaM": 0.5, "MaB": 1.0}},
            {},
        ),  # fmt: skip
        ("fuzzy-pd: Table I corrected", "fuzzy-pd", {"rules": corrected}, {}),
        ("anfc: dt=2 ms", "anfc", {}, {"dt": 0.002}),
        ("afpdc: dt=2 ms", "afpdc", {}, {"dt": 0.002}),
    ]


def sensitivity_variant(
    name: str, scenario: Scenario, params: PlantParams, overrides: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """One sensitivity variant (by its name in `_variants`): its phase IAEs, overshoot and recovery."""
    variants = {v[0]: v for v in _variants()}
    if name not in variants:
        raise KeyError(f"no sensitivity variant {name!r}; variants: {', '.join(variants)}")
    _, cid, kwargs, env = variants[name]
    s = replace(scenario, env_kwargs={**scenario.env_kwargs, **env}) if env else scenario
    merged = {cid: {**dict(overrides.get(cid, {})), **kwargs}}
    policy = make_controller(cid, params=params, dt=s.dt, overrides=merged, tuned=False)
    m = phase_metrics(rollout(policy, s), s)
    return {
        "variant": name, "controller": cid,
        "iae_after_learning": m["iae_after_learning"], "iae_after_change": m["iae_after_change"],
        "max_overshoot_after_change": m["max_overshoot_after_change"],
        "recovery_time": m["recovery_time"],
    }  # fmt: skip


def sensitivity(
    scenario: Scenario, params: PlantParams, overrides: Mapping[str, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """Each variant's ``iae_after_learning`` and ``iae_after_change`` on ``scenario``."""
    return [sensitivity_variant(name, scenario, params, overrides) for name, *_ in _variants()]


LONG_RUN_CONTROLLERS: tuple[str, ...] = ("anfc", "afpdc", "fuzzy-pd", "pid")
"""The controllers of the long run (``--long-run``); with overrides (a tuned run), the ANFC at its
defaults and ``anfc-leaky`` (the tuned ANFC with sigma-modification) as well."""

TUNED_ONLY: tuple[str, ...] = ("anfc-leaky",)
"""Controllers that exist only as tuned variants: scored in a run with overrides, left out at the defaults."""


def long_square_wave(
    periods: int, spring: float | None = None, horizon_scale: float = 1.0, seed: int | None = None
) -> Scenario:
    """The ``paper-static`` task run for ``periods`` periods, one scoring window per period.

    The spring is fixed (``spring``, default the paper's 1000 N/m); ``seed`` replaces the scenario's
    (the run is deterministic: a fixed spring and the square wave draw nothing).
    """
    base = get_scenario("paper-static", horizon_scale=horizon_scale)
    options = dict(base.reset_options)
    if spring is not None:
        options["spring_constant"] = float(spring)
    k = options.get("spring_constant", 1000.0)
    scenario = replace(base, duration=periods * _period(base), reset_options=options, windows=(),
                       seeds=base.seeds if seed is None else (int(seed),),
                       description=f"paper square wave, k = {k:g} N/m, learning from zero weights "
                       f"({periods} periods)")  # fmt: skip
    return replace(scenario, windows=_periods(scenario))


def period_iaes(policy: Any, scenario: Scenario) -> tuple[list[float], bool]:
    """IAE (m s) of each window of ``scenario`` (`long_square_wave`) for ``policy``, and whether its
    first episode ended at an end stop."""
    traj = rollout(policy, scenario)
    windows = score(traj, scenario)[0]["windows"]
    return [windows[w.name]["iae"] for w in scenario.windows], bool(traj.terminated[0])


def long_run_cases(overrides: Mapping[str, Any]) -> list[str]:
    """The names of `long_run`'s runs: `LONG_RUN_CONTROLLERS`, and with overrides tuning the ANFC
    ``anfc (defaults)``, and with any overrides `TUNED_ONLY`."""
    cases = list(LONG_RUN_CONTROLLERS)
    if overrides.get("anfc"):
        cases.append("anfc (defaults)")
    if overrides:
        cases += TUNED_ONLY
    return cases


def long_run_case(case: str, periods: int, params: PlantParams, overrides: Mapping[str, Any],
                  horizon_scale: float = 1.0, spring: float | None = None, plant: str = "linear",
                  plant_params: Any = None) -> list[float]:  # fmt: skip
    """The IAE (m s) of every period of one of `long_run`'s runs (``case``, from `long_run_cases`).
    ``params``: the model-based controllers' model; ``plant_params``: the plant's parameters (None: the
    package's)."""
    scenario = long_square_wave(periods, spring, horizon_scale).with_plant(plant, plant_params)
    if case == "anfc (defaults)":
        policy = make_controller("anfc", params=params, dt=scenario.dt, tuned=False)
    else:
        policy = make_controller(case, params=params, dt=scenario.dt, overrides=overrides, tuned=False)
    return period_iaes(policy, scenario)[0]


def long_run(
    periods: int,
    params: PlantParams,
    overrides: Mapping[str, Any],
    horizon_scale: float = 1.0,
    spring: float | None = None,
    plant: str = "linear",
    plant_params: Any = None,
) -> dict[str, list[float]]:
    """IAE (m s) of every period of the paper's square wave run for ``periods`` periods, per controller.

    The ``paper-static`` task (spring fixed, 1000 N/m unless ``spring`` is given; learning on from the
    initial state) made longer: the paper stops at 12 periods (192 s). A controller whose adaptation
    drifts shows a per-period IAE that grows after its learning phase. Where ``overrides`` tune the
    ANFC, ``anfc (defaults)`` (its constructor defaults) is run too.
    """
    return {case: long_run_case(case, periods, params, overrides, horizon_scale, spring, plant, plant_params)
            for case in long_run_cases(overrides)}  # fmt: skip


# -- the job lists (benchmarks.jobs): one job per sensitivity variant and per long run ------------


def sensitivity_job(variant: str, quick: bool, horizon_scale: float, overrides: dict[str, Any],
                    plant: str = "linear", plant_params: dict[str, Any] | None = None
                    ) -> dict[str, Any]:  # fmt: skip
    """`sensitivity_variant` on the run's ``paper-load-change`` scenario, on ``plant`` (``plant_params``:
    the ``--plant-params`` file's content, None: the package's plant)."""
    own = job_plant_params(plant_params)
    scenario = get_scenario("paper-load-change", quick=quick, horizon_scale=horizon_scale)
    scenario = scenario.with_plant(plant, own)
    return sensitivity_variant(variant, scenario, plant_params_of(plant, own)[1], overrides)


def long_run_job(case: str, periods: int, spring: float, horizon_scale: float, overrides: dict[str, Any],
                 plant: str = "linear", plant_params: dict[str, Any] | None = None
                 ) -> list[float]:  # fmt: skip
    """`long_run_case` on ``plant`` (``plant_params`` as in `sensitivity_job`)."""
    own = job_plant_params(plant_params)
    return long_run_case(case, periods, plant_params_of(plant, own)[1], overrides, horizon_scale, spring,
                         plant, own)  # fmt: skip


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=+-]+", "_", text).strip("_")


def condition_jobs(args: argparse.Namespace, overrides: Mapping[str, Any]) -> list[Job]:
    """The claims' controllers on the conditions (`conditions_job`), one job each; none for
    ``--conditions 0``."""
    cids = [c for c in CLAIM_CONTROLLERS if c not in TUNED_ONLY or overrides]
    common: dict[str, Any] = {"plant": args.plant}
    if getattr(args, "plant_file", None) is not None:  # its content, never its path
        common["plant_params"] = args.plant_file.document()
    return [Job(f"conditions-{args.conditions}-{cid}", conditions_job,
                {"controller": cid, "conditions": args.conditions, "quick": args.quick,
                 "horizon_scale": args.horizon_scale, "overrides": dict(overrides), **common})
            for cid in (cids if args.conditions else [])]  # fmt: skip


def study_jobs(args: argparse.Namespace, overrides: Mapping[str, Any]) -> tuple[list[Job], list[Job]]:
    """The sensitivity and long-run jobs of a command line (either list may be empty)."""
    common = {"horizon_scale": args.horizon_scale, "overrides": dict(overrides), "plant": args.plant}
    if getattr(args, "plant_file", None) is not None:  # its content, never its path
        common["plant_params"] = args.plant_file.document()
    sens = [] if args.no_sensitivity else [
        Job(f"sensitivity-{k:02d}-{_slug(name)}", sensitivity_job,
            {"variant": name, "quick": args.quick, **common})
        for k, (name, *_) in enumerate(_variants())
    ]  # fmt: skip
    longs = [
        Job(f"long-run-k{spring:g}-{_slug(case)}", long_run_job,
            {"case": case, "periods": args.long_run, "spring": spring, **common})
        for spring in (args.long_run_springs if args.long_run else [])
        for case in long_run_cases(overrides)
    ]  # fmt: skip
    return sens, longs


def _long_run_figure(out: Path, runs: Mapping[str, Mapping[str, Sequence[float]]], period: float) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs), 1, figsize=(9, 2.6 + 2.2 * len(runs)), sharex=True, squeeze=False)
    for ax, (spring, by_controller) in zip(axes[:, 0], runs.items(), strict=True):
        for name, iaes in by_controller.items():
            k = np.arange(1, len(iaes) + 1)
            ax.plot(k, 1e3 * np.asarray(iaes), lw=1.6 if name.startswith("anfc") else 1.0,
                    ls="--" if "defaults" in name else "-", label=name)  # fmt: skip
        ax.axvline(12, color="0.5", lw=0.8, ls=":")
        ax.set_yscale("log")
        ax.set_ylabel("IAE per period (mm s)")
        ax.set_title(f"k = {spring} N/m", fontsize=9, loc="left")
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel(f"period ({period:g} s each); dotted: the paper's run ends (192 s)")
    fig.suptitle("The paper's square wave run on, learning on from the initial state", fontsize=10)
    fig.tight_layout()
    path = out / "long_run.png"
    write_atomic_path(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path


def _figures(out: Path, trajs: Mapping[str, Trajectories], scenario: Scenario) -> list[Path]:
    period = _period(scenario)
    phases = {w.name: (w.start, w.stop, w.load_change_time) for w in _phases(scenario)}
    shown = {c: trajs[c] for c in FIGURE_CONTROLLERS if c in trajs}
    half = 0.5 * period

    def zoom(t: float) -> tuple[float, float]:  # from just before a step to its settling
        return (max(0.0, t - period / 32), min(scenario.duration, t + period / 8))

    s0, s1, _ = phases["after_learning"]
    c0, c1, change = phases["around_change"]
    a0, a1, _ = phases["after_change"]
    specs = [
        ("fig6a.png", "Fig. 6(a): during learning (ANFC from zero weights)",
         [("first two periods", 0.0, 2 * period), ("first step, 0 -> +50 mm", *zoom(0.0)),
          ("first full move, +50 -> -50 mm", *zoom(half))]),
        ("fig6b.png", f"Fig. 6(b): after learning ({s0:g}-{s1:g} s, k = 1000 N/m)",
         [("one period", s0, s1), ("step up", *zoom(s0)), ("step down", *zoom(s0 + half))]),
        ("fig7a.png", f"Fig. 7(a): around the load change at {change:g} s (k = 1000 -> 3000 N/m)",
         [("the period holding the change", c0, c1),
          ("the change", max(c0, change - period / 32), change + period / 8),
          ("next step", *zoom(c0 + half))]),
        ("fig7b.png", f"Fig. 7(b): after the load change ({a0:g}-{a1:g} s, k = 3000 N/m)",
         [("one period", a0, a1), ("step up", *zoom(a0)), ("step down", *zoom(a0 + half))]),
    ]  # fmt: skip
    return [report.plot_trajectories(out / name, shown, scenario, spans=spans, title=title)
            for name, title, spans in specs]  # fmt: skip


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(prog=prog_name(),
                                     description=__doc__.split("\n\n")[0])  # fmt: skip
    parser.add_argument("--out", default="results/paper", help="output folder (default results/paper)")
    parser.add_argument("--quick", action="store_true",
                        help="the quick suite's variant: 6 periods of the 4 s square wave, change at 13 s")
    parser.add_argument("--horizon-scale", type=float, default=1.0,
                        help="multiply every time by this factor (tests)")  # fmt: skip
    parser.add_argument("--params", default="tuned",
                        help="'tuned' (default: controllers/tuned_params.json), 'defaults', or a JSON file "
                        "of controller keyword overrides")  # fmt: skip
    parser.add_argument("--plant", choices=PLANTS, default=None,
                        help="'linear' (PneumaticPosition-v0, default) or 'nonlinear' "
                        "(PneumaticPositionNonlinear-v0)")  # fmt: skip
    add_plant_params_argument(parser)
    parser.add_argument("--conditions", type=int, default=CONDITIONS, metavar="N",
                        help=f"judge the claims over N conditions (default {CONDITIONS}: seeds 0..N-1 of "
                        "springs before/after the change from the training range and amplitudes 40-60 mm); "
                        "0 judges them on the single run at the paper's conditions")  # fmt: skip
    parser.add_argument("--resamples", type=int, default=9999,
                        help="bootstrap resamples of the claims' intervals (default 9999)")
    parser.add_argument("--no-sensitivity", action="store_true", help="skip the sensitivity runs")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--long-run", type=int, default=0, metavar="PERIODS",
                        help="also run the paper's square wave for PERIODS periods (long_run.png, "
                             "summary['long_run']); 0 (default) skips it")  # fmt: skip
    parser.add_argument("--long-run-springs", default="1000", metavar="K,K,...",
                        help="spring constants (N/m) of the long runs (default 1000: the paper's)")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    resolve_plant_params(args, parser)
    try:
        check_tuned_for(args.params, args.plant_file)
    except ValueError as exc:
        parser.error(str(exc))
    args.backend_options = backend_options(args, parser)
    if not (args.horizon_scale > 0 and math.isfinite(args.horizon_scale)):
        parser.error(f"--horizon-scale must be positive, got {args.horizon_scale}")
    if args.conditions < 0 or args.conditions == 1:
        parser.error(f"--conditions must be 0 (the single run) or at least 2, got {args.conditions}")
    if args.resamples < 1:
        parser.error(f"--resamples must be a positive integer, got {args.resamples}")
    if args.long_run < 0:
        parser.error(f"--long-run must be a number of periods >= 0, got {args.long_run}")
    try:
        args.long_run_springs = [float(k) for k in args.long_run_springs.split(",")]
    except ValueError:
        parser.error(f"--long-run-springs must be comma-separated numbers, got {args.long_run_springs!r}")
    if not all(math.isfinite(k) and k >= 0.0 for k in args.long_run_springs):
        parser.error(f"--long-run-springs must be non-negative N/m, got {args.long_run_springs}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pneumatic-gym reproduce``: 0, or 2 (printed) for an ``--out`` that
    cannot be written or a bad ``--params``, at start-up."""
    args = parse_args(argv)
    wall = time.perf_counter()
    out = Path(args.out)
    scenario = get_scenario("paper-load-change", quick=args.quick, horizon_scale=args.horizon_scale)
    file = args.plant_file
    own = None if file is None else file.params
    scenario = scenario.with_plant(args.plant, own)
    plant, params = plant_params_of(args.plant, own)  # the plant, and the linear model controllers are given
    try:
        check_out_dir(out)
        try:
            overrides = load_overrides(args.params, plant=args.plant)  # the plant's own tuned set
        except (OSError, ValueError, KeyError) as exc:
            raise BenchmarkError(f"--params {args.params}: {exc}") from None
    except BenchmarkError as exc:
        print(f"{prog_name()}: error: {exc}", file=sys.stderr)
        return 2
    trajs: dict[str, Trajectories] = {}
    metrics: dict[str, dict[str, Any]] = {}
    timings: dict[str, Any] = {"rollout_s": {}}  # machine-dependent, apart from the numbers
    controllers = (*CONTROLLERS, *TUNED_ONLY) if overrides else CONTROLLERS
    for cid in controllers:
        policy = make_controller(cid, params=params, dt=scenario.dt, overrides=overrides, tuned=False)
        trajs[cid] = rollout(policy, scenario)
        metrics[cid] = phase_metrics(trajs[cid], scenario)
        metrics[cid]["config"] = policy.config() if hasattr(policy, "config") else {}
        timings["rollout_s"][cid] = round(trajs[cid].wall_time, 3)
        metrics[cid]["plant"] = args.plant
        if file is not None:
            metrics[cid].update(file.record_fields())
    single = summarize(metrics)
    parameters = f"overrides from --params {args.params}" if overrides else "constructor defaults (not tuned)"
    summary: dict[str, Any] = {
        "plant": args.plant,
        # --plant-params: the cylinder's name, content hash, class and fields (None: the package's plant)
        "plant_params_file": None if file is None else file.describe(),
        "scenario": describe_scenario(scenario),
        "parameters": parameters,
        "controller_overrides": overrides,
        "controller_params_plant": overrides_plant(args.params, args.plant),
        "controllers": metrics,
    }
    cond_jobs = condition_jobs(args, overrides)
    sens_jobs, long_jobs = study_jobs(args, overrides)
    results: dict[str, Any] = {}
    if cond_jobs or sens_jobs or long_jobs:
        study = run_jobs([*cond_jobs, *sens_jobs, *long_jobs], out / "jobs", name="reproduce_paper",
                         **args.backend_options).exit_on_failure()  # fmt: skip
        timings["jobs"] = study.timings
        results = dict(zip([j.key for j in study.jobs], study.results, strict=True))
    if cond_jobs:
        per = {j.description["controller"]: results[j.key] for j in cond_jobs}
        cscenario = condition_scenario(scenario, args.conditions)
        tic = time.perf_counter()
        claims = claims_over_conditions(per, _hold(scenario), n_resamples=args.resamples)
        timings["claims_statistics_s"] = round(time.perf_counter() - tic, 3)
        for claim, one in zip(claims, single, strict=True):
            claim["single_run"] = {"holds": one["holds"], "verdict": _verdict(one["holds"]),
                                   "evidence": one["evidence"]}  # fmt: skip
        summary["conditions"] = {
            "n": args.conditions, "seeds": list(cscenario.seeds), "scenario": describe_scenario(cscenario),
            "confidence": CONFIDENCE, "n_resamples": args.resamples, "bound_share": BOUND_SHARE,
            "never_counts_as_s": _hold(scenario),
            "metrics": {cid: {k: [m[k] for m in rows] for k in rows[0]} for cid, rows in per.items()},
        }  # fmt: skip
    else:
        claims = [{**c, "verdict": _verdict(c["holds"]), "n_conditions": 1} for c in single]
    summary["claims"] = claims
    if sens_jobs or long_jobs:
        if sens_jobs:
            summary["sensitivity"] = [results[j.key] for j in sens_jobs]
        if long_jobs:
            per_spring: dict[str, dict[str, list[float]]] = {}
            for j in long_jobs:
                spring, case = f"{j.description['spring']:g}", j.description["case"]
                per_spring.setdefault(spring, {})[case] = results[j.key]
            summary["long_run"] = {"periods": args.long_run, "iae_per_period": per_spring}
    summary["timings"] = timings
    summary["provenance"] = report.provenance(
        params=plant, dt=scenario.dt,
        extra={"plant": args.plant, "plant_params_file": None if file is None else file.describe()},
        command_line=["python", "-m", "benchmarks.reproduce_paper", *sys.argv[1:]] if argv is None
        else ["python", "-m", "benchmarks.reproduce_paper", *argv],
    )  # fmt: skip
    report.write_json_atomic(out / "summary.json", summary)
    figures = [] if args.no_plots else _figures(out, trajs, scenario)
    if args.long_run and not args.no_plots:
        figures.append(_long_run_figure(out, summary["long_run"]["iae_per_period"], _period(scenario)))

    rows = []
    for cid in controllers:
        m = metrics[cid]
        rows.append(f"{cid:10s} " + "  ".join(
            f"{m['iae_' + p] * 1e3:7.1f}" for p in ("during_learning", "after_learning", "around_change",
                                                     "after_change")
        ) + f"  {_pct(m['max_overshoot_after_change']):>8s}  {_s(m['recovery_time'])}")  # fmt: skip
    print("IAE [mm s] per phase: during learning, after learning, around change, after change;"
          " max overshoot after change; recovery time [s]")  # fmt: skip
    print("\n".join(rows))
    where = f"over {args.conditions} conditions" if cond_jobs else "on the single run"
    print(f"the paper's claims, {where}:")
    for c in claims:
        verdict = {True: "holds", False: "does NOT hold", None: "undecided"}[c["holds"]]
        print(f"- {c['claim']}: {verdict} ({c['evidence']})")
        if "single_run" in c:
            print(f"    single run at the paper's conditions: {c['single_run']['verdict']} "
                  f"({c['single_run']['evidence']})")  # fmt: skip
    if "sensitivity" in summary:
        print("sensitivity (IAE after learning / after change, mm s):")
        for v in summary["sensitivity"]:
            after = v["iae_after_learning"] * 1e3
            print(f"  {v['variant']:36s} {after:6.1f} / {v['iae_after_change'] * 1e3:6.1f}")
    if "long_run" in summary:
        print(f"long run ({args.long_run} periods), IAE per period [mm s] at periods 1, 12, then every "
              f"{max(1, args.long_run // 8)}:")  # fmt: skip
        picks = sorted({0, min(11, args.long_run - 1), *range(0, args.long_run, max(1, args.long_run // 8)),
                        args.long_run - 1})  # fmt: skip
        for spring, by_controller in summary["long_run"]["iae_per_period"].items():
            for name, iaes in by_controller.items():
                cells = "  ".join(f"{k + 1}:{iaes[k] * 1e3:.1f}" for k in picks)
                print(f"  k={spring:>5s} {name:16s} {cells}")
    print(f"wrote {out / 'summary.json'} and {len(figures)} figure(s) in {time.perf_counter() - wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
