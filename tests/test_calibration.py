"""The calibration library: logs (validation, files), recording, the fit, fit %, the linear fit, the command.

Independent references: ``scipy.integrate.solve_ivp`` on `nonlinear.derivative` for the recorder,
``scipy.signal.dlsim`` of the linear plant's ZOH for the linear recorder, the hidden parameters a log was
recorded from for the fits, the fit % formula evaluated by hand.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from pneumatic_gym.calibration import (
    CSV_COLUMNS,
    ExperimentLog,
    calibrate,
    calibrate_linear,
    chirp,
    fit_percent,
    multisine,
    prbs,
    record,
    setpoint_profile,
    steps,
)
from pneumatic_gym.loads import SpringSchedule
from pneumatic_gym.nonlinear import NonlinearParams, derivative
from pneumatic_gym.plant import PlantParams, to_scipy

DT = 0.005
N = 400
T = np.arange(N) * DT
Z = np.zeros(N)


def _with(a: np.ndarray, k: int, v: float) -> np.ndarray:
    b = np.array(a, dtype=float)
    b[k] = v
    return b


# -- ExperimentLog validation ----------------------------------------------------------------------

_UNEVEN = T.copy()
_UNEVEN[250:] += 0.001


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: ExperimentLog(T, Z, _with(Z, 123, np.nan)), ["'position'", "row 123"]),
        (lambda: ExperimentLog(T, _with(Z, 77, np.inf), Z), ["'voltage'", "row 77"]),
        (lambda: ExperimentLog(T, Z, Z, p_p=_with(Z, 9, np.nan) + 4e5, p_n=Z + 4e5), ["'p_p'", "row 9"]),
        (lambda: ExperimentLog(_with(T, 50, T[49]), Z, Z), ["'time'", "row 50", "strictly increasing"]),
        (lambda: ExperimentLog(_UNEVEN, Z, Z), ["'time'", "row 250", "1 %"]),
        (lambda: ExperimentLog(T[:150], Z[:150], Z[:150]), ["'time'", "150 rows", "200"]),
        (lambda: ExperimentLog(T, Z, Z[:-3]), ["'position'", "row 397"]),
        (lambda: ExperimentLog(T, Z, Z, p_p=Z + 4e5), ["'p_n'", "both"]),
        (lambda: ExperimentLog(T, Z, Z, p_n=Z + 4e5), ["'p_p'", "both"]),
    ],
)
def test_bad_logs_name_column_and_row(make, words):  # noqa: ANN001
    with pytest.raises(ValueError) as exc:
        make()
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


@pytest.mark.parametrize(
    "log, words",
    [
        (ExperimentLog(T, Z, _with(Z, 310, 0.12)), ["log 0", "'position'", "row 310", "stroke"]),
        (ExperimentLog(T, _with(Z, 5, -10.5), Z), ["log 0", "'voltage'", "row 5", "max_voltage"]),
        (ExperimentLog(T, Z, Z, p_p=Z + 4e5, p_n=_with(Z + 4e5, 222, -1.0)), ["'p_n'", "row 222"]),
        (
            ExperimentLog(T, Z, Z, p_p=_with(Z + 4e5, 17, 1.3e6), p_n=Z + 4e5),
            ["'p_p'", "row 17", "2 p_supply"],
        ),
    ],
)
def test_calibrate_rejects_what_the_plant_cannot_produce(log, words):  # noqa: ANN001
    with pytest.raises(ValueError) as exc:
        calibrate([log], ["mass"])
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_resample_is_explicit_and_recorded():
    u = np.where(T < 1.0, 1.0, -1.0)
    log = ExperimentLog(_UNEVEN, u, np.sin(_UNEVEN), resample=True)
    assert log.metadata["resampled"]["from_samples"] == N
    assert log.metadata["resampled"]["first_uneven_row"] == 250
    assert np.allclose(np.diff(log.time), DT, rtol=1e-9, atol=0.0)
    assert np.allclose(log.position, np.sin(log.time), atol=1e-4)  # interpolated
    # the voltage is held: each resampled value is one the log applied at or before that time
    held = np.searchsorted(_UNEVEN, log.time, side="right") - 1
    assert np.array_equal(log.voltage, u[held])


def test_unknown_or_unfittable_field():
    log = ExperimentLog(T, Z, Z)
    with pytest.raises(ValueError, match="'masss'.*not a NonlinearParams field"):
        calibrate([log], ["masss"])
    with pytest.raises(ValueError, match="'null_pressure'"):
        calibrate([log], ["null_pressure"])


# -- files -----------------------------------------------------------------------------------------


def _log(pressures: bool = True) -> ExperimentLog:
    rng = np.random.default_rng(0)
    return ExperimentLog(
        T + 0.5,
        rng.uniform(-3, 3, N),
        rng.uniform(-0.05, 0.05, N),
        *((rng.uniform(2e5, 6e5, N), rng.uniform(2e5, 6e5, N)) if pressures else ()),
        spring=SpringSchedule(1000.0, 2500.0, 1.0),
        metadata={"rig": "bench 2"},
    )


def test_csv_and_npz_round_trip_bit_for_bit(tmp_path):
    log = _log()
    for back in (
        ExperimentLog.from_csv(log.to_csv(tmp_path / "a.csv")),
        ExperimentLog.from_npz(log.to_npz(tmp_path / "a.npz")),
    ):
        for c in ("time", "voltage", "position", "p_p", "p_n"):
            assert np.array_equal(getattr(back, c), getattr(log, c)), c
        assert back.spring == log.spring
        assert back.metadata["rig"] == "bench 2"
    header = [line for line in (tmp_path / "a.csv").read_text().splitlines() if not line.startswith("#")][0]
    assert header == ",".join(CSV_COLUMNS.values())


def test_csv_other_names_and_units(tmp_path):
    log = _log()
    f = tmp_path / "rig.csv"
    with open(f, "w") as fh:
        fh.write("t [ms];u;x [mm];pA [bar g];pB [kPa]\n")
        for k in range(N):
            row = (
                1e3 * log.time[k],
                log.voltage[k],
                1e3 * log.position[k],
                (log.p_p[k] - 1.013e5) / 1e5,
                log.p_n[k] / 1e3,
            )
            fh.write(";".join(repr(float(v)) for v in row) + "\n")
    columns = {"time": "t [ms]", "voltage": "u", "position": "x [mm]", "p_p": "pA [bar g]", "p_n": "pB [kPa]"}
    back = ExperimentLog.from_csv(
        f,
        delimiter=";",
        spring=1000.0,
        columns=columns,
        units={"time": "ms", "position": "mm", "p_p": "bar gauge", "p_n": "kPa"},
    )
    assert np.allclose(back.time, log.time, rtol=1e-14)
    assert np.allclose(back.position, log.position, rtol=1e-14)
    assert np.allclose(back.p_p, log.p_p, rtol=1e-13)
    assert np.allclose(back.p_n, log.p_n, rtol=1e-14)
    with pytest.raises(ValueError, match="unit 'psi'"):
        ExperimentLog.from_csv(f, delimiter=";", columns=columns, units={"p_p": "psi"})
    with pytest.raises(ValueError, match="no column 'time_s'"):
        ExperimentLog.from_csv(f, delimiter=";")


# -- excitation and recording ------------------------------------------------------------------------


def test_excitation_signals():
    u = prbs(2.0, DT, 1.5, hold=0.05, seed=1)
    assert set(np.abs(u)) == {1.5} and u.size == 401
    assert np.all(u.reshape(-1)[:400].reshape(40, 10).std(axis=1) == 0.0)  # constant over each clock period
    c = chirp(4.0, DT, 2.0, f0=0.5, f1=5.0)
    crossings = np.flatnonzero(np.diff(np.sign(c[1:])) != 0)
    half_periods = np.diff(crossings)  # samples per half period: 1 / (2 f dt), from 0.5 Hz up to 5 Hz
    assert half_periods[-1] == pytest.approx(1.0 / (2 * 5.0 * DT), rel=0.2)
    assert half_periods[0] > 3 * half_periods[-1]
    m = multisine(2.0, DT, 1.0, frequencies=[1.0, 3.0], seed=0)
    spec = np.abs(np.fft.rfft(m[:400]))
    assert set(np.argsort(spec)[-2:]) == {2, 6}  # 1 Hz and 3 Hz bins at 0.5 Hz resolution
    s = steps(5.0, DT, 0.05, hold=(0.5, 0.5), seed=2)
    assert np.count_nonzero(np.diff(s)) <= 10
    assert np.abs(setpoint_profile(10.0, seed=3)).max() <= 0.06 * 1.15 + 1e-12


def test_record_open_loop_matches_solve_ivp():
    """The recorder (the compiled kernel) against scipy's adaptive integrator on `derivative`."""
    p = NonlinearParams.ideal()
    u = 3.0 * np.sin(2 * np.pi * 2.0 * np.arange(200) * DT)
    log = record(p, voltage=u)
    x = np.empty(51)
    state = p.rest_state
    x[0] = state[2]
    for k in range(50):
        sol = solve_ivp(lambda t, s: derivative(p, s, u[k]), (0.0, DT), state, rtol=1e-9, atol=1e-9)  # noqa: B023
        state = sol.y[:, -1]
        x[k + 1] = state[2]
    assert np.max(np.abs(log.position[:51] - x)) < 1e-6 * np.max(np.abs(x)) + 1e-9


