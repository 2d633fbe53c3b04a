"""The comparison rule of the pins (`tests.pins`), and that the defects the pins exist for still fail them.

The tolerance must pass another CPU's last bits and still catch every change a pin is for: a flipped
claim margin, a moved scoring window and a changed trajectory are planted here, each against the stored
references, and each must miss them by more than `FAR` tolerances (a verdict: changed outright).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests import pins

ROOT = Path(__file__).resolve().parents[1]

FAR = 1e3
"""A planted defect misses its pin by more than this many tolerances."""


# -- the rule ----------------------------------------------------------------------------------------


def test_continuous_values_follow_the_allclose_formula() -> None:
    """Against `numpy.isclose` (the formula of ``assert_allclose``: ``|a - b| <= atol + rtol |b|``)."""
    rng = np.random.default_rng(0)
    want = np.concatenate([rng.lognormal(0.0, 8.0, 400) * rng.choice([-1, 1], 400), np.zeros(10), [1e-13]])
    for scale in (0.3, 0.99, 1.01, 3.0):
        got = want + scale * (pins.ATOL + pins.RTOL * np.abs(want)) * rng.choice([-1, 1], want.size)
        ok = np.isclose(got, want, rtol=pins.RTOL, atol=pins.ATOL)
        assert ok.all() == (scale < 1) and (~ok).all() == (scale > 1)
        ratios = [r for _, r in pins.deviations(got.tolist(), want.tolist())]
        np.testing.assert_array_equal(np.array(ratios) <= 1.0, ok)
        assert (pins.worst(got, want)[0] <= 1.0) == (scale < 1)  # the array form: its largest element
    # the stated rule: relative 1e-9, an absolute floor of 1e-12
    assert pins.worst(1.0 + 1e-8, 1.0)[0] > 1.0 > pins.worst(1.0 + 1e-10, 1.0)[0]
    assert pins.worst(-3e-12, 0.0)[0] > 1.0 > pins.worst(-3e-13, 0.0)[0]
    # the tolerance passes the last-bit differences seen between instruction sets (1e-15 relative)
    pins.assert_pinned(0.02903035950575236, 0.02903035950575234)
    pins.assert_pinned(0.0, 1e-17)  # near zero: the absolute floor


def test_times_agree_to_within_one_sample() -> None:
    dt = 0.005
    for late, ok in ((0, True), (1, True), (-1, True), (2, False), (-2, False)):
        got = {"settling_time": 0.5 + late * dt, "iae": 0.1}
        assert (pins.worst(got, {"settling_time": 0.5, "iae": 0.1}, times={"settling_time"},
                           time_step=dt)[0] <= 1.0) == ok, late  # fmt: skip
    # a time not named in `times` is a continuous value: one sample is far outside its tolerance
    assert pins.worst({"settling_time": 0.505}, {"settling_time": 0.5})[0] > FAR
    with pytest.raises(ValueError, match="time_step"):
        pins.deviations({"t": 1.0}, {"t": 1.0}, times={"t"})


@pytest.mark.parametrize(("got", "want"), [
    (True, False), (None, 0.3), (0.3, None), (1, True), (3, 4), ("holds", "held"), (math.nan, 0.0),
    ({"a": 1.0}, {"a": 1.0, "b": 2.0}), ([1.0, 2.0], [1.0]), (np.zeros(3), np.zeros(4)),
    (np.zeros(3, np.float32), np.zeros(3)), (np.array([True, False]), np.array([True, True])),
    (np.array([1.0, np.nan]), np.array([1.0, 2.0])), (math.inf, 1e308), (0.0, [0.0]),
])  # fmt: skip
def test_verdicts_counts_and_shapes_compare_exactly(got: Any, want: Any) -> None:
    assert pins.worst(got, want)[0] == math.inf
    with pytest.raises(AssertionError, match="differ"):
        pins.assert_pinned(got, want)


def test_exact_values_and_nan_pass_when_equal() -> None:
    plain = {"holds": [True, False, None], "n": 7, "claim": "x", "v": [math.nan, math.inf, 0.0]}
    pins.assert_pinned(json.loads(json.dumps(plain)), plain)  # as stored and loaded
    stored = {**plain, "a": np.array([1.0, np.nan], np.float32), "flags": np.array([True, False])}
    pins.assert_pinned({**plain, "a": np.array([1.0, np.nan], np.float32), "flags": np.array([True, False])},
                       stored)  # fmt: skip


def test_float32_values_get_one_float32_rounding() -> None:
    want = np.linspace(-1.0, 1.0, 101, dtype=np.float32)
    pins.assert_pinned(np.nextafter(want, np.float32(2.0)), want)  # one float32 ulp: rounding moved
    assert pins.worst(want * np.float32(1.000001), want)[0] > 1.0  # eight ulps: a change


def test_machine_block_names_cpu_simd_and_versions() -> None:
    m = pins.machine()
    assert m["cpu"] and m["architecture"]
    simd = m["numpy_simd"]
    assert set(simd) == {"baseline", "found", "not_found"} and not set(simd["found"]) & set(simd["not_found"])
    assert m["versions"]["numpy"] == np.__version__ and m["versions"]["python"] == sys.version.split()[0]
    for name in ("scipy", "numba", "llvmlite"):
        assert m["versions"][name]


# -- the planted defects ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    from tests.test_regression import REFERENCE

    return json.loads(REFERENCE.read_text())


@pytest.mark.pinned
def test_flipped_claim_margin_fails_the_pins(reference: dict[str, Any], monkeypatch) -> None:
    """``MARGIN`` negated: the tie on the recovery time (equal times) counts as a win; a verdict flips."""
    from pneumatic_gym.studies import reproduce_paper
    from tests.test_regression import CLAIM_FIELDS

    def claims() -> list[dict[str, Any]]:
        return [{f: c[f] for f in CLAIM_FIELDS} for c in reproduce_paper.summarize(reference["paper_phases"])]

    pins.assert_pinned(claims(), reference["claims"])  # the stored phases give the stored verdicts
    monkeypatch.setattr(reproduce_paper, "MARGIN", -reproduce_paper.MARGIN)
    ratio, where = pins.worst(claims(), reference["claims"])
    assert ratio == math.inf and where.endswith("holds"), (ratio, where)
    with pytest.raises(AssertionError, match="holds"):
        pins.assert_pinned(claims(), reference["claims"])


@pytest.mark.pinned
def test_moved_after_learning_window_fails_the_pins(reference: dict[str, Any], tmp_path, monkeypatch) -> None:
    """The quick ``paper-static`` ``after_learning`` window moved one period earlier, scored by
    ``benchmarks.score`` as the pinned run does: the still-learning ANFCs' IAEs move far outside the
    tolerance (a converged controller's periods are alike to about 1e-14: those pins alone would not)."""
    from pneumatic_gym.evaluation import scenarios
    from pneumatic_gym.studies import score
    from tests.test_regression import TIME_FIELDS, assert_records_pinned, record_entry, record_key, time_step

    quick = scenarios._QUICK["paper-static"]
    windows = {w.name: w for w in quick.windows}
    period = windows["after_learning"].stop - windows["after_learning"].start
    moved = replace(windows["after_learning"], start=windows["after_learning"].start - period,
                    stop=windows["after_learning"].stop - period)  # fmt: skip
    monkeypatch.setitem(
        scenarios._QUICK, "paper-static", replace(quick, windows=(windows["during_learning"], moved))
    )
    argv = ["--quick", "--controllers", "anfc,anfc-leaky,afpdc", "--scenarios", "paper-static", "--jobs", "1",
            "--no-plots", "--out", str(tmp_path)]  # fmt: skip
    assert score.main(argv) == 0
    got = {
        record_key(r): record_entry(r) for r in json.loads((tmp_path / "results.json").read_text())["records"]
    }
    want = {key: reference["records"][key] for key in got}
    ratio, where = max(
        pins.worst(got[k], want[k], times=TIME_FIELDS, time_step=time_step(k), where=k) for k in got
    )
    assert ratio > FAR and "after_learning" in where, (ratio, where)
    with pytest.raises(AssertionError, match="after_learning"):
        assert_records_pinned(got, want)


@pytest.mark.pinned
def test_changed_trajectory_fails_the_pins(monkeypatch) -> None:
    """The plant's damping changed by one part in a million: the recorded trajectory misses by far more
    than the tolerance (the float32 observations by the fewest tolerances, since theirs is the widest)."""
    from pneumatic_gym import PlantParams
    from tests import reference_trajectories as rt

    with np.load(rt.FIXTURE) as data:
        want = {k.split("/", 1)[1]: data[k] for k in data.files if k.startswith("single-default-limitNone/")}
    damping = PlantParams().damping * (1.0 + 1e-6)
    sets = [(n, {**kw, "params": PlantParams(damping=damping)} if n == "default" else kw, o, s)
            for n, kw, o, s in rt.OPTION_SETS]  # fmt: skip
    monkeypatch.setattr(rt, "OPTION_SETS", tuple(sets))
    got = dict(rt.configurations())["single-default-limitNone"]()
    ratio, where = pins.worst(got, want)
    assert ratio > FAR, (ratio, where)


# -- CI's second configuration ----------------------------------------------------------------------

KNOBS = (
    "NPY_DISABLE_CPU_FEATURES",
    "GLIBC_TUNABLES",
    "NUMBA_CPU_NAME",
    "NUMBA_CPU_FEATURES",
    "NUMBA_CACHE_DIR",
)
"""The second configuration's settings (`.ci/low_bits_env.py`); the first three change bits."""


def probe() -> dict[str, np.ndarray]:
    """Values whose last bits depend on NumPy's SIMD loops and numba's CPU target."""
    from tests import reference_trajectories as rt

    x = np.linspace(-20.0, 20.0, 20001)
    out = {}
    for name in ("exp", "sin", "cos", "tanh", "log1p", "arctan", "expm1"):
        f = getattr(np, name)
        arg = np.abs(x) if name == "log1p" else x
        out[f"numpy.{name}"] = f(arg)
        out[f"numpy.{name}[float32]"] = f(arg.astype(np.float32))
    out["numpy.power"] = np.power(np.abs(x) + 0.5, 1.7)
    run = dict(rt.configurations())["single-sine-limitNone"]()  # the compiled kernels
    out["numba.kernels"] = np.concatenate([run["obs"].ravel().astype(np.float64), run["position"]])
    return out


@pytest.mark.pinned
@pytest.mark.skipif(not any(k in os.environ for k in KNOBS[:3]), reason="the low-bit knobs are not set")
def test_low_bit_knobs_take_effect_and_report_what_they_changed(tmp_path) -> None:
    """Under `.ci/low_bits_env.py`'s settings: NumPy and numba took them, and which values changed their
    last bits against a run without them (a warning in the summary; none changed: said so, and the pins
    keep their tolerance all the same)."""
    import numba

    disabled = [f for f in os.environ.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split() if f]
    assert not set(disabled) & set(pins.numpy_simd()["found"]), "NumPy ignored NPY_DISABLE_CPU_FEATURES"
    if "NUMBA_CPU_NAME" in os.environ:
        assert numba.config.CPU_NAME == os.environ["NUMBA_CPU_NAME"]
    env = {k: v for k, v in os.environ.items() if k not in KNOBS}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    out = tmp_path / "plain.npz"
    code = f"import numpy as np; from tests.test_pins import probe; np.savez({str(out)!r}, **probe())"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True, timeout=600)
    with np.load(out) as data:
        plain = {k: data[k] for k in data.files}
    here = probe()
    changed = {k: int(np.sum(here[k] != plain[k])) for k in plain}
    knobs = ", ".join(f"{k}={os.environ[k]}" for k in KNOBS[:3] if k in os.environ)
    moved = {k: n for k, n in changed.items() if n}
    if moved:
        rel = {
            k: float(
                np.max(np.abs(here[k] - plain[k]) / np.maximum(np.abs(plain[k].astype(np.float64)), 1e-300))
            )
            for k in moved
        }
        lines = ", ".join(
            f"{k} ({n} of {plain[k].size}, by up to {rel[k]:.1e} relative)" for k, n in moved.items()
        )
        warnings.warn(f"{knobs} changed the last bits of {lines}", stacklevel=1)
    else:
        warnings.warn(f"{knobs} changed no bits on this machine: the pins are checked at this machine's bits "
                      "only here (the tolerance stays)", stacklevel=1)  # fmt: skip
    for k in moved:  # float64 values (the project's arithmetic) move in their last bits only
        if here[k].dtype == np.float64:
            pins.assert_pinned(here[k], plain[k], where=k)
