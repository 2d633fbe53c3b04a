"""The benchmark: every controller on every scenario, scored the same way.

Run from the repository root::

    pneumatic-gym score                    # everything (about 135 s of CPU time)
    pneumatic-gym score --quick            # the short suite (about 35 s of CPU time)
    pneumatic-gym score --quick --plant nonlinear   # the short suite on the nonlinear plant
    pneumatic-gym score --plant nonlinear --tuned-on linear   # the transfer of the linear tuning
    pneumatic-gym score --controllers anfc,afpdc --scenarios paper-load-change --out results/

Prints a leaderboard per scenario (mean ± std over seeds) and writes into ``--out`` (default
``results/``): ``results.json`` (``provenance`` and one record per controller x scenario x seed with
every metric, null where it does not apply), ``results.csv`` (the same records, windows flattened to
``window.metric`` columns) and PNG plots: ``trajectories_<scenario>.png`` (the first seed of every
controller overlaid) and ``metrics.png`` (IAE per scenario relative to the do-nothing policy).
Results files are rewritten after every scenario, each whole or not at all, so an interrupted run
keeps what finished (``"complete": false``).

Every controller is built before the first scenario runs: one that cannot be built (a bad ``--params``
value, a corrupt checkpoint) stops the run with the reason and exit status 2, as do an unknown id in a
``--params`` file and an ``--out`` that cannot be written. Only a learned agent (``ppo``, ``sac``,
``td3`` trained on the linear plant, ``ppo-nl``, ``sac-nl``, ``td3-nl`` on the nonlinear one; each runs
on the plant of ``--plant``) that was not asked for by name and whose checkpoint (or SB3) is missing is
skipped, as is ``mpc`` should ``osqp`` (a core dependency) be missing, with a line
on stdout saying so, recorded in ``results.json`` (``provenance.skipped_controllers``).

The hand-written controllers take the tuned set of the plant they run on (``--params tuned``,
``controllers/tuned_params.json``); ``--tuned-on PLANT`` takes another plant's set instead (the transfer
of a tuning: the linear-tuned parameters on the nonlinear plant). Every record carries ``tuned_on``: the
plant whose set gave that controller its parameters, or null where none did (no entry for it in the
set, ``--params defaults``, a flat ``--params`` file, the learned agents).

Your own cylinder (docs/calibration.md): ``--plant-params FILE`` runs every scenario on the plant of a
parameter file (`NonlinearParams.save`, `PlantParams.save` or a calibration result; a NonlinearParams file
implies ``--plant nonlinear``; `pneumatic_gym.studies.plant_file`), and gives the oracle and MPC that
plant's linear model. Every record carries ``plant_params_file`` and ``plant_params_sha256``, the provenance
the whole file (``plant_params_file``). The controllers take ``--params`` as ever: the package's tuned set
by default, or the set ``benchmarks.tune --plant-params FILE --out TUNED.json`` wrote for that cylinder with
``--params TUNED.json`` (such a file records the cylinder's hash, and is refused with another)::

    python -m benchmarks.score --quick --plant-params my_cylinder.json --params my_cylinder_tuned.json

Your own controller, beside the others in the same tables, plots and files (its records' ``controller``
is ``--policy-name``, default the file's stem or the callable's name)::

    pneumatic-gym score --policy path/to/model.zip [--policy-name mine] [--policy-algo ppo]
        [--policy-vecnormalize path/to/vecnormalize.pkl]        # an SB3 checkpoint (PPO, SAC, TD3, A2C, DDPG)
    pneumatic-gym score --policy my_module:MyController  # any object with predict(), or a
                                                                # callable returning one (one per scenario)

PyTorch inference runs on ``--threads`` threads (default 1: the agents' small batches are slower on
more, and a benchmark on a shared machine should not take every core).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pneumatic_gym import PlantParams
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
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.jobs import add_backend_arguments, backend_options
from pneumatic_gym.studies.plant_file import (
    PlantFile,
    add_plant_params_argument,
    check_tuned_for,
    plant_file_from_document,
    resolve_plant_params,
)
from pneumatic_gym.studies.registry import (
    CONTROLLER_IDS,
    FILE_BACKED,
    LEARNED,
    OPTIONAL_DEPENDENCY,
    available_controllers,
    load_overrides,
    make_controller,
    overrides_plant,
    policy_from_spec,
)
from pneumatic_gym.studies.registry import plant_params as plant_params_of

__all__ = ["BenchmarkError", "main", "parse_args", "run"]


class BenchmarkError(Exception):
    """A run that cannot do what was asked (a controller that cannot be built, an unwritable --out):
    `main` prints it and exits with status 2."""


def _names(text: str, valid: Sequence[str], what: str, parser: argparse.ArgumentParser) -> list[str]:
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        parser.error(f"--{what} needs at least one name; valid {what}: {', '.join(valid)}")
    unknown = [n for n in names if n not in valid]
    if unknown:
        parser.error(f"unknown {what} {', '.join(map(repr, unknown))}; valid {what}: {', '.join(valid)}")
    return list(dict.fromkeys(names))


def _seeds(text: str, parser: argparse.ArgumentParser) -> int | list[int]:
    """``N`` (the first N seeds of each scenario) or a list ``0,1,5`` / range ``0-9`` of seeds (>= 0, each
    once)."""
    try:
        if "," not in text and "-" not in text:
            n = int(text)
            if n < 1:
                raise ValueError
            return n
        seeds: list[int] = []
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                cut = part.index("-", 1)
                lo, hi = int(part[:cut]), int(part[cut + 1:])
                if lo > hi:
                    raise ValueError
                seeds += list(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        if not seeds:
            raise ValueError
    except ValueError:
        parser.error(f"--seeds must be a positive count N or a list like 0,1,2 or 0-9, got {text!r}")
    negative = [s for s in seeds if s < 0]
    if negative:
        parser.error(f"--seeds must be non-negative (Gymnasium seeds), got {negative[0]} in {text!r}")
    twice = sorted({s for s in seeds if seeds.count(s) > 1})
    if twice:
        parser.error(f"--seeds lists seed(s) {', '.join(map(str, twice))} more than once in {text!r}")
    return seeds


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (unknown names are an argparse error listing the valid ones)."""
    parser = argparse.ArgumentParser(
        prog=prog_name(), description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    parser.add_argument("--controllers", default=None,
                        help=f"comma-separated ids (default all): {', '.join(CONTROLLER_IDS)}")  # fmt: skip
    parser.add_argument("--scenarios", default=",".join(SCENARIO_NAMES),
                        help=f"comma-separated names (default all): {', '.join(SCENARIO_NAMES)}")  # fmt: skip
    parser.add_argument("--seeds", default=None,
                        help="N (first N seeds of each scenario) or a list 0,1,2 / range 0-9")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="the short suite (smoke runs, CI)")
    parser.add_argument("--plant", choices=PLANTS, default=None,
                        help="the plant: 'linear' (PneumaticPosition-v0, default) or 'nonlinear' "
                        "(PneumaticPositionNonlinear-v0); every record carries it")  # fmt: skip
    add_plant_params_argument(parser)
    parser.add_argument("--tuned-on", choices=PLANTS, default=None,
                        help="whose tuned set the controllers take (default: the --plant's own); "
                        "--plant nonlinear --tuned-on linear scores the transfer of the linear tuning")
    parser.add_argument("--horizon-scale", type=float, default=1.0,
                        help="multiply every scenario time by this factor (tests)")  # fmt: skip
    parser.add_argument("--out", default="results", help="output folder (default results/)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument(
        "--params",
        default="tuned",
        help="controller parameters: 'tuned' (default: the package's controllers/tuned_params.json, chosen "
        "by the fair tuning protocol), 'defaults' (constructor defaults), or a JSON file {id: {kw: value}}",
    )
    parser.add_argument("--policy", default=None, metavar="MODEL.zip|MODULE:CALLABLE",
                        help="also score your own policy: an SB3 checkpoint (zip or folder) or an object "
                             "with predict() (or a callable returning one) as module:name")  # fmt: skip
    parser.add_argument("--policy-name", default=None,
                        help="its id in the results (default: the file's stem or the callable's name)")
    parser.add_argument("--policy-algo", default=None,
                        help="the SB3 algorithm of --policy (ppo, sac, td3, a2c, ddpg; default: inferred)")
    parser.add_argument("--policy-vecnormalize", default=None, metavar="PATH",
                        help="VecNormalize statistics of --policy (default: a vecnormalize.pkl beside it)")
    parser.add_argument("--threads", type=int, default=1,
                        help="PyTorch threads for the learned agents' inference (default 1)")
    add_backend_arguments(parser, jobs_help="run the controller x scenario cells as jobs on N local "
                          "processes (default: one process, as ever); ray: docs/scaling.md")  # fmt: skip
    args = parser.parse_args(argv)
    resolve_plant_params(args, parser)
    args.named_controllers = args.controllers is not None  # asked for by name: must be built
    if args.controllers is None:
        args.controllers = ",".join(CONTROLLER_IDS)
    args.controllers = _names(args.controllers, CONTROLLER_IDS, "controllers", parser)
    if args.threads < 1:
        parser.error(f"--threads must be a positive integer, got {args.threads}")
    args.backend_options = backend_options(args, parser)
    if args.policy is None and (args.policy_name or args.policy_algo or args.policy_vecnormalize):
        parser.error("--policy-name, --policy-algo and --policy-vecnormalize need --policy")
    if args.policy_name is not None and args.policy_name in CONTROLLER_IDS:
        parser.error(f"--policy-name {args.policy_name!r} is a controller id already; choose another")
    if args.tuned_on is None:
        args.tuned_on = args.plant
    elif str(args.params) == "defaults":
        parser.error("--tuned-on chooses a tuned set; it has no meaning with --params defaults")
    elif str(args.params) != "tuned" and Path(args.params).is_file() and (
        overrides_plant(args.params, args.tuned_on) is None
    ):  # a flat file has one set for every plant: --tuned-on would be silently ignored
        parser.error(f"--tuned-on {args.tuned_on} chooses the {args.tuned_on!r} set of a file keyed by "
                     f"plant; --params {args.params} has none")  # fmt: skip
    try:
        check_tuned_for(args.params, args.plant_file)
    except ValueError as exc:
        parser.error(str(exc))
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


