"""The benchmark: every controller on every scenario, scored the same way.

Run from the repository root::

    pneumatic-gym score                    # everything (its wall time: the README)
    pneumatic-gym score --quick            # the short suite
    pneumatic-gym score --quick --plant nonlinear   # the short suite on the nonlinear plant
    pneumatic-gym score --plant nonlinear --tuned-on linear   # the transfer of the linear tuning
    pneumatic-gym score --controllers anfc,afpdc --scenarios paper-load-change --out results/

Prints a leaderboard per scenario (mean ± std over seeds, and each controller's median per-episode IAE
ratio to the best hand-written controller of the scenario, `controllers.registry.BASELINES` by median
IAE, with its 95 % BCa interval and P(better): `pneumatic_gym.evaluation.statistics`) and writes into
``--out`` (default ``results/``): ``results.json`` (``provenance``, with the seconds the statistics took
in ``statistics_s``, and one record per controller x scenario x seed with every metric, null where it
does not apply), ``results.csv`` (the same records, windows flattened to ``window.metric`` columns),
``statistics.json`` and ``leaderboard.csv`` (the paired comparisons, Holm-adjusted per scenario; no
timing in them: the same command writes the same bytes) and PNG plots: ``trajectories_<scenario>.png``
(the first seed of every controller overlaid; agents trained on the other plant drawn faint, their
limit cycles would hide the rest) and ``metrics.png`` (IAE per scenario relative to the
do-nothing policy).
Results files are rewritten after every scenario, each whole or not at all, so an interrupted run
keeps what finished (``"complete": false``).

The controller x scenario cells run as jobs on ``--jobs`` local processes, by default one per usable
CPU (the output says how many); ``--jobs 1`` runs them in this process, with the same records bit for
bit (every process computes on the BLAS thread count of the one that started the run). Each finished
cell is kept in ``<out>/jobs/``; ``--resume`` reuses the cells a stopped run left there (without it a run
starts afresh, so that a run after a code change never reuses cells of the old code). The progress bar
weighs each cell by its expected cost (``cell_costs.json`` beside this module: each default cell's
measured seconds, scaled by its steps and seeds for other runs); ``--progress-log FILE`` logs its
predictions of the time left, to compare with the time the run took.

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

The learned agents are scored at their shipped training seed (the default benchmark says so);
``--all-seeds`` also scores every other training seed of each (``controllers/checkpoints/<id>/seeds/
<seed>/``) as ``<id>@<seed>``, on the scenarios of `SEED_SCENARIOS` (the two 1000-episode Monte Carlo
runs, where the tables over training seeds and the RL goal are read; the one-episode paper runs would
add minutes of single-env inference and nothing to a spread over seeds): ``python -m benchmarks.score
--all-seeds`` is the run docs/results.md is built from.

PyTorch inference runs on ``--threads`` threads (default 1: the agents' small batches are slower on
more, and a benchmark on a shared machine should not take every core).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pneumatic_gym import PlantParams
from pneumatic_gym.evaluation import report
from pneumatic_gym.evaluation.protocol import reset_policy
from pneumatic_gym.evaluation.runner import Trajectories, prefix, rollout, score
from pneumatic_gym.evaluation.scenarios import (
    PLANTS,
    SCENARIO_NAMES,
    Scenario,
    describe_scenario,
    get_scenario,
    is_prefix_of,
)
from pneumatic_gym.evaluation.statistics import leaderboard_statistics
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.jobs import (
    CostProgress,
    add_backend_arguments,
    backend_options,
    blas_threads_now,
    report_progress,
    usable_cpus,
)
from pneumatic_gym.studies.plant_file import (
    PlantFile,
    add_plant_params_argument,
    check_tuned_for,
    plant_file_from_document,
    resolve_plant_params,
)
from pneumatic_gym.studies.registry import (
    BASELINES,
    CONTROLLER_IDS,
    FILE_BACKED,
    LEARNED,
    OPTIONAL_DEPENDENCY,
    available_controllers,
    load_overrides,
    make_controller,
    overrides_plant,
    policy_from_spec,
    seed_ids,
    shipped_seed,
    split_seed_id,
    trained_plant,
    training_seeds,
)
from pneumatic_gym.studies.registry import plant_params as plant_params_of

__all__ = ["BenchmarkError", "SEED_SCENARIOS", "main", "parse_args", "run"]

QUICK_AGENTS = ("trained on the {plant} plant: --quick scores the learned agents of the plant it runs "
                "(name it in --controllers to score it here)")
"""Why ``--quick`` without ``--controllers`` leaves an agent out: the quick suite is a smoke run of every
hand-written controller and every agent of the plant it runs; the other plant's agents (a transfer) are
scored by the full run."""

SEED_SCENARIOS: tuple[str, ...] = ("monte-carlo", "monte-carlo-heldout")
"""The scenarios ``--all-seeds`` scores the learned agents' other training seeds on."""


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
    parser.add_argument("--quick", action="store_true",
                        help="the short suite (smoke runs, CI): every scenario shortened, the learned "
                        "agents of the plant it runs (the other plant's only when named in "
                        "--controllers)")  # fmt: skip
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
    parser.add_argument("--all-seeds", action="store_true",
                        help="score every training seed of each learned agent (controllers/checkpoints/<id>/"
                        "seeds/<seed>/, as <id>@<seed>; <id> itself is the shipped seed); default: the "
                        "shipped seed only")  # fmt: skip
    parser.add_argument("--resamples", type=int, default=9999,
                        help="bootstrap resamples of the paired statistics (default 9999)")
    parser.add_argument("--threads", type=int, default=1,
                        help="PyTorch threads for the learned agents' inference (default 1)")
    add_backend_arguments(parser, jobs_help="run the controller x scenario cells as jobs on N local "
                          f"processes (default: the usable CPUs, {usable_cpus()} here; 1: in this "
                          "process); ray: docs/scaling.md")  # fmt: skip
    parser.add_argument("--resume", action="store_true",
                        help="reuse the cells a stopped run left in <out>/jobs/ (default: start afresh)")
    parser.add_argument("--progress-log", default=None, metavar="FILE",
                        help="log the progress bar's predicted time left (JSON lines), to check it")
    args = parser.parse_args(argv)
    resolve_plant_params(args, parser)
    args.named_controllers = args.controllers is not None  # asked for by name: must be built
    if args.controllers is None:
        args.controllers = ",".join(CONTROLLER_IDS)
    seeds = [i for c in LEARNED for i in seed_ids(c)]  # the other training seeds, by name (<id>@<seed>)
    args.controllers = _names(args.controllers, [*CONTROLLER_IDS, *seeds], "controllers", parser)
    if args.all_seeds:
        args.controllers = [x for c in args.controllers for x in (c, *(seed_ids(c) if c in LEARNED else ()))]
    args.left_out = {}  # --quick without --controllers: the agents of the plant it runs (QUICK_AGENTS)
    if args.quick and not args.named_controllers:
        args.left_out = {c: QUICK_AGENTS.format(plant=trained_plant(c)) for c in args.controllers
                         if trained_plant(c) not in (None, args.plant)}  # fmt: skip
        args.controllers = [c for c in args.controllers if c not in args.left_out]
    if args.resamples < 1:
        parser.error(f"--resamples must be a positive integer, got {args.resamples}")
    if args.threads < 1:
        parser.error(f"--threads must be a positive integer, got {args.threads}")
    args.backend_options = backend_options(args, parser)
    if args.jobs is None and args.backend == "local":
        args.jobs = args.backend_options["workers"] = usable_cpus()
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