def test_record_linear_matches_scipy_dlsim():
    p = PlantParams(valve_gain=1.3e-4)
    u = 0.5 * np.sin(2 * np.pi * 2.0 * np.arange(300) * DT)
    log = record(p, voltage=u)
    _, y, _ = signal.dlsim(to_scipy(p, DT), u)
    assert np.allclose(log.position, y[:, 0], atol=1e-10, rtol=1e-9)


def test_record_noise_quantisation_and_closed_loop():
    from controllers.pid import PID

    p = NonlinearParams()
    sp = np.where(np.arange(600) * DT < 0.5, 0.0, 0.03)
    clean = record(p, controller=PID(), setpoint=sp)
    noisy = record(
        p, controller=PID(), setpoint=sp, position_noise=1e-5, quantisation=1e-6, pressure_noise=0.005, seed=3
    )
    assert abs(clean.position[-1] - 0.03) < 2e-3  # the PID follows the step
    assert np.allclose(noisy.position / 1e-6, np.round(noisy.position / 1e-6), atol=1e-6)
    early = slice(0, 90)  # at rest before the step: the noise alone
    assert 0.5e-5 < np.std(noisy.position[early]) < 2e-5
    rel = noisy.p_p[early] / clean.p_p[early] - 1.0
    assert 0.003 < np.std(rel) < 0.008
    assert np.array_equal(
        record(p, controller=PID(), setpoint=sp, position_noise=1e-5, seed=3).position,
        record(p, controller=PID(), setpoint=sp, position_noise=1e-5, seed=3).position,
    )


