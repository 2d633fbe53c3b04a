"""Compare groups of RL training runs on the harness, with a measure of valve chatter per load.

    pneumatic-gym rl-study --group ppo='runs/study/ppo-[0-9]' \
        --group ppo-pressures='runs/study/ppo-pressures-*' --out docs/figures/rl_study

Each run directory (from `pneumatic_gym.studies.train_rl`) contributes its ``best_model.zip`` (the
checkpoint the
shipping protocol picks: best on the held training-evaluation seeds), loaded with `load_agent`, so an
agent trained on extra observations gets them (``env_requirements``). Every agent and the best tuned
hand-written controller (FuzzyPD, `controllers/tuned_params.json`) run the same harness scenarios
(``--scenarios``, default ``random-steps`` and ``monte-carlo``); per run the table gives the median IAE
and its ratio to FuzzyPD's, and the *chatter*: the mean absolute voltage change per sample (V) over the
samples where the setpoint has held for at least ``--settle`` s (default 1 s), when a settled
controller should hold a near-constant voltage; sustained ringing of the piston mode (about 12 Hz,
damping ratio 0.13 at the defaults) shows as chatter of tenths of a volt per sample. The median
chatter is given for light loads (spring < 1000 N/m), the rest and all episodes, and the share of
episodes above 0.1 V among those not ended at an end stop (the end stops are counted apart).

Writes ``<out>.json`` (every number) and ``<out>.png`` (chatter against the spring constant per
group, and the voltage on the lightest-load episode) when ``--out`` is given.

With ``--train`` it first trains the runs it compares, one job per (algorithm, seed) through
`pneumatic_gym.studies.jobs` (``--backend local|ray``, ``--jobs N``, ``--address``), each run in
``<out>.jobs/<algo>-<seed>/``, one group per algorithm; stopped part-way, the same command trains only
the runs without a result::

    pneumatic-gym rl-study --train --algos ppo,sac --seeds 0-4 --timesteps 100000 \
        --out results/rl_study --backend ray
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym.evaluation.runner import Trajectories, rollout, score
from pneumatic_gym.evaluation.scenarios import get_scenario
from pneumatic_gym.studies.jobs import add_backend_arguments, backend_options, parse_seeds, run_jobs
from pneumatic_gym.studies.registry import load_overrides, make_controller

LIGHT = 1000.0
"""Spring constants below this (N/m) count as light loads."""


def chatter(traj: Trajectories, settle: float) -> np.ndarray:
    """Per episode: mean ``|u[k+1] - u[k]|`` (V) over samples whose setpoint has held ``settle`` s.

    NaN for an episode with no such samples, and for one that ended at an end stop (its record is
    held from there on).
    """
    dt = float(traj.time[1] - traj.time[0])
    need = int(round(settle / dt))
    sp = traj.setpoint
    k = np.arange(sp.shape[1])
    changed = np.zeros(sp.shape, dtype=bool)
    changed[:, 1:] = sp[:, 1:] != sp[:, :-1]
    last_change = np.maximum.accumulate(np.where(changed, k, 0), axis=1)
    # the step from k - 1 to k counts when sample k - 1 has held `need` samples and k is the same hold
    settled = ((k - last_change)[:, :-1] >= need) & ~changed[:, 1:]
    du = np.abs(np.diff(traj.voltage, axis=1))
    count = settled.sum(axis=1)
    with np.errstate(invalid="ignore"):
        out = np.where(count > 0, (du * settled).sum(axis=1) / np.maximum(count, 1), np.nan)
    out[traj.terminated] = np.nan
    return out


def _median(values: np.ndarray) -> float | None:
    """Median of the finite values; None where there are none (every episode ended at a stop)."""
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else None


def _v(value: float | None) -> str:
    return "  n/a" if value is None else f"{value:.3f}"


def _pct(value: float | None) -> str:
    return "  n/a" if value is None else f"{100 * value:4.1f} %"


def _expand(pattern: str) -> list[Path]:
    runs = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "best_model.zip").is_file())
    if not runs:
        raise SystemExit(f"no run directory with a best_model.zip matches {pattern!r}")
    return runs


def _policies(groups: dict[str, list[Path]], action_repeat: int | None) -> dict[str, tuple[str, Any]]:
    """``{run name: (group, policy)}``, FuzzyPD (tuned) first."""
    from controllers.rl import load_agent

    out: dict[str, tuple[str, Any]] = {"fuzzy-pd": ("fuzzy-pd", None)}
    for group, runs in groups.items():
        for run in runs:
            agent = load_agent(run / "best_model.zip", action_repeat=action_repeat)
            out[f"{group}/{run.name}"] = (group, agent)
    return out


def _train(args: argparse.Namespace, backend: dict[str, Any], parser: argparse.ArgumentParser
           ) -> dict[str, list[Path]]:  # fmt: skip
    """Train every (algorithm, seed) as a job into ``<out>.jobs/``; the groups of run folders."""
    from controllers.rl import ALGOS
    from pneumatic_gym.studies.train_rl import seed_jobs

    algos = [a.strip().lower() for a in args.algos.split(",") if a.strip()]
    unknown = [a for a in algos if a not in ALGOS]
    if unknown or not algos:
        parser.error(f"--algos: unknown {unknown}; algorithms are {', '.join(ALGOS)}")
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        parser.error(str(exc))
    options = ["--threads", "1", "--verbose", "1"]
    for flag, value in (("--timesteps", args.timesteps), ("--eval-freq", args.eval_freq),
                        ("--eval-episodes", args.eval_episodes)):  # fmt: skip
        if value is not None:
            options += [flag, str(value)]
    jobs = []
    for algo in algos:
        hp = None if args.hyperparams is None else args.hyperparams / f"{algo}.yml"
        jobs += seed_jobs(algo, seeds, options, hp)
    folder = args.out.with_name(args.out.name + ".jobs")
    study = run_jobs(jobs, folder, name="rl_study --train", **backend).exit_on_failure()
    args.training_timings = study.timings
    return {algo: [study.files_dir(f"{algo}-{seed}") for seed in seeds] for algo in algos}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--group", action="append", default=[], metavar="NAME=GLOB",
                        help="a named group of train_rl run directories (a glob)")  # fmt: skip
    parser.add_argument("--scenarios", default="random-steps,monte-carlo")
    parser.add_argument("--settle", type=float, default=1.0, help="hold time before chatter counts (s)")
    parser.add_argument("--quick", action="store_true", help="the scenarios' short variants")
    parser.add_argument("--action-repeat", type=int, default=None,
                        help="deploy every agent deciding every N samples (default: each run's training "
                             "setting; the shipped SAC and TD3 are deployed with 1)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, help="write <out>.json and <out>.png")
    train = parser.add_argument_group("training the runs first (--train)")
    train.add_argument("--train", action="store_true",
                       help="train one run per (algorithm, seed) as a job list, then compare")  # fmt: skip
    train.add_argument("--algos", default="ppo,sac", help="--train: algorithms (default ppo,sac)")
    train.add_argument("--seeds", default="0-4", help="--train: seeds (default 0-4)")
    train.add_argument("--timesteps", type=int, default=None, help="--train: default each YAML's n_timesteps")
    train.add_argument("--hyperparams", type=Path, default=None, metavar="DIR",
                       help="--train: a folder of <algo>.yml (default: the package's)")  # fmt: skip
    train.add_argument("--eval-freq", type=int, default=None, help="--train: as train_rl's")
    train.add_argument("--eval-episodes", type=int, default=None, help="--train: as train_rl's")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    backend = backend_options(args, parser)
    if not args.group and not args.train:
        parser.error("give --group NAME=GLOB (existing runs) or --train")
    groups: dict[str, list[Path]] = {}
    if args.train:
        if args.out is None:
            parser.error("--train needs --out (the runs go to <out>.jobs/)")
        groups.update(_train(args, backend, parser))
    for spec in args.group:
        name, sep, pattern = spec.partition("=")
        if not sep or not name:
            raise SystemExit(f"--group must be NAME=GLOB, got {spec!r}")
        groups[name] = _expand(pattern)
    overrides = load_overrides("tuned")
    policies = _policies(groups, args.action_repeat)
    results: dict[str, Any] = {"settle_s": args.settle, "light_spring": LIGHT, "runs": {}}
    traces: dict[str, Any] = {}
    for name in args.scenarios.split(","):
        scenario = get_scenario(name, quick=args.quick)
        print(f"\n{name} ({len(scenario.seeds)} episodes)", flush=True)
        base = None
        for run, (group, policy) in policies.items():
            if policy is None:
                policy = make_controller("fuzzy-pd", dt=scenario.dt, overrides=overrides, tuned=False)
            traj = rollout(policy, scenario)
            iae = np.array([r["iae"] for r in score(traj, scenario)])
            med = float(np.median(iae))
            base = med if base is None else base
            ch = chatter(traj, args.settle)
            spring = traj.spring[:, -1]
            light = spring < LIGHT
            row = {"group": group, "iae_median_mm_s": 1e3 * med, "ratio_to_fuzzy_pd": med / base,
                   "chatter_V": _median(ch),
                   "chatter_light_V": _median(ch[light]),
                   "chatter_rest_V": _median(ch[~light]),
                   # share of the episodes with a chatter figure (not ended at a stop) above 0.1 V
                   "limit_cycle_fraction": float(np.mean(ch[np.isfinite(ch)] > 0.1)) if np.isfinite(ch).any()
                   else None,
                   "terminated": int(traj.terminated.sum()),
                   # what the shipping protocol picks by: the run's best IAE on its held eval seeds
                   "selection_eval_iae": getattr(policy, "meta", {}).get("best_eval_iae_median")}  # fmt: skip
            results["runs"].setdefault(run, {})[name] = row
            print(f"  {run:34s} IAE {row['iae_median_mm_s']:7.1f} mm s  "
                  f"ratio {row['ratio_to_fuzzy_pd']:5.2f}  chatter {_v(row['chatter_V'])} V "
                  f"(light {_v(row['chatter_light_V'])}, rest {_v(row['chatter_rest_V'])})  "
                  f"limit cycles {_pct(row['limit_cycle_fraction'])}, end stops {row['terminated']}",
                  flush=True)  # fmt: skip
            if name == "monte-carlo":
                traces[run] = (group, spring, ch, traj)
    summary: dict[str, Any] = {}
    for group in ["fuzzy-pd", *groups]:
        rows = [v for v in results["runs"].values() if next(iter(v.values()))["group"] == group]
        summary[group] = {
            scen: {key: _median(np.array([np.nan if r[scen][key] is None else r[scen][key] for r in rows]))
                   for key in ("iae_median_mm_s", "ratio_to_fuzzy_pd", "chatter_V", "chatter_light_V",
                               "limit_cycle_fraction")}  # fmt: skip
            for scen in args.scenarios.split(",")
        }
    results["group_medians"] = summary
    if getattr(args, "training_timings", None) is not None:  # backend-dependent: kept apart
        results["timings"] = {"training": args.training_timings}
    print("\nmedians over each group's runs:")
    for group, scens in summary.items():
        for scen, v in scens.items():
            print(f"  {group:16s} {scen:14s} IAE {v['iae_median_mm_s']:7.1f}  "
                  f"ratio {v['ratio_to_fuzzy_pd']:5.2f}  "
                  f"chatter {_v(v['chatter_V'])} V (light {_v(v['chatter_light_V'])})  "
                  f"limit cycles {_pct(v['limit_cycle_fraction'])}")  # fmt: skip
    if args.out is not None:
        from pneumatic_gym.evaluation.io import write_json_atomic

        write_json_atomic(args.out.with_suffix(".json"), results)
        if traces:
            _plot(traces, args.out.with_suffix(".png"))
        print(f"\nwrote {args.out.with_suffix('.json')}" + (" and .png" if traces else ""))
    return 0


def _plot(traces: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneumatic_gym.evaluation.io import write_atomic_path

    groups = list(dict.fromkeys(g for g, *_ in traces.values()))
    colours = dict(zip(groups, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7.5))
    edges = np.linspace(500.0, 3000.0, 11)
    centres = 0.5 * (edges[1:] + edges[:-1])

    def binned(spring: np.ndarray, ch: np.ndarray) -> np.ndarray:
        idx = np.clip(np.digitize(spring, edges) - 1, 0, len(centres) - 1)
        return np.array([np.nanmedian(ch[idx == b]) if np.any(idx == b) else np.nan
                         for b in range(len(centres))])  # fmt: skip

    for group in groups:  # thin: each run; thick: all of the group's episodes pooled
        runs = [(spring, ch) for g, spring, ch, _ in traces.values() if g == group]
        for spring, ch in runs:
            ax1.plot(centres, binned(spring, ch), color=colours[group], lw=0.8, alpha=0.45)
        pooled = binned(np.concatenate([r[0] for r in runs]), np.concatenate([r[1] for r in runs]))
        ax1.plot(centres, pooled, color=colours[group], lw=2.5, marker="o", ms=4,
                 label=f"{group} ({len(runs)} run{'s' if len(runs) > 1 else ''})")  # fmt: skip
    ax1.set_yscale("log")
    ax1.set_xlabel("spring constant at the end of the episode (N/m), 250 N/m bins")
    ax1.set_ylabel("median chatter (V per sample)")
    episodes = next(iter(traces.values()))[3].num_episodes
    ax1.set_title(f"monte-carlo, {episodes} episodes per run: mean |du| once the setpoint has held",
                  fontsize=10)  # fmt: skip
    ax1.legend(fontsize=8)
    first = next(iter(traces.values()))
    lightest = int(np.argmin(first[1]))
    shown = set()
    for run, (group, _, _, traj) in traces.items():
        if group in shown:
            continue
        shown.add(group)
        ax2.plot(traj.time, traj.voltage[lightest], lw=0.7, color=colours[group], label=f"{group} ({run})")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("valve voltage (V)")
    ax2.set_title(f"valve voltage, lightest-load episode (seed {first[3].seeds[lightest]}, "
                  f"k = {first[1][lightest]:.0f} N/m), first run of each group", fontsize=10)  # fmt: skip
    ax2.legend(fontsize=8)
    fig.tight_layout()
    write_atomic_path(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