PARTIAL_EVERY_S = 30.0
"""The partial ``results.json`` / ``results.csv`` (``complete: false``) are rewritten when a scenario is
complete, at most once in this many seconds: a rewrite of the default run's 38,000 records takes a few
seconds, and the last scenarios complete within seconds of each other, just before the final write.
Every finished cell is kept in ``<out>/jobs/`` either way (``--resume``)."""


class PartialResults:
    """Writes the partial results (`report.write_results` with ``complete=False``), at most once every
    ``every`` seconds: a call sooner after the last write is skipped (the final write follows)."""

    def __init__(self, out: Path, provenance: dict[str, Any], every: float = PARTIAL_EVERY_S,
                 clock: Any = time.monotonic) -> None:  # fmt: skip
        self.out, self.provenance, self.every, self.clock = out, provenance, float(every), clock
        self.last = -float("inf")
        self.writes = 0

    def __call__(self, records: list[dict[str, Any]]) -> None:
        now = self.clock()
        if now - self.last < self.every:
            return
        report.write_results(self.out, self.provenance, records, complete=False)
        self.last = self.clock()
        self.writes += 1


COST_TABLE = Path(__file__).resolve().parent / "cell_costs.json"
"""Each cell's measured seconds in the default run (`cell_costs`): the progress bar's weights."""


