"""Reports of benchmark results: leaderboards, results files, plots.

A *record* is one scored episode: ``controller``, ``scenario``, ``seed``, ``terminated``, every key of
`METRIC_KEYS` (None where a metric does not apply), ``num_steps`` and ``windows`` (``{window: {metric:
value}}``), as `score` returns it plus the two ids. Files are written whole or not at all
(`pneumatic_gym.evaluation.io`). Plots need matplotlib (``pip install "pneumatic-gym[plot]"``), imported
only when a plot is made.
"""

from __future__ import annotations

import csv
import io as _io
import math
import os
import platform
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym.evaluation.io import write_atomic, write_json_atomic
from pneumatic_gym.evaluation.runner import METRIC_KEYS, Trajectories
from pneumatic_gym.evaluation.scenarios import Scenario
from pneumatic_gym.plants.linear import PlantParams

__all__ = [
    "LEADERBOARD_COLUMNS",
    "aggregate",
    "format_leaderboard",
    "format_ratio",
    "format_window_table",
    "provenance",
    "pyplot",
    "plot_metric_comparison",
    "plot_trajectories",
    "records_to_csv",
    "statistics_to_csv",
    "write_results",
    "write_statistics",
]

LEADERBOARD_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("iae", "IAE [mm s]", 1e3),
    ("ise", "ISE [mm2 s]", 1e6),
    ("itae", "ITAE [mm s2]", 1e3),
    ("overshoot", "OS [%]", 1.0),
    ("settling_time", "Ts [s]", 1.0),
    ("steady_state_error", "SSE [mm]", 1e3),
    ("control_effort", "effort [V2 s]", 1.0),
)
"""(metric key, column header, display factor) of the printed leaderboard."""

_PACKAGES = ("pneumatic-gym", "numpy", "scipy", "gymnasium", "matplotlib", "stable-baselines3", "torch")


# -- provenance ------------------------------------------------------------------------------------


