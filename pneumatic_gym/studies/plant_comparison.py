"""The two plants at a glance: one controller, the same steps, on the linear and the nonlinear plant.

    pneumatic-gym plant-comparison --out docs/figures   # writes docs/figures/two_plants.png
    pneumatic-gym plant-comparison --controller afpdc --out figures

The first 16 s of the paper's experiment (`paper-static`: the +-50 mm square wave, k = 1000 N/m, seed
0) run on ``PneumaticPosition-v0`` and ``PneumaticPositionNonlinear-v0`` with the controller's tuned
parameters for each plant (`controllers.make_controller(..., plant=...)`), learning on as in the
benchmark. The figure shows position and setpoint, the valve voltage, and both chamber pressures (the
linear model's are its small-signal pressures about the null point, ``env.chamber_pressures``). The
printed lines give each plant's IAE over the window, overshoot of the first step and the pressure
range, the numbers docs/results.md quotes.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controllers.registry import CONTROLLER_IDS, make_controller
from pneumatic_gym.evaluation.metrics import compute_metrics
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.scenarios import get_scenario
from pneumatic_gym.studies.registry import plant_params

WINDOW_S = 16.0
"""One period of the paper's square wave: a step up at 0 s and a step down at 8 s."""
ZOOM_S = 1.5
"""Each panel shows the first 1.5 s after a step (the rest of the hold is flat on both plants)."""


def run(controller_id: str, plant: str, duration: float = WINDOW_S) -> dict[str, np.ndarray]:
    """One episode of ``paper-static`` on ``plant`` (`runner.rollout`), the pressures read at every sample."""
    scenario = replace(get_scenario("paper-static"), duration=duration, windows=()).with_plant(plant)
    policy = make_controller(controller_id, params=plant_params(plant)[1], dt=scenario.dt, plant=plant)
    pressures: list[tuple[float, float]] = []
    traj = rollout(policy, scenario, mode="single",
                   on_step=lambda env: pressures.append(env.chamber_pressures))  # fmt: skip
    p = np.array(pressures)
    if len(p) < traj.time.size:  # an end stop ended the episode: the piston rests there, so do the chambers
        p = np.concatenate([p, np.repeat(p[-1:], traj.time.size - len(p), axis=0)])
    return {"time": traj.time, "position": traj.position[0], "setpoint": traj.setpoint[0],
            "voltage": traj.voltage[0], "p_p": p[:, 0], "p_n": p[:, 1]}  # fmt: skip


def summary(trace: dict[str, np.ndarray]) -> dict[str, float]:
    """The benchmark's metrics over the window (`compute_metrics`: IAE in m s, overshoot in %), and the
    range of the chamber pressures (bar)."""
    m = compute_metrics(trace["time"], trace["position"], trace["setpoint"], trace["voltage"])
    pressures = np.concatenate([trace["p_p"], trace["p_n"]]) / 1e5
    return {"iae": float(m["iae"]), "overshoot_pct": float(m["overshoot"]),
            "p_min_bar": float(pressures.min()), "p_max_bar": float(pressures.max())}  # fmt: skip


def figure(controller_id: str, traces: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, grid = plt.subplots(3, 2, figsize=(11, 8.2), sharex="col", sharey="row")
    colors = {"linear": "C0", "nonlinear": "C3"}
    for col, (lo, name) in enumerate(((0.0, "step up at 0 s"), (WINDOW_S / 2, "step down at 8 s"))):
        axes = grid[:, col]
        for plant, trace in traces.items():
            color = colors[plant]
            t = trace["time"]
            s = summary(trace)
            axes[0].plot(t, 1e3 * trace["position"], color=color,
                         label=f"{plant} plant (IAE {1e3 * s['iae']:.1f} mm s over 0-16 s)")  # fmt: skip
            axes[1].plot(t, trace["voltage"], color=color, lw=0.9, label=plant)
            axes[2].plot(t, trace["p_p"] / 1e5, color=color, lw=1.2, label=f"{plant}: p_p")
            axes[2].plot(t, trace["p_n"] / 1e5, color=color, lw=1.2, ls="--", label=f"{plant}: p_n")
        trace = next(iter(traces.values()))
        axes[0].plot(trace["time"], 1e3 * trace["setpoint"], color="k", lw=0.8, ls=":", label="setpoint")
        axes[0].set_title(name)
        axes[2].set_xlabel("time (s)")
        axes[2].set_xlim(lo, lo + ZOOM_S)
        for ax in axes:
            ax.grid(alpha=0.3)
    grid[0, 0].set_ylabel("position (mm)")
    grid[1, 0].set_ylabel("valve voltage (V)")
    grid[2, 0].set_ylabel("chamber pressure (bar abs)")
    for row in range(3):
        grid[row, 0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{controller_id}, tuned per plant: the paper's square wave (k = 1000 N/m), first period")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="fuzzy-pd", choices=CONTROLLER_IDS)
    parser.add_argument("--out", type=Path, default=Path("figures"),
                        help="folder of the PNG (default: figures)")
    args = parser.parse_args(argv)
    traces = {plant: run(args.controller, plant) for plant in ("linear", "nonlinear")}
    result = {plant: summary(trace) for plant, trace in traces.items()}
    for plant, s in result.items():
        print(f"{args.controller} on the {plant} plant: IAE {1e3 * s['iae']:.2f} mm s over 0-16 s, "
              f"overshoot {s['overshoot_pct']:.2f} %, "
              f"pressures {s['p_min_bar']:.2f}-{s['p_max_bar']:.2f} bar")  # fmt: skip
    path = args.out / "two_plants.png"
    figure(args.controller, traces, path)
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