def cell_costs(scenarios: Sequence[Scenario], controllers: Sequence[str],
               table: Path | None = COST_TABLE) -> dict[tuple[str, str], float]:  # fmt: skip
    """The expected cost of every (scenario, controller) cell, in seconds of the run the table is from.

    A cell in the table costs its measured seconds times its steps x seeds over the measured cell's
    (the quick suite, ``--horizon-scale``, ``--seeds``); a controller the table lacks (``--policy``) costs
    what the learned agents cost on the scenario (their median), or the scenario's median cell; a
    scenario it lacks costs its steps x seeds at the table's median rate. Without a table every cell
    costs its steps x seeds (the bar then counts env steps).
    """
    import statistics

    data: dict[str, Any] = {}
    if table is not None and table.is_file():
        try:
            data = json.loads(table.read_text()).get("cells", {})
        except (OSError, ValueError):
            data = {}
    rates = [c["seconds"] / c["work"] for cells in data.values() for c in cells.values() if c.get("work")]
    median_rate = statistics.median(rates) if rates else 1.0
    out: dict[tuple[str, str], float] = {}
    for s in scenarios:
        work = float(s.num_steps * len(s.seeds))
        cells = data.get(s.name, {})
        # a scenario the table's run scored from a longer one's job (`prefix_cells`): that one's rates
        covers = [t for t in data if t != s.name and t in SCENARIO_NAMES and s.name in SCENARIO_NAMES
                  and is_prefix_of(get_scenario(s.name), get_scenario(t))]  # fmt: skip
        for cid in controllers:
            known = cells.get(cid)
            if known is None:
                known = next((data[t][cid] for t in covers if cid in data[t]), None)
            if known is None:
                like = [c for k, c in cells.items() if k in LEARNED] or list(cells.values())
                rate = statistics.median(c["seconds"] / c["work"] for c in like) if like else median_rate
            else:
                rate = known["seconds"] / known["work"]
            out[(s.name, cid)] = max(rate * work, 1e-3)
    return out


def cost_table(results: dict[str, Any]) -> dict[str, Any]:
    """A `COST_TABLE` document from a run's ``results.json`` (its cells' wall times, steps and seeds)."""
    prov = results["provenance"]
    seconds = prov["timings_s"].get("cells", prov["timings_s"])  # --jobs N, or the in-process run's
    work = {d["name"]: round(d["duration"] / d["dt"]) * len(d["seeds"]) for d in prov["scenarios"]}
    return {"what": "seconds each cell took in the run below (jobs' wall time, default run): the progress "
                    "bar's weights (pneumatic_gym.studies.score.cell_costs)",
            "command": _portable_command(prov.get("command_line") or []), "jobs": prov.get("jobs"),
            "cells": {name: {cid: {"seconds": t, "work": work[name]} for cid, t in cells.items()
                             if t is not None}  # None: scored from a longer scenario's job
                      for name, cells in seconds.items() if name in work}}  # fmt: skip