def _git_commit(root: Path) -> dict[str, Any]:
    def run(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=True
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip()

    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def provenance(
    *,
    command_line: Sequence[str] | None = None,
    params: Any = None,
    dt: float | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Where results came from: package versions, git commit, plant parameters, dt, command line.

    Parameters
    ----------
    command_line : sequence of str, optional
        The command (default ``sys.argv``).
    params : PlantParams or NonlinearParams, optional
        The plant's parameters (``PlantParams()`` if omitted).
    dt : float, optional
        Sampling time (s).
    extra : mapping, optional
        More entries (scenario descriptions, controller settings, ...).

    Returns
    -------
    dict
        JSON-ready.
    """
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    root = Path(__file__).resolve().parents[2]
    out: dict[str, Any] = {
        "packages": versions,
        "git": _git_commit(root),
        "platform": platform.platform(),
        "plant_params": asdict(PlantParams() if params is None else params),
        "dt": dt,
        "command_line": list(sys.argv if command_line is None else command_line),
    }
    out.update(dict(extra or {}))
    return out


# -- aggregation and tables ------------------------------------------------------------------------


def _values(records: Iterable[Mapping[str, Any]], key: str, window: str | None) -> list[float | None]:
    out = []
    for r in records:
        source = r if window is None else r.get("windows", {}).get(window, {})
        out.append(source.get(key))
    return out


def aggregate(
    records: Sequence[Mapping[str, Any]],
    scenario: str,
    *,
    window: str | None = None,
    keys: Sequence[str] = METRIC_KEYS,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Mean and spread over seeds, per controller, of one scenario (and window).

    Returns
    -------
    dict
        ``{controller: {metric: {"mean", "std", "n", "missing"}}}``, controllers in record order.
        ``mean``/``std`` are over the seeds where the metric is not None (``std`` is the population
        standard deviation, 0 for one seed); ``missing`` counts the seeds where it is None (a step that
        never settled, say); ``mean`` is None if every seed misses it.
    """
    by_controller: dict[str, list[Mapping[str, Any]]] = {}
    for r in records:
        if r["scenario"] == scenario:
            by_controller.setdefault(r["controller"], []).append(r)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for controller, rows in by_controller.items():
        stats: dict[str, dict[str, Any]] = {}
        for key in keys:
            vals = _values(rows, key, window)
            present = np.array([v for v in vals if v is not None], dtype=float)
            stats[key] = {
                "mean": float(present.mean()) if present.size else None,
                "std": float(present.std()) if present.size else None,
                "n": int(present.size),
                "missing": len(vals) - int(present.size),
            }
        out[controller] = stats
    return out


def _cell(stat: Mapping[str, Any], factor: float, spread: bool) -> str:
    if stat["mean"] is None:
        return "-"
    text = f"{stat['mean'] * factor:.3g}"
    if spread and stat["n"] > 1:
        text += f" ± {stat['std'] * factor:.2g}"
    if stat["missing"]:
        text += f" ({stat['missing']} n/a)"
    return text


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    rule = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    return "\n".join([line, rule, *body])


def format_leaderboard(
    records: Sequence[Mapping[str, Any]],
    scenario: str,
    *,
    window: str | None = None,
    columns: Sequence[tuple[str, str, float]] = LEADERBOARD_COLUMNS,
    ratios: Mapping[str, Any] | None = None,
) -> str:
    """The leaderboard of one scenario: a row per controller, sorted by mean IAE (best first).

    Cells are ``mean ± std`` over seeds in the units of the header; ``-`` where the metric does not
    apply (or never does for any seed), ``(k n/a)`` where it does not for ``k`` seeds. With ``ratios``
    (the scenario's `statistics.compare_to_best`), two more columns: each controller's median per-episode
    IAE ratio to the best hand-written controller with its interval, and the probability that it is
    better on an episode (`format_ratio`).
    """
    stats = aggregate(records, scenario, window=window, keys=[c[0] for c in columns])
    order = sorted(
        stats, key=lambda c: math.inf if stats[c]["iae"]["mean"] is None else stats[c]["iae"]["mean"]
    )
    n_seeds = max((s["iae"]["n"] + s["iae"]["missing"] for s in stats.values()), default=0)
    rows = [[c] + [_cell(stats[c][key], f, True) for key, _, f in columns] for c in order]
    header = ["controller"] + [c[1] for c in columns]
    title = f"{scenario}" + (f" [{window}]" if window else "") + f"  ({n_seeds} seed(s), mean ± std)"
    if ratios is not None and window is None:
        comps = ratios["comparisons"]
        pct = round(100 * float(ratios.get("confidence", 0.95)))
        header += [f"IAE / {ratios['reference']} [{pct} % CI]", "P(better) [CI]"]
        for row, c in zip(rows, order, strict=True):
            comp = comps.get(c)
            row += ["-", "-"] if comp is None else [format_ratio(comp), format_ratio(comp, "p_better")]
        title += f"; ratios: median per-episode IAE ratio to the best hand-written ({ratios['reference']})"
    return title + "\n" + _table(header, rows)


def format_ratio(comparison: Mapping[str, Any], key: str = "median_ratio", digits: int = 3) -> str:
    """``value [low, high]`` of a comparison's statistic (``median_ratio``, ``ratio_of_means``,
    ``p_better``); the value alone where there is no interval (one episode)."""
    value, ci = comparison.get(key), comparison.get(f"{key}_ci")
    if value is None:
        return "-"
    if ci is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def format_window_table(
    records: Sequence[Mapping[str, Any]],
    scenario: Scenario,
    keys: Sequence[tuple[str, str, float]] = (
        ("iae", "IAE [mm s]", 1e3),
        ("overshoot", "OS [%]", 1.0),
        ("settling_time", "Ts [s]", 1.0),
        ("recovery_time", "Tr [s]", 1.0),
    ),
) -> str:
    """Per-window metrics of a scenario with scoring windows (one row per controller)."""
    names = [w.name for w in scenario.windows]
    per_window = {w: aggregate(records, scenario.name, window=w, keys=[k[0] for k in keys]) for w in names}
    controllers = list(aggregate(records, scenario.name, keys=["iae"]))
    header = ["controller"]
    cols: list[tuple[str, str, float]] = []
    for w in names:
        for key, label, factor in keys:
            if key == "recovery_time" and not any(
                x.name == w and x.load_change_time is not None for x in scenario.windows
            ):
                continue
            header.append(f"{w}: {label}")
            cols.append((w, key, factor))
    rows = [[c] + [_cell(per_window[w][c][key], f, True) for w, key, f in cols] for c in controllers]
    return f"{scenario.name} windows\n" + _table(header, rows)


# -- files -----------------------------------------------------------------------------------------


def _flat(record: Mapping[str, Any]) -> dict[str, Any]:
    row = {k: v for k, v in record.items() if k != "windows"}
    for window, metrics in record.get("windows", {}).items():
        for key, value in metrics.items():
            row[f"{window}.{key}"] = value
    return row


def records_to_csv(records: Sequence[Mapping[str, Any]]) -> str:
    """CSV text of the records, windows flattened to ``window.metric`` columns; empty cells for None."""
    rows = [_flat(r) for r in records]
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    buf = _io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in fields})
    return buf.getvalue()