def check_out_dir(out: Path) -> None:
    """Create ``out`` and write a file into it now, so that a bad ``--out`` fails at start-up."""
    probe = out / f".write-test-{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        reason = f"{exc.__class__.__name__}: {exc}"
        raise BenchmarkError(f"--out {out}: cannot write results there ({reason})") from None


def _set_threads(n: int, needed: bool) -> None:
    """PyTorch inference on ``n`` threads (where torch is already needed: never import it for nothing)."""
    if not needed and "torch" not in sys.modules:
        return
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(n)


def _build_controllers(
    args: argparse.Namespace, overrides: dict[str, Any], skipped: dict[str, str], dt: float,
    params: PlantParams,
) -> tuple[list[str], dict[str, Any]]:
    """Check every controller builds (before any scenario runs); returns the ids and one policy of each.

    A learned agent whose checkpoint (or SB3) is missing, or a hand-written controller whose optional
    package is not installed (``mpc`` without ``osqp``), is skipped when not asked for by name
    (``skipped``); every other failure is a `BenchmarkError` naming the controller and the reason.
    """
    controllers, missing = available_controllers(args.controllers)
    for cid, reason in missing.items():
        if args.named_controllers or (cid not in LEARNED and cid not in OPTIONAL_DEPENDENCY):
            raise BenchmarkError(f"controller {cid!r} cannot be built: {reason}")
        skipped[cid] = reason
    if not overrides:  # the constructor defaults: the tuned-by-construction variants do not belong
        for cid in [c for c in controllers if c in FILE_BACKED]:
            controllers.remove(cid)
            skipped[cid] = "a tuned variant, left out of a run at the constructor defaults"
    built: dict[str, Any] = {}
    for cid in controllers:
        try:
            built[cid] = make_controller(cid, params=params, dt=dt, overrides=overrides, tuned=False)
        except Exception as exc:  # the reason goes to the user; the run stops before it starts
            reason = f"{exc.__class__.__name__}: {exc}"
            raise BenchmarkError(f"controller {cid!r} cannot be built: {reason}") from exc
    return controllers, built


