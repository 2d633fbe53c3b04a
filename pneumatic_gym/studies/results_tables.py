"""The markdown tables of docs/results.md, from the files the benchmark and the paper reproduction write.

    pneumatic-gym score --out results/linear
    pneumatic-gym score --plant nonlinear --out results/nonlinear
    pneumatic-gym score --plant nonlinear --tuned-on linear --out results/nonlinear-linear-tuned
    pneumatic-gym reproduce --out docs/figures ...
    pneumatic-gym reproduce --plant nonlinear --out docs/figures/nonlinear ...
    pneumatic-gym tables --scores results/linear results/nonlinear \\
        --tuning-transfer results/nonlinear-linear-tuned \\
        --paper docs/figures/summary.json docs/figures/nonlinear/summary.json

Prints, in this order: the leaderboard of each plant (mean IAE per scenario and controller), the
Monte-Carlo metrics of each plant, the transfer of a tuning (the linear plant's tuned parameters on the
nonlinear plant, records with ``"tuned_on": "linear"``, against the nonlinear plant's own set), the
paper's per-phase IAEs and its claims on both plants side by side. Every number is computed here from
the per-episode records (`results.json`) or `summary.json`; nothing is typed in.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO_ORDER = ("paper-static", "paper-load-change", "random-steps", "sine-tracking", "monte-carlo",
                  "monte-carlo-heldout")  # fmt: skip
REFERENCES = ("oracle", "mpc", "zero")
"""Not contenders: the model-based references (they know the model and the load) and doing nothing."""
HAND_WRITTEN = ("anfc", "anfc-leaky", "anfc-pretrained", "afpdc", "fuzzy-pd", "pid")
PHASES = (("iae_during_learning", "during learning"), ("iae_after_learning", "after learning"),
          ("iae_around_change", "around change"), ("iae_after_change", "after change"))  # fmt: skip


def load_results(path: str | Path) -> dict[str, Any]:
    """``results.json`` of `pneumatic_gym.studies.score` (a folder or the file); refuses an incomplete run."""
    path = Path(path)
    if path.is_dir():
        path = path / "results.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no results.json (run pneumatic-gym score --out ...)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read benchmark results {path}: {exc}") from None
    if not isinstance(doc, dict) or "records" not in doc:
        raise ValueError(f"{path}: not a results.json of benchmarks.score (no 'records')")
    if not doc.get("complete", False):
        raise ValueError(
            f"{path}: the run did not complete (an interrupted benchmark); its numbers would be partial"
        )
    return doc


def group(records: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str, str], list[Mapping[str, Any]]]:
    """Records by ``(plant, scenario, controller)``."""
    out: dict[tuple[str, str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in records:
        out[(str(r["plant"]), str(r["scenario"]), str(r["controller"]))].append(r)
    return out


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown table: the header cells, the separator line, a line per row of cells."""
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def _fmt(x: float) -> str:
    return f"{x:.1f}" if abs(x) < 100 else f"{x:.0f}"


def controller_order(groups: Mapping[tuple[str, str, str], Any], plant: str) -> list[str]:
    """Controllers of ``plant`` by their Monte-Carlo mean IAE (the references first, zero last)."""
    names = sorted({c for (p, _, c) in groups if p == plant})
    mc = {c: _mean_std([r["iae"] for r in groups.get((plant, "monte-carlo", c), [])] or [np.inf])[0]
          for c in names}  # fmt: skip
    refs = [c for c in ("oracle", "mpc") if c in names]
    rest = sorted((c for c in names if c not in REFERENCES), key=lambda c: mc[c])
    return refs + rest + (["zero"] if "zero" in names else [])


def leaderboard(groups: Mapping[tuple[str, str, str], list[Mapping[str, Any]]], plant: str) -> str:
    """Mean IAE (mm s) +- std over seeds per scenario (rows) and controller (columns); bold: the lowest
    of the contenders (every controller but `REFERENCES`)."""
    cols = controller_order(groups, plant)
    scenarios = [s for s in SCENARIO_ORDER if any((plant, s, c) in groups for c in cols)]
    rows = []
    for s in scenarios:
        cells, means = [], {}
        n = 0
        for c in cols:
            recs = groups.get((plant, s, c), [])
            if not recs:
                cells.append("-")
                continue
            n = max(n, len(recs))
            m, sd = _mean_std([1e3 * r["iae"] for r in recs])
            means[c] = m
            cells.append(_fmt(m) + (f" ± {_fmt(sd)}" if len(recs) > 1 else ""))
        contenders = {c: m for c, m in means.items() if c not in REFERENCES}
        if contenders:
            best = min(contenders, key=contenders.__getitem__)
            cells[cols.index(best)] = f"**{cells[cols.index(best)]}**"
        rows.append([f"{s} ({n})", *cells])
    return markdown_table(["scenario", *cols], rows)