def _portable_command(command: Sequence[str]) -> list[str]:
    """A command line without this machine's paths: ``--out DIR``, ``--progress-log FILE``."""
    out = list(command)
    for flag, placeholder in (("--out", "DIR"), ("--progress-log", "FILE")):
        for i, word in enumerate(out[:-1]):
            if word == flag:
                out[i + 1] = placeholder
    return out


def _cell_key(scenario: str, controller: str) -> str:
    """A cell's job key (a file name): ``monte-carlo--ppo``; a training seed ``ppo@2`` as ``ppo=seed2``."""
    return f"{scenario}--{controller.replace('@', '=seed')}"


def _scored(scenario: str, controller_id: str) -> bool:
    """Whether a cell runs: a learned agent's other training seeds (``ppo@2``) only on `SEED_SCENARIOS`."""
    return split_seed_id(controller_id)[1] is None or scenario in SEED_SCENARIOS


def _checkpoint_key(controller_id: str) -> Path | None:
    """The model file of a learned agent (its cache key within a run); None for the others.

    None too where the checkpoint does not resolve: `make_controller` then fails with the reason.
    """
    setting, seed = split_seed_id(controller_id)
    if setting not in LEARNED:
        return None
    try:
        from controllers.rl import checkpoint_file

        return checkpoint_file(controller_id if seed is None else training_seeds(setting)[seed])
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
    params: PlantParams, load_learned: bool = True,
) -> tuple[list[str], dict[str, Any]]:
    """Check every controller builds (before any scenario runs); returns the ids and one policy of each.

    A learned agent whose checkpoint (or SB3) is missing, or a hand-written controller whose optional
    package is not installed (``mpc`` without ``osqp``), is skipped when not asked for by name
    (``skipped``); every other failure is a `BenchmarkError` naming the controller and the reason.
    ``load_learned=False`` (the jobs path: the workers load the agents) checks the learned agents'
    checkpoints without loading them (`controllers.rl.check_checkpoint`: no torch in this process);
    they are then not among the policies returned.
    """
    controllers, missing = available_controllers(args.controllers)
    for cid, reason in missing.items():
        optional = split_seed_id(cid)[0] in LEARNED or cid in OPTIONAL_DEPENDENCY
        if args.named_controllers or not optional:
            raise BenchmarkError(f"controller {cid!r} cannot be built: {reason}")
        skipped[cid] = reason
    if not overrides:  # the constructor defaults: the tuned-by-construction variants do not belong
        for cid in [c for c in controllers if c in FILE_BACKED]:
            controllers.remove(cid)
            skipped[cid] = "a tuned variant, left out of a run at the constructor defaults"
    built: dict[str, Any] = {}
    for cid in controllers:
        try:
            if not load_learned and split_seed_id(cid)[0] in LEARNED:
                from controllers.rl import check_checkpoint

                check_checkpoint(_checkpoint_key(cid) or cid)  # (unresolved: the id names what is missing)
                continue
            built[cid] = make_controller(cid, params=params, dt=dt, overrides=overrides, tuned=False)
        except Exception as exc:  # the reason goes to the user; the run stops before it starts
            reason = f"{exc.__class__.__name__}: {exc}"
            raise BenchmarkError(f"controller {cid!r} cannot be built: {reason}") from exc
    return controllers, built


def _training_seeds_info(controllers: Sequence[str], all_seeds: bool) -> dict[str, Any]:
    """Per learned setting in the run: its shipped seed, the training seeds shipped and those scored."""
    out: dict[str, Any] = {}
    for cid in controllers:
        setting, seed = split_seed_id(cid)
        if setting not in LEARNED:
            continue
        info = out.setdefault(setting, {"shipped": shipped_seed(setting),
                                        "available": sorted({*training_seeds(setting), shipped_seed(setting)}
                                                            - {None}),
                                        "scored": {}})  # fmt: skip
        info["scored"][cid] = info["shipped"] if seed is None else seed
    return out