def write_results(
    out_dir: str | os.PathLike[str],
    provenance_info: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    *,
    complete: bool = True,
) -> tuple[Path, Path]:
    """Write ``results.json`` and ``results.csv`` into ``out_dir``, each whole or not at all.

    ``results.json`` is ``{"provenance": ..., "complete": bool, "records": [...]}``; an interrupted
    benchmark that writes after each scenario leaves a valid file with ``complete: false``.
    """
    out = Path(out_dir)
    payload = {"provenance": dict(provenance_info), "complete": bool(complete), "records": list(records)}
    json_path = write_json_atomic(out / "results.json", payload)
    text = records_to_csv(records)
    csv_path = write_atomic(out / "results.csv", lambda f: f.write(text))
    return json_path, csv_path


STATISTICS_COLUMNS: tuple[str, ...] = (
    "scenario", "controller", "reference", "n_pairs", "median_ratio", "median_ratio_low", "median_ratio_high",
    "ratio_of_means", "ratio_of_means_low", "ratio_of_means_high", "p_better", "p_better_low",
    "p_better_high", "wilcoxon_p", "wilcoxon_p_holm",
)  # fmt: skip
"""Columns of ``leaderboard.csv`` (`statistics_to_csv`)."""


def statistics_to_csv(doc: Mapping[str, Any]) -> str:
    """CSV text of `statistics.leaderboard_statistics`: a row per scenario and controller (empty cells
    where there is no interval)."""
    buf = _io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(STATISTICS_COLUMNS)
    for name, table in doc["scenarios"].items():
        for cid, c in table["comparisons"].items():
            row: list[Any] = [name, cid, table["reference"], c["n_pairs"]]
            for key in ("median_ratio", "ratio_of_means", "p_better"):
                ci = c.get(f"{key}_ci")
                row += [c.get(key), *(ci if ci is not None else (None, None))]
            row += [c.get("wilcoxon_p"), c.get("wilcoxon_p_holm")]
            writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def write_statistics(out_dir: str | os.PathLike[str], doc: Mapping[str, Any]) -> tuple[Path, Path]:
    """Write ``statistics.json`` (the document) and ``leaderboard.csv`` (`statistics_to_csv`) into
    ``out_dir``, each whole or not at all; neither holds a timing, so one command gives the same bytes."""
    out = Path(out_dir)
    json_path = write_json_atomic(out / "statistics.json", dict(doc))
    text = statistics_to_csv(doc)
    csv_path = write_atomic(out / "leaderboard.csv", lambda f: f.write(text))
    return json_path, csv_path


