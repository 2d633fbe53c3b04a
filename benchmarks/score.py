"""The benchmark: every controller on every scenario, scored the same way.

Run from the repository root::

    python -m benchmarks.score                    # everything (about two minutes on 2 cores)
    python -m benchmarks.score --quick            # the short suite (under a minute)
    python -m benchmarks.score --quick --plant nonlinear   # the same on the nonlinear plant
    python -m benchmarks.score --controllers anfc,afpdc --scenarios paper-load-change --out results/

Prints a leaderboard per scenario (mean ± std over seeds) and writes into ``--out`` (default
``results/``): ``results.json`` (``provenance`` and one record per controller x scenario x seed with
every metric, null where it does not apply), ``results.csv`` (the same records, windows flattened to
``window.metric`` columns) and PNG plots: ``trajectories_<scenario>.png`` (the first seed of every
controller overlaid) and ``metrics.png`` (IAE per scenario relative to the do-nothing policy).
Results files are rewritten after every scenario, each whole or not at all, so an interrupted run
keeps what finished (``"complete": false``). Learned agents (``ppo``, ``sac``, ``td3``) are included
when their checkpoints exist, and skipped with a note otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.registry import (
    CONTROLLER_IDS,
    FILE_BACKED,
    LEARNED,
    available_controllers,
    load_overrides,
    make_controller,
    plant_params,
)
from pneumatic_gym.evaluation import report
from pneumatic_gym.evaluation.protocol import reset_policy
from pneumatic_gym.evaluation.runner import Trajectories, rollout, score
from pneumatic_gym.evaluation.scenarios import (
    PLANTS,
    SCENARIO_NAMES,
    Scenario,
    describe_scenario,
    get_scenario,
)

__all__ = ["main", "parse_args", "run"]


def _names(text: str, valid: Sequence[str], what: str, parser: argparse.ArgumentParser) -> list[str]:
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        parser.error(f"--{what} needs at least one name; valid {what}: {', '.join(valid)}")
    unknown = [n for n in names if n not in valid]
    if unknown:
        parser.error(f"unknown {what} {', '.join(map(repr, unknown))}; valid {what}: {', '.join(valid)}")
    return list(dict.fromkeys(names))


def _seeds(text: str, parser: argparse.ArgumentParser) -> int | list[int]:
    """``N`` (the first N seeds of each scenario) or a list ``0,1,5`` / range ``0-9`` of seeds."""
    try:
        if "," not in text and "-" not in text:
            n = int(text)
            if n < 1:
                raise ValueError
            return n
        seeds: list[int] = []
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                seeds += list(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
        if not seeds:
            raise ValueError
        return seeds
    except ValueError:
        parser.error(f"--seeds must be a positive count N or a list like 0,1,2 or 0-9, got {text!r}")
        raise  # unreachable: parser.error exits


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (unknown names are an argparse error listing the valid ones)."""
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.score", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    parser.add_argument("--controllers", default=",".join(CONTROLLER_IDS),
                        help=f"comma-separated ids (default all): {', '.join(CONTROLLER_IDS)}")  # fmt: skip
    parser.add_argument("--scenarios", default=",".join(SCENARIO_NAMES),
                        help=f"comma-separated names (default all): {', '.join(SCENARIO_NAMES)}")  # fmt: skip
    parser.add_argument("--seeds", default=None,
                        help="N (first N seeds of each scenario) or a list 0,1,2 / range 0-9")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="the short suite (smoke runs, CI)")
    parser.add_argument("--plant", choices=PLANTS, default="linear",
                        help="the plant: 'linear' (PneumaticPosition-v0, default) or 'nonlinear' "
                        "(PneumaticPositionNonlinear-v0); every record carries it")  # fmt: skip
    parser.add_argument("--horizon-scale", type=float, default=1.0,
                        help="multiply every scenario time by this factor (tests)")  # fmt: skip
    parser.add_argument("--out", default="results", help="output folder (default results/)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument(
        "--params",
        default="tuned",
        help="controller parameters: 'tuned' (default: benchmarks/tuned_params.json, chosen by the fair "
        "tuning protocol), 'defaults' (constructor defaults), or a JSON file {id: {kw: value}}",
    )
    args = parser.parse_args(argv)
    args.controllers = _names(args.controllers, CONTROLLER_IDS, "controllers", parser)
    args.scenarios = _names(args.scenarios, SCENARIO_NAMES, "scenarios", parser)
    args.seeds = None if args.seeds is None else _seeds(args.seeds, parser)
    if not (args.horizon_scale > 0):
        parser.error(f"--horizon-scale must be positive, got {args.horizon_scale}")
    return args