def metrics_table(groups: Mapping[tuple[str, str, str], list[Mapping[str, Any]]], plant: str,
                  scenario: str = "monte-carlo") -> str:  # fmt: skip
    """One scenario's metrics per controller: means over seeds (settling time over the seeds that have
    one), end-stop episodes counted."""
    rows = []
    for c in controller_order(groups, plant):
        recs = groups.get((plant, scenario, c), [])
        if not recs:
            continue
        iae = np.mean([r["iae"] for r in recs]) * 1e3
        os_ = np.mean([r["overshoot"] for r in recs])
        ts = [r["settling_time"] for r in recs if r["settling_time"] is not None]
        sse = np.mean([r["steady_state_error"] for r in recs]) * 1e3
        effort = np.mean([r["control_effort"] for r in recs])
        stops = sum(bool(r["terminated"]) for r in recs)
        ts_txt = (
            f"{np.mean(ts):.2f}" + (f" ({len(recs) - len(ts)} n/a)" if len(ts) < len(recs) else "")
            if ts
            else "-"
        )
        rows.append([c, f"{iae:.1f}", f"{os_:.1f}", ts_txt, f"{sse:.2f}", f"{effort:.0f}", str(stops)])
    header = ["controller", "IAE (mm s)", "overshoot (%)", "settling (s)", "steady-state error (mm)",
              "effort (V² s)", "end stops"]  # fmt: skip
    return markdown_table(header, rows)


Groups = Mapping[tuple[str, str, str], list[Mapping[str, Any]]]
TRANSFER_SCENARIOS = ("random-steps", "monte-carlo", "monte-carlo-heldout")


def tuning_transfer(own: Groups, other: Groups, plant: str = "nonlinear",
                    scenarios: Sequence[str] = TRANSFER_SCENARIOS) -> str:  # fmt: skip
    """Mean IAE of each hand-written controller on ``plant`` with its own tuned set and with the other
    plant's (``other``'s records, ``tuned_on`` != plant), and their ratio (other / own)."""
    rows = []
    for c in (*HAND_WRITTEN, "mpc"):
        cells = []
        for s in scenarios:
            a, b = own.get((plant, s, c), []), other.get((plant, s, c), [])
            if not a or not b:
                cells.append("-")
                continue
            if [r["seed"] for r in a] != [r["seed"] for r in b]:
                raise ValueError(f"{c} on {s}: the two runs scored different seeds")
            tuned_on = {r.get("tuned_on") for r in b}
            if tuned_on & {plant}:
                raise ValueError(f"{c} on {s}: the transferred records say tuned_on {plant!r}")
            ma, mb = 1e3 * np.mean([r["iae"] for r in a]), 1e3 * np.mean([r["iae"] for r in b])
            cells.append(f"{ma:.1f} / {mb:.1f} ({mb / ma:.2f}x)")
        if any(x != "-" for x in cells):
            rows.append([c, *cells])
    return markdown_table(["controller", *(f"{s}: own / transferred (ratio)" for s in scenarios)], rows)


def load_summary(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        path = path / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no summary.json (run pneumatic-gym reproduce --out ...)"
        )
    doc = json.loads(path.read_text())
    for key in ("plant", "controllers", "claims"):
        if key not in doc:
            raise ValueError(f"{path}: not a reproduce_paper summary (no {key!r})")
    return doc


def paper_phases(summaries: Sequence[Mapping[str, Any]]) -> str:
    """Per-phase IAE (mm s per 16 s period), a column per plant: during learning / after learning /
    around the change / after the change."""
    plants = [s["plant"] for s in summaries]
    names = [c for c in summaries[0]["controllers"] if all(c in s["controllers"] for s in summaries)]
    phases = " / ".join(label for _, label in PHASES)
    rows = [[c, *(" / ".join(f"{1e3 * s['controllers'][c][key]:.1f}" for key, _ in PHASES)
                  for s in summaries)] for c in names]  # fmt: skip
    return markdown_table(["controller", *(f"{p}: {phases}" for p in plants)], rows)