def score_cell(controller_id: str, scenario: str, quick: bool, horizon_scale: float, seeds: Any,
               params: str, threads: int, policy: dict[str, Any] | None = None, plant: str = "linear",
               tuned_on: str | None = None, plant_params: dict[str, Any] | None = None
               ) -> dict[str, Any]:  # fmt: skip
    """One controller on one scenario (a job of ``--backend ray`` / ``--jobs N``): its records, and its
    first episode (for the trajectory plots). ``tuned_on``: whose tuned set (default ``plant``'s);
    ``plant_params``: the ``--plant-params`` file's content (`PlantFile.document`), None for the
    package's plant."""
    tuned_on = plant if tuned_on is None else tuned_on
    set_plant = None
    file = plant_file_from_document(plant_params)
    own_params = None if file is None else file.params
    extra = {} if file is None else file.record_fields()
    s = get_scenario(scenario, quick=quick, horizon_scale=horizon_scale)
    if seeds is not None:
        s = s.with_seeds(seeds)
    s = s.with_plant(plant, own_params)
    _set_threads(threads, needed=controller_id in LEARNED or policy is not None)
    if policy is not None:
        built = policy_from_spec(policy["spec"], name=policy["name"], algo=policy["algo"],
                                 vecnormalize=policy["vecnormalize"]).policy()  # fmt: skip
    else:
        overrides = load_overrides(params, plant=tuned_on)
        set_plant = overrides_plant(params, tuned_on) if controller_id in overrides else None
        built = make_controller(controller_id, params=plant_params_of(plant, own_params)[1], dt=s.dt,
                                overrides=overrides, tuned=False)  # fmt: skip
    traj = rollout(built, s)
    fields = ("position", "setpoint", "voltage", "spring", "terminated")
    first = {f: getattr(traj, f)[:1].tolist() for f in fields}
    return {"records": [{"controller": controller_id, "scenario": s.name, "tuned_on": set_plant, **rec,
                         **extra} for rec in score(traj, s)],
            "first_episode": {"time": traj.time.tolist(), "seed": traj.seeds[0], **first}}  # fmt: skip


