"""Learning curves of groups of training runs (seeds of one setting) in one figure.

    pneumatic-gym rl-curves --out docs/figures/rl_residual_linear.png \
        --group "residual S=0.5=runs/res/e0/lin/res-s0.5-*" --group "PPO=runs/seeds/ppo/*"

Each ``--group LABEL=GLOB`` is a setting: the run folders matching ``GLOB`` (each with the
``learning_curve.csv`` of `pneumatic_gym.studies.train_rl`), drawn as the median over its runs of the
evaluation IAE (median of the held training-evaluation episodes) against the environment steps, with the runs'
range shaded. The table printed gives per group the number of runs and the median over its runs of each
run's evaluation IAE (m s) at step 0, at its best, at its best after step 0 (a residual run's step 0
is its base), and at the end.
"""

from __future__ import annotations

import argparse
import csv
import glob
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pneumatic_gym.evaluation.io import write_atomic_path
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.results_tables import markdown_table


def read_curve(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, median eval IAE) of a run's ``learning_curve.csv``.

    Raises
    ------
    FileNotFoundError
        The run has no ``learning_curve.csv``.
    """
    path = Path(run) / "learning_curve.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing (a run of benchmarks.train_rl with --eval-freq > 0)")
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["timesteps"]) for r in rows])
    return steps, np.array([float(r["eval_iae_median"]) for r in rows])


def group_runs(spec: str) -> tuple[str, list[Path]]:
    """``LABEL=GLOB`` -> (label, the run folders the glob matches that have a learning curve).

    Raises
    ------
    ValueError
        No ``=`` in ``spec``, or no run folder matches.
    """
    label, sep, pattern = spec.rpartition("=")
    if not sep or not label:
        raise ValueError(f"--group must be LABEL=GLOB, got {spec!r}")
    runs = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "learning_curve.csv").is_file())
    if not runs:
        raise ValueError(f"--group {label!r}: no run folder with a learning_curve.csv matches {pattern!r}")
    return label, runs


def main(argv: Sequence[str] | None = None) -> int:
    """``pneumatic-gym rl-curves``: the figure and the table."""
    parser = argparse.ArgumentParser(prog=prog_name(), description=__doc__.split("\n")[0])
    parser.add_argument("--group", action="append", required=True, metavar="LABEL=GLOB")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    try:
        groups = [group_runs(g) for g in args.group]
    except ValueError as exc:
        parser.error(str(exc))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    rows = []
    for label, runs in groups:
        curves = [read_curve(r) for r in runs]
        steps = curves[0][0]
        n = min(len(c[0]) for c in curves)
        values = np.array([c[1][:n] for c in curves])
        ax.plot(steps[:n], np.median(values, axis=0), marker=".", label=f"{label} ({len(runs)})")
        if len(runs) > 1:
            ax.fill_between(steps[:n], values.min(axis=0), values.max(axis=0), alpha=0.15)
        start = np.median([c[1][0] for c in curves])
        best = np.median([c[1].min() for c in curves])
        trained = np.median([c[1][1:].min() if len(c[1]) > 1 else np.nan for c in curves])
        final = np.median([c[1][-1] for c in curves])
        rows.append([label, str(len(runs)), f"{start:.4f}", f"{best:.4f}", f"{trained:.4f}", f"{final:.4f}"])
    header = ["setting", "runs", "at step 0", "best", "best after step 0", "final"]
    print(markdown_table(header, rows))
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval IAE, median of the held episodes (m s)")
    ax.set_title(args.title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic_path(args.out, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
