"""Calibrate the nonlinear plant to logged experiments: parameters, report and plots.

Run from the repository root::

    python -m benchmarks.calibrate run1.csv run2.csv run3.csv --fit static_friction,coulomb_friction,\\
        sonic_conductance,dead_volume_p,mass --out calib/
    python -m benchmarks.calibrate --demo --out calib-demo/      # logs from a hidden cylinder, then the fit

Each LOG is a CSV in `pneumatic_gym.calibration.ExperimentLog.to_csv`'s format (``time_s, voltage_V,
position_m[, p_p_Pa, p_n_Pa]``; other column names and units: ``--columns`` and ``--units``) or an ``.npz``
written by ``ExperimentLog.to_npz``. Writes into ``--out``:

- ``params.json``: the `CalibrationResult` (``NonlinearParams.load`` reads it, so ``--plant-params
  calib/params.json`` on score, tune, train_rl and reproduce_paper runs the studies on the cylinder);
- ``report.md``: fit % per log (and per held-out log, ``--heldout``), every fitted field with its standard
  error, start value and default, the correlations and the warnings;
- ``fit_<log>.png``: measured against simulated position and pressures, and the residuals, per log.

A fit that does not converge exits with status 1 and says why; bad input (a log that fails validation,
an unknown field) exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pneumatic_gym.calibration import (
    CalibrationResult,
    ExperimentLog,
    calibrate,
    fit_percent,
    record,
    setpoint_profile,
    simulate_log,
)
from pneumatic_gym.files import write_atomic, write_atomic_path
from pneumatic_gym.nonlinear import NonlinearParams
from pneumatic_gym.studies import prog_name

DEMO_HIDDEN = NonlinearParams(
    static_friction=9.0, coulomb_friction=6.3, sonic_conductance=3.9e-9, dead_volume_p=8.0e-6, mass=1.5
)
"""The demo's hidden cylinder (a 50 % stickier seal, a bigger valve, longer tubing on side p, more load)."""
DEMO_FIT = ("static_friction", "coulomb_friction", "sonic_conductance", "dead_volume_p", "mass")
DEMO_NOISE = {"position_noise": 1e-5, "quantisation": 1e-6, "pressure_noise": 0.005}
"""The demo's sensors: 10 um position noise, 1 um resolution, 0.5 % of reading pressure noise."""


def demo_logs(
    n: int = 4,
    duration: float = 20.0,
    hidden: NonlinearParams = DEMO_HIDDEN,
    seed: int = 0,
    pressures: bool = True,
) -> list[ExperimentLog]:
    """``n`` closed-loop logs (PID, `setpoint_profile`) recorded from ``hidden`` with the demo's sensors."""
    from controllers.pid import PID

    return [
        record(
            hidden,
            controller=PID(),
            setpoint=setpoint_profile(duration, seed=seed + i),
            pressures=pressures,
            seed=1000 + seed + i,
            metadata={"demo": True, "experiment": i},
            **DEMO_NOISE,
        )
        for i in range(n)
    ]


class _Progress:
    """tqdm over residual evaluations if installed, else a line every 20 evaluations."""

    def __init__(self, total: int) -> None:
        self.bar: Any = None
        self.t0 = time.perf_counter()
        try:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total,
                unit="eval",
                file=sys.stderr,
                mininterval=0.5,
                dynamic_ncols=True,
                desc="calibrate",
            )
        except ImportError:  # pragma: no cover - tqdm missing
            pass

    def __call__(self, n: int, cost: float) -> None:
        if self.bar is not None:
            if n > self.bar.total:
                self.bar.total = n
            self.bar.update(n - self.bar.n)
            self.bar.set_postfix(cost=f"{cost:.4g}", refresh=False)
        elif n % 20 == 0:
            print(
                f"calibrate: {n} evaluations, cost {cost:.4g}, {time.perf_counter() - self.t0:.0f} s",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _parse_map(items: Sequence[str] | None, what: str) -> dict[str, str]:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{what} entries are NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _parse_bounds(items: Sequence[str] | None) -> dict[str, tuple[float, float]]:
    out = {}
    for k, v in _parse_map(items, "--bounds").items():
        try:
            lo, hi = (float(x) for x in v.split(":"))
        except ValueError as exc:
            raise ValueError(f"--bounds {k}={v!r}: give LOW:HIGH in the field's SI unit") from exc
        out[k] = (lo, hi)
    return out


def read_log(
    path: str, columns: dict[str, str], units: dict[str, str], spring: float | None
) -> ExperimentLog:
    """A log file: ``.npz`` (`ExperimentLog.from_npz`) or CSV (`ExperimentLog.from_csv`)."""
    if path.endswith(".npz"):
        log = ExperimentLog.from_npz(path)
        if spring is not None:
            log = ExperimentLog(
                log.time, log.voltage, log.position, log.p_p, log.p_n, spring=spring, metadata=log.metadata
            )
        return log
    return ExperimentLog.from_csv(path, columns=columns or None, units=units or None, spring=spring)


def _fmt(x: float) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.4g}"