def claims_table(summaries: Sequence[Mapping[str, Any]]) -> str:
    """The paper's claims (and the context lines) with each plant's verdict and evidence."""
    plants = [s["plant"] for s in summaries]
    rows = []
    for k, claim in enumerate(summaries[0]["claims"]):
        cells = []
        for s in summaries:
            other = s["claims"][k]
            if other["claim"] != claim["claim"]:
                raise ValueError(f"the summaries list different claims at {k}: {claim['claim']!r}")
            verdict = "holds" if other["holds"] else "**does not hold**"
            cells.append(f"{verdict} ({other['evidence']})")
        rows.append([claim["claim"], *cells])
    return markdown_table(["claim", *plants], rows)


def long_runs(summaries: Sequence[Mapping[str, Any]], periods: Sequence[int] = (12, 46, 120)) -> str:
    """IAE per 16 s period (mm s) at the given periods (1-based; 12 ends at the paper's 192 s): a row
    per plant and spring, a column per controller."""
    rows = [
        (s["plant"], k, v)
        for s in summaries
        for k, v in s.get("long_run", {}).get("iae_per_period", {}).items()
    ]
    if not rows:
        return "(no long runs in these summaries: reproduce_paper --long-run PERIODS)"
    names = list(rows[0][2])
    lines = []
    for plant, k, table in rows:
        cells = []
        for c in names:
            series = table.get(c)
            picked = [] if series is None else [series[n - 1] for n in periods if n <= len(series)]
            cells.append(" / ".join(f"{1e3 * x:.1f}" for x in picked) if picked else "-")
        lines.append([f"{plant}, {float(k):g} N/m", *cells])
    return markdown_table(["plant, spring", *names], lines)


def sensitivity(summaries: Sequence[Mapping[str, Any]]) -> str:
    """The sensitivity variants' IAE after learning / after the change (mm s), a column per plant."""
    plants = [s["plant"] for s in summaries]
    variants = [v["variant"] for v in summaries[0].get("sensitivity", [])]
    rows = []
    for name in variants:
        cells = []
        for s in summaries:
            row = next((v for v in s.get("sensitivity", []) if v["variant"] == name), None)
            if row is None:
                cells.append("-")
            else:
                cells.append(f"{1e3 * row['iae_after_learning']:.1f} / {1e3 * row['iae_after_change']:.1f}")
        rows.append([name, *cells])
    return markdown_table(["variant", *(f"{p}: after learning / after change" for p in plants)], rows)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scores", nargs="+", type=Path, default=[], help="benchmarks.score output folders")
    parser.add_argument("--tuning-transfer", type=Path, default=None,
                        help="a score folder with another plant's tuned set (--tuned-on)")  # fmt: skip
    parser.add_argument(
        "--paper", nargs="+", type=Path, default=[], help="reproduce_paper summary.json files"
    )
    args = parser.parse_args(argv)
    parts: list[str] = []
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for path in args.scores:
        records = load_results(path)["records"]
        moved = sorted({str(r["tuned_on"]) for r in records if r.get("tuned_on") not in (None, r["plant"])})
        if moved:  # another plant's tuned set: a transfer run, not this plant's leaderboard
            parser.error(f"--scores {path}: records tuned on {', '.join(moved)} (a --tuned-on run); give it "
                         "as --tuning-transfer")  # fmt: skip
        new = group(records)
        twice = sorted(set(new) & set(groups))
        if twice:
            parser.error(f"--scores {path}: {twice[0]} is also in an earlier --scores folder")
        groups.update(new)
    plants = sorted({p for (p, _, _) in groups})
    for plant in plants:
        parts += [
            f"### Leaderboard: {plant} plant (mean IAE, mm s ± std over seeds)",
            leaderboard(groups, plant),
        ]
    for plant in plants:
        n = len(groups.get((plant, "monte-carlo", "zero"), next(iter(groups.values()))))
        parts += [f"### Monte Carlo, {plant} plant (means over {n} episodes)", metrics_table(groups, plant)]
    if args.tuning_transfer is not None:
        other = group(load_results(args.tuning_transfer)["records"])
        parts += ["### Transfer of a tuning: the linear set on the nonlinear plant (mean IAE, mm s)",
                  tuning_transfer(groups, other)]  # fmt: skip
    if args.paper:
        summaries = [load_summary(p) for p in args.paper]
        parts += ["### The paper's phases (IAE per 16 s period, mm s)", paper_phases(summaries),
                  "### The paper's claims", claims_table(summaries),
                  "### Sensitivity (tuned parameters)", sensitivity(summaries),
                  "### Long runs (IAE per period, mm s, at periods 12 / 46 / 120)",
                  long_runs(summaries)]  # fmt: skip
    text = "\n\n".join(parts)
    print(text)
    return text


if __name__ == "__main__":
    main()
