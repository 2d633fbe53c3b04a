"""Control metrics as pure functions of recorded arrays (time, position, setpoint, voltage).

Everything here works on any sampled trajectory, from the environment or from elsewhere;
nothing simulates. The conventions, in one place:

**Error.**
``error = setpoint - position`` (the controller's error). Size metrics use ``|error|``.

**Integrals (IAE, ISE, ITAE, RMSE, control effort).**
Rectangle rule on the samples, with the time differences as weights: sample ``i`` stands
for the interval ``[t[i], t[i+1])`` (zero-order hold, as the valve voltage is applied);
the last sample closes the record and has weight zero. Non-uniform time works. With a
uniform step ``dt`` this differs from the trapezoidal rule only at the ends, by
``dt * (f[0] - f[-1]) / 2``. ITAE weights by the time since the start of the record,
``t - t[0]``, so every integral is invariant under a shift of the time axis.
``rmse = sqrt(ise / (t[-1] - t[0]))``, the time-weighted root mean square.

**Step segments.**
The setpoint is split into maximal runs of exactly equal values. A run is a *step
segment* when it holds for at least two samples and either starts the record or follows
another held run (so a sine or a ramp, whose value changes every sample, has no steps,
and neither has the hold at the end of a ramp), and when the position at its first
sample is not already at the setpoint. The step of a segment goes from the position at
its first sample, ``y0``, to the held setpoint ``r``: its size is ``r - y0``. The first
run is thereby a step from ``position[0]`` to ``setpoint[0]``, and a later step starts
wherever the previous segment left the piston (settled or not). A segment covers
``[start_time, end_time)``, ``end_time`` being the next jump (or the end of the record).

**Step metrics (per segment), following python-control's ``step_info``.**
``step_info`` scores a response from 0 against a final value (the last sample, or the
DC gain). We score against the setpoint: our "final value" is ``r``, and the relative
quantities of ``step_info`` become relative to the step size, i.e. we apply its rules to
``position - y0`` with final value ``r - y0``. On the same data the two agree exactly
with ``step_info(position - y0, t - t0, yfinal=r - y0)``; ``step_info`` without
``yfinal`` differs where the response settles away from the setpoint (a steady-state
error), as it then measures against the value the response settled to.

* ``overshoot``: ``100 * max(0, max((position - y0) / (r - y0)) - 1)``, percent of the
  step.
* ``rise_time``: from the first sample at or beyond 10 % of the step to the first sample
  at or beyond 90 % (no interpolation, as ``step_info``); ``None`` if the segment never
  reaches 90 %.
* ``settling_time``: from the segment start to the first sample after the last one with
  ``|error| >= settling_band * |r - y0|`` (the ``>=`` of ``step_info``); ``None`` if the
  last sample of the segment is still outside the band.
* ``steady_state_error``: mean of ``|error|`` over the samples in the last 10 % of the
  segment's duration (at least the last sample).

**Aggregates over segments.**
``overshoot``, ``rise_time``, ``settling_time``, ``steady_state_error`` are means over
the step segments. A mean where some segment is ``None`` is ``None`` (as a NaN would
propagate): a run that failed to settle once has no settling time, rather than the mean
of the steps that did. With no step segments the step metrics are ``None`` and
``steady_state_error`` is the mean ``|error|`` over the last 10 % of the record.

**Recovery after a load change at ``load_change_time``.**
Time from ``load_change_time`` until ``|error|`` re-enters and stays within the band,
looked at up to the next jump of the setpoint to a held value (or the end of the record),
as a new step starts a new transient. The band is ``recovery_band`` if given, else
``settling_band`` times the size of the step segment in force, else times the
peak-to-peak range of the setpoint, else times its largest magnitude. ``0.0`` if the
error never leaves the band, ``None`` if it has not recovered by the end of the window,
or where there is no load change.

All results are plain Python floats or ``None`` (JSON-ready), never NaN or infinity.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "compute_metrics",
    "control_effort",
    "control_variation",
    "iae",
    "ise",
    "itae",
    "rmse",
    "step_metrics",
    "step_segments",
]

# Fraction of a segment (or, without steps, of the record) averaged for the steady-state error.
STEADY_STATE_FRACTION = 0.1
# Rise time limits, as step_info's default RiseTimeLimits.
RISE_LIMITS = (0.1, 0.9)
# A step smaller than this fraction of the signal scale is numerical noise, not a step.
_STEP_RTOL = 1e-9


# --------------------------------------------------------------------------------------------------
# validation


def _as_series(value: ArrayLike, name: str, length: int | None = None) -> np.ndarray:
    """A finite 1-D float array, or a ValueError naming ``name``."""
    array = np.asarray(value, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise ValueError(f"{name} has {array.shape[0]} samples, time has {length}")
    if not np.isfinite(array).all():
        bad = int(np.flatnonzero(~np.isfinite(array))[0])
        raise ValueError(f"{name} contains NaN or infinity (first at index {bad})")
    return array


def _as_time(time: ArrayLike) -> np.ndarray:
    """A finite, strictly increasing 1-D time array with at least two samples."""
    t = _as_series(time, "time")
    if t.shape[0] < 2:
        raise ValueError(f"time needs at least 2 samples, got {t.shape[0]}")
    dt = np.diff(t)
    if not (dt > 0).all():
        bad = int(np.flatnonzero(dt <= 0)[0])
        raise ValueError(
            f"time must be strictly increasing (time[{bad + 1}] = {t[bad + 1]!r} "
            f"after time[{bad}] = {t[bad]!r})"
        )
    return t


def _check_band(settling_band: float) -> float:
    band = float(settling_band)
    if not (0.0 < band < 1.0):
        raise ValueError(f"settling_band must lie in (0, 1), got {settling_band!r}")
    return band


# --------------------------------------------------------------------------------------------------
# integrals and signal metrics


def _weights(t: np.ndarray) -> np.ndarray:
    """Rectangle-rule weights: sample i holds over [t[i], t[i+1]); the last one weighs nothing."""
    w = np.empty_like(t)
    np.subtract(t[1:], t[:-1], out=w[:-1])
    w[-1] = 0.0
    return w


def _iae(w: np.ndarray, abs_error: np.ndarray) -> float:
    return float(w @ abs_error)


def _ise(w: np.ndarray, error: np.ndarray) -> float:
    return float(w @ (error * error))


def _itae(t: np.ndarray, w: np.ndarray, abs_error: np.ndarray) -> float:
    return float(w @ ((t - t[0]) * abs_error))


def iae(time: ArrayLike, error: ArrayLike) -> float:
    """Integral of the absolute error, ``sum |e_i| (t_{i+1} - t_i)``.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), strictly increasing, ``n >= 2``.
    error : array_like, shape (n,)
        Tracking error (m), ``setpoint - position``.

    Returns
    -------
    float
        IAE (m s), rectangle rule (see the module docstring).

    Examples
    --------
    >>> iae([0.0, 1.0, 3.0], [1.0, -2.0, 5.0])
    5.0
    """
    t = _as_time(time)
    e = _as_series(error, "error", t.shape[0])
    return _iae(_weights(t), np.abs(e))


def ise(time: ArrayLike, error: ArrayLike) -> float:
    """Integral of the squared error, ``sum e_i^2 (t_{i+1} - t_i)`` (m^2 s).

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), strictly increasing, ``n >= 2``.
    error : array_like, shape (n,)
        Tracking error (m).

    Returns
    -------
    float
        ISE (m^2 s).

    Examples
    --------
    >>> ise([0.0, 1.0, 3.0], [1.0, -2.0, 5.0])
    9.0
    """
    t = _as_time(time)
    e = _as_series(error, "error", t.shape[0])
    return _ise(_weights(t), e)


def itae(time: ArrayLike, error: ArrayLike) -> float:
    """Integral of time-weighted absolute error, ``sum (t_i - t_0) |e_i| (t_{i+1} - t_i)``.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), strictly increasing, ``n >= 2``.
    error : array_like, shape (n,)
        Tracking error (m).

    Returns
    -------
    float
        ITAE (m s^2), time measured from ``time[0]``.

    Examples
    --------
    >>> itae([0.0, 1.0, 3.0], [1.0, -2.0, 5.0])
    4.0
    """
    t = _as_time(time)
    e = _as_series(error, "error", t.shape[0])
    return _itae(t, _weights(t), np.abs(e))


def rmse(time: ArrayLike, error: ArrayLike) -> float:
    """Time-weighted root mean square error, ``sqrt(ISE / (t[-1] - t[0]))`` (m).

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), strictly increasing, ``n >= 2``.
    error : array_like, shape (n,)
        Tracking error (m).

    Returns
    -------
    float
        RMSE (m).

    Examples
    --------
    >>> rmse([0.0, 1.0, 2.0], [3.0, -3.0, 100.0])
    3.0
    """
    t = _as_time(time)
    return float(np.sqrt(ise(t, error) / (t[-1] - t[0])))


def control_effort(time: ArrayLike, voltage: ArrayLike) -> float:
    """Integral of the squared valve voltage, ``sum v_i^2 (t_{i+1} - t_i)`` (V^2 s).

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), strictly increasing, ``n >= 2``.
    voltage : array_like, shape (n,)
        Valve voltage (V), ``voltage[i]`` applied over ``[time[i], time[i+1])``.

    Returns
    -------
    float
        Control effort (V^2 s).

    Examples
    --------
    >>> control_effort([0.0, 0.5, 2.0], [2.0, 2.0, 2.0])
    8.0
    """
    t = _as_time(time)
    v = _as_series(voltage, "voltage", t.shape[0])
    return _ise(_weights(t), v)


def control_variation(voltage: ArrayLike) -> float:
    """Total variation of the valve voltage, ``sum |v_{i+1} - v_i|`` (V).

    Parameters
    ----------
    voltage : array_like, shape (n,)
        Valve voltage (V).

    Returns
    -------
    float
        Total variation (V); 0 for a constant voltage.

    Examples
    --------
    >>> control_variation([0.0, 1.0, -1.0, -1.0])
    3.0
    """
    v = _as_series(voltage, "voltage")
    return float(np.abs(np.diff(v)).sum())


# --------------------------------------------------------------------------------------------------
# step segments and step metrics


def step_segments(setpoint: ArrayLike) -> list[tuple[int, int]]:
    """Index ranges ``[start, stop)`` of the held setpoint runs that can be steps.

    A run is a maximal stretch of exactly equal setpoint values. It is returned when it holds
    for at least two samples and either starts the record or follows another held run: the
    jumps of a piecewise-constant setpoint. A sine or a ramp (a new value every sample) yields
    none. Whether a run is a real step also depends on the position at its start (a piston
    already at the setpoint makes no step); `compute_metrics` drops those.

    Parameters
    ----------
    setpoint : array_like, shape (n,)
        Setpoint (m).

    Returns
    -------
    list of (int, int)
        ``(start, stop)`` index pairs, in order, non-overlapping.

    Examples
    --------
    >>> step_segments([0.0, 0.0, 1.0, 1.0, 1.0, -1.0, -1.0])
    [(0, 2), (2, 5), (5, 7)]
    >>> step_segments([0.0, 0.1, 0.2, 0.3, 0.3, 0.3])
    []
    """
    r = _as_series(setpoint, "setpoint")
    return _held_runs(r)


def _held_runs(r: np.ndarray) -> list[tuple[int, int]]:
    starts = np.concatenate(([0], np.flatnonzero(r[1:] != r[:-1]) + 1))
    stops = np.concatenate((starts[1:], [r.shape[0]]))
    held = (stops - starts) >= 2
    # a run counts if it is held and starts the record or follows a held run
    follows_held = np.concatenate(([True], held[:-1]))
    keep = held & follows_held
    return [(int(a), int(b)) for a, b in zip(starts[keep], stops[keep], strict=True)]


def _step_metrics(
    t: np.ndarray,
    y: np.ndarray,
    target: float,
    start: int,
    stop: int,
    band: float,
    end_time: float,
) -> dict[str, Any]:
    """Step metrics of ``y[start:stop]``, a step from ``y[start]`` to ``target`` (unvalidated)."""
    ts = t[start:stop]
    ys = y[start:stop]
    y0 = float(ys[0])
    step = target - y0
    progress = (ys - y0) / step  # 0 at the start, 1 at the setpoint, whatever the sign of the step

    overshoot = 100.0 * max(0.0, float(progress.max()) - 1.0)

    # rise: first samples at or beyond 10 % and 90 % of the step (as step_info: no interpolation)
    reached_low = np.flatnonzero(progress >= RISE_LIMITS[0])
    reached_high = np.flatnonzero(progress >= RISE_LIMITS[1])
    rise_time = float(ts[reached_high[0]] - ts[reached_low[0]]) if reached_high.size else None

    # settling: the sample after the last one outside the band (step_info's >= threshold)
    abs_error = np.abs(target - ys)
    outside = np.flatnonzero(abs_error >= band * abs(step))
    settled = 0 if outside.size == 0 else int(outside[-1]) + 1
    settling_time = float(ts[settled] - ts[0]) if settled < ts.shape[0] else None

    # steady state: the samples in the last 10 % of the segment's duration, at least the last one
    window_start = ts[0] + (1.0 - STEADY_STATE_FRACTION) * (end_time - ts[0])
    first = min(int(np.searchsorted(ts, window_start, side="left")), ts.shape[0] - 1)
    steady_state_error = float(abs_error[first:].mean())

    return {
        "start_time": float(ts[0]),
        "end_time": float(end_time),
        "initial_position": y0,
        "setpoint": float(target),
        "step_size": float(step),
        "overshoot": overshoot,
        "rise_time": rise_time,
        "settling_time": settling_time,
        "steady_state_error": steady_state_error,
    }


def step_metrics(
    time: ArrayLike,
    position: ArrayLike,
    setpoint: float,
    *,
    settling_band: float = 0.02,
) -> dict[str, Any]:
    """Step metrics of one response stepping from ``position[0]`` to a constant ``setpoint``.

    ``step_info``'s rules applied to ``position - position[0]`` with final value
    ``setpoint - position[0]`` (see the module docstring).

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), strictly increasing, ``n >= 2``; the step is applied at ``time[0]``.
    position : array_like, shape (n,)
        Piston position (m).
    setpoint : float
        The held setpoint (m); must differ from ``position[0]``.
    settling_band : float, optional
        Settling band as a fraction of the step size (default 0.02).

    Returns
    -------
    dict
        ``start_time``, ``end_time`` (= ``time[-1]``), ``initial_position``, ``setpoint``,
        ``step_size``, ``overshoot`` (%), ``rise_time`` (s or None), ``settling_time`` (s from
        ``time[0]``, or None), ``steady_state_error`` (m).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 10.0, 10001)
    >>> m = step_metrics(t, 1.0 - np.exp(-t), 1.0)
    >>> round(m["rise_time"], 2), round(m["settling_time"], 2), m["overshoot"]
    (2.2, 3.91, 0.0)
    """
    t = _as_time(time)
    y = _as_series(position, "position", t.shape[0])
    target = float(setpoint)
    if not np.isfinite(target):
        raise ValueError(f"setpoint must be finite, got {setpoint!r}")
    if target == y[0]:
        raise ValueError("setpoint equals position[0]: there is no step to score")
    band = _check_band(settling_band)
    return _step_metrics(t, y, target, 0, t.shape[0], band, float(t[-1]))


# --------------------------------------------------------------------------------------------------
# everything at once


def _mean_or_none(values: list[float | None]) -> float | None:
    if not values or any(v is None for v in values):
        return None
    return float(np.mean(values))


def compute_metrics(
    time: ArrayLike,
    position: ArrayLike,
    setpoint: ArrayLike,
    voltage: ArrayLike,
    *,
    load_change_time: float | None = None,
    settling_band: float = 0.02,
    recovery_band: float | None = None,
) -> dict[str, Any]:
    """Score one recorded trajectory with every control metric.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times (s), finite, strictly increasing, ``n >= 2``.
    position : array_like, shape (n,)
        Piston position (m) at each sample.
    setpoint : array_like, shape (n,)
        Setpoint (m) in force at each sample.
    voltage : array_like, shape (n,)
        Valve voltage (V), ``voltage[i]`` applied over ``[time[i], time[i+1])``.
    load_change_time : float, optional
        Time (s) of a load change, within ``[time[0], time[-1]]``; enables ``recovery_time``.
    settling_band : float, optional
        Settling band as a fraction of the step size (default 0.02, python-control's default).
    recovery_band : float, optional
        Absolute error band (m) for ``recovery_time``; by default ``settling_band`` times a
        reference size (see the module docstring).

    Returns
    -------
    dict
        ``iae`` (m s), ``ise`` (m^2 s), ``itae`` (m s^2), ``rmse`` (m), ``overshoot`` (%),
        ``rise_time`` (s), ``settling_time`` (s), ``steady_state_error`` (m), ``control_effort``
        (V^2 s), ``control_variation`` (V), ``recovery_time`` (s), and ``segments``: one dict per
        step segment with ``start_time``, ``end_time``, ``initial_position``, ``setpoint``,
        ``step_size``, ``overshoot``, ``rise_time``, ``settling_time``, ``steady_state_error``.
        Values are floats, or None where a metric does not apply or was never reached.

    Raises
    ------
    ValueError
        On NaN or infinite values, arrays that are not 1-D or differ in length, time that does
        not strictly increase, fewer than two samples, a band outside (0, 1), or a load change
        outside the record; the message names the argument.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0.0, 5.0, 1e-3)
    >>> m = compute_metrics(t, 1.0 - np.exp(-t), np.ones_like(t), np.zeros_like(t))
    >>> round(m["iae"], 3), round(m["itae"], 3), m["overshoot"], m["recovery_time"]
    (0.994, 0.96, 0.0, None)
    """
    t = _as_time(time)
    n = t.shape[0]
    y = _as_series(position, "position", n)
    r = _as_series(setpoint, "setpoint", n)
    v = _as_series(voltage, "voltage", n)
    band = _check_band(settling_band)

    w = _weights(t)
    error = r - y
    abs_error = np.abs(error)
    duration = float(t[-1] - t[0])
    ise_value = _ise(w, error)

    scale = max(float(np.abs(r).max()), float(np.abs(y).max()))
    min_step = _STEP_RTOL * scale
    runs = _held_runs(r)
    spans = [(a, b) for a, b in runs if abs(r[a] - y[a]) > min_step]
    segments = [
        _step_metrics(t, y, float(r[a]), a, b, band, float(t[b]) if b < n else float(t[-1])) for a, b in spans
    ]

    if segments:
        steady_state_error = _mean_or_none([s["steady_state_error"] for s in segments])
    else:
        window_start = t[0] + (1.0 - STEADY_STATE_FRACTION) * duration
        first = min(int(np.searchsorted(t, window_start, side="left")), n - 1)
        steady_state_error = float(abs_error[first:].mean())

    return {
        "iae": _iae(w, abs_error),
        "ise": ise_value,
        "itae": _itae(t, w, abs_error),
        "rmse": float(np.sqrt(ise_value / duration)),
        "overshoot": _mean_or_none([s["overshoot"] for s in segments]),
        "rise_time": _mean_or_none([s["rise_time"] for s in segments]),
        "settling_time": _mean_or_none([s["settling_time"] for s in segments]),
        "steady_state_error": steady_state_error,
        "control_effort": _ise(w, v),
        "control_variation": float(np.abs(np.diff(v)).sum()),
        "recovery_time": _recovery_time(
            t, r, abs_error, runs, spans, segments, load_change_time, band, recovery_band
        ),
        "segments": segments,
    }


def _recovery_time(
    t: np.ndarray,
    r: np.ndarray,
    abs_error: np.ndarray,
    runs: list[tuple[int, int]],
    spans: list[tuple[int, int]],
    segments: list[dict[str, Any]],
    load_change_time: float | None,
    band: float,
    recovery_band: float | None,
) -> float | None:
    """Time from the load change until |error| stays within the band (see the module docstring)."""
    if load_change_time is None:
        return None
    t_load = float(load_change_time)
    if not np.isfinite(t_load) or not (t[0] <= t_load <= t[-1]):
        raise ValueError(
            f"load_change_time must lie within the record [{t[0]}, {t[-1]}], got {load_change_time!r}"
        )
    if recovery_band is not None:
        tolerance = float(recovery_band)
        if not (np.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"recovery_band must be positive and finite, got {recovery_band!r}")
    first = int(np.searchsorted(t, t_load, side="left"))  # first sample at or after the change
    # the window ends at the next setpoint jump to a held value; the band scales with the step
    # segment in force
    stop = next((start for start, _ in runs if start > first), t.shape[0])
    size = next(
        (
            abs(segment["step_size"])
            for (start, end), segment in zip(spans, segments, strict=True)
            if start <= first < end
        ),
        None,
    )
    if recovery_band is None:
        if size is None:
            size = float(r.max() - r.min()) or float(np.abs(r).max())
        if size == 0.0:
            return None  # no reference size to scale the band by; pass recovery_band
        tolerance = band * size

    outside = np.flatnonzero(abs_error[first:stop] >= tolerance)
    if outside.size == 0:
        return 0.0
    settled = first + int(outside[-1]) + 1
    if settled >= stop:
        return None
    return float(t[settled] - t_load)