def score_cell(controller_id: str, scenario: str, quick: bool, horizon_scale: float, seeds: Any,
               params: str, threads: int, policy: dict[str, Any] | None = None, plant: str = "linear",
               tuned_on: str | None = None, plant_params: dict[str, Any] | None = None,
               also: Sequence[str] = ()) -> dict[str, Any]:  # fmt: skip
    """One controller on one scenario (a job of ``--backend ray`` / ``--jobs N``): its records, and its
    first episode (for the trajectory plots). ``tuned_on``: whose tuned set (default ``plant``'s);
    ``plant_params``: the ``--plant-params`` file's content (`PlantFile.document`), None for the
    package's plant. ``also``: scenarios whose episodes are the first samples of this one's
    (`is_prefix_of`: ``paper-static`` of ``paper-load-change``), scored from its trajectories
    (`runner.prefix`; run on their own where an episode hit an end stop), under ``"also"``: ``{name:
    {"records", "first_episode"}}``."""
    tuned_on = plant if tuned_on is None else tuned_on
    set_plant = None
    file = plant_file_from_document(plant_params)
    own_params = None if file is None else file.params
    extra = {} if file is None else file.record_fields()

    def scenario_of(name: str) -> Scenario:
        one = get_scenario(name, quick=quick, horizon_scale=horizon_scale)
        return (one if seeds is None else one.with_seeds(seeds)).with_plant(plant, own_params)

    s = scenario_of(scenario)
    _set_threads(threads, needed=split_seed_id(controller_id)[0] in LEARNED or policy is not None)
    if policy is None:
        overrides = load_overrides(params, plant=tuned_on)
        set_plant = overrides_plant(params, tuned_on) if controller_id in overrides else None

    def build() -> Any:
        """The cell's policy as the single-process run has it: a fresh one, a learned agent loaded once
        per process (a new episode)."""
        if policy is not None:
            return policy_from_spec(policy["spec"], name=policy["name"], algo=policy["algo"],
                                    vecnormalize=policy["vecnormalize"]).policy()  # fmt: skip
        key = _checkpoint_key(controller_id)
        if key is not None:
            stat = key.stat()
            key = (key, stat.st_mtime_ns, stat.st_size)  # a checkpoint rewritten since is loaded again
        agent = _AGENTS.get(key) if key is not None else None
        if agent is not None:
            reset_policy(agent)  # a learned agent of an earlier cell of this process: a new episode
            return agent
        made = make_controller(controller_id, params=plant_params_of(plant, own_params)[1], dt=s.dt,
                               overrides=overrides, tuned=False)  # fmt: skip
        if key is not None:
            _AGENTS[key] = made
        return made

    built = build()
    work = s.num_steps * len(s.seeds)
    done = [0]

    def progress(n: int) -> None:
        done[0] += n
        report_progress(done[0] / work)

    traj = rollout(built, s, progress=progress)

    def result(one: Scenario, run: Trajectories) -> dict[str, Any]:
        fields = ("position", "setpoint", "voltage", "spring", "terminated")
        first = {f: getattr(run, f)[:1].tolist() for f in fields}
        return {"records": [{"controller": controller_id, "scenario": one.name, "tuned_on": set_plant, **rec,
                             **extra} for rec in score(run, one)],
                "first_episode": {"time": run.time.tolist(), "seed": run.seeds[0], **first}}  # fmt: skip

    out = result(s, traj)
    if also:
        out["also"] = {}
        for name in also:
            short = scenario_of(name)
            if not is_prefix_of(short, s):
                raise ValueError(f"{name} is not a prefix of {s.name}: it cannot be scored from its run")
            cut = prefix(traj, short)  # None: an episode hit an end stop, so the short one runs itself
            out["also"][name] = result(short, rollout(build(), short) if cut is None else cut)
    return out


_AGENTS: dict[tuple[Path, int, int], Any] = {}
"""Learned agents by checkpoint file, loaded once per process (a pool worker scores many cells)."""

Cells = tuple[list[dict[str, Any]], dict[str, dict[str, "Trajectories"]], dict[str, Any]]


