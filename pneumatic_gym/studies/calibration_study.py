"""The calibration's figures: recovery of a hidden cylinder, the linear plant, speed, bad logs, verdicts.

Run from the repository root (each part prints its figures and PASS/FAIL against its target)::

    python -m benchmarks.calibration_study                  # recovery (with and without pressures),
                                                            # linear, bad logs
    python -m benchmarks.calibration_study --part recovery  # one part: recovery, position-only, linear,
                                                            # bad-logs
    python -m benchmarks.calibration_study --part speed     # 3 cold processes, one fit each
    python -m benchmarks.calibration_study --part verdicts  # the quick benchmark on the hidden and the
                                                            # calibrated plant (score --plant-params)

The hidden cylinder is `pneumatic_gym.studies.calibrate.DEMO_HIDDEN`: ``NonlinearParams(static_friction=9.0,
coulomb_friction=6.3, sonic_conductance=3.9e-9, dead_volume_p=8.0e-6, mass=1.5)``; three 20 s closed-loop
logs (PID on `setpoint_profile`) with 10 um position noise, 1 um quantisation and pressure noise of 0.5 %
of the reading are fitted from the defaults, a fourth is held out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pneumatic_gym.calibration import (
    ExperimentLog,
    calibrate,
    calibrate_linear,
    check_log,
    fit_percent,
    multisine,
    record,
    setpoint_profile,
)
from pneumatic_gym.nonlinear import NonlinearParams
from pneumatic_gym.plant import PlantParams
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.calibrate import DEMO_FIT, DEMO_HIDDEN, demo_logs

TOLERANCE = {
    "static_friction": 0.10,
    "coulomb_friction": 0.10,
    "sonic_conductance": 0.05,
    "dead_volume_p": 0.15,
    "mass": 0.05,
}
"""Largest relative error of each recovered field (the targets)."""


def _recovery_table(
    res, hidden: NonlinearParams, fields: Sequence[str], only: Sequence[str] | None = None
) -> bool:  # noqa: ANN001
    ok = True
    print(
        f"{'field':18s} {'hidden':>11s} {'fitted':>11s} {'error':>8s} {'target':>7s} {'SE':>10s} "
        f"{'err/SE':>7s}  verdict"
    )
    for f in fields:
        h, v, se = float(getattr(hidden, f)), float(getattr(res.params, f)), res.standard_errors[f]
        err = v / h - 1.0
        ratio = (v - h) / se if se > 0 else math.inf
        judged = only is None or f in only
        good = abs(err) <= TOLERANCE[f] and abs(ratio) <= 3.0
        ok &= good or not judged
        verdict = ("PASS" if good else "FAIL") if judged else "not identified (reported)"
        print(
            f"{f:18s} {h:11.4g} {v:11.5g} {100 * err:+7.3f}% {100 * TOLERANCE[f]:6.0f}% {se:10.3g} "
            f"{ratio:+7.2f}  {verdict}"
        )
    return ok


def part_recovery(position_only: bool = False) -> bool:
    """Fit the five fields to three logs of the hidden cylinder; score a fourth."""
    title = "position only" if position_only else "with pressures"
    print(f"\n== Recovery, {title} ==")
    t0 = time.perf_counter()
    logs = demo_logs(4, pressures=not position_only)
    print(f"recorded 4 closed-loop logs of 20 s in {time.perf_counter() - t0:.1f} s")
    res = calibrate(logs[:3], list(DEMO_FIT))
    print(
        f"solver: success={res.success} ({res.message}); {res.evaluations} evaluations, cost {res.cost:.6g}, "
        f"{res.wall_time:.1f} s, {res.segments} segments, {res.substeps} substeps"
    )
    flagged = {
        f
        for f in DEMO_FIT
        if any(w.startswith(f + ":") or f + " and" in w or "and " + f in w for w in res.warnings)
    }
    identifiable = [f for f in DEMO_FIT if f not in flagged]
    for w in res.warnings:
        print("warning:", w)
    ok = _recovery_table(res, DEMO_HIDDEN, DEMO_FIT, None if not position_only else identifiable)
    print("fit % on the fit's segments:", [{k: round(v, 2) for k, v in d.items()} for d in res.fit_percent])
    held = fit_percent(logs[3], res.params)
    free = fit_percent(logs[3], res.params, horizon=None)
    print(
        f"held-out log, 2 s segments: fit % { ({k: round(v, 2) for k, v in held.items()}) }; "
        f"free run: { ({k: round(v, 2) for k, v in free.items()}) }"
    )
    good = held["position"] >= 97.0
    print(f"held-out position fit % {held['position']:.2f} >= 97: {'PASS' if good else 'FAIL'}")
    if position_only:
        print(f"identifiable from position only (no warning): {identifiable}; not: {sorted(flagged)}")
    return ok and good and res.success


def part_linear() -> bool:
    """`calibrate_linear` on logs of the linear plant with a changed valve gain and damping."""
    print("\n== Linear plant ==")
    hidden = PlantParams(valve_gain=1.45e-4, damping=32.0)
    from controllers.pid import PID

    logs = [
        record(
            hidden,
            controller=PID(),
            setpoint=setpoint_profile(20.0, seed=20 + i),
            position_noise=1e-5,
            quantisation=1e-6,
            seed=200 + i,
        )
        for i in range(2)
    ]
    logs.append(record(hidden, voltage=multisine(10.0, 0.005, 0.3, seed=7), position_noise=1e-5, seed=9))
    t0 = time.perf_counter()
    fitted = calibrate_linear(logs)
    dt = time.perf_counter() - t0
    ok = True
    for name in ("k1", "k2"):
        h, v = getattr(hidden, name), getattr(fitted, name)
        good = abs(v / h - 1.0) <= 0.02
        ok &= good
        print(
            f"{name}: hidden {h:.6g}, fitted {v:.6g}, error {100 * (v / h - 1):+.3f} % (target 2 %): "
            f"{'PASS' if good else 'FAIL'}"
        )
    print(
        f"damping ratio: hidden {hidden.damping_ratio:.4f}, fitted {fitted.damping_ratio:.4f}; "
        f"fields valve_gain {fitted.valve_gain:.4g}, damping {fitted.damping:.4g}, mass {fitted.mass:.4g} "
        f"({dt:.1f} s)"
    )
    return ok


def part_bad_logs() -> bool:
    """Each bad log a ValueError naming the column and the first bad row."""
    print("\n== Bad logs ==")
    n = 400
    t = np.arange(n) * 0.005
    z = np.zeros(n)

    def with_(arr: np.ndarray, k: int, v: float) -> np.ndarray:
        a = arr.copy()
        a[k] = v
        return a

    uneven = t.copy()
    uneven[250:] += 0.001
    cases = {
        "NaN in position": lambda: ExperimentLog(t, z, with_(z, 123, np.nan)),
        "inf in voltage": lambda: ExperimentLog(t, with_(z, 77, np.inf), z),
        "time not increasing": lambda: ExperimentLog(with_(t, 50, t[49]), z, z),
        "uneven interval": lambda: ExperimentLog(uneven, z, z),
        "too few samples": lambda: ExperimentLog(t[:150], z[:150], z[:150]),
        "lengths differ": lambda: ExperimentLog(t, z, z[:-3]),
        "one pressure": lambda: ExperimentLog(t, z, z, p_p=z + 4e5),
        "position outside stroke": lambda: check_log(
            ExperimentLog(t, z, with_(z, 310, 0.12)), NonlinearParams()
        ),
        "voltage beyond max": lambda: check_log(ExperimentLog(t, with_(z, 5, 11.0), z), NonlinearParams()),
        "pressure outside 0..2 p_supply": lambda: check_log(
            ExperimentLog(t, z, z, p_p=with_(z + 4e5, 222, 1.3e6), p_n=z + 4e5), NonlinearParams()
        ),
    }
    ok = True
    for name, make in cases.items():
        try:
            make()
        except ValueError as exc:
            print(f"{name:32s} ValueError: {exc}")
            continue
        ok = False
        print(f"{name:32s} NOT REJECTED")
    resampled = ExperimentLog(uneven, z, z, resample=True)
    print(
        f"resample=True: {resampled.n} samples at {resampled.dt} s, "
        f"recorded as {resampled.metadata['resampled']}"
    )
    return ok


def part_speed(runs: int = 3) -> bool:
    """With-pressures calibration in a cold process (imports and compilation included: each run with an
    empty numba cache of its own), median of runs."""
    print("\n== Speed ==")
    with tempfile.TemporaryDirectory() as d:
        logs = demo_logs(3)
        paths = [str(log.to_npz(Path(d) / f"log{i}.npz")) for i, log in enumerate(logs)]
        code = (
            "import time; t0 = time.perf_counter(); import sys; from pneumatic_gym.calibration import "
            "ExperimentLog, calibrate; logs = [ExperimentLog.from_npz(p) for p in sys.argv[1:]]; "
            f"r = calibrate(logs, {list(DEMO_FIT)!r}); print(time.perf_counter() - t0, r.success)"
        )
        times = []
        for i in range(runs):
            t0 = time.perf_counter()
            cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            # an empty numba cache of its own: the run compiles the kernels, as a first run would
            env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(d) / f"numba-cache-{i}")}
            out = subprocess.run(
                [sys.executable, "-c", code, *paths], capture_output=True, text=True, check=True, env=env
            )
            wall = time.perf_counter() - t0
            cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
            inner, success = out.stdout.split()
            times.append(wall)
            print(
                f"run {i}: {wall:.1f} s wall (process start to exit; "
                f"{float(inner):.1f} s from the first import; {cpu:.1f} s of CPU), "
                f"converged {success}"
            )
    med = statistics.median(times)
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else ["?"]
    good = med <= 60.0 and max(times) <= 60.0
    print(
        f"median {med:.1f} s, max {max(times):.1f} s (target 60 s), load average {' '.join(load)}: "
        f"{'PASS' if good else 'FAIL'}"
    )
    return good


def _mean_iae(results: Path) -> dict[str, float]:
    doc = json.loads(results.read_text())
    by: dict[str, list[float]] = {}
    for r in doc["records"]:
        if r.get("iae") is not None:
            by.setdefault(r["controller"], []).append(float(r["iae"]))
    return {k: float(np.mean(v)) for k, v in by.items()}


def part_verdicts() -> bool:
    """The quick benchmark on the hidden and on the calibrated plant: IAE within 3 %, order kept."""
    print("\n== Same verdicts ==")
    from pneumatic_gym.studies import score

    ctrls = "fuzzy-pd,pid,afpdc,anfc"
    with tempfile.TemporaryDirectory() as d:
        logs = demo_logs(3)
        res = calibrate(logs, list(DEMO_FIT))
        files = {
            "hidden": DEMO_HIDDEN.save(Path(d) / "hidden.json"),
            "calibrated": res.save(Path(d) / "calib.json"),
        }
        iae = {}
        for name, f in files.items():
            out = Path(d) / name
            try:
                rc = score.main(
                    [
                        "--quick",
                        "--plant",
                        "nonlinear",
                        "--plant-params",
                        str(f),
                        "--controllers",
                        ctrls,
                        "--out",
                        str(out),
                        "--no-plots",
                    ]
                )
            except SystemExit as exc:  # argparse: the flag does not exist (yet)
                print(f"score --plant-params is not available here (exit {exc.code}): verdicts OPEN")
                return False
            if rc != 0:
                print(f"score failed with status {rc}")
                return False
            iae[name] = _mean_iae(out / "results.json")
    ok = True
    for c in iae["hidden"]:
        h, v = iae["hidden"][c], iae["calibrated"][c]
        good = abs(v / h - 1.0) <= 0.03
        ok &= good
        print(
            f"{c:10s} IAE hidden {h:.5g}, calibrated {v:.5g}, {100 * (v / h - 1):+.2f} % (3 %): "
            f"{'PASS' if good else 'FAIL'}"
        )
    names = list(iae["hidden"])
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            ha, hb = iae["hidden"][a], iae["hidden"][b]
            if abs(ha / hb - 1.0) > 0.03:
                kept = (ha < hb) == (iae["calibrated"][a] < iae["calibrated"][b])
                ok &= kept
                print(f"order {a} vs {b}: {'kept' if kept else 'CHANGED'}")
    return ok


FRICTION_DATA = Path(__file__).resolve().parents[2] / "docs" / "data" / "zillen-friction"
"""The measured friction subset of a checkout (not installed with the package)."""


def sliding_friction(path: Path, bore: float = 0.025) -> tuple[float, float]:
    """``(gauge pressure in bar, sliding friction in N)`` of one friction file of the Zillen data set.

    Friction is ``force - p A`` (the source's definition); the sliding friction is half the gap between
    its retracting and extending levels, each the median over the moving half of the samples.
    """
    d = np.loadtxt(path)[15:]  # the source drops the first 15 samples too
    t, x, p, force = d[:, 0] / 1e3, d[:, 4], d[:, 5], d[:, 6]
    friction = force - p * 1e5 * math.pi * (bore / 2) ** 2
    v = np.gradient(x, t)
    moving = np.abs(v) > np.median(np.abs(v))
    mid = friction.mean()
    upper = np.median(friction[moving & (friction > mid)])
    lower = np.median(friction[moving & (friction < mid)])
    return float(np.median(p)), float(0.5 * (upper - lower))


def part_friction_data() -> bool:
    """The defaults' friction against the measured 25 mm seal friction (docs/data/zillen-friction)."""
    print("\n== Measured seal friction (Zillen et al., CC0; O-ring, 25 mm bore) ==")
    rows = [sliding_friction(FRICTION_DATA / f"O-ring_{b}bar.csv") for b in (1, 3, 5, 7)]
    for p, f in rows:
        print(f"{p:5.2f} bar gauge: sliding friction {f:5.2f} N")
    ps, fs = np.array(rows).T
    slope, offset = np.polyfit(ps, fs, 1)
    default = NonlinearParams()
    p_rest = (default.rest_pressure - default.p_atm) / 1e5
    at_rest = offset + slope * p_rest
    print(
        f"linear fit: {offset:.2f} N + {slope:.2f} N/bar x gauge pressure; at the default rest pressure "
        f"({p_rest:.2f} bar gauge) {at_rest:.2f} N"
    )
    print(
        f"defaults: coulomb_friction {default.coulomb_friction} N, "
        f"static_friction {default.static_friction} N"
    )
    return bool(fs.min() <= default.static_friction and slope > 0)


PARTS = {
    "recovery": part_recovery,
    "position-only": lambda: part_recovery(position_only=True),
    "linear": part_linear,
    "bad-logs": part_bad_logs,
    "speed": part_speed,
    "verdicts": part_verdicts,
    "friction-data": part_friction_data,
}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=prog_name(), description=__doc__.split("\n")[0])
    ap.add_argument(
        "--part",
        action="append",
        choices=sorted(PARTS),
        help="run only these parts (default: recovery, position-only, linear, bad-logs)",
    )
    args = ap.parse_args(argv)
    parts = args.part or ["recovery", "position-only", "linear", "bad-logs"]
    verdicts = {p: PARTS[p]() for p in parts}
    print("\n== Summary ==")
    for p, ok in verdicts.items():
        print(f"{p:14s} {'PASS' if ok else 'FAIL'}")
    return 0 if all(verdicts.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
