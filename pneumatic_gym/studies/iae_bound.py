"""The least IAE any controller can reach on the paper's runs under the valve limit, and how close each
controller comes to it.

    pneumatic-gym iae-bound                                  # mpc, oracle, fuzzy-pd, pid (tuned)
    pneumatic-gym iae-bound --controllers mpc,oracle --scenarios paper-static

On the paper's square wave every move starts from rest at the last setpoint (8 s holds; every
controller here has settled), and the spring change at 196 s hits a piston at rest too. From such a
state, the least IAE over the next ``steps`` samples with ``|u| <= 1`` on the exact ZOH model is a
linear program (`least_iae`): minimise ``sum t_i dt`` subject to ``t_i >= |r - x_i|`` with the positions
linear in the moves. It knows the whole move in advance (a causal controller cannot do better) and
ignores the rest of the hold (where the IAE is not negative), so the sum over a run's moves and load
changes is a lower bound on the run's IAE, whatever the controller. The script checks the premise (the
controller at rest before each event) and prints, per scenario, the bound and each controller's IAE.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from pneumatic_gym import PlantParams
from pneumatic_gym.studies import prog_name

__all__ = ["least_iae", "scenario_events", "main"]

#: Samples each LP looks ahead (1.5 s: every move here has settled well within it).
LP_STEPS = 300


def least_iae(
    params: PlantParams,
    dt: float,
    start: float,
    target: float,
    spring: float,
    spring_before: float | None = None,
    steps: int = LP_STEPS,
) -> float:
    """Least IAE (m s) of a move from rest at ``start`` to ``target`` (m) under the valve limit.

    The piston rests at ``start`` with the pressure difference holding ``spring_before`` (default
    ``spring``, N/m); from the sample of the event on the plant has ``spring``. Returns the LP's optimum
    plus the event sample's own ``|target - start| dt`` (the harness's rectangle rule counts it).
    """
    import scipy.optimize

    from controllers.mpc import prediction_matrices
    from controllers.oracle import motion_model

    model = params.replace(spring=float(spring))
    ad, bd = motion_model(model, dt)
    bd = bd * params.max_voltage
    before = float(spring if spring_before is None else spring_before)
    phi, gamma = prediction_matrices(ad[None], bd[None], (1,) * steps)
    z0 = np.array([start, 0.0, before / params.mass * start])
    free, g = phi[0][:, 0] @ z0, gamma[0][:, 0]  # the position k + 1 samples on is free + g u
    eye = np.eye(steps)
    res = scipy.optimize.linprog(
        np.r_[np.zeros(steps), np.full(steps, dt)],
        A_ub=np.block([[g, -eye], [-g, -eye]]), b_ub=np.r_[target - free, free - target],
        bounds=[(-1.0, 1.0)] * steps + [(0.0, None)] * steps, method="highs",
    )  # fmt: skip
    if res.status != 0:  # pragma: no cover - the LP is always feasible (u = 0) and bounded (t >= 0)
        raise RuntimeError(f"LP failed: {res.message}")
    return float(res.fun) + abs(target - start) * dt


def scenario_events(setpoint: np.ndarray, spring: np.ndarray) -> list[tuple[int, float, float, float, float]]:
    """Moves and load changes of one recorded run: ``(sample, start, target, spring, spring_before)``."""
    events = []
    previous_r, previous_k = 0.0, float(spring[0])
    for i, (r, k) in enumerate(zip(setpoint.tolist(), spring.tolist(), strict=True)):
        if r != previous_r or k != previous_k:
            events.append((i, previous_r, r, k, previous_k))
        previous_r, previous_k = r, k
    return events


def _bound_table(controllers: Sequence[str], scenarios: Sequence[str]) -> tuple[str, dict[str, Any]]:
    from pneumatic_gym.evaluation.runner import rollout, score
    from pneumatic_gym.evaluation.scenarios import get_scenario
    from pneumatic_gym.studies.registry import load_overrides, make_controller

    params, overrides = PlantParams(), load_overrides("tuned")
    lines = ["| scenario (window) | least IAE (LP) | " + " | ".join(controllers) + " |",
             "|---|---|" + "---|" * len(controllers)]  # fmt: skip
    out: dict[str, Any] = {}
    for name in scenarios:
        s = get_scenario(name)
        runs = {cid: rollout(make_controller(cid, params=params, dt=s.dt, overrides=overrides), s)
                for cid in controllers}  # fmt: skip
        first = next(iter(runs.values()))
        events = scenario_events(first.setpoint[0], first.spring[0])
        bounds = [least_iae(params, s.dt, a, b, k, kb) for _, a, b, k, kb in events]
        rows = [("whole run", 0.0, s.duration)] + [(w.name, w.start, w.stop) for w in s.windows]
        for label, t0, t1 in rows:
            inside = [b for (i, *_), b in zip(events, bounds, strict=True) if t0 <= i * s.dt < t1 - 1e-9]
            bound = float(sum(inside))
            cells = []
            for cid, traj in runs.items():
                rec = score(traj, s)[0]
                value = rec["iae"] if label == "whole run" else rec["windows"][label]["iae"]
                # the premise: at rest at the last setpoint when each event comes (within 0.1 mm)
                lag = max(abs(traj.setpoint[0, i - 1] - traj.position[0, i - 1]) for i, *_ in events if i > 0)
                cells.append(f"{1e3 * value:.2f} ({100 * (value / bound - 1):+.1f} %)"
                             + ("" if lag < 1e-4 else f" [not at rest: {lag:.1e} m]"))  # fmt: skip
                out.setdefault(name, {}).setdefault(label, {"bound": bound})[cid] = value
            lines.append(f"| {name} ({label}) | {1e3 * bound:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines), out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the bound table (IAE in mm s; in brackets, how far above the bound)."""
    parser = argparse.ArgumentParser(prog=prog_name(),
                                     description=__doc__.split("\n\n")[0])  # fmt: skip
    parser.add_argument("--controllers", default="mpc,oracle,fuzzy-pd,pid")
    parser.add_argument("--scenarios", default="paper-static,paper-load-change")
    args = parser.parse_args(argv)
    table, _ = _bound_table(args.controllers.split(","), args.scenarios.split(","))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())

