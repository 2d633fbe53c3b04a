"""Tune the hand-written controllers by one written protocol (docs/tuning.md) and save the result.

    pneumatic-gym tune --jobs 2 --sensitivity --docs docs/tuning.md --write-package   # linear (shipped)
    pneumatic-gym tune --plant nonlinear --jobs 2 --docs docs/tuning.md --write-package   # the nonlinear set
    pneumatic-gym tune --controllers anfc,pid --budget 25 --out results/t.json
    pneumatic-gym tune --quick --out results/tuned.json   # a smoke run (short episodes, short guard)
    pneumatic-gym tune --quick   # the same, written to results/tuned_params.quick.json (QUICK_OUT)

The protocol is the same for every controller (ANFC, ANFC with sigma-modification, AFPDC, FuzzyPD, PID,
MPC) and for each plant (``--plant linear``, the default, or ``nonlinear``):

* **Search space.** Three free parameters each (`SEARCH_PARAMETERS`), a log-uniform box around the
  constructor default, a factor ``box_factor`` (4) each way. PID's default ``td = 0`` has no log box:
  its box is centred on ``td = dt / 2``, and the default point (``td = 0``) is evaluated as for every
  controller. ``anfc-leaky`` searches ``k_de``, ``eta`` and the leakage (default 0.2).
* **Budget.** ``budget`` evaluations (49): the default point, then ``budget - 1`` search points: two
  thirds from a scrambled Sobol sequence over the box (the same unit points, same seed, for every
  controller), the rest from a second Sobol sequence in a box a quarter as wide (in log space) around
  the best point so far, clipped to the global box.
* **Objective.** Mean IAE (m s) over the tuning episodes (`tuning_scenarios`): the paper's square wave
  with a load change drawn from the training range, and random steps, on `TUNING_SEEDS` (never
  scored). Every episode starts every controller from its initial state, adaptive ones from their
  initial parameters (ANFC from zero weights), learning on: ANFC's learning phase is inside the
  objective, the same way for every controller. A candidate whose piston reaches an end stop in any
  tuning episode fails: its objective is `FAILURE_PENALTY`.
* **Long-horizon guard.** The candidates that did not fail, best objective first (ties: the earlier
  point, the default first), each run `GUARD_PERIODS` (60) periods of the paper's square wave at the
  light spring `GUARD_SPRING` (600 N/m) on the tuning seed `GUARD_SEED`, learning on from the initial
  state (`guard_scenario`); a candidate fails when any period after period 12 (the one ending at the
  paper's 192 s) is more than `GUARD_TOLERANCE` (10 %) worse than the best of periods 2-12 (hence
  also than period 12), or it hits an end stop (`guard_verdict`). The first that passes wins.
  ``--quick``: 16 periods of 4 s (`QUICK_GUARD`).

All candidates of a stage run as one batch through the native vector env (`CandidateStack`, one block of
rows per candidate) with the harness's `rollout`, so the search costs about one rollout per stage; the
guard runs its long episode one candidate at a time on the single env (faster for one long episode).
The output goes into ``tuned_params.json`` in the working directory (``--out``), or with ``--write-package``
into ``controllers/tuned_params.json`` (package data, `controllers.registry.TUNED_PARAMS`):
the chosen keywords under the plant's key (``{id: {keyword: value}}``, what ``make_controller(id,
plant=...)`` and the benchmarks' ``--params tuned`` apply), the whole record (protocol with the guard's
settings, every candidate with its guard verdict, sensitivity) under ``"provenance"`` / plant /
``"benchmarks.tune"``; the other plant's set is kept. `write_tuned` does the update.

Your own cylinder: ``--plant-params FILE`` (a `NonlinearParams` or `PlantParams` file,
`pneumatic_gym.studies.plant_file`; a NonlinearParams file implies ``--plant nonlinear``) tunes on that
plant, the oracle and MPC given its linear model, and writes to ``--out`` (default `PLANT_OUT`,
``results/tuned_params.<FILE stem>.json``; never the package's file) the same layout plus
``"plant_params_file"``: the cylinder's name, content hash, class and fields. ``benchmarks.score
--plant-params FILE --params THAT.json`` then scores with that set (and refuses it with another
cylinder)::

    python -m benchmarks.tune --plant-params my_cylinder.json --jobs 2
    python -m benchmarks.score --plant-params my_cylinder.json --params results/tuned_params.my_cylinder.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import qmc

from pneumatic_gym import DEFAULT_DT
from pneumatic_gym.evaluation.io import write_json_atomic
from pneumatic_gym.evaluation.metrics import iae
from pneumatic_gym.evaluation.protocol import env_requirements, reset_policy
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.scenarios import TUNING_SEEDS, Scenario, describe_scenario, get_scenario
from pneumatic_gym.loads import LoadContext
from pneumatic_gym.references import PAPER_SQUARE_WAVE
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.jobs import Job, add_backend_arguments, backend_options, run_jobs
from pneumatic_gym.studies.plant_file import (
    PlantFile,
    add_plant_params_argument,
    job_plant_params,
    resolve_plant_params,
)
from pneumatic_gym.studies.registry import PLANTS, TUNED_FORMAT, TUNED_PARAMS, make_controller, plant_params
from pneumatic_gym.studies.reproduce_paper import long_square_wave, period_iaes

__all__ = [
    "TUNED_IDS",
    "SEARCH_PARAMETERS",
    "FAILURE_PENALTY",
    "SearchSpace",
    "CandidateStack",
    "search_space",
    "unit_points",
    "tuning_scenarios",
    "evaluate_candidates",
    "guard_scenario",
    "guard_verdict",
    "run_guard",
    "tune_controller",
    "run_sensitivity",
    "sensitivity_variants",
    "sensitivity_dt",
    "jobs_dir",
    "main",
]

TUNED_IDS: tuple[str, ...] = ("anfc", "anfc-leaky", "afpdc", "pid", "fuzzy-pd", "mpc")
"""Controllers the protocol tunes (benchmark ids)."""

SEARCH_PARAMETERS: dict[str, tuple[str, str, str]] = {
    "pid": ("kp", "ti", "td"),
    "fuzzy-pd": ("k_e", "k_de", "k_o"),
    "afpdc": ("k_e", "k_de", "ma_max"),
    "anfc": ("k_e", "k_de", "eta"),
    "anfc-leaky": ("k_de", "eta", "leakage"),  # k_e at its default (the plain ANFC's stayed near it)
    "mpc": ("position_weight", "velocity_weight", "acceleration_weight"),  # horizon and blocks fixed
}
"""The three free constructor parameters of each controller."""

FAILURE_PENALTY = 1000.0
"""Objective (m s) of a candidate that hit an end stop in any tuning episode (typical values: 0.1)."""

GUARD_SPRING = 600.0
"""Spring (N/m) of the long-horizon guard episode: a light load, where the ANFC drifts fastest."""
GUARD_PERIODS = 60
"""Periods of the paper's square wave in the guard episode (60 x 16 s = 960 s)."""
GUARD_REFERENCE_PERIOD = 12
"""The guard's reference: period 12 (1-based), the one that ends at the paper's 192 s."""
GUARD_TOLERANCE = 0.10
"""A later period more than this fraction worse than the reference period fails the guard."""
GUARD_SEED = TUNING_SEEDS[-1]
"""The guard episode's seed (a tuning seed; the episode draws nothing: fixed spring, square wave)."""
QUICK_GUARD = {"periods": 16, "horizon_scale": 0.25}
"""``--quick``: 16 periods of the quarter-scale square wave (4 s each, 64 s); the reference: period 12."""

