"""The ``pneumatic-gym`` command line: one subcommand per study, each the study's own options.

    pneumatic-gym --help                      # every subcommand, one line each
    pneumatic-gym score --quick --out DIR     # the main job: the benchmark (pneumatic_gym.studies.score)
    pneumatic-gym SUB --help                  # the options of one study

Each subcommand hands the rest of the command line to its study's ``main(argv)``; from a checkout,
``python -m benchmarks.<module>`` runs the same function. `SUBCOMMANDS` is the table: a new study is
one entry, and an entry whose module is not installed is not offered.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Sequence

__all__ = ["SUBCOMMANDS", "available_subcommands", "main", "run_study"]

PROG = "pneumatic-gym"
"""The console script's name (``[project.scripts]`` in pyproject.toml)."""

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "score": ("score", "the benchmark: every controller on every scenario (results.json, CSV, plots)"),
    "reproduce": ("reproduce_paper", "the paper's figures and tables on the load-change scenario"),
    "tune": ("tune", "tune the hand-written controllers by the written protocol"),
    "train": ("train_rl", "train an SB3 agent (PPO, SAC, TD3, RecurrentPPO; residual) on either plant"),
    "calibrate": ("calibrate", "fit a plant's parameters to experiment logs"),
    "calibration-study": ("calibration_study", "the calibration's figures (recovery, speed, bad logs)"),
    "goal": ("rl_goal", "the RL goal and transfer tables from benchmark results"),
    "tables": ("results_tables", "the Markdown tables of the results report"),
    "throughput": ("throughput", "env and kernel throughput (steps per second)"),
    "rl-study": ("rl_study", "score and compare groups of trained RL runs (chatter, IAE)"),
    "rl-curves": ("rl_curves", "learning curves of groups of RL training runs (seeds of a setting)"),
    "rl-throughput": ("rl_throughput", "SB3 training throughput: the native vector env against Gymnasium's"),
    "startup": ("startup", "time to make and step the first env, warm and cold cache"),
    "main-job-time": ("main_job_time", "the main job's wall time against an older commit's, back to back"),
    "plant-comparison": ("plant_comparison", "one controller on the linear and the nonlinear plant (figure)"),
    "nonlinear-figures": ("nonlinear_figures", "figures of the nonlinear plant against the linear one"),
    "iae-bound": ("iae_bound", "the least IAE a controller can reach (an LP bound), beside the controllers'"),
    "ship-seeds": ("ship_seeds", "ship every training seed of a learned setting (checkpoints/<id>/seeds/)"),
    "pretrain-anfc": ("pretrain_anfc", "pre-train the ANFC's rule weights (the anfc-pretrained controller)"),
    "info-read-out": ("info_read_out", "the vector env's step time with its info dropped, held or read"),
    "ray-cost": ("ray_cost", "a local Ray instance's import, start, task and memory costs on this machine"),
}
"""Subcommand -> (module under `pneumatic_gym.studies`, one-line description)."""

_PACKAGE = "pneumatic_gym.studies"


def available_subcommands() -> dict[str, tuple[str, str]]:
    """The entries of `SUBCOMMANDS` whose study module is installed.

    Returns
    -------
    dict of str to (str, str)
        Subcommand -> (module name under `pneumatic_gym.studies`, description), in table order.

    Examples
    --------
    >>> "score" in available_subcommands()
    True
    """
    return {name: entry for name, entry in SUBCOMMANDS.items()
            if importlib.util.find_spec(f"{_PACKAGE}.{entry[0]}") is not None}  # fmt: skip


def run_study(module: str, argv: Sequence[str], prog: str) -> int:
    """Run ``pneumatic_gym.studies.<module>.main(argv)`` under the program name ``prog``.

    ``sys.argv`` is ``[prog, *argv]`` while it runs (the studies' usage and error lines and recorded
    command lines read it), then restored.

    Parameters
    ----------
    module : str
        The study's module name under `pneumatic_gym.studies` (``"score"``).
    argv : sequence of str
        The study's own options.
    prog : str
        The name its usage line shows (``"pneumatic-gym score"``, ``"python -m benchmarks.score"``).

    Returns
    -------
    int
        The study's exit status: what its ``main`` returned if an int, else 0.

    Raises
    ------
    SystemExit
        From the study's argument parser (``--help``: 0; a bad option: 2).

    Examples
    --------
    >>> run_study("startup", ["--help"], "pneumatic-gym startup")  # doctest: +SKIP
    """
    study = importlib.import_module(f"{_PACKAGE}.{module}")
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        result = study.main(list(argv))
    finally:
        sys.argv = saved
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def _usage(subcommands: dict[str, tuple[str, str]]) -> str:
    width = max(len(name) for name in subcommands)
    lines = [f"usage: {PROG} SUBCOMMAND [options]   ({PROG} SUBCOMMAND --help: its options)", "",
             "Pneumatic position control: the studies of pneumatic-gym (output under the current directory).",
             "", "subcommands:"]  # fmt: skip
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in subcommands.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pneumatic-gym`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        ``SUBCOMMAND [options]``; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The study's exit status; 0 for ``--help``; 2 for a missing or unknown subcommand.

    Examples
    --------
    >>> main(["--help"])  # doctest: +SKIP
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    subcommands = available_subcommands()
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(subcommands))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in subcommands:
        why = ("its study module is not installed" if name in SUBCOMMANDS
               else f"choose from {', '.join(subcommands)}")  # fmt: skip
        print(f"{PROG}: error: no subcommand {name!r} ({why})", file=sys.stderr)
        return 2
    return run_study(subcommands[name][0], rest, f"{PROG} {name}")


if __name__ == "__main__":
    sys.exit(main())
