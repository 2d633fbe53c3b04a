"""Choose the ANFC's sigma-modification (``leakage``) on tuning data: the ``anfc-leaky`` controller.

    python -m benchmarks.tune_leakage          # about a minute on two cores

Eqs. 7-8 drift into a limit cycle at light loads when run long (docs/results.md, "Long runs"). The
textbook remedy is sigma-modification (`controllers.ANFC`'s ``leakage``). This picks its gain for the
tuned ANFC (the ``anfc`` entry of ``controllers/tuned_params.json``: its ``k_e``, ``k_de``, ``eta`` stay as
the written protocol chose them) by the protocol's own objective plus a long-horizon guard, on tuning
seeds only:

1. candidates ``leakage`` in `CANDIDATES` (six points, log-spaced over 0.02-1);
2. objective: the tuning objective of `benchmarks.tune` (mean IAE over its 16 tuning episodes,
   end stop = failure);
3. guard: the paper's square wave at a light load (`GUARD_SPRING`, 600 N/m, where drift is fastest)
   for `GUARD_PERIODS` periods, learning on: a candidate fails if any period after the 12th is more than
   `GUARD_TOLERANCE` worse than the 12th (drift), or it hits an end stop;
4. the lowest objective among those passing wins. Six evaluations on top of the protocol's 49: a
   larger budget for this variant than for the others, stated wherever it is scored.

Writes the constructor arguments into the ``anfc-leaky`` entry of ``controllers/tuned_params.json``
(``"linear"``), which the registry serves as ``anfc-leaky``, and every candidate's numbers under
``"provenance"`` / ``"linear"`` / ``"benchmarks.tune_leakage"``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.registry import TUNED_PARAMS, load_overrides, make_controller
from benchmarks.reproduce_paper import long_square_wave, period_iaes
from benchmarks.tune import evaluate_candidates, tuning_scenarios, write_tuned
from pneumatic_gym.evaluation.scenarios import TUNING_SEEDS

CANDIDATES: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
GUARD_SPRING = 600.0
GUARD_PERIODS = 60
GUARD_TOLERANCE = 0.10


def guard(policy: Any, periods: int = GUARD_PERIODS, spring: float = GUARD_SPRING) -> dict[str, Any]:
    """Per-period IAE of ``policy`` on the long light-load square wave, and whether it drifts."""
    iaes, terminated = period_iaes(policy, long_square_wave(periods, spring, seed=TUNING_SEEDS[-1]))
    learned = iaes[min(11, periods - 1)]
    worst_late = max(iaes[12:], default=learned)
    drifts = terminated or worst_late > (1.0 + GUARD_TOLERANCE) * learned
    return {"iae_period_12": learned, "worst_later_period": worst_late, "drifts": drifts,
            "terminated": terminated}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=TUNED_PARAMS,
                        help=f"tuned-parameters file to update (default {TUNED_PARAMS})")
    args = parser.parse_args(argv)
    wall = time.perf_counter()
    base = dict(load_overrides("tuned")["anfc"])
    candidates = [{**base, "leakage": leak} for leak in CANDIDATES]
    factories = [lambda kw=kw: make_controller("anfc", overrides={"anfc": kw}, tuned=False)
                 for kw in candidates]
    objectives = evaluate_candidates(factories, tuning_scenarios())
    rows = []
    for kw, obj, make in zip(candidates, objectives, factories, strict=True):
        g = guard(make())
        rows.append({"leakage": kw["leakage"], "objective": obj["objective"], "guard": g})
        print(f"leakage {kw['leakage']:5.2f}: objective {obj['objective']:.4f} m s, guard period 12 "
              f"{1e3 * g['iae_period_12']:.1f} mm s, worst later {1e3 * g['worst_later_period']:.1f}"
              f"{'  DRIFTS' if g['drifts'] else ''}", flush=True)  # fmt: skip
    passing = [r for r in rows if not r["guard"]["drifts"] and np.isfinite(r["objective"])]
    if not passing:
        raise SystemExit("no leakage candidate passes the long-horizon guard")
    best = min(passing, key=lambda r: r["objective"])  # ties: the smaller leakage (listed first)
    chosen = {**base, "leakage": best["leakage"]}
    doc = {
        "command": "python -m benchmarks.tune_leakage",
        "protocol": {"candidates": list(CANDIDATES), "objective": "benchmarks.tune tuning objective",
                     "guard": {"spring": GUARD_SPRING, "periods": GUARD_PERIODS,
                               "tolerance": GUARD_TOLERANCE, "seed": TUNING_SEEDS[-1]},
                     "base": "the linear anfc entry of controllers/tuned_params.json"},  # fmt: skip
        "candidates": rows,
        "wall_time_s": round(time.perf_counter() - wall, 1),
    }
    write_tuned(args.out, {"anfc-leaky": chosen}, "benchmarks.tune_leakage", doc)
    print(f"chose leakage {best['leakage']} (objective {best['objective']:.4f} m s); wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