FULL_OUT = "tuned_params.json"
"""Where the full protocol writes without ``--out`` (the working directory); ``--write-package`` updates
the package's own set, `TUNED_PARAMS`, which ``--params tuned`` reads."""

QUICK_OUT = "results/tuned_params.quick.json"
"""Where ``--quick`` writes without ``--out`` (relative to the working directory, as score's
``results/``): a smoke run's short-episode parameters never replace the package's tuned set unasked."""

PLANT_OUT = "results/tuned_params.{stem}{quick}.json"
"""Where ``--plant-params FILE`` writes without ``--out`` (``{stem}``: FILE's stem; ``{quick}``: ``.quick``
with ``--quick``): a set tuned on a user's cylinder never replaces the package's."""


def check_out_for(out: str | os.PathLike[str], file: PlantFile) -> None:
    """A set tuned on a cylinder (``--plant-params``) goes to a file of that cylinder only.

    Raises
    ------
    ValueError
        If ``out`` is the package's `TUNED_PARAMS`, or a tuned file recording another cylinder (or none:
        the sets of the package's plants).
    """
    path = Path(out)
    if path.resolve() == TUNED_PARAMS.resolve():
        raise ValueError(f"--out {out} is the package's tuned set; a set tuned on --plant-params "
                         f"{file.name} goes to a file of its own (default {PLANT_OUT})")  # fmt: skip
    if not path.is_file():
        return
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return  # write_tuned starts afresh
    if not (isinstance(doc, dict) and doc.get("format") == TUNED_FORMAT):
        return
    recorded = doc.get("plant_params_file")
    sha = recorded.get("sha256") if isinstance(recorded, dict) else None
    if sha != file.sha256:
        what = "the package's plants" if sha is None else f"the cylinder {recorded.get('name')!r} ({sha})"
        raise ValueError(f"--out {out} holds sets tuned on {what}, not on --plant-params {file.name} "
                         f"({file.sha256}): choose another --out")  # fmt: skip


RETIRED_WRITERS: tuple[str, ...] = ("benchmarks.tune_leakage",)
"""Writers of the tuned file that this protocol replaced (their records are dropped when it writes):
``benchmarks.tune_leakage``'s one-parameter step for ``anfc-leaky`` is now the ``anfc-leaky`` entry here."""

DEFAULT_BUDGET = 49
BOX_FACTOR = 4.0
LOCAL_SHRINK = 4.0  # the local box is this much narrower (in log space) than the global box
GLOBAL_SEED = 20240601
LOCAL_SEED = 20240602
MAX_STACK = 64  # candidates per batched rollout (memory: rows x steps x 4 float64 arrays)


