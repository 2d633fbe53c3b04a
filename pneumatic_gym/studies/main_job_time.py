"""The main job's wall time against an older commit's, measured back to back on this machine.

Run from the repository root::

    python -m benchmarks.main_job_time                       # against 494a4a5, the default run
    python -m benchmarks.main_job_time --jobs1 --write-costs pneumatic_gym/studies/cell_costs.json
    python -m benchmarks.main_job_time --pairs 3             # three pairs back to back: the median ratio

It makes a ``git worktree`` of ``--baseline`` in a temporary folder, runs ``python -m benchmarks.score
--no-plots --out DIR`` there (that commit's code), then the same command in this checkout, and prints
both wall times (``--pairs N``: N such pairs, one after the other, and the median ratio), their CPU
times (every process of the run), their ratios and the load average around each run (on a machine
shared with other work a run on two processes takes a larger share of it than a run on one: the CPU
times tell the work apart from the share). It then compares the two runs' records field for field on
the controllers both score (the benchmark's numbers are meant to stay the same; the controllers only
this checkout scores are named), reads each run's progress log (``--progress-log``) to show how far the
progress bar's time left was from the truth after the first 10 % of the run, and with ``--jobs1`` runs
this checkout once more with ``--jobs 1`` and checks its records equal the default run's.
``--write-costs FILE`` stores the default run's cell times as the progress bar's cost table
(`pneumatic_gym.studies.score.cost_table`). Extra ``score`` arguments go after ``--`` (both runs get
them). Pause other work on the machine for a timing you quote.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.jobs import progress_log_check

__all__ = ["compare_records", "main", "timed_score"]


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover - no load average on this OS
        return "n/a"


def timed_score(cwd: Path, out: Path, extra: Sequence[str] = ()) -> dict[str, Any]:
    """Run ``python -m benchmarks.score --no-plots --out OUT [extra]`` in ``cwd``; its wall time and load.

    Returns ``{"wall_s", "cpu_s", "load_before", "load_after", "results"}`` (``cpu_s``: user + system
    time of the run and every process it started; ``results``: its results.json).
    Raises ``RuntimeError`` with the run's last output lines if it fails.
    """
    cmd = [sys.executable, "-m", "benchmarks.score", "--no-plots", "--out", str(out), *extra]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the checkout's own code
    before = _load()
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - usage.ru_utime) + (after.ru_stime - usage.ru_stime)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-20:])
        raise RuntimeError(f"{' '.join(cmd)} in {cwd} failed ({proc.returncode}):\n{tail}")
    results = json.loads((out / "results.json").read_text())
    return {"wall_s": wall, "cpu_s": cpu, "load_before": before, "load_after": _load(), "results": results}


def compare_records(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]) -> list[str]:
    """The differences of two runs' records, field for field (an empty list: identical).

    Records are matched by (controller, scenario, seed); every field of each, windows included.
    """

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r.get("controller"), r.get("scenario"), r.get("seed"))

    left, right = {key(r): r for r in a}, {key(r): r for r in b}
    out = [f"only in the first run: {k}" for k in left.keys() - right.keys()]
    out += [f"only in the second run: {k}" for k in right.keys() - left.keys()]

    def walk(x: Any, y: Any, where: str) -> None:
        if isinstance(x, dict) and isinstance(y, dict):
            for f in sorted(set(x) | set(y)):
                walk(x.get(f, "<missing>"), y.get(f, "<missing>"), f"{where}.{f}")
        elif x != y:
            out.append(f"{where}: {x!r} != {y!r}")

    for k in sorted(left.keys() & right.keys(), key=str):
        walk(left[k], right[k], "/".join(map(str, k)))
    if not out and [key(r) for r in a] != [key(r) for r in b]:
        out.append("the same records in another order")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 if the runs' records are identical, 1 otherwise."""
    parser = argparse.ArgumentParser(prog=prog_name(),
                                     description=__doc__.split("\n\n")[0])  # fmt: skip
    parser.add_argument("--baseline", default="494a4a5", help="the commit to time against (default 494a4a5)")
    parser.add_argument("--jobs1", action="store_true",
                        help="also run this checkout with --jobs 1 and compare its records")
    parser.add_argument("--write-costs", default=None, metavar="FILE",
                        help="write the default run's cell times as the progress bar's cost table")
    parser.add_argument("--pairs", type=int, default=1, metavar="N",
                        help="N back-to-back pairs (baseline, then this checkout); the median ratio")
    parser.add_argument("score_args", nargs="*", help="extra benchmarks.score arguments (after --)")
    args = parser.parse_args(argv)
    if args.pairs < 1:
        parser.error(f"--pairs must be at least 1, got {args.pairs}")
    root = Path.cwd()  # the checkout to time: run from its root
    with tempfile.TemporaryDirectory(prefix="main-job-time-") as tmp:
        tmp_path = Path(tmp)
        base_tree = tmp_path / "baseline"
        subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(base_tree), args.baseline],
                       check=True, capture_output=True)  # fmt: skip
        command = " ".join(["python -m benchmarks.score --no-plots", *args.score_args])
        ratios: list[float] = []
        logs: list[Path] = []
        try:
            for pair in range(1, args.pairs + 1):
                label = f"pair {pair}/{args.pairs}: " if args.pairs > 1 else ""
                print(f"{label}baseline {args.baseline}: {command}", flush=True)
                # a fresh output folder per run: a folder with results would be resumed, not run
                base = timed_score(base_tree, tmp_path / f"base-out-{pair}", args.score_args)
                print(f"  {base['wall_s']:.1f} s wall, {base['cpu_s']:.1f} s CPU (load average "
                      f"{base['load_before']} -> {base['load_after']})", flush=True)  # fmt: skip
                print(f"{label}this checkout: the same command", flush=True)
                logs.append(tmp_path / f"progress-{pair}.jsonl")
                new = timed_score(root, tmp_path / f"new-out-{pair}",
                                  [*args.score_args, "--progress-log", str(logs[-1])])  # fmt: skip
                print(f"  {new['wall_s']:.1f} s wall, {new['cpu_s']:.1f} s CPU (load average "
                      f"{new['load_before']} -> {new['load_after']}), --jobs "
                      f"{new['results']['provenance'].get('jobs')}", flush=True)  # fmt: skip
                ratios.append(new["wall_s"] / base["wall_s"])
                print(f"  ratio (this / baseline): wall {ratios[-1]:.3f}, "
                      f"CPU {new['cpu_s'] / base['cpu_s']:.3f}", flush=True)  # fmt: skip
        finally:
            subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(base_tree)],
                           check=False, capture_output=True)  # fmt: skip
        if args.pairs > 1:
            import statistics

            print(f"wall ratio over {args.pairs} pairs: median {statistics.median(ratios):.3f} "
                  f"(from {min(ratios):.3f} to {max(ratios):.3f})")  # fmt: skip
        for pair, log in enumerate(logs, 1):
            rows = progress_log_check(log)
            if not rows:
                continue
            worst = max(rows, key=lambda r: max(r["ratio"], 1.0 / r["ratio"]))
            label = f"pair {pair}: " if args.pairs > 1 else ""
            print(f"{label}progress bar after 10 % of the run: predicted / actual time left from "
                  f"{min(r['ratio'] for r in rows):.2f} to {max(r['ratio'] for r in rows):.2f} "
                  f"(worst at {worst['t']:.1f} s: {worst['predicted']:.1f} s predicted, "
                  f"{worst['actual']:.1f} s actual; {len(rows)} predictions)")  # fmt: skip
        # the controllers both commits score (this checkout may score more: its own are listed)
        base_ids = {r["controller"] for r in base["results"]["records"]}
        new_records = new["results"]["records"]
        extra = sorted({r["controller"] for r in new_records} - base_ids)
        common = [r for r in new_records if r["controller"] in base_ids]
        diffs = compare_records(base["results"]["records"], common)
        if extra:
            print(f"controllers the baseline does not score: {', '.join(extra)} "
                  f"({len(new_records) - len(common)} records, not compared)")  # fmt: skip
        print(f"records against the baseline: {len(common)} records, "
              + ("identical, field for field" if not diffs else f"{len(diffs)} differences:"))
        for line in diffs[:20]:
            print(f"  {line}")
        status = 0 if not diffs else 1
        if args.jobs1:
            one = timed_score(root, tmp_path / "jobs1-out", [*args.score_args, "--jobs", "1"])
            diffs1 = compare_records(new["results"]["records"], one["results"]["records"])
            print(f"--jobs 1 ({one['wall_s']:.1f} s wall, {one['cpu_s']:.1f} s CPU) against the default run: "
                  + ("identical records" if not diffs1 else f"{len(diffs1)} differences"))
            for line in diffs1[:20]:
                print(f"  {line}")
            status = status or (1 if diffs1 else 0)
        if args.write_costs:
            from pneumatic_gym.files import write_atomic
            from pneumatic_gym.studies.score import cost_table

            doc = cost_table(new["results"])
            write_atomic(Path(args.write_costs), lambda f: f.write(json.dumps(doc, indent=1) + "\n"))
            print(f"wrote {args.write_costs}")
    return status


if __name__ == "__main__":
    sys.exit(main())