# -- fit % -------------------------------------------------------------------------------------------


def test_fit_percent_free_run_of_the_true_plant_is_exact():
    """A noise-free log starting at rest, scored against its own plant: the same kernel, 100 %."""
    p = NonlinearParams()
    u = np.concatenate([np.zeros(30), multisine(3.0, DT, 2.0, seed=5)])
    log = record(p, voltage=u)
    fp = fit_percent(log, p, horizon=None)
    assert fp["position"] == pytest.approx(100.0, abs=1e-9)
    assert fp["p_p"] == pytest.approx(100.0, abs=1e-9)
    other = fit_percent(log, p.replace(sonic_conductance=3e-9), horizon=None)["position"]
    y, yh = log.position, record(p.replace(sonic_conductance=3e-9), voltage=u).position
    by_hand = 100.0 * (1.0 - np.sqrt(np.sum((y - yh) ** 2)) / np.sqrt(np.sum((y - y.mean()) ** 2)))
    assert other == pytest.approx(by_hand, rel=1e-9)
    assert other < 90.0


# -- the fit -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hidden_logs():
    from controllers.pid import PID

    hidden = NonlinearParams(mass=1.4, sonic_conductance=3.2e-9)
    logs = [
        record(
            hidden,
            controller=PID(),
            setpoint=setpoint_profile(4.0, seed=s),
            position_noise=1e-5,
            pressure_noise=0.005,
            seed=10 + s,
        )
        for s in range(2)
    ]
    return hidden, logs


def test_calibrate_recovers_hidden_fields(hidden_logs, tmp_path):
    hidden, logs = hidden_logs
    res = calibrate(logs, ["mass", "sonic_conductance"], horizon=1.0)
    assert res.success
    for f in ("mass", "sonic_conductance"):
        v, h = getattr(res.params, f), getattr(hidden, f)
        assert abs(v / h - 1.0) < 0.03, (f, v, h)
        assert 0.0 < res.standard_errors[f] < 0.05 * h
        assert res.start_values[f] == getattr(NonlinearParams(), f)
    assert all(d["position"] > 97.0 for d in res.fit_percent)
    assert set(res.fit_percent[0]) == {"position", "p_p", "p_n"}
    assert res.correlation.shape == (2, 2) and res.correlation[0, 0] == 1.0
    # the result file: NonlinearParams.load reads it back exactly
    f = res.save(tmp_path / "calib.json")
    assert NonlinearParams.load(f) == res.params
    doc = json.loads(f.read_text())
    assert doc["format"] == "pneumatic-gym.CalibrationResult" and doc["version"] == 1
    assert doc["params_format"] == "pneumatic-gym.NonlinearParams"
    assert set(doc["params"]) == {f.name for f in __import__("dataclasses").fields(NonlinearParams)}
    assert doc["standard_errors"]["mass"] == res.standard_errors["mass"]