class _Progress:
    """tqdm over env steps if installed, else a printed line per job."""

    def __init__(self, total: int) -> None:
        self.total = total
        try:
            from tqdm import tqdm
        except ImportError:
            self.bar = None
        else:
            self.bar = tqdm(total=total, unit="step", unit_scale=True, file=sys.stderr, mininterval=0.5,
                            dynamic_ncols=True)  # fmt: skip
        self.done = 0

    def job(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_description(text)

    def update(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)

    def finished(self, text: str) -> None:
        if self.bar is None:
            print(f"  [{100.0 * self.done / max(1, self.total):5.1f} %] {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _checkpoint_key(controller_id: str) -> Path | None:
    """The model file of a learned agent (its cache key within a run); None for the others.

    None too where the checkpoint does not resolve: `make_controller` then fails with the reason.
    """
    if controller_id not in LEARNED:
        return None
    try:
        from controllers.rl import checkpoint_file

        return checkpoint_file(controller_id)
    except Exception:
        return None


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the benchmark described by parsed arguments; returns ``{"records", "trajectories", ...}``."""
    wall = time.perf_counter()
    out = Path(args.out)
    controllers, skipped = available_controllers(args.controllers)
    overrides = load_overrides(args.params)
    if not overrides:  # the constructor defaults: the tuned-by-construction variants do not belong
        for cid in [c for c in controllers if c in FILE_BACKED]:
            controllers.remove(cid)
            skipped[cid] = "a tuned variant, left out of a run at the constructor defaults"
    for cid, reason in skipped.items():
        print(f"note: skipping {cid}: {reason}", file=sys.stderr)
    scenarios: list[Scenario] = []
    for name in args.scenarios:
        s = get_scenario(name, quick=args.quick, horizon_scale=args.horizon_scale)
        if args.seeds is not None:
            s = s.with_seeds(args.seeds)
        scenarios.append(s.with_plant(args.plant))
    plant, params = plant_params(args.plant)
    prov = report.provenance(
        params=plant, dt=scenarios[0].dt, command_line=["python", "-m", "benchmarks.score", *sys.argv[1:]],
        extra={
            "plant": args.plant,
            "quick": bool(args.quick),
            "horizon_scale": args.horizon_scale,
            "controllers": controllers,
            "skipped_controllers": skipped,
            "controller_overrides": overrides,
            "scenarios": [describe_scenario(s) for s in scenarios],
        },
    )  # fmt: skip
    total = sum(s.num_steps * len(s.seeds) for s in scenarios) * len(controllers)
    progress = _Progress(total)
    records: list[dict[str, Any]] = []
    trajectories: dict[str, dict[str, Trajectories]] = {}
    timings: dict[str, dict[str, float]] = {}
    agents: dict[Path, Any] = {}  # learned agents by checkpoint file: each loaded once per run
    try:
        for s in scenarios:
            trajectories[s.name] = {}
            timings[s.name] = {}
            for cid in list(controllers):
                progress.job(f"{cid} on {s.name}")
                key = _checkpoint_key(cid)
                try:
                    if key in agents:
                        policy = agents[key]
                        reset_policy(policy)  # a new episode; rollout resets it again
                    else:
                        policy = make_controller(cid, params=params, dt=s.dt, overrides=overrides)
                        if key is not None:
                            agents[key] = policy
                except Exception as exc:  # a learned agent that fails to load must not stop the run
                    print(f"note: skipping {cid}: {exc}", file=sys.stderr)
                    controllers.remove(cid)
                    skipped[cid] = str(exc)
                    continue
                traj = rollout(policy, s, progress=progress.update)
                for rec in score(traj, s):
                    records.append({"controller": cid, "scenario": s.name, **rec})
                trajectories[s.name][cid] = traj
                timings[s.name][cid] = round(traj.wall_time, 4)
                progress.finished(f"{cid} on {s.name}: {traj.wall_time:.2f} s")
            prov["timings_s"] = timings
            report.write_results(out, prov, records, complete=False)
    finally:
        progress.close()
    prov["wall_time_s"] = round(time.perf_counter() - wall, 2)
    report.write_results(out, prov, records, complete=True)

    for s in scenarios:
        print()
        print(report.format_leaderboard(records, s.name))
        if s.windows:
            print()
            print(report.format_window_table(records, s))
    plots: list[Path] = []
    if not args.no_plots:
        try:
            for s in scenarios:
                if trajectories.get(s.name):
                    plots.append(report.plot_trajectories(out / f"trajectories_{s.name}.png",
                                                          trajectories[s.name], s))  # fmt: skip
            plots.append(
                report.plot_metric_comparison(out / "metrics.png", records, [s.name for s in scenarios])
            )
        except ImportError as exc:
            print(f"note: no plots: {exc}", file=sys.stderr)
    elapsed = time.perf_counter() - wall
    print(
        f"\nwrote {out / 'results.json'}, {out / 'results.csv'} and {len(plots)} plot(s) in {elapsed:.1f} s"
    )
    return {"records": records, "trajectories": trajectories, "provenance": prov, "plots": plots}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m benchmarks.score``."""
    run(parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