def _run_cells(args: argparse.Namespace, controllers: list[str], own: Any, scenarios: list[Scenario],
               costs: dict[tuple[str, str], float], write_partial: Any) -> Cells:  # fmt: skip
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
    covered = prefix_cells(scenarios)  # {scenario: the longer one whose job scores it too}
    jobs = []
    for name, cid, also in job_cells(scenarios, controllers):
        job_args = {"controller_id": cid, "scenario": name, **common,
                    "policy": spec if own is not None and cid == own.name else None}  # fmt: skip
        if also:  # (only then: a cell's arguments, and so its resumable job file, are as before)
            job_args["also"] = also
        jobs.append(Job(_cell_key("+".join([name, *also]), cid), score_cell, job_args,
                        cost=costs[(name, cid)]))  # fmt: skip
    folder = Path(args.out) / "jobs"
    processes = min(args.jobs or 1, len(jobs))  # run_jobs's pool: no more workers than jobs; one runs here
    where = ("on Ray" if args.backend == "ray" else f"as jobs on {processes} local processes"
             if processes > 1 else "as jobs in this process")  # fmt: skip
    merged = f"{len(jobs)} jobs: {', '.join(f'{k} scored from {v}' for k, v in covered.items())}; "
    print(f"{_running(scenarios, controllers)} {where} (--jobs; {merged if covered else ''}results in "
          f"{folder})", flush=True)  # fmt: skip
    if not args.resume:  # a fresh run: no cell of an earlier run (perhaps of other code) is reused
        for job in jobs:
            (folder / f"{job.key}.json").unlink(missing_ok=True)
    finished: dict[str, list[dict[str, Any]]] = {}  # by cell key (scenario, controller)
    per_scenario = {name: {_cell_key(name, cid) for cid in controllers if _scored(name, cid)}
                    for name in args.scenarios}  # fmt: skip

    def cells_of(job: Job, result: Any) -> dict[str, Any]:
        """A job's result per scenario it scored: {scenario: {"records", "first_episode"}}."""
        return {job.description["scenario"]: result, **result.get("also", {})}

    def on_result(job: Job, result: Any) -> None:  # rewrite the results when a scenario is complete
        names = cells_of(job, result)
        for name, cell in names.items():
            finished[_cell_key(name, job.description["controller_id"])] = cell["records"]
        if any(per_scenario[name] <= finished.keys() for name in names):
            write_partial([r for name in args.scenarios if per_scenario[name] <= finished.keys()
                           for cid in controllers if _cell_key(name, cid) in finished
                           for r in finished[_cell_key(name, cid)]])  # fmt: skip

    study = run_jobs(jobs, folder, name="score", blas_threads=blas_threads_now(), on_result=on_result,
                     progress_log=args.progress_log, **args.backend_options)  # fmt: skip
    if study.failures:
        raise BenchmarkError(str(JobsFailed(study.failures)))
    by_cell: dict[tuple[str, str], Any] = {}
    for job, result in zip(jobs, study.results, strict=True):
        for name, cell in cells_of(job, result).items():
            by_cell[(name, job.description["controller_id"])] = cell
    records: list[dict[str, Any]] = []
    trajectories: dict[str, dict[str, Trajectories]] = {}
    for name in args.scenarios:  # the order of the single-process run: scenario by scenario
        for cid in controllers:
            if (name, cid) not in by_cell:
                continue
            records += by_cell[(name, cid)]["records"]
            ep = dict(by_cell[(name, cid)]["first_episode"])
            seed = ep.pop("seed")
            ep = {k: np.asarray(v) for k, v in ep.items()}
            trajectories.setdefault(name, {})[cid] = Trajectories(
                time=ep["time"], position=ep["position"], setpoint=ep["setpoint"], voltage=ep["voltage"],
                spring=ep["spring"], seeds=(seed,), terminated=ep["terminated"].astype(bool))  # fmt: skip
    per_job = study.timings.get("per_job", {})
    job_of = {(job.description["scenario"], job.description["controller_id"]): job.key for job in jobs}
    # a cell scored from a longer scenario's job (`prefix_cells`) has no time of its own: None
    cells = {s.name: {cid: per_job.get(job_of.get((s.name, cid), ""), {}).get("wall_s")
                      for cid in controllers} for s in scenarios}  # fmt: skip
    return records, trajectories, {"cells": cells, "jobs": study.timings, "scored_from": covered}


