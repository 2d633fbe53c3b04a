"""The RL goal and the sim-to-sim transfer table, from the benchmark's per-episode records.

    pneumatic-gym score --plant linear --out results/linear
    pneumatic-gym score --plant nonlinear --out results/nonlinear
    pneumatic-gym goal results/linear/results.json results/nonlinear/results.json \
        --out results/rl_goal.json

**The goal**: on the 1000-episode Monte Carlo over training loads
(``monte-carlo``) and over held-out loads (``monte-carlo-heldout``), per episode seed ``i`` the ratio
``IAE_agent(i) / min_c IAE_c(i)`` over the six hand-written controllers `HAND_WRITTEN_BASELINES`
(not ``oracle``, ``mpc`` or ``zero``); the goal is met on a plant when the median of the ratios over the
seeds is at most `GOAL` (0.9) on both scenarios. `per_seed_ratios` computes the ratios and
`goal_rows` the medians, per (plant, scenario, agent); the baselines must all be in the records on
every seed the agent was scored on (a missing one would flatter the agent), else a ``ValueError``
names what is missing.

The second reading of the goal (the median over an agent's *training* seeds of its median IAE over
the scenario's episodes, divided by the best hand-written median) needs one scored agent per training
seed: give them in the records as controllers ``<id>@<seed>`` (``pneumatic-gym score --policy
RUN/best_model.zip --policy-name ppo-nl@3 ...``); `seed_medians_rows` groups them by the part before
``@``.

**The transfer table** (`transfer_rows`): per agent and scenario, its median IAE on each plant, the
ratio nonlinear / linear, and on each plant its ratio to the best hand-written median IAE there.

**Selecting agents on tuning seeds** (`candidate_records`, ``--candidates``): the same goal number for
training runs on seeds disjoint from the scored ones (the scored Monte Carlo uses seeds 0-999; the
default tuning seeds are `TUNING_SEEDS`, 1000000-1000199), against the baselines scored on the same
seeds by ``pneumatic_gym.studies.score --seeds``::

    pneumatic-gym score --plant nonlinear --scenarios monte-carlo,monte-carlo-heldout \
        --seeds 1000000-1000199 --controllers anfc,anfc-leaky,anfc-pretrained,afpdc,fuzzy-pd,pid \
        --no-plots --out runs/nl/tune_nl_base
    pneumatic-gym goal runs/nl/tune_nl_base/results.json --plant nonlinear \
        --candidates 'runs/nl/goal/*'

Both read `results.json` files of `pneumatic_gym.studies.score` (their ``records``: one per controller,
scenario
and episode, with ``plant``, ``seed`` and ``iae``); each file may hold one plant, and a (plant,
scenario, controller, seed) found twice is an error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers.registry import BASELINES, shipped_seed
from pneumatic_gym.evaluation.statistics import seed_summary
from pneumatic_gym.studies import prog_name

HAND_WRITTEN_BASELINES: tuple[str, ...] = BASELINES
"""The hand-written controllers the goal compares with (`controllers.registry.BASELINES`): not ``oracle``,
``mpc`` or ``zero``."""

GOAL_SCENARIOS: tuple[str, ...] = ("monte-carlo", "monte-carlo-heldout")
"""The scenarios of the goal: 1000 episodes each, training loads and held-out loads."""

GOAL = 0.9
"""The goal: median per-seed ratio at most this, on both scenarios."""

AGENTS: tuple[str, ...] = ("ppo", "sac", "td3", "ppo-nl", "sac-nl", "td3-nl", "ppo-res", "ppo-res-nl",
                           "recurrent-ppo-res", "recurrent-ppo-res-nl", "ppo-spring-res",
                           "ppo-spring-res-nl")  # fmt: skip
"""The shipped agents, linear-trained then nonlinear-trained (`controllers.registry.LEARNED`)."""

PLANTS: tuple[str, ...] = ("linear", "nonlinear")

TUNING_SEEDS: tuple[int, ...] = tuple(range(1_000_000, 1_000_200))
"""Episode seeds for choosing among agents (disjoint from the scored 0-999; the train_rl evaluation's
random-step episodes use the first 16 of these numbers with another scenario)."""


def candidate_records(runs: Sequence[Path], plant: str, seeds: Sequence[int] = TUNING_SEEDS,
                      model: str = "best_model.zip", names: Sequence[str] | None = None,
                      ) -> list[dict[str, Any]]:  # fmt: skip
    """Benchmark records of training runs (their ``model``, loaded with `load_agent`) on the goal's
    scenarios over ``seeds``; each run's records are named ``<run folder>/<model stem>``, or ``names``
    (one per run)."""
    from controllers.rl import load_agent
    from pneumatic_gym.evaluation.runner import rollout, score
    from pneumatic_gym.evaluation.scenarios import get_scenario

    out: list[dict[str, Any]] = []
    if names is not None and len(names) != len(runs):
        raise ValueError(f"{len(names)} names for {len(runs)} runs")
    for k, run in enumerate(runs):
        agent = load_agent(Path(run) / model)
        label = f"{Path(run).name}/{Path(model).stem}" if names is None else names[k]
        for name in GOAL_SCENARIOS:
            scenario = get_scenario(name).with_seeds(list(seeds)).with_plant(plant)
            for rec in score(rollout(agent, scenario), scenario):
                out.append({"controller": label, "scenario": name,
                            "iae": rec["iae"], "seed": rec["seed"], "plant": rec["plant"]})  # fmt: skip
    return out


def index_iae(records: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str, str], dict[int, float]]:
    """``{(plant, scenario, controller): {seed: iae}}`` from benchmark records (a duplicate is an error)."""
    out: dict[tuple[str, str, str], dict[int, float]] = {}
    for rec in records:
        try:
            key = (str(rec["plant"]), str(rec["scenario"]), str(rec["controller"]))
            seed, value = int(rec["seed"]), rec["iae"]
        except KeyError as exc:
            raise ValueError(f"a record without {exc.args[0]!r}: {dict(rec)}") from None
        cell = out.setdefault(key, {})
        if seed in cell:
            raise ValueError(f"two records for plant {key[0]!r}, scenario {key[1]!r}, {key[2]!r}, "
                             f"seed {seed} (give each plant's run once; a --tuned-on run is not an input "
                             "of the goal)")  # fmt: skip
        cell[seed] = float("nan") if value is None else float(value)
    return out


def per_seed_ratios(
    table: Mapping[tuple[str, str, str], Mapping[int, float]],
    plant: str,
    scenario: str,
    agent: str,
    baselines: Sequence[str] = HAND_WRITTEN_BASELINES,
) -> dict[int, float]:
    """``{seed: IAE_agent / min over baselines of IAE}`` on every seed the agent was scored on."""
    mine = table.get((plant, scenario, agent))
    if not mine:
        raise ValueError(f"no records of {agent!r} on scenario {scenario!r}, plant {plant!r}")
    missing = [b for b in baselines if not set(mine) <= set(table.get((plant, scenario, b), {}))]
    if missing:
        raise ValueError(
            f"the baselines {missing} lack records on some of {agent!r}'s seeds of {scenario!r} "
            f"(plant {plant!r}): the goal needs every hand-written controller on every seed"
        )
    out = {}
    for seed, value in sorted(mine.items()):
        best = min(table[(plant, scenario, b)][seed] for b in baselines)
        out[seed] = value / best
    return out


def goal_rows(records: Iterable[Mapping[str, Any]], agents: Sequence[str] | None = None,
              baselines: Sequence[str] = HAND_WRITTEN_BASELINES) -> list[dict[str, Any]]:  # fmt: skip
    """Per (plant, agent, scenario of `GOAL_SCENARIOS`) found in the records: the goal's numbers.

    Each row: ``plant``, ``agent``, ``scenario``, ``episodes``, ``median_ratio`` (the goal's number),
    ``ratio_of_medians`` (agent's median IAE / the best baseline's median IAE), ``best_baseline`` (by
    median IAE), ``met`` (``median_ratio <= GOAL``). Agents default to every controller in the
    records that is not a baseline, ``oracle``, ``mpc`` or ``zero``.
    """
    table = index_iae(records)
    rows = []
    present = sorted({(p, c) for (p, s, c) in table if s in GOAL_SCENARIOS})
    for plant in PLANTS:
        names = [c for (p, c) in present if p == plant]
        chosen = [a for a in (agents if agents is not None else _agents_of(names)) if a in names]
        for agent in chosen:
            for scenario in GOAL_SCENARIOS:
                if (plant, scenario, agent) not in table:
                    continue
                ratios = per_seed_ratios(table, plant, scenario, agent, baselines)
                medians = {b: float(np.median(list(table[(plant, scenario, b)].values()))) for b in baselines}
                best = min(medians, key=medians.get)  # type: ignore[arg-type]
                mine = float(np.median(list(table[(plant, scenario, agent)].values())))
                median_ratio = float(np.median(list(ratios.values())))
                rows.append({"plant": plant, "agent": agent, "scenario": scenario, "episodes": len(ratios),
                             "median_ratio": median_ratio, "ratio_of_medians": mine / medians[best],
                             "agent_median_iae": mine, "best_baseline": best,
                             "best_baseline_median_iae": medians[best],
                             "met": bool(median_ratio <= GOAL)})  # fmt: skip
    return rows


def _agents_of(names: Iterable[str]) -> list[str]:
    skip = set(HAND_WRITTEN_BASELINES) | {"oracle", "mpc", "zero"}
    known = [a for a in AGENTS if a in names]
    return known + sorted(n for n in names if n not in skip and n not in known)


def goal_verdict(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per plant: the agents that meet the goal on both scenarios (``met_by``), and the best agent's
    worse scenario ratio (``best``: ``{"agent", "worst_median_ratio"}``), from `goal_rows`."""
    out: dict[str, dict[str, Any]] = {}
    for plant in PLANTS:
        per_agent: dict[str, list[Mapping[str, Any]]] = {}
        for r in rows:
            if r["plant"] == plant:
                per_agent.setdefault(r["agent"], []).append(r)
        full = {a: rs for a, rs in per_agent.items() if {r["scenario"] for r in rs} == set(GOAL_SCENARIOS)}
        if not full:
            continue
        worst = {a: max(r["median_ratio"] for r in rs) for a, rs in full.items()}
        best = min(worst, key=worst.get)  # type: ignore[arg-type]
        out[plant] = {"met_by": sorted(a for a, w in worst.items() if w <= GOAL),
                      "best": {"agent": best, "worst_median_ratio": worst[best]}}  # fmt: skip
    return out


def seed_medians_rows(records: Iterable[Mapping[str, Any]],
                      baselines: Sequence[str] = HAND_WRITTEN_BASELINES) -> list[dict[str, Any]]:  # fmt: skip
    """The second reading: controllers ``<group>@<seed>`` grouped; per (plant, group, scenario) the
    median over the group's seeds of (its median IAE / the best baseline's median IAE)."""
    table = index_iae(records)
    groups: dict[tuple[str, str, str], list[float]] = {}
    seeded = {name.split("@")[0] for (_, _, name) in table if "@" in name}
    for (plant, scenario, name), values in table.items():  # <id>@<seed>, and <id> itself: the shipped seed
        if not ("@" in name or name in seeded) or scenario not in GOAL_SCENARIOS:
            continue
        medians = []
        for b in baselines:
            if (plant, scenario, b) not in table:
                raise ValueError(f"no records of baseline {b!r} on {scenario!r} (plant {plant!r})")
            medians.append(float(np.median(list(table[(plant, scenario, b)].values()))))
        groups.setdefault((plant, name.split("@")[0], scenario), []).append(
            float(np.median(list(values.values()))) / min(medians)
        )
    return [{"plant": p, "agent": g, "scenario": s, "seeds": len(v), "median_over_seeds": float(np.median(v)),
             "per_seed": v} for (p, g, s), v in sorted(groups.items())]  # fmt: skip


def goal_over_seeds(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The goal's number over training seeds: `goal_rows` of ``<id>`` (the shipped seed) and ``<id>@<seed>``
    grouped per (plant, setting, scenario), summarised by `statistics.seed_summary` (min / median / max,
    IQM with a stratified bootstrap interval over the seeds, the shipped seed's number)."""
    groups: dict[tuple[str, str, str], dict[int, float]] = {}
    for r in rows:
        base, _, seed = str(r["agent"]).partition("@")
        if seed and not seed.isdigit():
            continue
        shipped = shipped_seed(base)
        key = (r["plant"], base, r["scenario"])
        k = int(seed) if seed else (shipped if shipped is not None else -1)
        groups.setdefault(key, {})[k] = float(r["median_ratio"])
    return [{"plant": p, "agent": a, "scenario": s, **seed_summary(v, shipped_seed(a))}
            for (p, a, s), v in sorted(groups.items()) if len(v) > 1]  # fmt: skip


def transfer_rows(records: Iterable[Mapping[str, Any]], agents: Sequence[str] = AGENTS,
                  baselines: Sequence[str] = HAND_WRITTEN_BASELINES) -> list[dict[str, Any]]:  # fmt: skip
    """Per agent and scenario of `GOAL_SCENARIOS` scored on both plants: the transfer gap.

    Each row: ``agent``, ``scenario``, ``iae_linear``, ``iae_nonlinear`` (median IAE, m s),
    ``nonlinear_over_linear``, ``vs_best_linear``, ``vs_best_nonlinear`` (the agent's median over the
    best baseline's median on that plant) and ``best_linear``/``best_nonlinear`` (which baseline).
    """
    table = index_iae(records)
    rows = []
    for agent in agents:
        for scenario in GOAL_SCENARIOS:
            if not all((p, scenario, agent) in table for p in PLANTS):
                continue
            row: dict[str, Any] = {"agent": agent, "scenario": scenario}
            for plant in PLANTS:
                mine = float(np.median(list(table[(plant, scenario, agent)].values())))
                medians = {b: float(np.median(list(table[(plant, scenario, b)].values())))
                           for b in baselines if (plant, scenario, b) in table}  # fmt: skip
                if len(medians) != len(baselines):
                    missing = sorted(set(baselines) - set(medians))
                    raise ValueError(f"no records of {missing} on {scenario!r} (plant {plant!r})")
                best = min(medians, key=medians.get)  # type: ignore[arg-type]
                row[f"iae_{plant}"] = mine
                row[f"vs_best_{plant}"] = mine / medians[best]
                row[f"best_{plant}"] = best
            row["nonlinear_over_linear"] = row["iae_nonlinear"] / row["iae_linear"]
            rows.append(row)
    return rows


def format_goal(rows: Sequence[Mapping[str, Any]]) -> str:
    """The goal rows as a Markdown table (IAE in mm s)."""
    from pneumatic_gym.studies.results_tables import markdown_table

    header = ["plant", "agent", "scenario", "median per-seed ratio", "ratio of medians", "agent IAE (mm s)",
              "best hand-written (mm s)", "<= 0.9"]  # fmt: skip
    return markdown_table(header, [
        [r["plant"], r["agent"], r["scenario"], f"{r['median_ratio']:.3f}", f"{r['ratio_of_medians']:.3f}",
         f"{1e3 * r['agent_median_iae']:.1f}",
         f"{r['best_baseline']} {1e3 * r['best_baseline_median_iae']:.1f}", "yes" if r["met"] else "no"]
        for r in rows
    ])  # fmt: skip


def format_over_seeds(rows: Sequence[Mapping[str, Any]]) -> str:
    """`goal_over_seeds` as a Markdown table."""
    from pneumatic_gym.studies.results_tables import markdown_table, seed_cells

    header = ["plant", "agent", "scenario", "seeds", "min / median / max", "IQM [95 % CI]",
              "per seed (* shipped)", f"IQM <= {GOAL}"]  # fmt: skip
    return markdown_table(header, [
        [r["plant"], r["agent"], r["scenario"], str(r["n_seeds"]), *seed_cells(r),
         "yes" if r["iqm_ci"][1] <= GOAL else ("no" if r["iqm_ci"][0] > GOAL else "undecided")]
        for r in rows
    ])  # fmt: skip


def format_transfer(rows: Sequence[Mapping[str, Any]]) -> str:
    """The transfer rows as a Markdown table (IAE in mm s)."""
    from pneumatic_gym.studies.results_tables import markdown_table

    header = ["agent", "scenario", "IAE linear (mm s)", "IAE nonlinear (mm s)", "nonlinear / linear",
              "vs best hand-written, linear", "vs best hand-written, nonlinear"]  # fmt: skip
    return markdown_table(header, [
        [r["agent"], r["scenario"], f"{1e3 * r['iae_linear']:.1f}", f"{1e3 * r['iae_nonlinear']:.1f}",
         f"{r['nonlinear_over_linear']:.2f}", f"{r['vs_best_linear']:.2f} ({r['best_linear']})",
         f"{r['vs_best_nonlinear']:.2f} ({r['best_nonlinear']})"]
        for r in rows
    ])  # fmt: skip


GOAL_EPISODES = 1000
"""The goal is stated on the full benchmark's 1000-episode Monte Carlo scenarios."""


def read_records(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """The records of several ``results.json`` files, in order (an incomplete file is an error)."""
    from pneumatic_gym.studies.results_tables import load_results

    records: list[dict[str, Any]] = []
    for path in paths:
        records += load_results(path)["records"]
    return records


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog_name(),
                                     description=__doc__.split("\n")[0])  # fmt: skip
    parser.add_argument("results", nargs="+", type=Path, help="results.json files of benchmarks.score")
    parser.add_argument("--out", type=Path, default=None, help="write the tables as JSON here")
    parser.add_argument(
        "--candidates",
        default=None,
        metavar="GLOB",
        help="training run folders to score on the results' seeds (tuning seeds: see above)",
    )
    parser.add_argument("--plant", choices=PLANTS, default="linear", help="--candidates: the plant")
    parser.add_argument("--model", default="best_model.zip", help="--candidates: which model of each run")
    parser.add_argument("--seeds-of", default=None, metavar="ID[,ID]",
                        help="score every training seed of these shipped agents (controllers/checkpoints/"
                        "<id>/seeds/<seed>/, chosen before: on any seeds, the scored ones too) on the "
                        "results' seeds of --plant, as <id>@<seed>")  # fmt: skip
    parser.add_argument("--agents", default=None, metavar="A,B",
                        help="the controllers to report (default: every one but the hand-written, oracle, "
                        "mpc and zero); e.g. oracle,mpc for the references that know the load")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        records = read_records(args.results)
        if args.candidates is not None:
            import glob

            runs = sorted(Path(p) for p in glob.glob(args.candidates) if (Path(p) / args.model).is_file())
            if not runs:
                raise ValueError(f"no run folder with a {args.model} matches {args.candidates!r}")
            seeds = sorted({int(r["seed"]) for r in records if r["plant"] == args.plant})
            if set(seeds) & set(range(1000)):
                raise ValueError("--candidates chooses agents: give baseline results on tuning seeds "
                                 "(not the scored 0-999)")  # fmt: skip
            records += candidate_records(runs, args.plant, seeds, args.model)
        if args.seeds_of is not None:
            from controllers.rl import CHECKPOINT_DIR

            runs, names = [], []
            for agent_id in args.seeds_of.split(","):
                found = sorted((CHECKPOINT_DIR / agent_id / "seeds").glob("*/model.zip"),
                               key=lambda p: int(p.parent.name))  # fmt: skip
                if not found:
                    raise ValueError(f"no {CHECKPOINT_DIR / agent_id / 'seeds'}/<seed>/model.zip")
                runs += [p.parent for p in found]
                names += [f"{agent_id}@{p.parent.name}" for p in found]
            seeds = sorted({int(r["seed"]) for r in records if r["plant"] == args.plant})
            records += candidate_records(runs, args.plant, seeds, "model.zip", names)
        goal = goal_rows(records, None if args.agents is None else args.agents.split(","))
        verdict = goal_verdict(goal)
        transfer = transfer_rows(records)
        seeds = seed_medians_rows(records)
        over_seeds = goal_over_seeds(goal)
    except (OSError, ValueError) as exc:
        print(f"{prog_name()}: error: {exc}", file=sys.stderr)
        return 2
    print(
        "RL goal (median over episode seeds of agent IAE / best hand-written IAE on that seed; goal <= 0.9)"
    )
    print(format_goal(goal))
    short = sorted({(r["scenario"], r["episodes"]) for r in goal if r["episodes"] < GOAL_EPISODES})
    for scenario, n in short:
        print(f"note: {scenario} has {n} episodes here, not the goal's {GOAL_EPISODES} "
              "(a --quick or partial run)")  # fmt: skip
    for plant, v in verdict.items():
        print(f"{plant}: goal met by {v['met_by'] or 'no agent'}; best agent {v['best']['agent']} "
              f"(worse scenario {v['best']['worst_median_ratio']:.3f})")  # fmt: skip
    if transfer:
        print("\nTransfer (median IAE over the scenario's episodes)")
        print(format_transfer(transfer))
    if seeds:
        print("\nSecond reading (median over training seeds of median IAE / best hand-written median IAE)")
        for r in seeds:
            print(f"  {r['plant']:9s} {r['agent']:10s} {r['scenario']:20s} {r['median_over_seeds']:.3f} "
                  f"over {r['seeds']} seeds ({', '.join(f'{v:.3f}' for v in r['per_seed'])})")  # fmt: skip
    if over_seeds:
        print("\nThe goal over training seeds (the median per-episode ratio of each training seed; IQM over "
              "seeds with a stratified bootstrap 95 % interval; * the shipped default)")
        print(format_over_seeds(over_seeds))
    if args.out is not None:
        from pneumatic_gym.evaluation.io import write_json_atomic

        doc = {"goal": goal, "verdict": verdict, "transfer": transfer, "seed_medians": seeds,
               "goal_over_seeds": over_seeds,
               "inputs": [str(p) for p in args.results]}  # fmt: skip
        write_json_atomic(args.out, doc)
        print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