def test_calibrate_error_within_its_standard_errors_on_a_sticky_cylinder():
    """The demo's sticky cylinder (9 N breakaway), one 8 s log: the position residuals are the sensor's
    noise and each field's error is within 3 of its standard errors. The fit integrates with at least
    the fitted plant's own substep count (the count `record` and the envs use), converges every
    segment's start state and ends on the cost's envelope, not in a pit of its stick-event jumps:
    without that, the residuals were 36 um and the dead volume 25 standard errors off."""
    from controllers.pid import PID
    from pneumatic_gym.kernels.nonlinear import substeps_for

    hidden = NonlinearParams(
        static_friction=9.0, coulomb_friction=6.3, sonic_conductance=3.9e-9, dead_volume_p=8.0e-6, mass=1.5
    )
    log = record(
        hidden,
        controller=PID(),
        setpoint=setpoint_profile(8.0, seed=2),
        position_noise=1e-5,
        quantisation=1e-6,
        pressure_noise=0.005,
        seed=102,
    )
    fields = ["dead_volume_p", "sonic_conductance"]
    default = NonlinearParams()
    res = calibrate([log], fields, initial=hidden.replace(**{f: getattr(default, f) for f in fields}))
    assert res.success, res.message
    assert res.substeps >= substeps_for(res.params, log.dt, 1000.0)
    assert res.rms_residuals[0]["position"] < 1.3e-5, res.rms_residuals
    for f in fields:
        err = getattr(res.params, f) - getattr(hidden, f)
        assert abs(err) <= 3.0 * res.standard_errors[f], (f, err, res.standard_errors[f])


def test_calibrate_position_only(hidden_logs):
    hidden, logs = hidden_logs
    res = calibrate(logs, ["mass", "sonic_conductance"], horizon=1.0, use_pressures=False)
    assert set(res.fit_percent[0]) == {"position"}
    for f in ("mass", "sonic_conductance"):
        assert abs(getattr(res.params, f) / getattr(hidden, f) - 1.0) < 0.05, f


def test_unidentifiable_field_is_warned():
    """A piston that never moves says nothing about the Stribeck velocity."""
    log = record(NonlinearParams(), voltage=np.zeros(300), position_noise=1e-5, pressure_noise=0.005, seed=1)
    res = calibrate([log], ["stribeck_velocity"], horizon=0.5, max_nfev=5)
    assert any(w.startswith("stribeck_velocity: relative standard error") for w in res.warnings), res.warnings


def test_calibrate_linear_recovers_k1_k2():
    hidden = PlantParams(valve_gain=1.45e-4, damping=32.0, mass=1.2)
    logs = [
        record(hidden, voltage=multisine(4.0, DT, 0.4, seed=s), position_noise=1e-5, seed=s) for s in (1, 2)
    ]
    fitted = calibrate_linear(logs)
    for name in ("k1", "k2", "damping_ratio"):
        assert abs(getattr(fitted, name) / getattr(hidden, name) - 1.0) < 0.02, name


# -- the command -------------------------------------------------------------------------------------


def test_command_writes_params_report_and_plots(hidden_logs, tmp_path, capsys):
    from pneumatic_gym.studies import calibrate as cli

    _, logs = hidden_logs
    paths = [str(log.to_csv(tmp_path / f"run{i}.csv")) for i, log in enumerate(logs)]
    out = tmp_path / "out"
    rc = cli.main([paths[0], "--heldout", paths[1], "--fit", "mass,sonic_conductance", "--out", str(out)])
    assert rc == 0
    assert NonlinearParams.load(out / "params.json").mass == pytest.approx(1.4, rel=0.03)
    report = (out / "report.md").read_text()
    assert (
        "| mass |" in report
        and "| sonic_conductance |" in report
        and "run1 (held out)" in report
        and "## Warnings" in report
    )
    assert (out / "fit_run0.png").stat().st_size > 0 and (out / "fit_run1.png").stat().st_size > 0
    assert cli.main([paths[0], "--fit", "mas", "--out", str(out)]) == 2
    assert "not a NonlinearParams field" in capsys.readouterr().err
    rc = cli.main(
        [
            paths[0],
            "--fit",
            "mass,sonic_conductance",
            "--out",
            str(tmp_path / "o2"),
            "--max-nfev",
            "1",
            "--no-plots",
        ]
    )
    assert rc == 1
    assert "did not converge" in capsys.readouterr().err
    assert not math.isnan(json.loads((tmp_path / "o2" / "params.json").read_text())["cost"])