def _running(scenarios: Sequence[Scenario], controllers: Sequence[str]) -> str:
    """The start of the run's first line: ``running N cells (C controllers x S scenarios)``."""
    cells = sum(_scored(s.name, cid) for s in scenarios for cid in controllers)
    return f"running {cells} cells ({len(controllers)} controllers x {len(scenarios)} scenarios)"


def prefix_cells(scenarios: Sequence[Scenario]) -> dict[str, str]:
    """``{short: long}`` for each scenario of a run whose episodes are the first samples of another's
    (`is_prefix_of`; ``paper-static`` of ``paper-load-change``): the longer one's job scores both."""
    out: dict[str, str] = {}
    for short in scenarios:
        longer = [long for long in scenarios if long is not short and is_prefix_of(short, long)]
        if longer:  # the longest: itself no other's prefix (the relation is transitive)
            out[short.name] = max(longer, key=lambda s: s.duration).name
    return out


def job_cells(scenarios: Sequence[Scenario], controllers: Sequence[str]) -> list[tuple[str, str, list[str]]]:
    """The jobs of a run on the jobs path: ``(scenario, controller, also)`` per job, in run order.

    A cell of a scenario that is a prefix of a longer one (`prefix_cells`) is scored by that one's job
    (its ``also``) where the controller runs the longer scenario too; otherwise (a training-seed id
    such as ``ppo@2`` runs only `SEED_SCENARIOS`) it is a job of its own.
    """
    covered = prefix_cells(scenarios)
    out = []
    for s in scenarios:
        for cid in controllers:
            if not _scored(s.name, cid) or (s.name in covered and _scored(covered[s.name], cid)):
                continue
            also = [short for short, long in covered.items() if long == s.name and _scored(short, cid)]
            out.append((s.name, cid, also))
    return out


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
    _AGENTS.clear()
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
    skipped: dict[str, str] = dict(getattr(args, "left_out", {}))
    as_jobs = args.backend == "ray" or (args.jobs or 1) > 1  # the cells run in workers, not here
    learned = any(split_seed_id(c)[0] in LEARNED for c in args.controllers) or args.policy is not None
    _set_threads(args.threads, needed=learned and not as_jobs)
    plant, params = plant_params_of(args.plant, own_params)  # the plant, and the model controllers are given
    controllers, built = _build_controllers(args, overrides, skipped, scenarios[0].dt, params,
                                            load_learned=not as_jobs)  # fmt: skip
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
    left_out = getattr(args, "left_out", {})
    for cid, reason in skipped.items():
        if cid not in left_out:
            print(f"note: skipping {cid}: {reason}", flush=True)
    for other in sorted({str(trained_plant(c)) for c in left_out}):
        ids = [c for c in left_out if trained_plant(c) == other and available_controllers([c])[0]]
        if ids:
            print(f"note: --quick leaves out the agents trained on the {other} plant ({', '.join(ids)}): "
                  "name them in --controllers to score them here", flush=True)  # fmt: skip
    seeds_info = _training_seeds_info(controllers, args.all_seeds)
    if seeds_info and not args.all_seeds:
        print("note: each learned agent is scored at its shipped training seed only ("
              + ", ".join(f"{c}: seed {v['shipped']} (one of {len(v['available'])} seeds)"
                          for c, v in seeds_info.items())
              + "); --all-seeds scores every training seed", flush=True)  # fmt: skip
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
            "all_seeds": bool(args.all_seeds),
            "training_seeds": seeds_info,
            "jobs": args.jobs if args.backend == "local" else None,
            "scenarios": [describe_scenario(s) for s in scenarios],
        },
    )  # fmt: skip
    costs = cell_costs(scenarios, controllers)
    records: list[dict[str, Any]] = []
    trajectories: dict[str, dict[str, Trajectories]] = {}
    timings: dict[str, dict[str, float]] = {}
    agents: dict[Path, Any] = {}  # learned agents by checkpoint file: each loaded once per run
    first = scenarios[0]
    partial = PartialResults(out, prov)  # the partial results.json / .csv, on both paths below
    if as_jobs:  # (it says how it runs them)
        records, trajectories, prov["timings_s"] = _run_cells(args, controllers, own, scenarios, costs,
                                                              partial)  # fmt: skip
        scenarios_done: list[Scenario] = []
    else:
        print(f"{_running(scenarios, controllers)} in this process (--jobs 1)", flush=True)
        scenarios_done = scenarios
    progress = CostProgress({_cell_key(*k): v for k, v in costs.items() if _scored(*k)},
                            enabled=bool(scenarios_done),
                            progress_log=Path(args.progress_log) if args.progress_log and scenarios_done
                            else None, unit="cells")  # fmt: skip
    try:
        for s in scenarios_done:
            trajectories[s.name] = {}
            timings[s.name] = {}
            for cid in controllers:
                if not _scored(s.name, cid):
                    continue  # another training seed: scored on the Monte Carlo scenarios
                cell = _cell_key(s.name, cid)
                progress.label = f": {cid} on {s.name}"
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
                work, done = s.num_steps * len(s.seeds), [0]

                def step(n: int, cell: str = cell, work: int = work, done: list[int] = done) -> None:
                    done[0] += n
                    progress.partial(cell, done[0] / work)

                traj = rollout(policy, s, progress=step)
                tuned_on = set_plant if cid in overrides else None
                for rec in score(traj, s):
                    records.append({"controller": cid, "scenario": s.name, "tuned_on": tuned_on, **rec,
                                    **extra})
                trajectories[s.name][cid] = traj
                timings[s.name][cid] = round(traj.wall_time, 4)
                progress.finish(cell, None if progress.bar is not None else
                                f"{cid} on {s.name}: {traj.wall_time:.2f} s")  # fmt: skip
            prov["timings_s"] = timings
            partial(records)
    finally:
        progress.close()
    tic = time.perf_counter()
    stats_doc = leaderboard_statistics(records, [s.name for s in scenarios], BASELINES,
                                       n_resamples=args.resamples)  # fmt: skip
    prov["statistics_s"] = round(time.perf_counter() - tic, 2)
    report.write_statistics(out, stats_doc)
    prov["wall_time_s"] = round(time.perf_counter() - wall, 2)
    report.write_results(out, prov, records, complete=True)

    for s in scenarios:
        print()
        print(report.format_leaderboard(records, s.name, ratios=stats_doc["scenarios"].get(s.name)))
        if s.windows:
            print()
            print(report.format_window_table(records, s))
    plots: list[Path] = []
    if not args.no_plots:
        try:
            for s in scenarios:
                if trajectories.get(s.name):  # the agents of the other plant (a transfer) drawn faint
                    faint = {c: f"trained on the {trained_plant(c)} plant" for c in trajectories[s.name]
                             if trained_plant(c) not in (None, s.plant)}  # fmt: skip
                    plots.append(report.plot_trajectories(out / f"trajectories_{s.name}.png",
                                                          trajectories[s.name], s, faint=faint))  # fmt: skip
            plots.append(
                report.plot_metric_comparison(out / "metrics.png", records, [s.name for s in scenarios])
            )
        except ImportError as exc:
            print(f"note: no plots: {exc}", file=sys.stderr)
    elapsed = time.perf_counter() - wall
    n_comp = sum(len(t["comparisons"]) for t in stats_doc["scenarios"].values())
    print(f"\npaired statistics: {n_comp} comparisons ({stats_doc['method']}, {args.resamples} resamples, "
          f"Holm over each scenario) in {prov['statistics_s']:.2f} s")  # fmt: skip
    print(f"wrote {out / 'results.json'}, {out / 'results.csv'}, {out / 'statistics.json'}, "
          f"{out / 'leaderboard.csv'} and {len(plots)} plot(s) in {elapsed:.1f} s")  # fmt: skip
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