# -- search space ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SearchSpace:
    """A log-uniform box over a controller's free parameters.

    Attributes
    ----------
    controller_id : str
        Benchmark id (``pid``, ``fuzzy-pd``, ``afpdc``, ``anfc``).
    names : tuple of str
        Constructor keyword of each free parameter.
    default : dict
        The constructor defaults of the free parameters (the point always evaluated first).
    centre : tuple of float
        Geometric centre of the box (the default, except PID's ``td``: ``dt / 2``).
    low, high : tuple of float
        The box, ``centre / box_factor`` to ``centre * box_factor``.
    """

    controller_id: str
    names: tuple[str, ...]
    default: dict[str, float]
    centre: tuple[float, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @property
    def dim(self) -> int:
        """Number of free parameters."""
        return len(self.names)

    def to_params(self, log_point: Sequence[float]) -> dict[str, float]:
        """Constructor keywords of a point given in log coordinates."""
        return {n: float(math.exp(v)) for n, v in zip(self.names, log_point, strict=True)}

    def log_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``log(low)``, ``log(high)``."""
        return np.log(np.array(self.low)), np.log(np.array(self.high))


def search_space(controller_id: str, box_factor: float = BOX_FACTOR, dt: float = DEFAULT_DT) -> SearchSpace:
    """The search box of a controller: its three `SEARCH_PARAMETERS`, ``box_factor`` each way.

    The defaults are read from a freshly built controller (``config()``), so the box follows any change
    of the constructor defaults.
    """
    if controller_id not in SEARCH_PARAMETERS:
        raise KeyError(f"no search space for {controller_id!r}; tuned controllers are {', '.join(TUNED_IDS)}")
    if not (math.isfinite(box_factor) and box_factor > 1.0):
        raise ValueError(f"box_factor must be a number above 1, got {box_factor!r}")
    names = SEARCH_PARAMETERS[controller_id]
    config = make_controller(controller_id, dt=dt, tuned=False).config()
    default = {n: float(config[n]) for n in names}
    centre = tuple(default[n] if default[n] > 0.0 else 0.5 * dt for n in names)  # PID td = 0: dt / 2
    return SearchSpace(
        controller_id=controller_id,
        names=names,
        default=default,
        centre=centre,
        low=tuple(c / box_factor for c in centre),
        high=tuple(c * box_factor for c in centre),
    )


def unit_points(n: int, dim: int, seed: int) -> np.ndarray:
    """The first ``n`` points of a scrambled Sobol sequence in ``[0, 1)^dim`` (deterministic)."""
    if n <= 0:
        return np.zeros((0, dim))
    sobol = qmc.Sobol(dim, scramble=True, rng=np.random.default_rng(seed))
    return sobol.random_base2(max(0, math.ceil(math.log2(n))))[:n]


def _in_box(unit: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return lo + unit * (hi - lo)


# -- batched evaluation ----------------------------------------------------------------------------


class CandidateStack:
    """Several policies as one batched policy: block ``c`` of ``rows_each`` rows goes to policy ``c``.

    Lets the harness's `rollout` score many candidate parameter sets in one pass over the vector env.
    ``reset``/``forget``/``learning`` are passed on to every member.
    """

    batched = True

    def __init__(self, policies: Sequence[Any], rows_each: int) -> None:
        if not policies or rows_each < 1:
            raise ValueError("CandidateStack needs at least one policy and one row each")
        self.policies = list(policies)
        self.rows_each = int(rows_each)

    @property
    def env_requirements(self) -> dict[str, Any]:
        """What the members ask of the environment (``observe_spring`` for the MPC), merged."""
        merged: dict[str, Any] = {}
        for p in self.policies:
            merged.update(env_requirements(p))
        return merged

    @property
    def num_rows(self) -> int:
        """Rows of the whole batch."""
        return len(self.policies) * self.rows_each

    @property
    def learning(self) -> bool | None:
        """True if any member learns (None if no member has a learning flag)."""
        flags = [p.learning for p in self.policies if hasattr(p, "learning")]
        return any(flags) if flags else None

    @learning.setter
    def learning(self, value: bool | None) -> None:
        if value is None:
            return
        for p in self.policies:
            if hasattr(p, "learning"):
                p.learning = bool(value)

    def forget(self) -> None:
        """Every member back to its initial learned state."""
        for p in self.policies:
            forget = getattr(p, "forget", None)
            if callable(forget):
                forget()

    def reset(self, num_envs: int | None = None) -> None:
        """New episode on every row of every member (``num_envs`` must be `num_rows` if given)."""
        if num_envs is not None and int(num_envs) != self.num_rows:
            raise ValueError(f"CandidateStack has {self.num_rows} rows, reset asked for {num_envs}")
        for p in self.policies:
            reset_policy(p, self.rows_each)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions ``(num_rows, 1)`` for observations ``(num_rows, d)``."""
        obs = np.asarray(observation)
        if obs.ndim != 2 or obs.shape[0] != self.num_rows:
            raise ValueError(
                f"CandidateStack expects observations of shape ({self.num_rows}, d), got {obs.shape}"
            )
        out = np.empty((self.num_rows, 1), dtype=np.float32)
        m = self.rows_each
        for c, p in enumerate(self.policies):
            rows = slice(c * m, (c + 1) * m)
            start = None if episode_start is None else episode_start[rows]
            out[rows] = np.asarray(p.predict(obs[rows], episode_start=start)[0]).reshape(m, 1)
        return out, state


def tuning_scenarios(quick: bool = False, dt: float = DEFAULT_DT, plant: str = "linear",
                     plant_params: Any = None) -> list[Scenario]:  # fmt: skip
    """The tuning set: episodes on `TUNING_SEEDS`, loads from the training range.

    * ``tune-square-load-change``: the paper's square wave (+-50 mm, 16 s period) for 64 s, the spring
      drawn from the training range and stepping to a second draw at a time uniform in 36-60 s
      (4 seeds);
    * ``random-steps`` (the harness scenario: 20 s, +-80 mm, 1-3 s holds, spring changing with
      probability 0.5) on 12 further tuning seeds.

    ``quick``: a 16 s square wave (4 s period) and 5 s of random steps, two seeds each. ``plant``: the
    plant they run on (``"linear"`` or ``"nonlinear"``); ``plant_params`` its parameters (a user's
    cylinder, ``--plant-params``; None: the package's).
    """
    square = Scenario(
        name="tune-square-load-change",
        description="paper square wave, training loads, one load change at 36-60 s (64 s)",
        duration=64.0,
        seeds=TUNING_SEEDS[0:4],
        env_kwargs={
            "reference": PAPER_SQUARE_WAVE,
            "load": LoadContext(split="train", change_probability=1.0, change_time_range=(36.0, 60.0)),
        },
    )
    steps = get_scenario("random-steps").with_seeds(TUNING_SEEDS[4:16])
    if quick:
        square = square.scaled(0.25).with_seeds(TUNING_SEEDS[0:2])
        steps = replace(steps, duration=5.0).with_seeds(TUNING_SEEDS[4:6])
    out = [square, steps]
    if dt != DEFAULT_DT:
        out = [replace(s, env_kwargs={**s.env_kwargs, "dt": float(dt)}) for s in out]
    return [s.with_plant(_check_plant(plant), plant_params) for s in out]


def _check_plant(plant: str) -> str:
    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    return plant


# -- the long-horizon guard ------------------------------------------------------------------------


def guard_scenario(quick: bool = False, dt: float = DEFAULT_DT, plant: str = "linear",
                   periods: int | None = None, plant_params: Any = None) -> Scenario:  # fmt: skip
    """The guard episode: the paper's square wave (the ``paper-static`` task, learning on from the initial
    state) for `GUARD_PERIODS` periods at the light spring `GUARD_SPRING`, on the tuning seed
    `GUARD_SEED`, one scoring window per period (`pneumatic_gym.studies.reproduce_paper.long_square_wave`).

    ``quick``: `QUICK_GUARD` (16 periods of 4 s). ``periods`` replaces the number of periods (tests; it
    must exceed `GUARD_REFERENCE_PERIOD`). ``plant_params``: the plant's parameters (None: the package's).
    """
    n, scale = (QUICK_GUARD["periods"], QUICK_GUARD["horizon_scale"]) if quick else (GUARD_PERIODS, 1.0)
    periods = n if periods is None else periods
    if int(periods) != periods or periods <= GUARD_REFERENCE_PERIOD:
        raise ValueError(f"the guard needs more than {GUARD_REFERENCE_PERIOD} periods, got {periods!r}")
    s = long_square_wave(int(periods), GUARD_SPRING, float(scale), seed=GUARD_SEED)
    if dt != DEFAULT_DT:
        s = replace(s, env_kwargs={**s.env_kwargs, "dt": float(dt)})
    return s.with_plant(_check_plant(plant), plant_params)


def guard_verdict(iaes: Sequence[float], terminated: bool) -> dict[str, Any]:
    """The guard's judgement of one run's IAE per period (m s, period 1 first).

    Fails (``passed`` False) when any period after period `GUARD_REFERENCE_PERIOD` (the one ending at the
    paper's 192 s) is more than `GUARD_TOLERANCE` worse than the best of periods 2 to 12, when the run hit
    an end stop, or when an IAE is not finite. (Period 1 starts at rest at the centre, so its first move
    is half the others': it is not a level to hold.) The best of periods 2-12 is at most period 12, so
    every candidate whose later period is more than 10 % worse than period 12 fails (the issue's rule,
    ``ratio``); comparing with the best also fails a candidate whose drift began before 192 s (period 12
    already far above what it had reached, the later ones no worse than period 12: ``ratio_to_best``).
    """
    k = GUARD_REFERENCE_PERIOD
    if len(iaes) <= k:
        raise ValueError(f"the guard needs more than {k} periods, got {len(iaes)}")
    values = [float(v) for v in iaes]
    reference, best, later = values[k - 1], min(values[1:k]), values[k:]
    worst = int(np.argmax(later))
    finite = all(math.isfinite(v) for v in values)
    ratio = later[worst] / reference if finite and reference > 0.0 else math.inf
    ratio_to_best = later[worst] / best if finite and best > 0.0 else math.inf
    return {
        "iae_reference_period": reference,
        "best_until_reference": best,
        "worst_later_period": later[worst],
        "worst_later_period_number": k + 1 + worst,
        "ratio": ratio,
        "ratio_to_best": ratio_to_best,
        "terminated": bool(terminated),
        "passed": bool(finite and not terminated and ratio_to_best <= 1.0 + GUARD_TOLERANCE),
    }


def run_guard(factory: Callable[[], Any], scenario: Scenario) -> dict[str, Any]:
    """`guard_verdict` of the policy ``factory`` builds on the guard ``scenario``
    (`pneumatic_gym.studies.reproduce_paper.period_iaes`: the single env, which on this one long episode
    is several
    times faster than a batch of candidates through the vector env); the verdict also holds
    ``iae_per_period``."""
    iaes, done = period_iaes(factory(), scenario)
    return {**guard_verdict(iaes, done), "iae_per_period": iaes}


def _guarded_choice(candidates: list[dict[str, Any]], factory: Callable[[int], Callable[[], Any]],
                    scenario: Scenario, say: Callable[[str], None]
                    ) -> tuple[int, dict[str, Any]]:  # fmt: skip
    """The protocol's choice: the candidates that did not fail, best objective first (ties: the earlier),
    guarded one after another until one passes; that one wins. Writes each guarded candidate's verdict
    into its entry (``guard``); returns the chosen index and a summary (``tested``, ``rejected``,
    ``passed``). If none passes, the one whose worst later period drifted least (smallest
    ``ratio_to_best``) wins, and the summary says ``passed: False``; if every candidate failed the
    objective (end stops), the default point stands, unguarded."""
    ranked = sorted((i for i, c in enumerate(candidates) if c["objective"] < FAILURE_PENALTY),
                    key=lambda i: (candidates[i]["objective"], i))  # fmt: skip
    chosen = None
    for i in ranked:
        candidates[i]["guard"] = run_guard(factory(i), scenario)
        if candidates[i]["guard"]["passed"]:
            chosen = i
            break
    tested = [i for i in ranked if "guard" in candidates[i]]
    say(f"guard: {len(tested)} candidate(s) run, {len(tested) - (chosen is not None)} rejected")
    if not ranked:  # every candidate hit an end stop: the default stands, unguarded
        return 0, {"tested": 0, "rejected": 0, "passed": False}
    passed = chosen is not None
    if chosen is None:
        chosen = min(tested, key=lambda i: (candidates[i]["guard"]["ratio_to_best"], ranked.index(i)))
        say("guard: no candidate passed; the least drifting one is chosen (guard_passed: false)")
    rejected = sum(1 for i in ranked[: ranked.index(chosen)] if not candidates[i]["guard"]["passed"])
    return chosen, {"tested": len(tested), "rejected": rejected, "passed": passed}


def evaluate_candidates(
    factories: Sequence[Callable[[], Any]],
    scenarios: Sequence[Scenario],
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """The tuning objective of each candidate policy (built by its factory).

    Returns one dict per candidate: ``objective`` (mean IAE in m s over every tuning episode, or
    `FAILURE_PENALTY` if any episode hit an end stop), ``mean_iae`` (the mean IAE even if failed),
    ``terminated`` (number of episodes that hit an end stop) and ``iae_by_scenario``.
    """
    n = len(factories)
    total = sum(len(s.seeds) for s in scenarios)
    sums = np.zeros(n)
    terminated = np.zeros(n, dtype=int)
    by_scenario: list[dict[str, float]] = [{} for _ in range(n)]
    for first in range(0, n, MAX_STACK):
        block = list(range(first, min(n, first + MAX_STACK)))
        for scenario in scenarios:
            m = len(scenario.seeds)
            stack = CandidateStack([factories[c]() for c in block], m)
            traj = rollout(stack, scenario, seeds=list(scenario.seeds) * len(block), mode="batched")
            error = traj.setpoint - traj.position
            values = np.array([iae(traj.time, error[i]) for i in range(error.shape[0])]).reshape(
                len(block), m
            )
            done = traj.terminated.reshape(len(block), m)
            for k, c in enumerate(block):
                sums[c] += values[k].sum()
                terminated[c] += int(done[k].sum())
                by_scenario[c][scenario.name] = float(values[k].mean())
            if progress is not None:
                progress(f"{scenario.name}: {len(block)} candidates x {m} episodes in {traj.wall_time:.1f} s")
    out = []
    for c in range(n):
        mean = float(sums[c] / total)
        failed = terminated[c] > 0 or not math.isfinite(mean)
        out.append({
            "objective": FAILURE_PENALTY if failed else mean,
            "mean_iae": mean if math.isfinite(mean) else None,
            "terminated": int(terminated[c]),
            "iae_by_scenario": by_scenario[c],
        })  # fmt: skip
    return out


# -- the search ------------------------------------------------------------------------------------


def _factory(controller_id: str, params: Mapping[str, Any], dt: float, plant: str = "linear",
             own: Any = None) -> Callable[[], Any]:  # fmt: skip
    kwargs = dict(params)
    model = plant_params(plant, own)[1]  # the model-based controllers' model of the plant
    return lambda: make_controller(controller_id, params=model, dt=dt, overrides={controller_id: kwargs},
                                   tuned=False)  # fmt: skip


def split_budget(budget: int) -> tuple[int, int]:
    """``(global, local)`` search points for a budget (the default point is the remaining one)."""
    if budget < 1:
        raise ValueError(f"budget must be at least 1 (the default point), got {budget}")
    search = budget - 1
    local = search // 3
    return search - local, local


def tune_controller(
    controller_id: str,
    budget: int = DEFAULT_BUDGET,
    quick: bool = False,
    box_factor: float = BOX_FACTOR,
    dt: float = DEFAULT_DT,
    verbose: bool = True,
    plant: str = "linear",
    plant_params: Any = None,
) -> dict[str, Any]:
    """Run the protocol for one controller on ``plant`` (its parameters ``plant_params``, None: the
    package's); returns its entry of ``tuned_params.json``."""
    wall, cpu = time.perf_counter(), time.process_time()
    space = search_space(controller_id, box_factor, dt)
    scenarios = tuning_scenarios(quick, dt, plant, plant_params)
    n_global, n_local = split_budget(budget)
    lo, hi = space.log_bounds()

    def say(text: str) -> None:
        if verbose:
            print(f"[{controller_id}] {text}", file=sys.stderr, flush=True)

    candidates: list[dict[str, Any]] = []

    def run(stage: str, points: list[dict[str, float]]) -> None:
        if not points:
            return
        say(f"stage {stage}: {len(points)} candidates")
        results = evaluate_candidates([_factory(controller_id, p, dt, plant, plant_params) for p in points],
                                      scenarios, say)  # fmt: skip
        for p, r in zip(points, results, strict=True):
            candidates.append({"stage": stage, "params": p, **r})

    # stage 1: the default point and the global Sobol points
    globals_ = [space.to_params(x) for x in _in_box(unit_points(n_global, space.dim, GLOBAL_SEED), lo, hi)]
    run("global", [dict(space.default)] + globals_)
    # stage 2: a narrower Sobol box around the best point so far
    best = min(range(len(candidates)), key=lambda i: candidates[i]["objective"])
    centre = np.log([max(candidates[best]["params"][n], space.low[k]) for k, n in enumerate(space.names)])
    half = (hi - lo) / (2.0 * LOCAL_SHRINK)
    llo, lhi = np.maximum(lo, centre - half), np.minimum(hi, centre + half)
    run("local", [space.to_params(x) for x in _in_box(unit_points(n_local, space.dim, LOCAL_SEED), llo, lhi)])

    # the long-horizon guard, best candidates first, until one passes
    best, guard = _guarded_choice(
        candidates, lambda i: _factory(controller_id, candidates[i]["params"], dt, plant, plant_params),
        guard_scenario(quick, dt, plant, plant_params=plant_params), say,
    )  # fmt: skip
    default_objective = candidates[0]["objective"]
    chosen = candidates[best]
    improvement = 1.0 - chosen["objective"] / default_objective if default_objective > 0 else 0.0
    seconds = time.perf_counter() - wall
    say(f"default {default_objective:.5f} -> tuned {chosen['objective']:.5f} "
        f"({100 * improvement:.1f} % better) in {seconds:.1f} s")  # fmt: skip
    return {
        "params": chosen["params"],
        "objective": chosen["objective"],
        "default_params": dict(space.default),
        "default_objective": default_objective,
        "improvement": improvement,
        "chosen_index": best,
        "chosen_stage": chosen["stage"],
        "num_parameters": space.dim,
        "parameters": list(space.names),
        "box": {n: [space.low[k], space.high[k]] for k, n in enumerate(space.names)},
        "budget": budget,
        "evaluations": len(candidates),
        "failed_candidates": sum(1 for c in candidates if c["terminated"] > 0),
        "guard_tested": guard["tested"],
        "guard_rejected": guard["rejected"],
        "guard_passed": guard["passed"],
        "plant": plant,
        "candidates": candidates,
        # machine-dependent: `main` moves these under the document's top-level "timings"
        "timings": {"wall_s": seconds, "cpu_s": time.process_time() - cpu},
    }


def guard_settings(quick: bool = False, dt: float = DEFAULT_DT, plant: str = "linear",
                   plant_params: Any = None) -> dict[str, Any]:  # fmt: skip
    """The guard's settings, as the tuned file's provenance records them."""
    s = guard_scenario(quick, dt, plant, plant_params=plant_params)
    return {
        "rule": f"fails if any period after period {GUARD_REFERENCE_PERIOD} is more than "
        f"{100 * GUARD_TOLERANCE:g} % worse than the best of periods 2-{GUARD_REFERENCE_PERIOD} (so also "
        f"than period {GUARD_REFERENCE_PERIOD}, the one ending at 192 s), or the run hits an end stop",
        "applied": "to the candidates that did not fail, best objective first, one after another until "
        "one passes; the first passing wins (none passing: the least drifting, guard_passed false)",
        "spring": GUARD_SPRING,
        "periods": int(round(s.duration / s.env_kwargs["reference"].period)),
        "period_s": s.env_kwargs["reference"].period,
        "duration_s": s.duration,
        "reference_period": GUARD_REFERENCE_PERIOD,
        "tolerance": GUARD_TOLERANCE,
        "seed": GUARD_SEED,
        "plant": plant,
        "scenario": describe_scenario(s),
    }


def _protocol(budget: int, quick: bool, box_factor: float, dt: float, plant: str = "linear",
              plant_params: Any = None) -> dict[str, Any]:  # fmt: skip
    n_global, n_local = split_budget(budget)
    scenarios = tuning_scenarios(quick, dt, plant, plant_params)
    return {
        "document": "docs/tuning.md",
        "search": "log-uniform box around the default; default point + scrambled Sobol (global) "
        "+ scrambled Sobol in a narrower box around the best so far (local)",
        "budget": budget,
        "global_points": n_global,
        "local_points": n_local,
        "box_factor": box_factor,
        "local_shrink": LOCAL_SHRINK,
        "sobol_seeds": [GLOBAL_SEED, LOCAL_SEED],
        "objective": "mean IAE (m s) over the tuning episodes, learning on, every episode from the "
        "initial state (ANFC from zero weights)",
        "failure": f"any end-stop termination -> objective {FAILURE_PENALTY}",
        "failure_penalty": FAILURE_PENALTY,
        "guard": guard_settings(quick, dt, plant, plant_params),
        "plant": plant,
        "quick": quick,
        "dt": dt,
        "tuning_seeds": sorted({s for sc in scenarios for s in sc.seeds}),
        "scenarios": [describe_scenario(s) for s in scenarios],
    }


# -- sensitivity -----------------------------------------------------------------------------------


def _sensitivity_variants() -> list[tuple[str, str, str, dict[str, Any]]]:
    """``(group, controller id, variant, overrides)`` for the reproduction notes' sensitivity runs."""
    from controllers import RULES_CORRECTED

    corrected = [list(r) for r in RULES_CORRECTED]
    return [
        ("Ma sets (Fig. 5)", "afpdc", "MaS/MaM/MaB at 1/2, 3/4, 1 of ma_max (default)", {}),
        ("Ma sets (Fig. 5)", "afpdc", "uniform reading: MaS 0, MaM 1/2, MaB 1",
         {"ma_singletons": {"MaS": 0.0, "MaM": 0.5, "MaB": 1.0}}),
        ("Ma sets (Fig. 5)", "afpdc", "ma_max = 1/2", {"ma_max": 0.5}),
        ("Ma sets (Fig. 5)", "afpdc", "Ma as a state (ma_mode='state')", {"ma_mode": "state"}),
        ("learning signal (eq. 8)", "anfc", "error (default)", {}),
        ("learning signal (eq. 8)", "anfc", "feedback (Fig. 1)", {"learning_signal": "feedback"}),
        ("Table I", "fuzzy-pd", "printed (default)", {}),
        ("Table I", "fuzzy-pd", "row PM corrected", {"rules": corrected}),
        ("Table I", "afpdc", "printed (default)", {}),
        ("Table I", "afpdc", "row PM corrected", {"rules": corrected}),
    ]  # fmt: skip


def sensitivity_variants(tuned: Mapping[str, Mapping[str, Any]] | None = None, quick: bool = False,
                         verbose: bool = True, plant: str = "linear", plant_params: Any = None
                         ) -> list[dict[str, Any]]:  # fmt: skip
    """The tuning objective of each of the reproduction notes' variants (Ma sets, learning signal,
    Table I) at dt = 5 ms, at default and (where ``tuned`` has the controller) at tuned parameters.

    One batch, as `run_sensitivity` has always run it (one job of ``pneumatic_gym.studies.tune
    --sensitivity``).
    """
    tuned = tuned or {}
    rows: list[dict[str, Any]] = []
    jobs: list[tuple[dict[str, Any], str, Callable[[], Any]]] = []
    for group, cid, variant, overrides in _sensitivity_variants():
        row = {"group": group, "controller": cid, "variant": variant}
        rows.append(row)
        jobs.append((row, "default", _factory(cid, overrides, DEFAULT_DT, plant, plant_params)))
        if cid in tuned:
            jobs.append((row, "tuned", _factory(cid, {**tuned[cid], **overrides}, DEFAULT_DT, plant,
                                                plant_params)))  # fmt: skip
    results = evaluate_candidates([f for _, _, f in jobs],
                                  tuning_scenarios(quick, plant=plant, plant_params=plant_params),
                                  _sayer(verbose))  # fmt: skip
    for (row, which, _), r in zip(jobs, results, strict=True):
        row[which] = r["objective"]
    return rows


def sensitivity_dt(dt: float, tuned: Mapping[str, Mapping[str, Any]] | None = None, quick: bool = False,
                   verbose: bool = True, plant: str = "linear", plant_params: Any = None
                   ) -> list[dict[str, Any]]:  # fmt: skip
    """The tuning objective of every tuned controller at sampling time ``dt`` (s), default and tuned.

    One batch per ``dt`` (one job of ``pneumatic_gym.studies.tune --sensitivity``).
    """
    tuned = tuned or {}
    rows: list[dict[str, Any]] = []
    jobs = []
    for cid in TUNED_IDS:
        row = {"controller": cid, "dt": float(dt)}
        rows.append(row)
        jobs.append((row, "default", _factory(cid, {}, dt, plant, plant_params)))
        if cid in tuned:
            jobs.append((row, "tuned", _factory(cid, tuned[cid], dt, plant, plant_params)))
    _sayer(verbose)(f"dt = {dt * 1e3:g} ms")
    results = evaluate_candidates([f for _, _, f in jobs], tuning_scenarios(quick, dt, plant, plant_params),
                                  _sayer(verbose))  # fmt: skip
    for (row, which, _), r in zip(jobs, results, strict=True):
        row[which] = r["objective"]
    return rows


def _sayer(verbose: bool) -> Callable[[str], None]:
    def say(text: str) -> None:
        if verbose:
            print(f"[sensitivity] {text}", file=sys.stderr, flush=True)

    return say


SENSITIVITY_DTS: tuple[float, ...] = (0.0025, 0.005, 0.01)
"""Sampling times (s) of the sensitivity runs."""


def run_sensitivity(
    tuned: Mapping[str, Mapping[str, Any]] | None = None,
    quick: bool = False,
    dts: Sequence[float] = SENSITIVITY_DTS,
    verbose: bool = True,
) -> dict[str, Any]:
    """The tuning objective under the reproduction notes' variants, at default and at tuned parameters.

    Ma sets, learning signal and Table I at dt = 5 ms; every tuned controller at each ``dts``. Each
    variant is scored on the tuning episodes (tuned values, if given, are applied under the variant's
    own overrides). Returns ``{"variants": [...], "dt": [...]}``.
    """
    rows = sensitivity_variants(tuned, quick, verbose)
    return {"variants": rows, "dt": [r for dt in dts for r in sensitivity_dt(dt, tuned, quick, verbose)]}


# -- reporting -------------------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if value >= FAILURE_PENALTY:
            return "failed"
        return f"{value:.4g}"
    return str(value)


def _cpu(entry: Mapping[str, Any], seconds: float | None) -> str:
    value = entry.get("cpu_time", seconds)  # files written before the job lists kept it in the entry
    return "-" if value is None else f"{value:.0f} s"


def _guard_cell(entry: Mapping[str, Any]) -> str:
    if "guard_rejected" not in entry:  # files written before the guard
        return "-"
    cell = f"{entry['guard_rejected']} (of {entry['guard_tested']} run)"
    return cell if entry["guard_passed"] else cell + ", none passed"


def results_table(controllers: Mapping[str, Mapping[str, Any]], cpu_s: Mapping[str, float] | None = None
                  ) -> str:  # fmt: skip
    """Markdown table: default vs tuned objective and the chosen parameters per controller.

    ``cpu_s``: CPU seconds per controller (the document's ``timings``), for the last column.
    """
    cpu_s = cpu_s or {}
    lines = [
        "| controller | default objective | tuned objective | better by | chosen parameters (default) | "
        "stage | failed candidates | guard rejected | CPU time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cid, r in controllers.items():
        chosen = ", ".join(
            f"{n} = {r['params'][n]:.4g} ({r['default_params'][n]:.4g})" for n in r["parameters"]
        )
        lines.append(
            f"| {cid} | {_fmt(r['default_objective'])} | {_fmt(r['objective'])} | "
            f"{100 * r['improvement']:.1f} % | {chosen} | {r['chosen_stage']} | "
            f"{r['failed_candidates']} / {r['evaluations']} | {_guard_cell(r)} | {_cpu(r, cpu_s.get(cid))} |"
        )
    return "\n".join(lines)


def sensitivity_tables(sens: Mapping[str, Any]) -> str:
    """Markdown tables of `run_sensitivity`'s result."""
    lines = ["| group | controller | variant | objective at defaults | objective at tuned |",
             "|---|---|---|---|---|"]  # fmt: skip
    for r in sens["variants"]:
        lines.append(f"| {r['group']} | {r['controller']} | {r['variant']} | {_fmt(r.get('default'))} | "
                     f"{_fmt(r.get('tuned'))} |")  # fmt: skip
    lines += ["", "| controller | dt | objective at defaults | objective at tuned |", "|---|---|---|---|"]
    for r in sens["dt"]:
        lines.append(f"| {r['controller']} | {r['dt'] * 1e3:g} ms | {_fmt(r.get('default'))} | "
                     f"{_fmt(r.get('tuned'))} |")  # fmt: skip
    return "\n".join(lines)


def update_doc(path: str | os.PathLike[str], section: str, text: str) -> bool:
    """Replace the text between ``<!-- section:start -->`` and ``<!-- section:end -->`` in ``path``.

    Returns False (and changes nothing) if the file or the markers are missing.
    """
    p = Path(path)
    if not p.exists():
        return False
    doc = p.read_text()
    pattern = re.compile(
        rf"(<!-- {re.escape(section)}:start -->\n).*?(<!-- {re.escape(section)}:end -->)", re.S
    )
    if not pattern.search(doc):
        return False
    new = pattern.sub(lambda m: m.group(1) + text.rstrip("\n") + "\n" + m.group(2), doc)
    from pneumatic_gym.evaluation.io import write_atomic

    write_atomic(p, lambda f: f.write(new))
    return True


def write_tuned(
    path: str | os.PathLike[str], params: Mapping[str, Mapping[str, Any]], writer: str,
    record: Mapping[str, Any], plant: str = "linear", retires: Sequence[str] = (),
    plant_file: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Update a tuned-parameters file (the layout of `TUNED_PARAMS`) atomically; returns the document.

    ``params`` (``{id: {keyword: value}}``) replaces those ids' entries under ``plant``; ``record`` becomes
    ``provenance[plant][writer]``; the records of the writers in ``retires`` (whose entries this writer
    now owns) are removed from ``provenance[plant]``. Other ids, plants and writers' records in the file are
    kept; a missing file, or one in another layout, starts afresh. ``plant_file``: the cylinder the set
    was tuned on (`pneumatic_gym.studies.plant_file.PlantFile.describe`), recorded as the file's
    ``plant_params_file`` (``benchmarks.score`` takes the file only with that cylinder).
    """
    p = Path(path)
    doc: dict[str, Any] = {}
    if p.is_file():
        try:
            doc = json.loads(p.read_text())
        except ValueError:
            doc = {}
        if not (isinstance(doc, dict) and doc.get("format") == TUNED_FORMAT):
            doc = {}
    doc["format"] = TUNED_FORMAT
    if plant_file is not None:
        doc["plant_params_file"] = dict(plant_file)
    doc.setdefault(plant, {}).update({cid: dict(kw) for cid, kw in params.items()})
    records = doc.setdefault("provenance", {}).setdefault(plant, {})
    for old in retires:
        records.pop(old, None)
    records[writer] = dict(record)
    write_json_atomic(p, doc)
    return doc


# -- command line ----------------------------------------------------------------------------------


def _parse(argv: Iterable[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=prog_name(), description=__doc__.split("\n\n")[0])
    parser.add_argument("--controllers", default=",".join(TUNED_IDS),
                        help=f"comma-separated ids (default {','.join(TUNED_IDS)})")  # fmt: skip
    parser.add_argument(
        "--budget",
        type=int,
        default=DEFAULT_BUDGET,
        help=f"evaluations per controller, the default point included (default {DEFAULT_BUDGET})",
    )
    parser.add_argument("--quick", action="store_true",
                        help="short tuning episodes and a short guard episode (smoke runs, tests)")
    parser.add_argument("--plant", choices=PLANTS, default=None,
                        help="the plant tuned on: 'linear' (PneumaticPosition-v0, default) or 'nonlinear' "
                        "(PneumaticPositionNonlinear-v0); the result goes under that key of --out")
    add_plant_params_argument(parser)
    parser.add_argument("--out", default=None,
                        help=f"tuned-parameters file to update (default: {FULL_OUT} in the working folder; "
                        f"with --quick: {QUICK_OUT}; with --plant-params FILE: "
                        f"{PLANT_OUT.format(stem='<FILE stem>', quick='')}); the package's own set only with "
                        "--write-package")
    parser.add_argument("--write-package", action="store_true",
                        help="update the installed package's tuned set (controllers/tuned_params.json, what "
                        "--params tuned reads) instead of --out")
    parser.add_argument(
        "--sensitivity",
        action="store_true",
        help="also run the sensitivity variants (Ma sets, learning signal, Table I, dt)",
    )
    parser.add_argument(
        "--docs", default=None, help="markdown file whose tuning-results / sensitivity sections to rewrite "
        "(with --plant nonlinear: tuning-results-nonlinear / sensitivity-nonlinear)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    add_backend_arguments(parser, jobs_help="local: controllers tuned in N processes (default 1); ray "
                          "without an address: the local instance's CPUs")  # fmt: skip
    args = parser.parse_args(None if argv is None else list(argv))
    file = resolve_plant_params(args, parser)
    args.backend_options = backend_options(args, parser)
    ids = [s.strip() for s in args.controllers.split(",") if s.strip()]
    unknown = [s for s in ids if s not in TUNED_IDS]
    if not ids:
        parser.error(f"--controllers names no controller; tuned controllers are {', '.join(TUNED_IDS)}")
    if unknown:
        parser.error(f"unknown controller(s) {unknown}; tuned controllers are {', '.join(TUNED_IDS)}")
    args.controllers = ids
    if args.write_package and args.out is not None:
        parser.error("--write-package writes the package's tuned set: give it or --out, not both")
    if args.write_package and file is not None:
        parser.error(f"--write-package writes the package's tuned set; a set tuned on --plant-params "
                     f"{file.name} goes to a file of its own (--out, default {PLANT_OUT})")  # fmt: skip
    if args.write_package:
        args.out = str(TUNED_PARAMS)
    elif args.out is None and file is not None:
        args.out = PLANT_OUT.format(stem=Path(args.plant_params).stem, quick=".quick" if args.quick else "")
    elif args.out is None:
        args.out = QUICK_OUT if args.quick else FULL_OUT
    if file is not None:
        try:
            check_out_for(args.out, file)
        except ValueError as exc:
            parser.error(str(exc))
    if args.budget < 1:
        parser.error("--budget must be at least 1 (the default point)")
    return args


def tune_job(controller_id: str, budget: int, quick: bool, plant: str = "linear",
             plant_params: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """One job of ``pneumatic_gym.studies.tune``: `tune_controller`'s entry, its timings left to the job
    layer. ``plant_params``: the ``--plant-params`` file's content (None: the package's plant)."""
    entry = tune_controller(controller_id, budget=budget, quick=quick, verbose=True, plant=plant,
                            plant_params=job_plant_params(plant_params))  # fmt: skip
    entry.pop("timings")
    return entry


def sensitivity_variants_job(tuned: dict[str, dict[str, float]], quick: bool, plant: str = "linear",
                             plant_params: dict[str, Any] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """The job of `sensitivity_variants`."""
    return sensitivity_variants(tuned, quick, plant=plant, plant_params=job_plant_params(plant_params))


def sensitivity_dt_job(dt: float, tuned: dict[str, dict[str, float]], quick: bool, plant: str = "linear",
                       plant_params: dict[str, Any] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """The job of `sensitivity_dt`."""
    return sensitivity_dt(dt, tuned, quick, plant=plant, plant_params=job_plant_params(plant_params))


def jobs_dir(out: str | os.PathLike[str], plant: str = "linear") -> Path:
    """Where a run writing ``out`` for ``plant`` keeps its per-job results: ``<out>.jobs/<plant>/``."""
    out = Path(out)
    return out.with_name(out.name + ".jobs") / _check_plant(plant)


def main(argv: Iterable[str] | None = None) -> dict[str, Any]:
    """Command-line entry point; returns the tuning record (written as the file's provenance).

    The controllers are tuned as one job each, then (``--sensitivity``) the variants and each sampling
    time as one job each (`pneumatic_gym.studies.jobs`): a run stopped part-way and started again with
    the same
    command reruns only the jobs without a result in ``<out>.jobs/<plant>/``.
    """
    args = _parse(argv)
    wall = time.perf_counter()
    folder = jobs_dir(args.out, args.plant)
    options = {**args.backend_options, "progress": not args.quiet}
    file = args.plant_file
    # the file's content travels in each job (never its path); a run without one keeps its old descriptions
    own = {} if file is None else {"plant_params": file.document()}
    jobs = [Job(cid, tune_job, {"controller_id": cid, "budget": args.budget, "quick": args.quick,
                                "plant": args.plant, **own})
            for cid in args.controllers]  # fmt: skip
    study = run_jobs(jobs, folder, name="tune", **options).exit_on_failure()
    controllers = dict(zip(args.controllers, study.results, strict=True))
    timings: dict[str, Any] = {"tuning": study.timings}
    doc: dict[str, Any] = {
        "protocol": _protocol(args.budget, args.quick, BOX_FACTOR, DEFAULT_DT, args.plant,
                              None if file is None else file.params),
        "controllers": controllers,
    }
    if file is not None:
        doc["plant_params_file"] = file.describe()
    if args.sensitivity:
        tuned = {c: r["params"] for c, r in controllers.items()}
        same = {"tuned": tuned, "quick": args.quick, "plant": args.plant, **own}
        sens_jobs = [Job("sensitivity-variants", sensitivity_variants_job, same)]
        sens_jobs += [Job(f"sensitivity-dt-{dt * 1e3:g}ms", sensitivity_dt_job, {"dt": dt, **same})
                      for dt in SENSITIVITY_DTS]  # fmt: skip
        sens = run_jobs(sens_jobs, folder, name="tune --sensitivity", **options).exit_on_failure()
        dt_rows = [r for rows in sens.results[1:] for r in rows]
        doc["sensitivity"] = {"variants": sens.results[0], "dt": dt_rows}
        timings["sensitivity"] = sens.timings
    timings["wall_s"] = time.perf_counter() - wall
    doc["timings"] = timings
    write_tuned(args.out, {c: r["params"] for c, r in controllers.items()}, "benchmarks.tune", doc,
                args.plant, retires=RETIRED_WRITERS,
                plant_file=None if file is None else file.describe())  # fmt: skip
    cpu = {c: study.timings["per_job"].get(c, {}).get("cpu_s") for c in args.controllers}
    table = results_table(controllers, {c: v for c, v in cpu.items() if v is not None})
    if not args.quiet:
        print(table)
        if args.sensitivity:
            print()
            print(sensitivity_tables(doc["sensitivity"]))
        print(f"\nwrote {args.out} ({timings['wall_s']:.0f} s; per-job results in {folder})", file=sys.stderr)
    if args.docs:
        suffix = "" if args.plant == "linear" else f"-{args.plant}"
        update_doc(args.docs, f"tuning-results{suffix}", table)
        if args.sensitivity:
            update_doc(args.docs, f"sensitivity{suffix}", sensitivity_tables(doc["sensitivity"]))
    return doc


if __name__ == "__main__":
    main()