def report_markdown(
    res: CalibrationResult,
    names: Sequence[str],
    heldout: dict[str, dict[str, float]],
    hidden: NonlinearParams | None = None,
) -> str:
    """The Markdown report of a calibration (fit %, fields, correlations, warnings, solver)."""
    lines = ["# Calibration report", ""]
    lines += [
        f"Solver: {'converged' if res.success else 'DID NOT CONVERGE'} (status {res.status}: {res.message}); "
        f"cost {res.cost:.6g}, {res.evaluations} evaluations, {res.wall_time:.1f} s; {res.segments} segments "
        f"of {res.horizon} s, {res.substeps} substeps per sample.",
        "",
    ]
    channels = ["position", "p_p", "p_n"]
    lines += [
        "## Fit % per log",
        "",
        "100 (1 - ||y - y_sim|| / ||y - mean(y)||) on the fit's segments "
        "(held-out logs: segments of the same length from start states estimated from the log alone).",
        "",
    ]
    lines += [
        "| log | " + " | ".join(channels) + " | RMS position (um) |",
        "|---|" + "---|" * (len(channels) + 1),
    ]
    for name, fp, rr in zip(names, res.fit_percent, res.rms_residuals, strict=True):
        lines.append(
            f"| {name} | "
            + " | ".join(f"{fp[c]:.2f}" if c in fp else "-" for c in channels)
            + f" | {1e6 * rr['position']:.2f} |"
        )
    for name, fp in heldout.items():
        lines.append(
            f"| {name} (held out) | "
            + " | ".join(f"{fp[c]:.2f}" if c in fp else "-" for c in channels)
            + " | - |"
        )
    lines += ["", "## Fitted fields", ""]
    head = "| field | value | standard error | relative SE | start | default |"
    sep = "|---|---|---|---|---|---|"
    if hidden is not None:
        head += " hidden | error / SE |"
        sep += "---|---|"
    lines += [head, sep]
    rel = res.relative_standard_errors()
    default = NonlinearParams()
    for f in res.fields:
        v, se = float(getattr(res.params, f)), res.standard_errors[f]
        row = (
            f"| {f} | {v:.6g} | {_fmt(se)} | {100 * rel[f]:.2f} % | {res.start_values[f]:.6g} | "
            f"{getattr(default, f):.6g} |"
        )
        if hidden is not None:
            h = float(getattr(hidden, f))
            row += f" {h:.6g} | {(v - h) / se if se > 0 else math.inf:+.2f} |"
        lines.append(row)
    lines += ["", "## Correlations of the fitted fields", ""]
    lines += ["| | " + " | ".join(res.fields) + " |", "|---|" + "---|" * len(res.fields)]
    for i, f in enumerate(res.fields):
        lines.append(
            f"| {f} | " + " | ".join(f"{res.correlation[i, j]:+.2f}" for j in range(len(res.fields))) + " |"
        )
    lines += ["", "## Warnings", ""]
    lines += [f"- {w}" for w in res.warnings] or [
        "None: every fitted field is identified (relative SE <= 50 %, |correlation| <= 0.95)."
    ]
    return "\n".join(lines) + "\n"