Cells = tuple[list[dict[str, Any]], dict[str, dict[str, "Trajectories"]], dict[str, Any]]


def _run_cells(args: argparse.Namespace, controllers: list[str], own: Any) -> Cells:
    """The controller x scenario cells as a job list (``<out>/jobs/``, resumable; docs/scaling.md)."""
    import numpy as np

    from pneumatic_gym.studies.jobs import Job, JobsFailed, run_jobs

    spec = None if own is None else {"spec": own.spec, "name": own.name, "algo": args.policy_algo,
                                     "vecnormalize": args.policy_vecnormalize}  # fmt: skip
    common = {"quick": bool(args.quick), "horizon_scale": args.horizon_scale, "seeds": args.seeds,
              "params": str(args.params), "threads": args.threads, "plant": args.plant,
              "tuned_on": args.tuned_on}  # fmt: skip
    file = getattr(args, "plant_file", None)
    if file is not None:  # the content, not the path (read on this machine, not on the workers)
        common["plant_params"] = file.document()
    jobs = [Job(f"{name}--{cid}", score_cell,
                {"controller_id": cid, "scenario": name, **common,
                 "policy": spec if own is not None and cid == own.name else None})
            for name in args.scenarios for cid in controllers]  # fmt: skip
    study = run_jobs(jobs, Path(args.out) / "jobs", name="score", **args.backend_options)
    if study.failures:
        raise BenchmarkError(str(JobsFailed(study.failures)))
    records: list[dict[str, Any]] = []
    trajectories: dict[str, dict[str, Trajectories]] = {}
    for job, result in zip(jobs, study.results, strict=True):
        records += result["records"]
        ep = dict(result["first_episode"])
        seed = ep.pop("seed")
        ep = {k: np.asarray(v) for k, v in ep.items()}
        cell = Trajectories(time=ep["time"], position=ep["position"], setpoint=ep["setpoint"],
                            voltage=ep["voltage"], spring=ep["spring"], seeds=(seed,),
                            terminated=ep["terminated"].astype(bool))  # fmt: skip
        trajectories.setdefault(job.description["scenario"], {})[job.description["controller_id"]] = cell
    return records, trajectories, {"jobs": study.timings}


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the benchmark described by parsed arguments; returns ``{"records", "trajectories", ...}``.

    Raises
    ------
    BenchmarkError
        A controller (or ``--policy``) that cannot be built, an unknown id in a ``--params`` file, an
        ``--out`` that cannot be written: before the first scenario runs.
    """
    wall = time.perf_counter()
    out = Path(args.out)
    check_out_dir(out)
    try:
        overrides = load_overrides(args.params, plant=args.tuned_on)
    except (OSError, ValueError, KeyError) as exc:
        raise BenchmarkError(f"--params {args.params}: {exc}") from None
    set_plant = overrides_plant(args.params, args.tuned_on)  # the plant whose tuned set `overrides` is
    file: PlantFile | None = getattr(args, "plant_file", None)
    own_params = None if file is None else file.params
    extra = {} if file is None else file.record_fields()  # every record names the cylinder
    scenarios: list[Scenario] = []
    for name in args.scenarios:
        s = get_scenario(name, quick=args.quick, horizon_scale=args.horizon_scale)
        if args.seeds is not None:
            s = s.with_seeds(args.seeds)
        scenarios.append(s.with_plant(args.plant, own_params))
    skipped: dict[str, str] = {}
    _set_threads(args.threads, needed=any(c in LEARNED for c in args.controllers) or args.policy is not None)
    plant, params = plant_params_of(args.plant, own_params)  # the plant, and the model controllers are given
    controllers, built = _build_controllers(args, overrides, skipped, scenarios[0].dt, params)
    own: Any = None
    if args.policy is not None:
        try:
            own = policy_from_spec(args.policy, name=args.policy_name, algo=args.policy_algo,
                                   vecnormalize=args.policy_vecnormalize)  # fmt: skip
        except Exception as exc:
            raise BenchmarkError(f"--policy {args.policy}: {exc.__class__.__name__}: {exc}") from exc
        if own.name in controllers:
            raise BenchmarkError(f"--policy-name {own.name!r} is a controller id already; choose another")
        controllers.append(own.name)
        _set_threads(args.threads, needed=False)  # a user's policy may have imported torch just now
    trained_on = None if own is None or own.kind != "sb3" else getattr(own.policy(), "trained_on", None)
    if trained_on is not None and (trained_on["plant"], trained_on["plant_params_sha256"]) != (
        args.plant, None if file is None else file.sha256
    ):  # (a transfer may be what is asked: said, not refused)
        print(f"note: --policy {own.name} was trained on the {trained_on['plant']} plant "
              f"({trained_on['plant_params_file'] or 'the package parameters'}), scored on the {args.plant} "
              f"plant ({'the package parameters' if file is None else file.name})", flush=True)  # fmt: skip
    for cid, reason in skipped.items():
        print(f"note: skipping {cid}: {reason}", flush=True)
    prov = report.provenance(
        params=plant, dt=scenarios[0].dt, command_line=["python", "-m", "benchmarks.score", *sys.argv[1:]],
        extra={
            "plant": args.plant,
            # --plant-params: the cylinder's file name, content hash, class and every field (None: the
            # package's parameters of the plant)
            "plant_params_file": None if file is None else file.describe(),
            # whose tuned set the controllers took (--tuned-on; default the plant's own), None if none
            "controller_params_plant": set_plant,
            "quick": bool(args.quick),
            "horizon_scale": args.horizon_scale,
            "controllers": controllers,
            "skipped_controllers": skipped,
            "controller_overrides": overrides,
            "policy": None if own is None else {"name": own.name, "spec": own.spec, "kind": own.kind,
                                                # an SB3 checkpoint: the plant its meta.json names
                                                **({} if trained_on is None else {"trained_on": trained_on})},
            "torch_threads": args.threads,
            "scenarios": [describe_scenario(s) for s in scenarios],
        },
    )  # fmt: skip
    total = sum(s.num_steps * len(s.seeds) for s in scenarios) * len(controllers)
    progress = _Progress(total)
    records: list[dict[str, Any]] = []
    trajectories: dict[str, dict[str, Trajectories]] = {}
    timings: dict[str, dict[str, float]] = {}
    agents: dict[Path, Any] = {}  # learned agents by checkpoint file: each loaded once per run
    first = scenarios[0]
    if args.backend == "ray" or (args.jobs or 1) > 1:
        progress.close()
        records, trajectories, prov["timings_s"] = _run_cells(args, controllers, own)
        scenarios_done: list[Scenario] = []
    else:
        scenarios_done = scenarios
    try:
        for s in scenarios_done:
            trajectories[s.name] = {}
            timings[s.name] = {}
            for cid in controllers:
                progress.job(f"{cid} on {s.name}")
                key = _checkpoint_key(cid)
                if own is not None and cid == own.name:
                    policy = own.policy()
                elif s is first and cid in built:  # the policy built at start-up, fresh
                    policy = built.pop(cid)
                    if key is not None:
                        agents[key] = policy
                elif key in agents:
                    policy = agents[key]
                    reset_policy(policy)  # a new episode; rollout resets it again
                else:
                    policy = make_controller(cid, params=params, dt=s.dt, overrides=overrides, tuned=False)
                    if key is not None:
                        agents[key] = policy
                traj = rollout(policy, s, progress=progress.update)
                tuned_on = set_plant if cid in overrides else None
                for rec in score(traj, s):
                    records.append({"controller": cid, "scenario": s.name, "tuned_on": tuned_on, **rec,
                                    **extra})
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
    """Entry point of ``pneumatic-gym score``: 0 on success, 2 on a `BenchmarkError` (printed)."""
    args = parse_args(argv)
    try:
        run(args)
    except BenchmarkError as exc:
        print(f"{prog_name()}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