# -- plots -----------------------------------------------------------------------------------------


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend, or an ImportError saying what to install."""
    try:
        import matplotlib
    except ImportError as exc:
        raise ImportError(
            'plots need matplotlib: pip install "pneumatic-gym[plot]" (or pip install matplotlib)'
        ) from exc
    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
        matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    plt = pyplot()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    data = buf.getvalue()
    return write_atomic(path, lambda f: f.write(data), mode="wb")


_STYLE = {
    "zero": {"color": "0.6", "lw": 0.8, "ls": ":"},
    "anfc": {"color": "tab:red", "lw": 1.4},
    "afpdc": {"color": "tab:blue", "lw": 1.2},
    "pid": {"color": "tab:green", "lw": 0.9, "ls": "--"},
    "fuzzy-pd": {"color": "tab:purple", "lw": 0.9, "ls": "-."},
    "oracle": {"color": "black", "lw": 0.8, "ls": "--"},
    "mpc": {"color": "0.35", "lw": 0.8, "ls": (0, (1, 1))},
    "ppo": {"color": "tab:orange", "lw": 0.9},
    "sac": {"color": "tab:brown", "lw": 0.9},
    "td3": {"color": "tab:pink", "lw": 0.9},
    "anfc-leaky": {"color": "tab:olive", "lw": 1.2},
    "anfc-pretrained": {"color": "tab:cyan", "lw": 1.0, "ls": "--"},
    # the agents trained on the nonlinear plant: their own colours, dashed
    "ppo-nl": {"color": "#d4a000", "lw": 0.9, "ls": "--"},
    "sac-nl": {"color": "#4a2c17", "lw": 0.9, "ls": "--"},
    "td3-nl": {"color": "#9b1d8a", "lw": 0.9, "ls": "--"},
    # the residual agents (a correction on the tuned fuzzy-pd), the recurrent and the load-observing ones
    "ppo-res": {"color": "#1b9e77", "lw": 1.0},
    "ppo-res-nl": {"color": "#66a61e", "lw": 1.0, "ls": "--"},
    "recurrent-ppo-res": {"color": "#7570b3", "lw": 1.0},
    "recurrent-ppo-res-nl": {"color": "#b3b0e0", "lw": 1.0, "ls": "--"},
    "ppo-spring-res": {"color": "#00008b", "lw": 1.0},
    "ppo-spring-res-nl": {"color": "#6a8caf", "lw": 1.0, "ls": "--"},
}


def style(controller: str) -> dict[str, Any]:
    """Line style of a controller in every plot (colour, width, dash)."""
    return dict(_STYLE.get(controller, {"lw": 1.0}))


def plot_trajectories(
    path: str | os.PathLike[str],
    trajectories: Mapping[str, Trajectories],
    scenario: Scenario,
    *,
    row: int = 0,
    spans: Sequence[tuple[str, float, float]] | None = None,
    title: str | None = None,
    voltage: bool = True,
    faint: Mapping[str, str] | None = None,
) -> Path:
    """Overlay the position of several controllers on one episode, with the setpoint (and voltages).

    Parameters
    ----------
    path : path-like
        PNG to write.
    trajectories : mapping of str to Trajectories
        ``{controller: rollout}`` of the same scenario.
    scenario : Scenario
        For the title, the load change and the default panels.
    row : int
        Which episode (seed) to show.
    spans : sequence of (label, start, stop), optional
        One column of panels per time span (s); default: the whole run and each scoring window.
    title : str, optional
        Figure title.
    voltage : bool
        Add a row of valve-voltage panels under the position panels.
    faint : mapping of str to str, optional
        ``{controller: note}``: drawn thin, translucent and under the others, labelled
        ``"<controller> (<note>)"`` (the benchmark passes the agents trained on another plant, whose
        limit cycles would hide the rest).

    Returns
    -------
    Path
    """
    plt = pyplot()
    faint = dict(faint or {})
    unknown = sorted(set(faint) - set(trajectories))
    if unknown:
        raise ValueError(f"faint names controllers with no trajectories: {', '.join(unknown)}")
    if spans is None:
        spans = [("whole run", 0.0, scenario.duration)]
        spans += [(w.name.replace("_", " "), w.start, w.stop) for w in scenario.windows]
    n_rows = 2 if voltage else 1
    fig, axes = plt.subplots(
        n_rows, len(spans), figsize=(max(9.0, 4.2 * len(spans) + 1.0), 3.0 * n_rows + 0.6), squeeze=False,
        sharex="col", gridspec_kw={"height_ratios": [2, 1] if voltage else [1]},
    )  # fmt: skip
    first = next(iter(trajectories.values()))
    change = scenario.load_change_time
    for j, (label, start, stop) in enumerate(spans):
        ax = axes[0, j]
        part = first.window(start, stop)
        ax.plot(
            part.time, 1e3 * part.setpoint[row], color="0.3", lw=1.0, drawstyle="steps-post", label="setpoint"
        )
        for controller, traj in trajectories.items():
            p = traj.window(start, stop)
            line = style(controller)
            legend = controller
            if controller in faint:
                line.update(lw=0.6, alpha=0.35, zorder=1)
                legend = f"{controller} ({faint[controller]})"
            ax.plot(p.time, 1e3 * p.position[row], label=legend, **line)
            if voltage:
                axes[1, j].plot(p.time, p.voltage[row], **line)
        ax.set_title(f"{label} ({start:g}-{stop:g} s)", fontsize=9)
        ax.grid(alpha=0.3)
        if j == 0:
            ax.set_ylabel("position [mm]")
        if change is not None and start <= change <= stop:
            for a in axes[:, j]:
                a.axvline(change, color="tab:gray", lw=0.8, ls="--")
            ax.annotate(" load change", (change, ax.get_ylim()[0]), fontsize=7, ha="left", va="bottom",
                        color="tab:gray")  # fmt: skip
        bottom = axes[-1, j]
        bottom.set_xlabel("time [s]")
        if voltage:
            axes[1, j].grid(alpha=0.3)
            if j == 0:
                axes[1, j].set_ylabel("voltage [V]")
    axes[0, -1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7,
                       ncol=max(1, math.ceil((len(trajectories) + 1) / 24)))  # beside the panels  # fmt: skip
    seed = first.seeds[row]
    fig.suptitle(title or f"{scenario.name} (seed {seed}): {scenario.description}", fontsize=10, x=0.01,
                 ha="left")  # fmt: skip
    fig.tight_layout(rect=(0, 0, 1, 0.95 if voltage else 0.9))
    return _save(fig, path)


def plot_metric_comparison(
    path: str | os.PathLike[str],
    records: Sequence[Mapping[str, Any]],
    scenarios: Sequence[str],
    *,
    metric: str = "iae",
    baseline: str | None = "zero",
) -> Path:
    """Grouped bars: mean ``metric`` (± std over seeds) per scenario and controller.

    With ``baseline`` (default the do-nothing ``zero`` policy) each bar is relative to the baseline's
    mean on that scenario, so scenarios of different scale share one axis.
    """
    plt = pyplot()
    controllers: list[str] = []
    for r in records:
        if r["controller"] not in controllers:
            controllers.append(r["controller"])
    shown = [c for c in controllers if c != baseline] if baseline in controllers else controllers
    columns = max(1, math.ceil(len(shown) / 20))  # the legend beside the axes, clear of the bars
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(scenarios) + 1.5 * columns, 4.0))
    width = 0.8 / max(1, len(shown))
    for i, controller in enumerate(shown):
        means, stds = [], []
        for s in scenarios:
            stats = aggregate(records, s, keys=[metric])
            ref = stats.get(baseline, {}).get(metric, {}).get("mean") if baseline else None
            st = stats.get(controller, {}).get(metric)
            if st is None or st["mean"] is None:
                means.append(np.nan)
                stds.append(0.0)
                continue
            scale = ref if ref else 1.0
            means.append(st["mean"] / scale)
            stds.append(st["std"] / scale)
        x = np.arange(len(scenarios)) + (i - (len(shown) - 1) / 2) * width
        st = style(controller)
        ax.bar(x, means, width, yerr=stds, label=controller, color=st.get("color"), alpha=0.85, capsize=2)
    ax.set_xticks(np.arange(len(scenarios)))
    ax.set_xticklabels(scenarios, rotation=15, fontsize=8)
    ref_label = f" / {metric.upper()} of '{baseline}'" if baseline in controllers else ""
    ax.set_ylabel(f"{metric.upper()}{ref_label}")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, axis="y", which="both")
    ax.legend(fontsize=8, ncol=columns, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0)
    ax.set_title(f"{metric.upper()} per scenario (mean ± std over seeds; lower is better)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