def plot_log(path: Path, log: ExperimentLog, params: NonlinearParams, horizon: float, title: str) -> None:
    """Measured against simulated position (and pressures), and the residuals, in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sim = simulate_log(log, params, horizon)
    t = log.time - log.time[0]
    rows = 4 if log.has_pressures else 2
    fig, ax = plt.subplots(rows, 1, figsize=(9, 2.2 * rows), sharex=True)
    ax[0].plot(t, 1e3 * log.position, lw=0.8, label="measured")
    ax[0].plot(t, 1e3 * sim["position"], lw=0.8, label=f"simulated ({horizon} s segments)")
    ax[0].set_ylabel("position (mm)")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(t, 1e6 * (log.position - sim["position"]), lw=0.6, color="C3")
    ax[1].set_ylabel("residual (um)")
    if log.has_pressures:
        for i, c in enumerate(("p_p", "p_n")):
            ax[2].plot(t, getattr(log, c) / 1e5, lw=0.6, color=f"C{i}", label=f"{c} measured")
            ax[2].plot(t, sim[c] / 1e5, lw=0.8, color=f"C{i + 2}", label=f"{c} simulated")
            ax[3].plot(t, (getattr(log, c) - sim[c]) / 1e3, lw=0.5, color=f"C{i}", label=c)
        ax[2].set_ylabel("pressure (bar abs)")
        ax[2].legend(loc="upper right", fontsize=7, ncol=2)
        ax[3].set_ylabel("residual (kPa)")
        ax[3].legend(loc="upper right", fontsize=7)
    ax[-1].set_xlabel("time (s)")
    ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    write_atomic_path(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=prog_name(), description=__doc__.split("\n")[0])
    ap.add_argument("logs", nargs="*", metavar="LOG", help="log files (CSV or .npz)")
    ap.add_argument("--fit", help="comma-separated NonlinearParams fields to fit")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--initial", help="NonlinearParams JSON to start from (default: the defaults)")
    ap.add_argument(
        "--bounds", nargs="*", metavar="FIELD=LOW:HIGH", help="bounds of fitted fields (SI units)"
    )
    ap.add_argument("--horizon", type=float, default=1.0, help="segment length (s), default 1")
    ap.add_argument("--position-only", action="store_true", help="ignore logged pressures")
    ap.add_argument("--loss", default="linear", help="least_squares loss: linear, soft_l1, huber, cauchy")
    ap.add_argument("--max-nfev", type=int, default=200, help="evaluation limit of the solver")
    ap.add_argument("--heldout", nargs="*", default=[], metavar="LOG", help="logs scored, not fitted")
    ap.add_argument(
        "--columns", nargs="*", metavar="NAME=COLUMN", help="CSV column names, e.g. position=x_mm"
    )
    ap.add_argument(
        "--units", nargs="*", metavar="NAME=UNIT", help="CSV units, e.g. position=mm p_p='bar gauge'"
    )
    ap.add_argument(
        "--spring", type=float, help="load spring (N/m) of every log (default: the file's, or 1000)"
    )
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    ap.add_argument(
        "--demo",
        action="store_true",
        help="record 3 logs (and a held-out fourth) from a hidden cylinder, then calibrate to them",
    )
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 converged, 1 not converged (the reason printed), 2 bad input."""
    args = parse_args(argv)
    out = Path(args.out)
    hidden = None
    try:
        columns, units = _parse_map(args.columns, "--columns"), _parse_map(args.units, "--units")
        bounds = _parse_bounds(args.bounds)
        initial = NonlinearParams.load(args.initial) if args.initial else NonlinearParams()
        if args.demo:
            hidden = DEMO_HIDDEN
            fields = list(DEMO_FIT) if not args.fit else [f.strip() for f in args.fit.split(",") if f.strip()]
            print("demo: recording 4 closed-loop logs of 20 s from the hidden cylinder", file=sys.stderr)
            logs_all = demo_logs(4, pressures=not args.position_only)
            paths = []
            for i, log in enumerate(logs_all):
                paths.append(str(log.to_csv(out / "logs" / f"demo_{i}.csv")))
            log_paths, held_paths = paths[:3], paths[3:]
            logs, held = logs_all[:3], logs_all[3:]
        else:
            if not args.logs:
                raise ValueError("give at least one LOG (or --demo)")
            if not args.fit:
                raise ValueError("--fit FIELDS is required (comma-separated NonlinearParams fields)")
            fields = [f.strip() for f in args.fit.split(",") if f.strip()]
            log_paths, held_paths = list(args.logs), list(args.heldout)
            logs = [read_log(p, columns, units, args.spring) for p in log_paths]
            held = [read_log(p, columns, units, args.spring) for p in held_paths]
    except (ValueError, FileNotFoundError) as exc:
        print(f"{prog_name()}: error: {exc}", file=sys.stderr)
        return 2
    bar = _Progress(args.max_nfev)
    try:
        res = calibrate(
            logs,
            fields,
            initial=initial,
            bounds=bounds or None,
            horizon=args.horizon,
            use_pressures=not args.position_only,
            loss=args.loss,
            max_nfev=args.max_nfev,
            progress=bar,
        )
    except ValueError as exc:
        bar.close()
        print(f"{prog_name()}: error: {exc}", file=sys.stderr)
        return 2
    bar.close()
    names = [Path(p).stem for p in log_paths]
    heldout = {
        Path(p).stem: fit_percent(log, res.params, horizon=args.horizon)
        for p, log in zip(held_paths, held, strict=True)
    }
    res.save(out / "params.json")
    text = report_markdown(res, names, heldout, hidden)
    write_atomic(out / "report.md", lambda f: f.write(text))
    if not args.no_plots:
        for name, log in list(zip(names, logs, strict=True)) + list(zip(heldout, held, strict=True)):
            plot_log(
                out / f"fit_{name}.png", log, res.params, args.horizon, f"{name}: measured and simulated"
            )
    print(text)
    print(f"wrote {out / 'params.json'}, {out / 'report.md'}" + ("" if args.no_plots else " and the plots"))
    if not res.success:
        print(
            f"{prog_name()}: the fit did not converge: {res.message} (status {res.status}, "
            f"{res.evaluations} evaluations; raise --max-nfev, narrow --bounds or fit fewer fields)",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
