"""Calibrate the plant to a user's own cylinder from logged experiments (grey-box identification).

The workflow of MATLAB's ``idnlgrey`` / ``nlgreyest`` / ``compare``, on this package's plants:

1. *Design and run experiments* on the rig (or, to try the workflow, in the simulator): excitation
   signals for the valve command (`prbs`, `chirp`, `multisine`, `steps`) and setpoint profiles for
   closed-loop experiments (`setpoint_profile`); `record` gives the log a rig would give, from the
   simulator, with sensor noise, quantisation and a sampling period.
2. *Hold each experiment* in an `ExperimentLog` (validated columns; CSV and NPZ files).
3. *Fit*: `calibrate` fits chosen `NonlinearParams` fields by multiple shooting with
   ``scipy.optimize.least_squares``; the simulator is the package's compiled nonlinear kernel
   (`pneumatic_gym.kernels.nonlinear.integrate`, the integrator the envs step), so the fitted plant is
   the plant the envs simulate. `calibrate_linear` does the same for the linear plant (`PlantParams`,
   its exact ZOH).
4. *Check*: `fit_percent` scores any log (a held-out one) against a parameter set, from start states
   estimated from the log alone: ``100 (1 - ||y - y_sim|| / ||y - mean(y)||)``, MATLAB's fit %.

Multiple shooting: each log is cut into segments of ``horizon`` seconds; each segment is simulated from
its own start state with the logged voltage replayed, so neither a closed loop (a real cylinder is
driven closed loop) nor the free integrator of the piston can drift away over a long log. Each
segment's start state is four free variables of the fit (an offset of the position from the log's
smoothed one, the velocity, the pressure difference and the pressure sum, started from estimates from
the log), because the log does not give them accurately enough: 10 um position noise at 5 ms is
3 mm/s of noise on a finite-difference velocity against a 10 mm/s Stribeck velocity, and 0.5 % pressure
noise (2.5 kPa at 5 bar) is 1.7 N of noise on the piston force ``A (p_p - p_n)`` against a 6 N
breakaway force; a few hundred samples per segment determine them much better. Each segment's free
variables touch only that segment's residuals: the Jacobian's sparsity (``jac_sparsity``) lets
``least_squares`` perturb every segment's variables at once, so a finite-difference Jacobian costs
about ``len(fit) + 4`` simulations whatever the number of segments.

Stiction: the breakaway force decides whether a stuck piston moves in a substep or not, so the
simulated trajectory is a staircase in ``static_friction`` at the scale of one substep's force rise
(tens of mN). A default finite-difference step (1e-8 relative) sees a zero or an enormous slope; the fit
therefore takes finite differences of 1 % in the log of every parameter (``diff_step``: the force rise
over one substep at 50 N/s is 60 mN, below 1 % of a 6-9 N breakaway, so the difference spans many
stick events' thresholds and measures the slope of the staircase, not of one step), and starts from the
best of a grid over ``static_friction`` (``friction_grid``: multiples of the start value evaluated before
the descent) so that a start on the wrong side of the breakaway threshold of the logged motions does not
trap it.

The cost is therefore a smooth envelope plus jumps: a stick or breakaway event that moves by a substep
offsets the piston for the rest of its segment. The descent (``least_squares``, one trust region for
every variable) stops where some segment's jump defeats its step, in a pit of the jumps off the
envelope's minimum, with other segments' start states unconverged; the parameters absorb both, by many
of their standard errors. So the fit then (i) integrates with the fitted plant's own substep count where
that is larger than the bounds' count, (ii) searches each segment's start again at the fitted parameters
(`_polish_starts`, each segment's own damped Gauss-Newton; from the current start, from rest, and from
the previous segment's simulated end), and (iii) takes Gauss-Newton steps on the envelope, with a
Jacobian of central differences over 10 % (`ENVELOPE_STEP`) and each step's start states polished
again per segment, until no field moves by more than a quarter of its standard error; the standard
errors come from that Jacobian. These steps solve the linearised envelope, so they do not seek its pits.

Examples
--------
>>> import numpy as np
>>> from pneumatic_gym.nonlinear import NonlinearParams
>>> hidden = NonlinearParams(sonic_conductance=3.0e-9)
>>> u = multisine(2.0, 0.005, amplitude=1.5, seed=1)
>>> log = record(hidden, voltage=u, position_noise=1e-5, pressure_noise=0.005, seed=2)
>>> res = calibrate([log], fit=["sonic_conductance"], horizon=0.5, friction_grid=None)
>>> bool(abs(res.params.sonic_conductance / 3.0e-9 - 1.0) < 0.05)
True
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import os
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym.envs.core import DEFAULT_DT
from pneumatic_gym.files import write_atomic, write_json_atomic
from pneumatic_gym.loads import SpringSchedule
from pneumatic_gym.nonlinear import _BOUNDS, SPRING, NonlinearParams
from pneumatic_gym.params_file import CALIBRATION_FORMAT, VERSION, params_document
from pneumatic_gym.plant import (
    PlantParams,
    chamber_pressure_deviations,
    motion_coefficients,
    motion_step,
    pressure_coefficients,
    sum_mode_gain,
)

__all__ = [
    "ExperimentLog",
    "CalibrationResult",
    "MIN_SAMPLES",
    "CSV_COLUMNS",
    "prbs",
    "chirp",
    "multisine",
    "steps",
    "setpoint_profile",
    "record",
    "calibrate",
    "fit_percent",
    "calibrate_linear",
    "check_log",
]

MIN_SAMPLES = 200
"""Fewest samples an `ExperimentLog` accepts (1 s at 200 Hz)."""

INTERVAL_TOLERANCE = 0.01
"""Largest relative deviation of a sample interval from the median interval (1 %)."""

CSV_COLUMNS = {
    "time": "time_s",
    "voltage": "voltage_V",
    "position": "position_m",
    "p_p": "p_p_Pa",
    "p_n": "p_n_Pa",
}
"""Header of the CSV format of `ExperimentLog.to_csv`: each column named with its SI unit."""

_UNITS: dict[str, tuple[str, float, float]] = {
    # unit: (quantity, scale to SI, offset added after scaling: gauge -> absolute uses p_atm instead)
    "s": ("time", 1.0, 0.0),
    "ms": ("time", 1e-3, 0.0),
    "m": ("length", 1.0, 0.0),
    "mm": ("length", 1e-3, 0.0),
    "um": ("length", 1e-6, 0.0),
    "V": ("voltage", 1.0, 0.0),
    "mV": ("voltage", 1e-3, 0.0),
    "Pa": ("pressure", 1.0, 0.0),
    "kPa": ("pressure", 1e3, 0.0),
    "bar": ("pressure", 1e5, 0.0),
    "MPa": ("pressure", 1e6, 0.0),
    "Pa gauge": ("pressure", 1.0, 1.0),
    "kPa gauge": ("pressure", 1e3, 1.0),
    "bar gauge": ("pressure", 1e5, 1.0),
}
_QUANTITY = {"time": "time", "voltage": "voltage", "position": "length", "p_p": "pressure", "p_n": "pressure"}
_COLUMNS = ("time", "voltage", "position", "p_p", "p_n")


# -- the log ------------------------------------------------------------------------------------------


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


@dataclass(frozen=True)
class ExperimentLog:
    """One logged experiment on a cylinder: the valve command and the measured position (and pressures).

    Parameters
    ----------
    time : array_like
        Sample times (s), strictly increasing and evenly spaced (each interval within 1 % of the median).
    voltage : array_like
        Valve command about its null (V); ``voltage[k]`` is held from ``time[k]`` to ``time[k+1]``.
    position : array_like
        Measured piston position from mid-stroke (m) at ``time[k]``.
    p_p, p_n : array_like, optional
        Measured absolute chamber pressures (Pa) at ``time[k]``: both or neither.
    spring : float or SpringSchedule
        Load spring constant (N/m), or its schedule over the log (times from the first sample).
    metadata : mapping, optional
        Free-form notes (JSON-serialisable: rig, date, controller); kept in the files.
    resample : bool
        Uneven sample intervals are an error unless True: then the log is resampled onto the evenly
        spaced grid of the median interval (position and pressures interpolated linearly, the voltage
        held, as it was applied) and ``metadata["resampled"]`` records the original sample count.

    Raises
    ------
    ValueError
        Naming the column and the first bad row (counted from 0): NaN or inf; time not strictly
        increasing; an interval more than 1 % from the median (without ``resample``); fewer than
        `MIN_SAMPLES` samples; columns of different lengths; one pressure without the other.

    Examples
    --------
    >>> t = np.arange(300) * 0.005
    >>> log = ExperimentLog(t, np.zeros(300), np.zeros(300))
    >>> log.dt, log.n, log.has_pressures
    (0.005, 300, False)
    >>> bad = np.zeros(300); bad[17] = np.nan
    >>> ExperimentLog(t, np.zeros(300), bad)
    Traceback (most recent call last):
    ...
    ValueError: ExperimentLog column 'position' holds NaN or inf at row 17
    """

    time: np.ndarray
    voltage: np.ndarray
    position: np.ndarray
    p_p: np.ndarray | None = None
    p_n: np.ndarray | None = None
    spring: float | SpringSchedule = 1000.0
    metadata: Mapping[str, Any] | None = None
    resample: dataclasses.InitVar[bool] = False

    def __post_init__(self, resample: bool) -> None:
        if (self.p_p is None) != (self.p_n is None):
            missing = "p_n" if self.p_n is None else "p_p"
            raise ValueError(
                f"ExperimentLog column {missing!r} is missing: give both chamber pressures or neither"
            )
        cols: dict[str, np.ndarray] = {}
        for name in _COLUMNS:
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.array(value, dtype=float, copy=True)
            if arr.ndim != 1:
                raise ValueError(f"ExperimentLog column {name!r} must be 1-D, got shape {arr.shape}")
            cols[name] = arr
        n = cols["time"].size
        for name, arr in cols.items():
            if arr.size != n:
                row = min(arr.size, n)
                raise ValueError(
                    f"ExperimentLog column {name!r} has {arr.size} rows, column 'time' has {n}: "
                    f"the columns differ from row {row}"
                )
        for name, arr in cols.items():
            bad = ~np.isfinite(arr)
            if bad.any():
                raise ValueError(f"ExperimentLog column {name!r} holds NaN or inf at row {_first_bad(bad)}")
        if n < MIN_SAMPLES:
            raise ValueError(
                f"ExperimentLog column 'time' has {n} rows: at least {MIN_SAMPLES} samples are needed"
            )
        t = cols["time"]
        dts = np.diff(t)
        if (dts <= 0.0).any():
            row = _first_bad(dts <= 0.0) + 1
            raise ValueError(
                f"ExperimentLog column 'time' is not strictly increasing at row {row} "
                f"({float(t[row - 1])!r} s then {float(t[row])!r} s)"
            )
        median = float(np.median(dts))
        uneven = np.abs(dts - median) > INTERVAL_TOLERANCE * median
        meta = dict(self.metadata or {})
        if uneven.any():
            row = _first_bad(uneven) + 1
            if not resample:
                raise ValueError(
                    f"ExperimentLog column 'time': the interval ending at row {row} is "
                    f"{float(dts[row - 1]):.6g} s, more than 1 % from the median interval {median:.6g} s "
                    "(pass resample=True to resample onto an even grid)"
                )
            grid = t[0] + median * np.arange(int(math.floor((t[-1] - t[0]) / median + 1e-9)) + 1)
            held = np.searchsorted(t, grid, side="right") - 1
            meta["resampled"] = {"from_samples": int(n), "dt": median, "first_uneven_row": row}
            new = {"time": grid, "voltage": cols["voltage"][held]}
            for name in ("position", "p_p", "p_n"):
                if name in cols:
                    new[name] = np.interp(grid, t, cols[name])
            cols = new
            if grid.size < MIN_SAMPLES:
                raise ValueError(
                    f"ExperimentLog column 'time' has {grid.size} rows after resampling: at least "
                    f"{MIN_SAMPLES} samples are needed"
                )
        for name, arr in cols.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        spring = self.spring
        if not isinstance(spring, SpringSchedule):
            spring = SpringSchedule(spring).before  # validates
        object.__setattr__(self, "spring", spring)
        try:
            json.dumps(meta)
        except TypeError as exc:
            raise ValueError(f"ExperimentLog metadata must be JSON-serialisable: {exc}") from exc
        object.__setattr__(self, "metadata", meta)

    # -- read-outs -------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.time.size)

    @property
    def dt(self) -> float:
        """Sample interval (s): the median interval, rounded to 12 significant digits."""
        return float(f"{float(np.median(np.diff(self.time))):.12g}")

    @property
    def duration(self) -> float:
        """``time[-1] - time[0]`` (s)."""
        return float(self.time[-1] - self.time[0])

    @property
    def has_pressures(self) -> bool:
        """Whether both chamber pressures are logged."""
        return self.p_p is not None

    def springs(self) -> np.ndarray:
        """Spring constant in force over each sample interval (N/m), shape ``(n,)``."""
        if isinstance(self.spring, SpringSchedule):
            return np.asarray(self.spring(self.time - self.time[0]), dtype=float) * np.ones(self.n)
        return np.full(self.n, float(self.spring))

    def channels(self) -> dict[str, np.ndarray]:
        """The measured outputs: ``{"position": ...}`` and, where logged, ``"p_p"``, ``"p_n"``."""
        out = {"position": self.position}
        if self.has_pressures:
            out["p_p"], out["p_n"] = self.p_p, self.p_n
        return out

    def _spring_json(self) -> Any:
        if isinstance(self.spring, SpringSchedule):
            return {
                "before": self.spring.before,
                "after": self.spring.after,
                "change_time": None if math.isinf(self.spring.change_time) else self.spring.change_time,
            }
        return float(self.spring)

    @staticmethod
    def _spring_from_json(value: Any) -> float | SpringSchedule:
        if isinstance(value, dict):
            ct = value.get("change_time")
            return SpringSchedule(value["before"], value.get("after"), math.inf if ct is None else ct)
        return float(value)

    # -- files -----------------------------------------------------------------------------------
    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write the log as CSV, atomically, in the format `from_csv` reads by default.

        Comment lines (``#``) carry the spring and the metadata as JSON; then a header naming each
        column with its SI unit (`CSV_COLUMNS`: ``time_s, voltage_V, position_m[, p_p_Pa, p_n_Pa]``);
        then one row per sample, floats written by ``repr`` (read back bit for bit).

        Examples
        --------
        >>> import tempfile, pathlib
        >>> t = np.arange(250) * 0.01
        >>> log = ExperimentLog(t, np.sin(t), 0.01 * np.cos(t), spring=1500.0)
        >>> f = log.to_csv(pathlib.Path(tempfile.mkdtemp()) / "run.csv")
        >>> back = ExperimentLog.from_csv(f)
        >>> bool(np.array_equal(back.position, log.position)), back.spring
        (True, 1500.0)
        """
        names = [c for c in _COLUMNS if getattr(self, c) is not None]
        arrays = [getattr(self, c) for c in names]

        def write(f: Any) -> None:
            f.write("# pneumatic-gym ExperimentLog, version 1\n")
            f.write("# spring_N_per_m: " + json.dumps(self._spring_json()) + "\n")
            f.write("# metadata: " + json.dumps(self.metadata) + "\n")
            f.write(",".join(CSV_COLUMNS[c] for c in names) + "\n")
            for k in range(self.n):
                f.write(",".join(repr(float(a[k])) for a in arrays) + "\n")

        return write_atomic(path, write)

    @classmethod
    def from_csv(
        cls,
        path: str | os.PathLike,
        columns: Mapping[str, str] | None = None,
        units: Mapping[str, str] | None = None,
        spring: float | SpringSchedule | None = None,
        p_atm: float = 1.013e5,
        delimiter: str = ",",
        resample: bool = False,
        metadata: Mapping[str, Any] | None = None,
    ) -> ExperimentLog:
        """Read a log from CSV: `to_csv`'s format, or another one mapped by ``columns`` and ``units``.

        Parameters
        ----------
        path : path
            The file: optional ``#`` comment lines, one header line, then one row per sample.
        columns : mapping, optional
            The file's column name for each of ``"time"``, ``"voltage"``, ``"position"``, ``"p_p"``,
            ``"p_n"`` (default `CSV_COLUMNS`; pressures are read when their columns exist).
        units : mapping, optional
            The unit of a column when it is not SI: time ``"s"``, ``"ms"``; position ``"m"``, ``"mm"``,
            ``"um"``; voltage ``"V"``, ``"mV"``; pressures ``"Pa"``, ``"kPa"``, ``"bar"``, ``"MPa"``
            (absolute) or ``"Pa gauge"``, ``"kPa gauge"``, ``"bar gauge"`` (``p_atm`` added).
        spring : float or SpringSchedule, optional
            The load spring (N/m); default the file's ``# spring_N_per_m`` comment, else 1000.
        p_atm : float
            Atmospheric pressure (Pa) added to gauge pressures.
        delimiter : str
            Field separator.
        resample, metadata
            As in `ExperimentLog` (metadata updates the file's).

        Raises
        ------
        FileNotFoundError
            If the file does not exist.
        ValueError
            Naming the file: a missing column, an unknown unit or one of the wrong quantity, a cell that
            is not a number (with its row), and the log's own validation errors.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"log file {str(path)!r} does not exist")
        names = dict(CSV_COLUMNS)
        names.update(columns or {})
        unknown = sorted(set(columns or {}) - set(_COLUMNS)) + sorted(set(units or {}) - set(_COLUMNS))
        if unknown:
            raise ValueError(f"log file {str(path)!r}: unknown log column(s) {unknown}; known: {_COLUMNS}")
        file_spring: Any = None
        meta: dict[str, Any] = {}
        with open(path, newline="") as f:
            lines = f.read().splitlines()
        body = 0
        while body < len(lines) and (lines[body].startswith("#") or not lines[body].strip()):
            text = lines[body].lstrip("#").strip()
            if text.startswith("spring_N_per_m:"):
                file_spring = json.loads(text.split(":", 1)[1])
            elif text.startswith("metadata:"):
                meta = json.loads(text.split(":", 1)[1]) or {}
            body += 1
        if body >= len(lines):
            raise ValueError(f"log file {str(path)!r} has no header line")
        reader = csv.reader(lines[body:], delimiter=delimiter)
        header = [h.strip() for h in next(reader)]
        rows = [r for r in reader if r]
        data: dict[str, np.ndarray | None] = {}
        for col in _COLUMNS:
            if names[col] not in header:
                if col in ("p_p", "p_n"):
                    data[col] = None
                    continue
                raise ValueError(
                    f"log file {str(path)!r} has no column {names[col]!r} (the {col}); header: {header}"
                )
            j = header.index(names[col])
            values = np.empty(len(rows))
            for k, r in enumerate(rows):
                try:
                    values[k] = float(r[j])
                except (IndexError, ValueError) as exc:
                    raise ValueError(
                        f"log file {str(path)!r}: column {names[col]!r} at row {k} is not a number "
                        f"({r[j] if j < len(r) else 'missing'!r})"
                    ) from exc
            unit = (units or {}).get(col)
            if unit is not None:
                if unit not in _UNITS or _UNITS[unit][0] != _QUANTITY[col]:
                    ok = [u for u, (q, _, _) in _UNITS.items() if q == _QUANTITY[col]]
                    raise ValueError(f"log file {str(path)!r}: unit {unit!r} of {col} is not one of {ok}")
                _, scale, gauge = _UNITS[unit]
                values = values * scale + gauge * p_atm
            data[col] = values
        if data["p_p"] is None and data["p_n"] is not None or data["p_n"] is None and data["p_p"] is not None:
            missing = "p_p" if data["p_p"] is None else "p_n"
            raise ValueError(
                f"log file {str(path)!r} has no column {names[missing]!r} ({missing}): "
                "give both chamber pressures or neither"
            )
        meta.update(metadata or {})
        meta.setdefault("source", path.name)
        if spring is None:
            spring = 1000.0 if file_spring is None else cls._spring_from_json(file_spring)
        try:
            return cls(
                data["time"],
                data["voltage"],
                data["position"],
                data["p_p"],
                data["p_n"],
                spring=spring,
                metadata=meta,
                resample=resample,
            )
        except ValueError as exc:
            raise ValueError(f"log file {str(path)!r}: {exc}") from exc

    def to_npz(self, path: str | os.PathLike) -> Path:
        """Write the log as a NumPy ``.npz`` archive, atomically (arrays bit for bit, JSON for the rest)."""
        arrays = {c: getattr(self, c) for c in _COLUMNS if getattr(self, c) is not None}
        arrays["info"] = np.array(
            json.dumps(
                {
                    "format": "pneumatic-gym.ExperimentLog",
                    "version": 1,
                    "spring": self._spring_json(),
                    "metadata": self.metadata,
                }
            )
        )

        def write(f: Any) -> None:
            np.savez(f, **arrays)

        return write_atomic(path, write, mode="wb")

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> ExperimentLog:
        """Read a log written by `to_npz`; errors name the file."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"log file {str(path)!r} does not exist")
        with np.load(path, allow_pickle=False) as z:
            if "info" not in z.files:
                raise ValueError(f"log file {str(path)!r} is not a pneumatic-gym ExperimentLog (no 'info')")
            info = json.loads(str(z["info"]))
            cols = {c: (z[c] if c in z.files else None) for c in _COLUMNS}
        for c in ("time", "voltage", "position"):
            if cols[c] is None:
                raise ValueError(f"log file {str(path)!r} has no array {c!r}")
        try:
            return cls(
                cols["time"],
                cols["voltage"],
                cols["position"],
                cols["p_p"],
                cols["p_n"],
                spring=cls._spring_from_json(info.get("spring", 1000.0)),
                metadata=info.get("metadata"),
            )
        except ValueError as exc:
            raise ValueError(f"log file {str(path)!r}: {exc}") from exc

    @classmethod
    def load(cls, path: str | os.PathLike) -> ExperimentLog:
        """`from_npz` for a ``.npz`` file, else `from_csv` with the default format."""
        return cls.from_npz(path) if str(path).endswith(".npz") else cls.from_csv(path)


def check_log(log: ExperimentLog, params: NonlinearParams | PlantParams, index: int | None = None) -> None:
    """Reject what the plant cannot have produced, naming the column and the first bad row.

    Position outside the stroke (``|x| > stroke/2``), voltage beyond ``max_voltage``, pressures outside
    ``0 .. 2 p_supply``.

    Raises
    ------
    ValueError
        As above; ``index`` (the log's place in a list) is named too.

    Examples
    --------
    >>> t = np.arange(300) * 0.005
    >>> x = np.zeros(300); x[42] = 0.15
    >>> check_log(ExperimentLog(t, np.zeros(300), x), NonlinearParams())
    Traceback (most recent call last):
    ...
    ValueError: log: column 'position' at row 42 is 0.15 m, outside the stroke (+-0.1 m)
    """
    where = "log" if index is None else f"log {index}"
    half = 0.5 * params.stroke
    bad = np.abs(log.position) > half
    if bad.any():
        k = _first_bad(bad)
        raise ValueError(
            f"{where}: column 'position' at row {k} is {float(log.position[k])!r} m, outside the stroke "
            f"(+-{half!r} m)"
        )
    bad = np.abs(log.voltage) > params.max_voltage * (1.0 + 1e-12)
    if bad.any():
        k = _first_bad(bad)
        raise ValueError(
            f"{where}: column 'voltage' at row {k} is {float(log.voltage[k])!r} V, beyond max_voltage "
            f"({params.max_voltage!r} V)"
        )
    if log.has_pressures:
        for name in ("p_p", "p_n"):
            p = getattr(log, name)
            bad = (p < 0.0) | (p > 2.0 * params.p_supply)
            if bad.any():
                k = _first_bad(bad)
                raise ValueError(
                    f"{where}: column {name!r} at row {k} is {float(p[k])!r} Pa, outside 0 .. 2 p_supply "
                    f"(0 .. {2.0 * params.p_supply!r} Pa absolute)"
                )


# -- experiment design --------------------------------------------------------------------------------


def _n_samples(duration: float, dt: float) -> int:
    if not (math.isfinite(duration) and duration > 0.0 and math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"duration and dt must be positive finite seconds, got {duration!r}, {dt!r}")
    return int(round(duration / dt)) + 1


def prbs(
    duration: float, dt: float, amplitude: float, hold: float = 0.05, offset: float = 0.0, seed: int = 0
) -> np.ndarray:
    """A pseudo-random binary sequence: ``offset +- amplitude``, switching on a clock of ``hold`` seconds.

    Each clock period keeps or flips the level with equal chance (a random binary sequence; its
    spectrum is flat up to about ``1 / (2 hold)`` Hz). Returns one value per sample, ``n = duration/dt + 1``.

    Examples
    --------
    >>> u = prbs(1.0, 0.005, 2.0, hold=0.05, seed=3)
    >>> u.shape, sorted(set(np.abs(u).tolist()))
    ((201,), [2.0])
    """
    n = _n_samples(duration, dt)
    rng = np.random.default_rng(seed)
    per = max(1, int(round(hold / dt)))
    levels = np.where(rng.random(n // per + 1) < 0.5, -1.0, 1.0)
    return offset + amplitude * np.repeat(levels, per)[:n]


def chirp(
    duration: float, dt: float, amplitude: float, f0: float = 0.2, f1: float = 10.0, offset: float = 0.0
) -> np.ndarray:
    """A logarithmic sine sweep from ``f0`` to ``f1`` Hz: ``offset + amplitude sin(phi(t))``.

    Examples
    --------
    >>> u = chirp(2.0, 0.005, 1.0)
    >>> u.shape, float(u[0])
    ((401,), 0.0)
    """
    n = _n_samples(duration, dt)
    t = np.arange(n) * dt
    if not (0.0 < f0 < f1):
        raise ValueError(f"chirp needs 0 < f0 < f1, got f0={f0!r}, f1={f1!r}")
    k = math.log(f1 / f0) / duration
    phase = 2.0 * math.pi * f0 * (np.exp(k * t) - 1.0) / k
    return offset + amplitude * np.sin(phase)


def multisine(
    duration: float,
    dt: float,
    amplitude: float,
    frequencies: Sequence[float] | None = None,
    offset: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """A sum of sines with random phases, scaled so that its peak is ``amplitude``.

    ``frequencies`` (Hz) default to 12 log-spaced lines from 0.3 to 8 Hz (the pneumatic resonance of a
    25 mm cylinder is near 14 Hz; the valve-limited closed loop below a few Hz).

    Examples
    --------
    >>> u = multisine(2.0, 0.005, 1.5, seed=1)
    >>> round(float(np.abs(u).max()), 6)
    1.5
    """
    n = _n_samples(duration, dt)
    t = np.arange(n) * dt
    freqs = np.geomspace(0.3, 8.0, 12) if frequencies is None else np.asarray(frequencies, dtype=float)
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0.0, 2.0 * math.pi, freqs.size)
    s = np.sin(2.0 * math.pi * freqs[:, None] * t[None, :] + phases[:, None]).sum(axis=0)
    return offset + amplitude * s / np.abs(s).max()


def steps(
    duration: float,
    dt: float,
    amplitude: float,
    hold: tuple[float, float] = (0.5, 2.0),
    offset: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """Random steps: levels uniform in ``offset +- amplitude``, each held for a time uniform in ``hold``.

    Examples
    --------
    >>> y = steps(5.0, 0.005, 0.05, seed=0)
    >>> y.shape, bool(np.abs(y).max() <= 0.05)
    ((1001,), True)
    """
    n = _n_samples(duration, dt)
    rng = np.random.default_rng(seed)
    out = np.empty(n)
    k = 0
    while k < n:
        m = max(1, int(round(rng.uniform(*hold) / dt)))
        out[k : k + m] = offset + rng.uniform(-amplitude, amplitude)
        k += m
    return out


def setpoint_profile(
    duration: float,
    dt: float = 0.005,
    amplitude: float = 0.06,
    seed: int = 0,
    hold: tuple[float, float] = (0.4, 1.5),
    ripple: float = 0.15,
) -> np.ndarray:
    """A closed-loop calibration setpoint (m): random steps within ``+-amplitude`` plus a small multisine.

    The steps excite breakaway, acceleration and the pressure build-up of both directions at many
    positions (so the chamber volumes vary); the multisine, ``ripple`` times the amplitude, keeps the
    piston moving slowly between steps, where the Stribeck curve and the Coulomb force act. The default
    ``+-60 mm`` stays 40 mm inside the stops of a 200 mm stroke.

    Examples
    --------
    >>> y = setpoint_profile(4.0, seed=1)
    >>> y.shape, bool(np.abs(y).max() <= 0.06 * 1.15 + 1e-12)
    ((801,), True)
    """
    y = steps(duration, dt, amplitude, hold=hold, seed=seed)
    y = y + ripple * amplitude * multisine(duration, dt, 1.0, np.geomspace(0.2, 3.0, 6), seed=seed + 1)
    return np.clip(y, -amplitude * (1.0 + ripple), amplitude * (1.0 + ripple))


# -- recording from the simulator ---------------------------------------------------------------------


def _measure(value: float, draw: float, noise: float, step: float, relative: bool = False) -> float:
    """A sensor reading: ``value`` plus ``noise`` times a standard normal ``draw`` (relative: times
    ``|value|``), rounded to the resolution ``step``."""
    v = float(value)
    if noise > 0.0:
        v += (abs(v) if relative else 1.0) * noise * float(draw)
    if step > 0.0:
        v = round(v / step) * step
    return v


def record(
    params: NonlinearParams | PlantParams,
    *,
    voltage: Any = None,
    controller: Any = None,
    setpoint: Any = None,
    dt: float = DEFAULT_DT,
    spring: float | SpringSchedule | None = None,
    position_noise: float = 0.0,
    quantisation: float = 0.0,
    pressure_noise: float = 0.0,
    pressure_quantisation: float = 0.0,
    pressures: bool = True,
    initial_state: Any = None,
    seed: int = 0,
    metadata: Mapping[str, Any] | None = None,
) -> ExperimentLog:
    """The log a rig would give, recorded from the simulator, open loop or closed loop.

    Open loop: pass ``voltage`` (V, one value per sample). Closed loop: pass ``controller`` (anything
    with the policy protocol's ``predict``; its ``reset()`` is called first) and ``setpoint`` (m, one value
    per sample); the controller sees the env's observation ``[position, setpoint, error, error change]``
    (plus the pressures when its ``env_requirements`` ask for them) built from the *measured* position, as
    on a rig, and its action times ``max_voltage`` is the logged voltage.

    Parameters
    ----------
    params : NonlinearParams or PlantParams
        The cylinder (the nonlinear kernel, or the linear plant's exact ZOH).
    dt : float
        Sampling period (s): the log's interval and the control period.
    spring : float or SpringSchedule, optional
        Load spring (default ``params.spring``).
    position_noise, quantisation : float
        Standard deviation of white position noise (m) and the position sensor's resolution (m; 0: none).
    pressure_noise, pressure_quantisation : float
        Pressure noise as a fraction of the reading (0.005: 0.5 %) and the pressure resolution (Pa).
    pressures : bool
        Log the chamber pressures.
    initial_state : array_like, optional
        Start ``[p_p, p_n, x, v]`` (absolute Pa, m, m/s); default at rest at mid-stroke at the rest pressure
        (`NonlinearParams.rest_state`; for `PlantParams` its operating point).
    seed : int
        Seed of the sensor noise.

    Returns
    -------
    ExperimentLog

    Examples
    --------
    >>> log = record(NonlinearParams(), voltage=prbs(1.0, 0.005, 2.0), position_noise=1e-5, seed=0)
    >>> log.n, log.has_pressures
    (201, True)
    """
    if (voltage is None) == (controller is None):
        raise ValueError("record needs either voltage (open loop) or controller and setpoint (closed loop)")
    if controller is not None and setpoint is None:
        raise ValueError("record with a controller needs a setpoint (m, one value per sample)")
    drive = np.asarray(voltage if voltage is not None else setpoint, dtype=float)
    if drive.ndim != 1 or drive.size < 2:
        raise ValueError(f"voltage / setpoint must be a 1-D array of samples, got shape {drive.shape}")
    n = drive.size
    times = np.arange(n) * dt
    schedule = spring if spring is not None else params.spring
    springs = (
        np.asarray(schedule(times), dtype=float) * np.ones(n)
        if isinstance(schedule, SpringSchedule)
        else np.full(n, float(schedule))
    )
    rng = np.random.default_rng(seed)
    u_max = params.max_voltage
    observe_p = bool(getattr(controller, "env_requirements", {}).get("observe_pressures", False))
    if controller is not None and hasattr(controller, "reset"):
        controller.reset()
    xs, pps, pns, us = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    nonlinear = isinstance(params, NonlinearParams)
    if nonlinear:
        from pneumatic_gym.kernels.nonlinear import integrate, substeps_for

        substeps = substeps_for(params, dt, float(springs.max()))
        rows = np.array(params.row)[None, :].copy()
        state = np.zeros((1, 5))
        state[0, :4] = (
            params.rest_state[:4] if initial_state is None else np.asarray(initial_state, float)[:4]
        )
    else:
        lin = params
        p_coef = None
        x0 = (
            np.array([lin.p_p0, lin.p_n0, 0.0, 0.0])
            if initial_state is None
            else np.asarray(initial_state, float)
        )
        x, v = float(x0[2]), float(x0[3])
        dpp, dpn = float(x0[0]) - lin.p_p0, float(x0[1]) - lin.p_n0
        q = (lin.area * (dpp - dpn) - springs[0] * x) / lin.mass
        ap, an = lin._alpha
        sigma = an * dpp + ap * dpn
        sum_gain = sum_mode_gain(lin)
    prev_error = None
    draws = rng.standard_normal((3, n))
    for k in range(n):
        if nonlinear:
            p_p, p_n, x_true = state[0, 0], state[0, 1], state[0, 2]
        else:
            p_coef = pressure_coefficients(lin, springs[k])
            dpp, dpn = chamber_pressure_deviations(p_coef, x, q, sigma)
            p_p, p_n, x_true = lin.p_p0 + dpp, lin.p_n0 + dpn, x
        xm = _measure(x_true, draws[0, k], position_noise, quantisation)
        ppm = _measure(p_p, draws[1, k], pressure_noise, pressure_quantisation, relative=True)
        pnm = _measure(p_n, draws[2, k], pressure_noise, pressure_quantisation, relative=True)
        xs[k], pps[k], pns[k] = xm, ppm, pnm
        if controller is not None:
            half = 0.5 * params.stroke
            y = min(max(xm, -half), half)
            err = drive[k] - y
            change = 0.0 if prev_error is None else (err - prev_error) / dt
            prev_error = err
            obs = [y, drive[k], err, change] + ([ppm, pnm] if observe_p else [])
            action, _ = controller.predict(np.array(obs, dtype=np.float32), deterministic=True)
            u = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -1.0, 1.0)) * u_max
        else:
            u = float(np.clip(drive[k], -u_max, u_max))
        us[k] = u
        if nonlinear:
            rows[0, SPRING] = springs[k]
            integrate(rows, state, np.array([u]), dt, substeps)
        else:
            coef = motion_coefficients(lin, dt, float(springs[k]))
            x, v, q = motion_step(coef, x, v, q, u)
            sigma = sigma + sum_gain * dt * u
            if k + 1 < n and springs[k + 1] != springs[k]:  # q is taken with the spring in force
                q = q - (springs[k + 1] - springs[k]) * x / lin.mass
    meta = {
        "recorded_from": type(params).__name__,
        "loop": "closed" if controller is not None else "open",
        "position_noise": position_noise,
        "quantisation": quantisation,
        "pressure_noise": pressure_noise,
        "seed": seed,
    }
    meta.update(metadata or {})
    return ExperimentLog(
        times, us, xs, pps if pressures else None, pns if pressures else None, spring=schedule, metadata=meta
    )


# -- start states from a log alone --------------------------------------------------------------------


def _local_fit(y: np.ndarray, k: int, dt: float, half_window: int = 8) -> tuple[float, float, float]:
    """Value, slope and curvature (y, dy/dt, d2y/dt2) at sample ``k`` from a local quadratic fit."""
    lo, hi = max(0, k - half_window), min(y.size, k + half_window + 1)
    t = (np.arange(lo, hi) - k) * dt
    a = np.vander(t, 3, increasing=True)
    c, *_ = np.linalg.lstsq(a, y[lo:hi], rcond=None)
    return float(c[0]), float(c[1]), float(2.0 * c[2])


def _estimate_start(log: ExperimentLog, k: int, params: NonlinearParams) -> np.ndarray:
    """Kernel state ``[p_p, p_n, x, v, spool]`` at sample ``k`` estimated from the log alone.

    Position and velocity from a local quadratic fit (17 samples); the pressures the log's, averaged over
    5 samples, or, position-only, a pressure difference from the force balance ``A dp = k x + M a + C v``
    about the rest pressure.
    """
    x, v, a = _local_fit(log.position, k, log.dt)
    half = 0.5 * params.stroke
    x = min(max(x, -half), half)
    if log.has_pressures:
        lo, hi = max(0, k - 2), min(log.n, k + 3)
        p_p, p_n = float(np.mean(log.p_p[lo:hi])), float(np.mean(log.p_n[lo:hi]))
    else:
        spring = float(log.springs()[k])
        dp = (spring * x + params.mass * a + (params.damping + params.viscous_friction) * v) / params.area
        p0 = params.rest_pressure
        p_p, p_n = p0 + 0.5 * dp, p0 - 0.5 * dp
    u = float(np.clip(log.voltage[k], -params.max_voltage, params.max_voltage))
    return np.array([p_p, p_n, x, v, u])


# -- the segment simulator (the compiled kernel, on a batch of segments) ------------------------------


@dataclass
class _Segments:
    """Segments of the logs: start sample, length, voltages and springs, padded to one length."""

    log_index: np.ndarray  # (S,)
    start: np.ndarray  # (S,) first sample
    length: np.ndarray  # (S,) number of intervals simulated (<= L)
    voltage: np.ndarray  # (S, L)
    spring: np.ndarray  # (S, L)
    dt: float
    L: int

    @classmethod
    def cut(cls, logs: Sequence[ExperimentLog], horizon: float | None, min_intervals: int = 20) -> _Segments:
        dt = logs[0].dt
        for i, log in enumerate(logs):
            if abs(log.dt - dt) > 1e-9 * dt:
                raise ValueError(
                    f"log {i} has a sample interval {log.dt} s, log 0 has {dt} s: the fit needs "
                    "one sample interval (resample the logs)"
                )
        starts, lens, owners = [], [], []
        for i, log in enumerate(logs):
            total = log.n - 1
            seg = total if horizon is None else max(min_intervals, int(round(horizon / dt)))
            k = 0
            while k < total:
                m = min(seg, total - k)
                if m < min_intervals and starts and owners[-1] == i:  # a short tail joins the previous one
                    lens[-1] += m
                else:
                    starts.append(k)
                    lens.append(m)
                    owners.append(i)
                k += m
        L = int(max(lens))
        S = len(starts)
        volt, spr = np.zeros((S, L)), np.zeros((S, L))
        for s in range(S):
            log = logs[owners[s]]
            k, m = starts[s], lens[s]
            volt[s, :m] = log.voltage[k : k + m]
            volt[s, m:] = 0.0
            sp = log.springs()
            spr[s, :m] = sp[k : k + m]
            spr[s, m:] = sp[k + m - 1]
        return cls(np.array(owners), np.array(starts), np.array(lens), volt, spr, dt, L)

    def subset(self, idx: np.ndarray) -> _Segments:
        """The segments ``idx`` alone (padded to the same ``L``)."""
        return dataclasses.replace(
            self,
            log_index=self.log_index[idx],
            start=self.start[idx],
            length=self.length[idx],
            voltage=self.voltage[idx],
            spring=self.spring[idx],
        )

    def simulate(self, rows: np.ndarray, states: np.ndarray, substeps: int) -> np.ndarray:
        """Trajectories ``(S, L + 1, 5)`` from the start states, the logged voltages replayed."""
        from pneumatic_gym.kernels.nonlinear import integrate

        S, L = self.voltage.shape
        out = np.empty((S, L + 1, 5))
        z = np.ascontiguousarray(states, dtype=float).copy()
        out[:, 0] = z
        r = np.ascontiguousarray(rows, dtype=float).copy()
        varying = bool((self.spring != self.spring[:, :1]).any())
        r[:, SPRING] = self.spring[:, 0]
        for j in range(L):
            if varying:
                r[:, SPRING] = self.spring[:, j]
            integrate(r, z, np.ascontiguousarray(self.voltage[:, j]), self.dt, substeps)
            out[:, j + 1] = z
        return out


# -- the parameter transform --------------------------------------------------------------------------

DEFAULT_ZERO_BOUNDS: dict[str, tuple[float, float]] = {
    "viscous_friction": (0.0, 200.0),
    "leak_conductance": (0.0, 2e-10),
    "valve_dead_band": (0.0, 2.0),
    "spool_time_constant": (0.0, 0.05),
    "damping": (0.0, 500.0),
    "spring": (0.0, 2e4),
    "static_friction": (0.0, 100.0),
    "coulomb_friction": (0.0, 100.0),
}
"""Default bounds of fields whose start value is 0 (no log scale there): a rig's plausible range."""

_NOT_FITTABLE = {
    "gamma": "it does not enter the dynamics (the polytropic exponents alpha_* do)",
    "null_pressure": "it only sets the env's start state; a log's start states come from the log",
}


@dataclass(frozen=True)
class _Var:
    name: str
    kind: str  # "log", "linear", "ratio"
    ref: float  # log: the start value; linear: the scale; ratio: 1
    lo: float  # bounds of the variable (not the field)
    hi: float


def _transform(
    fit: Sequence[str], initial: NonlinearParams, bounds: Mapping[str, tuple[float, float]] | None
) -> list[_Var]:
    names = {f.name for f in dataclasses.fields(NonlinearParams)}
    fit = list(fit)
    if not fit:
        raise ValueError("fit must name at least one NonlinearParams field")
    for name in fit:
        if name not in names:
            raise ValueError(
                f"fit names {name!r}, which is not a NonlinearParams field; fields: {sorted(names)}"
            )
        if name in _NOT_FITTABLE:
            raise ValueError(f"fit names {name!r}, which a log cannot calibrate: {_NOT_FITTABLE[name]}")
    if len(set(fit)) != len(fit):
        raise ValueError(f"fit names a field twice: {fit}")
    bounds = dict(bounds or {})
    for name in bounds:
        if name not in fit:
            raise ValueError(f"bounds given for {name!r}, which is not in fit {fit}")
    out = []
    both = "static_friction" in fit and "coulomb_friction" in fit
    for name in fit:
        start = float(getattr(initial, name))
        if name == "coulomb_friction" and (both or "static_friction" not in fit):
            # the ratio coulomb / static in [lo, hi] within [0, 1]: every iterate has F_C <= F_s
            lo, hi = (
                bounds.get(name + "_ratio", (0.0, 1.0))
                if name not in bounds
                else (
                    bounds[name][0] / max(initial.static_friction, 1e-12),
                    bounds[name][1] / max(initial.static_friction, 1e-12),
                )
            )
            lo, hi = max(lo, 0.0), min(hi, 1.0)
            out.append(_Var(name, "ratio", 1.0, lo, hi))
            continue
        field_lo, field_hi = _BOUNDS[name]
        if name in bounds:
            lo, hi = (float(b) for b in bounds[name])
        elif start > 0.0:
            lo, hi = start / BOUND_FACTOR, start * BOUND_FACTOR
        elif name in DEFAULT_ZERO_BOUNDS:
            lo, hi = DEFAULT_ZERO_BOUNDS[name]
        else:
            raise ValueError(f"fit field {name!r} starts at 0: give its bounds")
        if name == "static_friction" and not both:
            lo = max(lo, initial.coulomb_friction)  # F_s >= the fixed F_C
        lo, hi = max(lo, field_lo), min(hi, field_hi)
        if not lo < hi:
            raise ValueError(f"bounds of {name!r} are empty after the field's own bounds: [{lo}, {hi}]")
        if not lo <= start <= hi:
            raise ValueError(f"initial {name} = {start!r} lies outside its bounds [{lo}, {hi}]")
        if lo > 0.0:
            out.append(_Var(name, "log", start, math.log(lo / start), math.log(hi / start)))
        else:
            out.append(_Var(name, "linear", hi, lo / hi, 1.0))
    return out


def _start_vector(vars_: list[_Var], initial: NonlinearParams) -> np.ndarray:
    x0 = []
    for v in vars_:
        if v.kind == "log":
            x0.append(0.0)
        elif v.kind == "linear":
            x0.append(float(getattr(initial, v.name)) / v.ref)
        else:
            x0.append(
                initial.coulomb_friction / initial.static_friction if initial.static_friction > 0 else 0.0
            )
    x0 = np.array(x0)
    lo = np.array([v.lo for v in vars_])
    hi = np.array([v.hi for v in vars_])
    span = hi - lo
    return np.clip(x0, lo + 1e-6 * span, hi - 1e-6 * span)  # trf starts strictly inside the bounds


def _params_of(theta: np.ndarray, vars_: list[_Var], initial: NonlinearParams) -> dict[str, float]:
    values: dict[str, float] = {}
    ratio = None
    for v, t in zip(vars_, theta, strict=True):
        if v.kind == "log":
            values[v.name] = v.ref * math.exp(float(t))
        elif v.kind == "linear":
            values[v.name] = v.ref * float(t)
        else:
            ratio = float(t)
    if ratio is not None:
        f_s = values.get("static_friction", initial.static_friction)
        values["coulomb_friction"] = min(ratio, 1.0) * f_s
    return values


def _param_jacobian(theta: np.ndarray, vars_: list[_Var], initial: NonlinearParams) -> np.ndarray:
    """d(field values, in `vars_` order) / d(theta): for the standard errors (the delta method)."""
    vals = _params_of(theta, vars_, initial)
    n = len(vars_)
    g = np.zeros((n, n))
    idx = {v.name: i for i, v in enumerate(vars_)}
    for i, v in enumerate(vars_):
        if v.kind == "log":
            g[i, i] = vals[v.name]
        elif v.kind == "linear":
            g[i, i] = v.ref
        else:
            f_s = vals.get("static_friction", initial.static_friction)
            g[i, i] = f_s
            if "static_friction" in idx:
                j = idx["static_friction"]
                g[i, j] = float(theta[i]) * g[j, j]  # C = r S: dC/dlogS = r S
    return g


def _fit_substeps(vars_: list[_Var], initial: NonlinearParams, dt: float, spring: float, reach: float) -> int:
    """One substep count for the whole fit: the most any parameter set inside the bounds needs.

    `stable_substep` is monotone in each field, so the worst corner is each field at its worse bound. The
    stiffest modes are those of a chamber at its smallest volume; the fit simulates the states the logs
    visit, so the smallest volume is the one at the logged extreme position plus a margin (``reach``,
    m from mid-stroke): the dead volumes passed to `substeps_for` are ``V_dead + A (L/2 - reach)``.
    """
    from pneumatic_gym.kernels.nonlinear import substeps_for

    def count(p: NonlinearParams) -> int:
        extra = p.area * max(0.0, 0.5 * p.stroke - reach)
        return substeps_for(
            p.replace(dead_volume_p=p.dead_volume_p + extra, dead_volume_n=p.dead_volume_n + extra),
            dt,
            spring,
        )

    worst = {}
    for v in vars_:
        if v.kind == "ratio" or v.name in ("static_friction", "coulomb_friction", "stribeck_velocity"):
            continue
        cands = []
        for t in (v.lo, v.hi):
            val = _params_of(np.array([t]), [v], initial)[v.name]
            try:
                cands.append((count(initial.replace(**{v.name: val})), val))
            except ValueError:
                continue
        if cands:
            worst[v.name] = max(cands)[1]
    try:
        return count(initial.replace(**worst))
    except ValueError:
        return max([count(initial)] + [count(initial.replace(**{k: w})) for k, w in worst.items()])


def _polish_starts(
    residuals: Callable[[np.ndarray, np.ndarray], np.ndarray],
    free: np.ndarray,
    idx: np.ndarray,
    diff_step: float,
    max_iter: int = 40,
    tol: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on each segment's start variables alone, the parameters held, all at once.

    ``residuals(free_rows, idx)`` returns the residuals ``(len(idx), m)`` of segments ``idx`` started
    from the variables ``free_rows``; ``free`` holds those of the segments ``idx`` (one row each). Each
    segment has its own damping and accepts or rejects its own steps, so a segment whose cost jumps (a
    stick event moving by a substep) does not hold the others back, as it does a trust region shared by
    all the variables; the Jacobian is forward differences of ``diff_step`` relative (as in the fit).
    A segment stops when a step gains less than ``tol`` of its cost or the damping exceeds 1e6.
    Returns the polished variables and each segment's cost ``0.5 sum(r^2)``.
    """
    free = np.array(free, dtype=float, copy=True)
    n, k = free.shape
    r = residuals(free, idx)
    cost = 0.5 * np.einsum("sm,sm->s", r, r)
    lam = np.full(n, 1e-3)
    active = np.ones(n, dtype=bool)
    stale = np.ones(n, dtype=bool)
    jac = np.zeros((n, r.shape[1], k))
    for _ in range(max_iter):
        upd = np.flatnonzero(active & stale)
        for j in range(k):
            if not upd.size:
                break
            h = diff_step * np.where(free[upd, j] >= 0.0, 1.0, -1.0) * np.maximum(1.0, np.abs(free[upd, j]))
            f = free[upd].copy()
            f[:, j] += h
            jac[upd, :, j] = (residuals(f, idx[upd]) - r[upd]) / h[:, None]
        stale[upd] = False
        act = np.flatnonzero(active)
        if not act.size:
            break
        ja = jac[act]
        a = np.einsum("smi,smj->sij", ja, ja)
        g = np.einsum("smi,sm->si", ja, r[act])
        d = np.einsum("sii->si", a)
        d = np.maximum(d, 1e-9 * d.max(axis=1, keepdims=True) + 1e-300)
        damped = a + lam[act, None, None] * (d[:, :, None] * np.eye(k))
        step = -np.linalg.solve(damped, g[:, :, None])[:, :, 0]
        trial = free[act] + step
        rt = residuals(trial, idx[act])
        ct = 0.5 * np.einsum("sm,sm->s", rt, rt)
        better = ct < cost[act]
        gain = (cost[act] - ct) / np.maximum(cost[act], 1e-300)
        acc, rej = act[better], act[~better]
        free[acc], r[acc], stale[acc] = trial[better], rt[better], True
        cost[acc] = ct[better]
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-9)
        lam[rej] *= 10.0
        active[acc[gain[better] < tol]] = False
        active[rej[lam[rej] > 1e6]] = False
    return free, cost


ENVELOPE_STEP = 0.1
"""Central-difference step of the fit's last stage and of its covariance, relative (``max(1, |x|)``
times it, on the scaled variables: 10 % of a log-scaled field, and of a start variable's value or
scale). A stick event moves by whole substeps, so the cost is the sum of a smooth envelope and of jumps
(an event a substep later offsets the piston for the rest of its segment: up to hundreds of cost units
each, in units of the noise-weighted ``0.5 sum(r^2)``). A
difference over a few per cent spans many events' thresholds and measures the envelope; a smaller
one counts the jumps it happens to cross, which inflates ``J^T J`` and shrinks the standard errors."""

DESCENT_TOLERANCE = 1e-3
"""``ftol`` and ``xtol`` of the descent (``least_squares``) at least: its end is the start of the
Gauss-Newton stage, which converges on the envelope (`ENVELOPE_STEP`) whatever pit of the jumps the
descent ends in."""

POLISH_TOLERANCE = 1e-4
"""A segment's start-state polish (`_polish_starts`) stops when a step gains less than this fraction of its
cost."""

ENVELOPE_ITERATIONS = 8
"""Most Gauss-Newton steps of the fit's last stage."""

ENVELOPE_TOLERANCE = 0.25
"""The last stage stops when no field's Gauss-Newton step exceeds this many of its standard errors (a
step that small adds at most 3 % to the standard error: ``sqrt(1 + 0.25^2)``)."""

REACH_MARGIN = 0.01
"""Margin (m) beyond the logged extreme positions that the fit's substep count is stable for."""

BOUND_FACTOR = 4.0
"""Default bounds of a positive field: its start value divided and multiplied by this."""


# -- the fit ------------------------------------------------------------------------------------------


def _noise_std(y: np.ndarray, floor: float) -> float:
    """White-noise level of a signal from its third differences (robust: median absolute deviation)."""
    d = np.diff(y, 3)
    mad = float(np.median(np.abs(d - np.median(d))))
    return max(1.4826 * mad / math.sqrt(20.0), floor)


def _fit_pct(y: np.ndarray, y_hat: np.ndarray) -> float:
    den = float(np.linalg.norm(y - y.mean()))
    if den == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_hat)) / den)


@dataclass(frozen=True)
class CalibrationResult:
    """What `calibrate` found: the parameters and the evidence for them.

    Attributes
    ----------
    params : NonlinearParams
        The calibrated parameters (fitted fields changed, the others as given).
    fields : tuple of str
        The fitted fields, in the order of `correlation`.
    initial : NonlinearParams
        The parameters the fit started from.
    start_values : dict
        Each fitted field's start value (after the stiction grid).
    fit_percent : tuple of dict
        Per log, ``{"position": ...}`` and ``"p_p"``, ``"p_n"`` where logged: MATLAB's fit %
        ``100 (1 - ||y - y_sim|| / ||y - mean(y)||)`` on the fit's own segments.
    rms_residuals : tuple of dict
        Per log, the RMS of measured minus simulated (m for position, Pa for pressures).
    standard_errors : dict
        Each fitted field's standard error (its unit), from the envelope Jacobian at the solution (central
        differences of `ENVELOPE_STEP`), the segment start variables included and marginalised: the
        larger of the cluster-robust covariance with the segments as clusters and ``s^2 (J^T J)^-1``
        (``s^2`` the residual variance), mapped to the fields by the delta method.
    correlation : numpy.ndarray
        Correlation matrix of the fitted fields (order `fields`).
    warnings : tuple of str
        What the logs cannot identify: relative standard error over 50 %, |correlation| over 0.95;
        a fit that did not converge.
    success : bool
        The descent reached a tolerance (not the evaluation limit) and the Gauss-Newton stage converged
        (a step below `ENVELOPE_TOLERANCE` standard errors within `ENVELOPE_ITERATIONS` steps).
    status : int
        ``scipy.optimize.least_squares``'s status; ``message`` its reason.
    cost, evaluations, wall_time : float, int, float
        Final cost ``0.5 sum(r^2)`` of the weighted residuals; simulations of all the segments (finite
        differences included; a batch of some segments counts in proportion); seconds.
    segments, horizon, substeps, noise : int, float, int, dict
        Number of segments, their length (s), the substeps per sample at the end of the fit, the residual
        weights (the noise level per channel, from the logs or as given).
    """

    params: NonlinearParams
    fields: tuple[str, ...]
    initial: NonlinearParams
    start_values: dict[str, float]
    fit_percent: tuple[dict[str, float], ...]
    rms_residuals: tuple[dict[str, float], ...]
    standard_errors: dict[str, float]
    correlation: np.ndarray
    warnings: tuple[str, ...]
    success: bool
    status: int
    message: str
    cost: float
    evaluations: int
    wall_time: float
    segments: int
    horizon: float | None
    substeps: int
    noise: dict[str, float] = field(default_factory=dict)

    def relative_standard_errors(self) -> dict[str, float]:
        """``standard_errors / |value|`` per fitted field (inf for a value of 0)."""
        out = {}
        for name, se in self.standard_errors.items():
            v = abs(float(getattr(self.params, name)))
            out[name] = se / v if v > 0 else math.inf
        return out

    def to_dict(self) -> dict[str, Any]:
        """The JSON document `save` writes (readable by `NonlinearParams.load`)."""
        doc = params_document(self.params)

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "format": CALIBRATION_FORMAT,
            "version": VERSION,
            "params_format": doc["format"],
            "params": doc["params"],
            "fields": list(self.fields),
            "start_values": self.start_values,
            "defaults": {f: getattr(NonlinearParams(), f) for f in self.fields},
            "standard_errors": {k: num(v) for k, v in self.standard_errors.items()},
            "correlation": [[num(c) for c in row] for row in np.asarray(self.correlation)],
            "fit_percent": [{k: num(v) for k, v in d.items()} for d in self.fit_percent],
            "rms_residuals": [{k: num(v) for k, v in d.items()} for d in self.rms_residuals],
            "warnings": list(self.warnings),
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "cost": num(self.cost),
            "evaluations": self.evaluations,
            "wall_time": self.wall_time,
            "segments": self.segments,
            "horizon": self.horizon,
            "substeps": self.substeps,
            "noise": self.noise,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the result as JSON, atomically; `NonlinearParams.load` reads its parameters.

        ``{"format": "pneumatic-gym.CalibrationResult", "version": 1, "params_format":
        "pneumatic-gym.NonlinearParams", "params": {every field}, ...the report...}``.
        """
        return write_json_atomic(path, self.to_dict())


def _one_blas_thread(func: Callable[..., Any]) -> Callable[..., Any]:
    """Run ``func`` on one BLAS thread: the fit's products are small (the descent's LSMR on vectors of
    tens of thousands), so more threads only contend with each other and with other processes (measured:
    the descent 4 times slower on a loaded 2-core machine), and a result's last digits, which decide
    where a descent ends among the jumps, depend on the thread count."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper


@_one_blas_thread
def calibrate(
    logs: Sequence[ExperimentLog] | ExperimentLog,
    fit: Sequence[str],
    initial: NonlinearParams | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    *,
    horizon: float = 1.0,
    use_pressures: bool = True,
    noise: Mapping[str, float] | None = None,
    loss: str = "linear",
    f_scale: float = 3.0,
    diff_step: float = 1e-2,
    friction_grid: Sequence[float] | None = (0.5, 0.7, 1.0, 1.4, 2.0),
    max_nfev: int = 200,
    tol: float = 1e-8,
    substeps: int | None = None,
    x_scale: Any = 1.0,
    progress: Callable[[int, float], None] | None = None,
) -> CalibrationResult:
    """Fit `NonlinearParams` fields to logged experiments by multiple shooting (the module docstring).

    Parameters
    ----------
    logs : ExperimentLog or sequence of them
        The experiments (one sample interval); open or closed loop.
    fit : sequence of str
        `NonlinearParams` fields to fit; the others are held at ``initial``'s values.
    initial : NonlinearParams, optional
        Start values and the fixed fields (default ``NonlinearParams()``).
    bounds : mapping, optional
        ``{field: (low, high)}`` in the field's unit; default a factor 4 either side of the start value
        (`BOUND_FACTOR`; for a start of 0, `DEFAULT_ZERO_BOUNDS`), inside the field's own bounds.
        Positive bounds: the field is fitted as its logarithm. ``coulomb_friction`` is fitted as the ratio to
        ``static_friction`` in [0, 1] (every iterate valid).
    horizon : float
        Segment length (s).
    use_pressures : bool
        Fit the logged pressures too (where logged); False: position only.
    noise : mapping, optional
        Noise standard deviation per channel (``"position"`` m, ``"p_p"``/``"p_n"`` Pa) weighting the
        residuals; default estimated from each log's third differences.
    loss, f_scale : str, float
        ``least_squares``'s robust loss (``"linear"``, ``"soft_l1"``, ``"huber"``, ...) and its scale in
        noise standard deviations.
    diff_step : float
        Finite-difference step, relative, on the log-scaled parameters (1 %: see the module docstring).
    friction_grid : sequence of float or None
        Multiples of the start ``static_friction`` tried before the descent (with ``static_friction``
        in ``fit``); the best start is kept. None: no grid.
    max_nfev, tol : int, float
        Evaluation limit of the descent (``least_squares``' ``max_nfev``) and its ``gtol``; its ``ftol``
        and ``xtol`` are ``max(tol, DESCENT_TOLERANCE)``.
    substeps : int, optional
        RK4 substeps per sample for the whole fit. Default: the most any parameter set inside the bounds
        needs for the logged positions (`_fit_substeps`), raised after the descent to the fitted plant's
        own count (``kernels.nonlinear.substeps_for``, the count `record` and the envs integrate it with)
        where that is larger.
    x_scale : float, array_like or "jac"
        ``least_squares``' ``x_scale`` for the descent.
    progress : callable, optional
        Called ``progress(evaluations, cost)`` after each residual evaluation.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    ValueError
        An unknown or unfittable field, bounds that exclude the start, and a log the plant cannot have
        produced (`check_log`: position outside the stroke, voltage beyond ``max_voltage``, pressures
        outside 0..2 p_supply), naming the log, column and first bad row.

    Examples
    --------
    >>> hidden = NonlinearParams(mass=1.3)
    >>> log = record(hidden, voltage=multisine(2.0, 0.005, 2.0, seed=4), position_noise=1e-5, seed=5)
    >>> res = calibrate(log, ["mass"], horizon=0.5, friction_grid=None)
    >>> bool(abs(res.params.mass - 1.3) < 0.05), res.success
    (True, True)
    """
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix, csr_matrix, lil_matrix

    from pneumatic_gym.kernels.nonlinear import substeps_for

    t_start = _time.perf_counter()
    logs = [logs] if isinstance(logs, ExperimentLog) else list(logs)
    if not logs:
        raise ValueError("calibrate needs at least one ExperimentLog")
    for i, log in enumerate(logs):
        if not isinstance(log, ExperimentLog):
            raise ValueError(f"log {i} is a {type(log).__name__}, not an ExperimentLog")
    initial = NonlinearParams() if initial is None else initial
    if not isinstance(initial, NonlinearParams):
        raise ValueError(f"initial must be a NonlinearParams, got {type(initial).__name__}")
    for i, log in enumerate(logs):
        check_log(log, initial, i)
    vars_ = _transform(fit, initial, bounds)
    n_p = len(vars_)
    segs = _Segments.cut(logs, horizon)
    S, L = segs.voltage.shape
    with_p = use_pressures and all(log.has_pressures for log in logs)
    if use_pressures and not with_p and any(log.has_pressures for log in logs):
        raise ValueError("some logs have pressures and some not: fit them apart or pass use_pressures=False")
    dt = segs.dt
    reach = max(float(np.abs(log.position).max()) for log in logs) + REACH_MARGIN
    auto_substeps = substeps is None
    spring_max = float(max(log.springs().max() for log in logs))
    if substeps is None:
        substeps = _fit_substeps(vars_, initial, dt, spring_max, reach)

    # noise levels (weights) and the measured data per segment, padded
    noise = dict(noise or {})
    noise.setdefault("position", float(np.median([_noise_std(lg.position, 1e-6) for lg in logs])))
    if with_p:
        for c in ("p_p", "p_n"):
            noise.setdefault(c, float(np.median([_noise_std(getattr(lg, c), 50.0) for lg in logs])))
    mask = np.zeros((S, L + 1), dtype=bool)
    meas = {c: np.zeros((S, L + 1)) for c in (("position", "p_p", "p_n") if with_p else ("position",))}
    est = np.zeros((S, 5))
    for s in range(S):
        log = logs[segs.log_index[s]]
        k, m = segs.start[s], segs.length[s]
        mask[s, : m + 1] = True
        for c in meas:
            meas[c][s, : m + 1] = getattr(log, c)[k : k + m + 1]
        est[s] = _estimate_start(log, k, initial)
    pos_mask = mask
    # free start variables per segment: position offset from the log's (scale 10 um), velocity (10 mm/s),
    # pressure difference (0.1 bar) and pressure sum (1 bar)
    n_free = 4
    x_scale0, v_scale, dp_scale, sum_scale = 1e-5, 0.01, 1e4, 1e5
    base_dp = est[:, 0] - est[:, 1]
    base_sum = est[:, 0] + est[:, 1]
    every = np.arange(S)
    sub_count = [int(substeps)]  # the substeps in force (raised to the fitted plant's own count: below)
    count = [0.0]  # simulations of all the segments (a batch of some of them counts in proportion)

    def states_of(free: np.ndarray, idx: np.ndarray) -> np.ndarray:
        z = est[idx].copy()
        z[:, 2] = np.clip(est[idx, 2] + free[:, 0] * x_scale0, -0.5 * initial.stroke, 0.5 * initial.stroke)
        z[:, 3] = free[:, 1] * v_scale
        dp = base_dp[idx] + free[:, 2] * dp_scale
        total = base_sum[idx] + free[:, 3] * sum_scale
        z[:, 0] = 0.5 * (total + dp)
        z[:, 1] = 0.5 * (total - dp)
        z[:, 0:2] = np.maximum(z[:, 0:2], 1.0)  # a start pressure stays positive
        return z

    def free_of(z: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The start variables of kernel states ``z`` of segments ``idx`` (`states_of` inverted)."""
        return np.stack(
            [
                (z[:, 2] - est[idx, 2]) / x_scale0,
                z[:, 3] / v_scale,
                ((z[:, 0] - z[:, 1]) - base_dp[idx]) / dp_scale,
                ((z[:, 0] + z[:, 1]) - base_sum[idx]) / sum_scale,
            ],
            axis=1,
        )

    def run(vals: Mapping[str, float], free: np.ndarray, idx: np.ndarray) -> np.ndarray:
        rows = np.repeat(np.array(initial.replace(**vals).row)[None, :], idx.size, axis=0)
        part = segs if idx.size == S else segs.subset(idx)
        count[0] += idx.size / S
        return part.simulate(rows, states_of(free, idx), sub_count[0])

    def residual_blocks(traj: np.ndarray, idx: np.ndarray = every) -> np.ndarray:
        """Weighted residuals of segments ``idx``, shape ``(channels, len(idx), L + 1)``."""
        if not np.isfinite(traj).all():  # an iterate far off can leave the stable range: penalise it
            traj = np.where(np.isfinite(traj), traj, 0.0)
            traj[..., 2] = np.where(np.abs(traj[..., 2]) < 1.0, traj[..., 2], 1.0)
        out = [np.where(pos_mask[idx], (traj[:, :, 2] - meas["position"][idx]) / noise["position"], 0.0)]
        if with_p:
            out.append(np.where(mask[idx], (traj[:, :, 0] - meas["p_p"][idx]) / noise["p_p"], 0.0))
            out.append(np.where(mask[idx], (traj[:, :, 1] - meas["p_n"][idx]) / noise["p_n"], 0.0))
        return np.stack(out)

    def fun(theta: np.ndarray) -> np.ndarray:
        r = residual_blocks(
            run(_params_of(theta[:n_p], vars_, initial), theta[n_p:].reshape(S, n_free), every)
        )
        r = r.ravel()
        if progress is not None:
            progress(int(round(count[0])), 0.5 * float(r @ r))
        return r

    def segment_residuals(theta: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """``f(free_rows, idx)``: residuals ``(len(idx), m)`` of segments ``idx`` from those start
        variables, at the parameters of ``theta`` (`_polish_starts`' ``residuals``)."""
        vals = _params_of(theta[:n_p], vars_, initial)

        def seg_res(free: np.ndarray, idx: np.ndarray) -> np.ndarray:
            return residual_blocks(run(vals, free, idx), idx).transpose(1, 0, 2).reshape(idx.size, -1)

        return seg_res

    def best_starts(theta: np.ndarray) -> np.ndarray:
        """Each segment's best start variables at the parameters of ``theta``.

        Three candidates per segment, each polished by `_polish_starts` (the parameters held): the
        current start, the same piston at rest (velocity 0: a piston stuck at the segment's start stays
        stuck until the force exceeds the breakaway; a start that moves, however slowly, is another
        basin of the cost), and the end state of the previous segment simulated from its current start
        (a segment that starts mid-transient, where the log's local fit misses the state).
        """
        seg_res = segment_residuals(theta)
        current = theta[n_p:].reshape(S, n_free)
        best, best_cost = _polish_starts(seg_res, current, every, diff_step, tol=POLISH_TOLERANCE)
        rest = best.copy()
        rest[:, 1] = 0.0
        traj = run(_params_of(theta[:n_p], vars_, initial), best, every)
        follows = np.flatnonzero(
            (segs.log_index[1:] == segs.log_index[:-1])
            & (segs.start[1:] == segs.start[:-1] + segs.length[:-1])
        )
        chained = best.copy()
        chained[follows + 1] = free_of(traj[follows, segs.length[follows]], follows + 1)
        for cand, idx in ((rest, np.flatnonzero(best[:, 1] != 0.0)), (chained, follows + 1)):
            if not idx.size:
                continue
            free_c, cost_c = _polish_starts(seg_res, cand[idx], idx, diff_step, tol=POLISH_TOLERANCE)
            better = cost_c < best_cost[idx]
            best[idx[better]] = free_c[better]
            best_cost[idx[better]] = cost_c[better]
        return best

    def polish_starts(theta: np.ndarray, other: np.ndarray, last_cost: np.ndarray) -> np.ndarray:
        """Each segment's start polished at the parameters of ``theta`` from its start variables there;
        where that leaves a segment's cost above ``last_cost`` (its cost before the step), also from
        ``other`` (its start before the step), the better of the two."""
        seg_res = segment_residuals(theta)
        best, cost = _polish_starts(
            seg_res, theta[n_p:].reshape(S, n_free), every, diff_step, tol=POLISH_TOLERANCE
        )
        worse = np.flatnonzero(cost > last_cost)
        if worse.size:
            alt, cost_alt = _polish_starts(seg_res, other[worse], worse, diff_step, tol=POLISH_TOLERANCE)
            better = cost_alt < cost[worse]
            best[worse[better]] = alt[better]
        return best

    theta0 = np.concatenate([_start_vector(vars_, initial), np.zeros(S * n_free)])
    theta0[n_p + 1 :: n_free] = est[:, 3] / v_scale
    lo = np.concatenate([[v.lo for v in vars_], np.full(S * n_free, -np.inf)])
    hi = np.concatenate([[v.hi for v in vars_], np.full(S * n_free, np.inf)])
    names = [v.name for v in vars_]
    if friction_grid and "static_friction" in names:
        i_fs = names.index("static_friction")
        best = None
        for mult in friction_grid:
            trial = theta0.copy()
            trial[i_fs] = theta0[i_fs] + math.log(mult) if vars_[i_fs].kind == "log" else theta0[i_fs] * mult
            if not lo[i_fs] < trial[i_fs] < hi[i_fs]:
                continue
            r = fun(trial)
            c = 0.5 * float(r @ r)
            if best is None or c < best[0]:
                best = (c, trial)
        if best is not None:
            theta0 = best[1]
    start_values = _params_of(theta0[:n_p], vars_, initial)
    start_values = {n: start_values[n] for n in names}

    # 1. the descent: every parameter touches every residual, a segment's start variables only its own rows
    n_ch = 3 if with_p else 1
    m = n_ch * S * (L + 1)
    sparsity = lil_matrix((m, n_p + S * n_free), dtype=int)
    sparsity[:, :n_p] = 1
    for s in range(S):
        for c in range(n_ch):
            r0 = c * S * (L + 1) + s * (L + 1)
            sparsity[r0 : r0 + L + 1, n_p + s * n_free : n_p + (s + 1) * n_free] = 1
    steps_rel = np.concatenate([np.full(n_p, diff_step), np.full(S * n_free, diff_step)])
    sol = least_squares(
        fun,
        theta0,
        jac_sparsity=sparsity,
        bounds=(lo, hi),
        method="trf",
        loss=loss,
        f_scale=f_scale,
        diff_step=steps_rel,
        x_scale=x_scale,
        max_nfev=max_nfev,
        ftol=max(tol, DESCENT_TOLERANCE),
        xtol=max(tol, DESCENT_TOLERANCE),
        gtol=tol,
    )
    theta = sol.x.copy()
    # 2. the fitted plant integrated as the envs and `record` integrate it: at least its own substep count
    if auto_substeps:
        own = substeps_for(initial.replace(**_params_of(theta[:n_p], vars_, initial)), dt, spring_max)
        sub_count[0] = max(sub_count[0], own)
    # 3. each segment's start searched again at the fitted parameters (the descent stops where one
    # segment's step fails, which leaves others' start states unconverged, some in the wrong basin)
    theta[n_p:] = best_starts(theta).ravel()
    # 4. Gauss-Newton on the cost's envelope: see `ENVELOPE_STEP`
    seg_rows = (np.arange(n_ch)[:, None, None] * S + every[None, :, None]) * (L + 1) + np.arange(L + 1)
    cluster = csr_matrix(
        (np.ones(m), (np.broadcast_to(every[None, :, None], seg_rows.shape).ravel(), seg_rows.ravel())),
        shape=(S, m),
    )
    h_env = ENVELOPE_STEP * np.maximum(1.0, np.abs(theta))
    inside = 1e-9 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)

    def envelope(theta: np.ndarray) -> tuple[np.ndarray, Any]:
        """Weighted residuals and their Jacobian by central differences of `ENVELOPE_STEP` (sparse)."""
        r0 = fun(theta)
        cols = np.empty((m, n_p))
        for i in range(n_p):
            up, dn = theta.copy(), theta.copy()
            a, b = min(h_env[i], hi[i] - theta[i]), min(h_env[i], theta[i] - lo[i])
            up[i] += a
            dn[i] -= b
            cols[:, i] = (fun(up) - fun(dn)) / (a + b)
        data = np.empty((n_ch, S, L + 1, n_free))
        for j in range(n_free):
            up, dn = theta.copy(), theta.copy()
            h = h_env[n_p + j :: n_free]
            up[n_p + j :: n_free] += h
            dn[n_p + j :: n_free] -= h
            data[..., j] = (fun(up) - fun(dn)).reshape(n_ch, S, L + 1) / (2.0 * h)[None, :, None]
        col = n_p + every[None, :, None, None] * n_free + np.arange(n_free)
        starts_block = coo_matrix(
            (data.ravel(), (np.broadcast_to(seg_rows[..., None], data.shape).ravel(),
                            np.broadcast_to(col, data.shape).ravel())),
            shape=(m, n_p + S * n_free),
        )  # fmt: skip
        jac = (csr_matrix(np.hstack([cols, np.zeros((m, S * n_free))])) + starts_block.tocsr()).tocsr()
        return r0, jac

    def robust(r: np.ndarray) -> np.ndarray:
        """IRLS weights ``sqrt(rho'(z))`` of ``loss`` (1 for the linear loss)."""
        z = (r / f_scale) ** 2
        rho1 = {
            "linear": lambda z: np.ones_like(z),
            "soft_l1": lambda z: 1.0 / np.sqrt(1.0 + z),
            "huber": lambda z: np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0))),
            "cauchy": lambda z: 1.0 / (1.0 + z),
            "arctan": lambda z: 1.0 / (1.0 + z * z),
        }[loss](z)
        return np.sqrt(rho1)

    refined = False
    for _ in range(ENVELOPE_ITERATIONS):
        r_fin, jac = envelope(theta)
        w = robust(r_fin)
        jw = jac.multiply(w[:, None]).tocsr()
        rw = w * r_fin
        normal = (jw.T @ jw).toarray()
        bread = np.linalg.pinv(normal)
        grads = (cluster @ jw.multiply(rw[:, None])).toarray()  # (S, variables): each segment's J_s' r_s
        meat = grads.T @ grads
        n_res = int(mask.sum() * n_ch)
        dof = max(1, n_res - jac.shape[1])
        cov_sandwich = (bread @ meat @ bread)[:n_p, :n_p] * (n_res / dof)
        cov_classic = bread[:n_p, :n_p] * (float(rw @ rw) / dof)
        cov_theta = cov_sandwich if np.trace(cov_sandwich) >= np.trace(cov_classic) else cov_classic
        step = -bread @ (jw.T @ rw)
        se_theta = np.sqrt(np.clip(np.diag(cov_theta), 0.0, None))
        if (np.abs(step[:n_p]) <= ENVELOPE_TOLERANCE * se_theta).all():
            refined = True
            break
        step *= min(1.0, float(np.min(h_env[:n_p] / np.maximum(np.abs(step[:n_p]), 1e-300))))
        before = theta[n_p:].reshape(S, n_free)
        theta = theta + step
        theta[:n_p] = np.clip(theta[:n_p], lo[:n_p] + inside[:n_p], hi[:n_p] - inside[:n_p])
        # the step's start variables are a linear prediction; where a segment's motion changes basin it
        # is a bad one: polish each segment's start at the new parameters from it and from the last ones
        seg_cost = 0.5 * (r_fin.reshape(n_ch, S, L + 1) ** 2).sum(axis=(0, 2))
        theta[n_p:] = polish_starts(theta, before, seg_cost).ravel()
    else:
        r_fin = fun(theta)
    cost = 0.5 * float(r_fin @ r_fin)
    substeps = sub_count[0]

    traj = run(_params_of(theta[:n_p], vars_, initial), theta[n_p:].reshape(S, n_free), every)
    fitted = initial.replace(**_params_of(theta[:n_p], vars_, initial))
    # the covariance of the last iterate's Gauss-Newton step (every variable, then the parameters' block).
    # Residuals within a segment are correlated where the model misses (integration, start-state errors,
    # stick events a substep off) and their noise differs by channel and level: the cluster-robust
    # ("sandwich") covariance with the segments as clusters, (J'J)^-1 (sum_s J_s' r_s r_s' J_s) (J'J)^-1,
    # holds for both. The larger (by trace) of it and the classical s^2 (J'J)^-1 is reported.
    g = _param_jacobian(theta[:n_p], vars_, initial)
    cov = g @ cov_theta @ g.T
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    # a direction the logs do not see (J'J singular there) has an unbounded variance, which pinv reports as 0
    lam, vec = np.linalg.eigh(normal)
    blind = lam <= 1e-10 * max(float(lam.max()), 1e-300)
    if blind.any():
        seen = np.abs(vec[:n_p][:, blind]).max(axis=1) > 1e-3
        se = np.where(seen, np.inf, se)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = 0.0
    np.fill_diagonal(corr, 1.0)
    standard_errors = {n: float(se[i]) for i, n in enumerate(names)}

    warnings = []
    for i, n in enumerate(names):
        val = abs(float(getattr(fitted, n)))
        rel = se[i] / val if val > 0 else math.inf
        if rel > 0.5:
            warnings.append(
                f"{n}: relative standard error {100 * rel:.0f} % > 50 %: the logs do not identify it"
            )
    for i in range(n_p):
        for j in range(i + 1, n_p):
            if abs(corr[i, j]) > 0.95:
                warnings.append(
                    f"{names[i]} and {names[j]}: correlation {corr[i, j]:+.3f} (|r| > 0.95): the logs "
                    "identify a combination of them, not each"
                )
    converged = bool(sol.success and sol.status > 0) and refined
    message = str(sol.message)
    if not refined:
        message += (
            f"; the Gauss-Newton stage took {ENVELOPE_ITERATIONS} steps without a step below "
            f"{ENVELOPE_TOLERANCE} standard errors"
        )
    if not converged:
        warnings.append(f"the fit did not converge: {message}")

    fits, rmss = [], []
    for i, _ in enumerate(logs):
        rows_i = segs.log_index == i
        fp, rr = {}, {}
        for c, col in (("position", 2), ("p_p", 0), ("p_n", 1)):
            if c not in meas:
                continue
            mk = (pos_mask if c == "position" else mask)[rows_i]
            y, yh = meas[c][rows_i][mk], traj[rows_i][:, :, col][mk]
            fp[c] = _fit_pct(y, yh)
            rr[c] = float(np.sqrt(np.mean((y - yh) ** 2)))
        fits.append(fp)
        rmss.append(rr)
    return CalibrationResult(
        params=fitted,
        fields=tuple(names),
        initial=initial,
        start_values=start_values,
        fit_percent=tuple(fits),
        rms_residuals=tuple(rmss),
        standard_errors=standard_errors,
        correlation=corr,
        warnings=tuple(warnings),
        success=converged,
        status=int(sol.status),
        message=message,
        cost=cost,
        evaluations=int(round(count[0])),
        wall_time=_time.perf_counter() - t_start,
        segments=S,
        horizon=horizon,
        substeps=substeps,
        noise={k: float(v) for k, v in noise.items()},
    )


def simulate_log(
    log: ExperimentLog, params: NonlinearParams, horizon: float | None = 2.0
) -> dict[str, np.ndarray]:
    """Simulated channels of a log, over segments of ``horizon`` s from start states from the log alone.

    Returns ``{"position": ..., "p_p": ..., "p_n": ...}`` (the simulated values at every sample; a
    segment's first sample is its estimated start). ``horizon=None``: one free run from the first sample.
    Position and velocity start from a local fit of the logged position; the pressures from the logged
    ones or, for a position-only log, from the end of the previous segment's simulation (the first
    segment: the force balance about the rest pressure), since the position says little about them.
    """
    check_log(log, params)
    segs = _Segments.cut([log], horizon, min_intervals=1)
    from pneumatic_gym.kernels.nonlinear import substeps_for

    substeps = substeps_for(params, log.dt, float(log.springs().max()))
    est = np.array([_estimate_start(log, int(k), params) for k in segs.start])
    rows = np.repeat(np.array(params.row)[None, :], len(segs.start), axis=0)
    if log.has_pressures:
        traj = segs.simulate(rows, est, substeps)
    else:
        traj = np.empty((len(segs.start), segs.L + 1, 5))
        for s in range(len(segs.start)):
            if s > 0:
                est[s, 0:2] = traj[s - 1, int(segs.length[s - 1]), 0:2]
            one = dataclasses.replace(segs, voltage=segs.voltage[s : s + 1], spring=segs.spring[s : s + 1])
            traj[s] = one.simulate(rows[s : s + 1], est[s : s + 1], substeps)[0]
    out = {c: np.empty(log.n) for c in ("position", "p_p", "p_n")}
    for s in range(len(segs.start)):
        k, m = int(segs.start[s]), int(segs.length[s])
        for c, col in (("position", 2), ("p_p", 0), ("p_n", 1)):
            out[c][k : k + m + 1] = traj[s, : m + 1, col]
    return out


def fit_percent(log: ExperimentLog, params: NonlinearParams, horizon: float | None = 2.0) -> dict[str, float]:
    """MATLAB's fit % of a log against a parameter set: ``100 (1 - ||y - y_sim|| / ||y - mean(y)||)``.

    The log is simulated over segments of ``horizon`` seconds, each from a start state estimated from the
    log alone (no fitting: position and velocity from a local fit, the pressures the log's or, without
    them, from the force balance), the logged voltage replayed; ``horizon=None`` is one free run from the
    first sample. Returns ``{"position": ...}`` and ``"p_p"``, ``"p_n"`` where logged; 100 is a perfect
    fit, 0 no better than the mean, negative worse.

    Examples
    --------
    >>> p = NonlinearParams()
    >>> log = record(p, voltage=multisine(2.0, 0.005, 2.0, seed=0), position_noise=1e-5, seed=1)
    >>> bool(fit_percent(log, p)["position"] > 95.0)
    True
    """
    sim = simulate_log(log, params, horizon)
    out = {}
    for c, y in log.channels().items():
        out[c] = _fit_pct(y, sim[c])
    return out


# -- the linear plant ---------------------------------------------------------------------------------

LINEAR_FIT = ("valve_gain", "damping", "mass")
"""Default fields of `calibrate_linear`: with the spring known they set k1, k2 and the damping C/M."""


def calibrate_linear(
    logs: Sequence[ExperimentLog] | ExperimentLog,
    fit: Sequence[str] = LINEAR_FIT,
    initial: PlantParams | None = None,
    horizon: float = 1.0,
    max_nfev: int = 200,
) -> PlantParams:
    """Fit the linear plant (`PlantParams`, ``PneumaticPosition-v0``) to logs by multiple shooting.

    The plant's position model is eq. 22, ``k1 / (s (s^2 + (C/M) s + k2))``, simulated by its exact ZOH
    (`pneumatic_gym.plant.motion_step`). Every segment's start state ``[x, v, q]`` enters linearly, so it
    is solved exactly for each parameter iterate (variable projection) and only the physical fields in
    ``fit`` (default `LINEAR_FIT`, each on a log scale) are searched by ``least_squares``. Positions are
    deviations from the operating point (mid-stroke); pressures are not used.

    Returns
    -------
    PlantParams
        ``initial`` with the fitted fields changed (its ``k1``, ``k2``, ``damping_ratio`` follow).

    Examples
    --------
    >>> hidden = PlantParams(valve_gain=1.4e-4, damping=30.0)
    >>> log = record(hidden, voltage=multisine(3.0, 0.005, 0.5, seed=2), position_noise=1e-5, seed=3)
    >>> fitted = calibrate_linear([log], fit=["valve_gain", "damping"])
    >>> bool(abs(fitted.k1 / hidden.k1 - 1) < 0.02)
    True
    """
    from scipy.optimize import least_squares

    logs = [logs] if isinstance(logs, ExperimentLog) else list(logs)
    initial = PlantParams() if initial is None else initial
    names = {f.name for f in dataclasses.fields(PlantParams)}
    fit = list(fit)
    for name in fit:
        if name not in names:
            raise ValueError(f"fit names {name!r}, which is not a PlantParams field")
    for i, log in enumerate(logs):
        check_log(log, initial, i)
    segs = _Segments.cut(logs, horizon)
    S, L = segs.voltage.shape
    y = np.zeros((S, L + 1))
    mask = np.zeros((S, L + 1), dtype=bool)
    for s in range(S):
        log = logs[segs.log_index[s]]
        k, m = segs.start[s], segs.length[s]
        y[s, : m + 1] = log.position[k : k + m + 1]
        mask[s, : m + 1] = True
    starts = {n: float(getattr(initial, n)) for n in fit}
    for n in fit:
        if starts[n] <= 0.0:
            raise ValueError(
                f"calibrate_linear fits positive fields on a log scale; {n} starts at {starts[n]}"
            )
    springs_vary = bool((segs.spring != segs.spring[:, :1]).any())

    def responses(theta: np.ndarray) -> np.ndarray:
        p = initial.replace(**{n: starts[n] * math.exp(t) for n, t in zip(fit, theta, strict=True)})
        # 4 trajectories per segment: unit x0, unit v0, unit q0 (free) and the forced response
        x = np.zeros((4, S))
        v = np.zeros((4, S))
        q = np.zeros((4, S))
        x[0], v[1], q[2] = 1.0, 1.0, 1.0
        out = np.empty((4, S, L + 1))
        out[:, :, 0] = x
        coef_const = motion_coefficients(p, segs.dt, segs.spring[:, 0])  # (9, S)
        for j in range(L):
            coef = motion_coefficients(p, segs.dt, segs.spring[:, j]) if springs_vary else coef_const
            u = np.zeros((4, S))
            u[3] = segs.voltage[:, j]
            c = np.repeat(coef[:, None, :], 4, axis=1).reshape(9, -1)
            xn, vn, qn = motion_step(c, x.ravel(), v.ravel(), q.ravel(), u.ravel())
            x, v, q = xn.reshape(4, S), vn.reshape(4, S), qn.reshape(4, S)
            out[:, :, j + 1] = x
        return out

    def fun(theta: np.ndarray) -> np.ndarray:
        r = responses(theta)
        res = np.empty((S, L + 1))
        for s in range(S):
            mk = mask[s]
            basis = r[:3, s, mk].T
            c, *_ = np.linalg.lstsq(basis, y[s, mk] - r[3, s, mk], rcond=None)
            res[s] = np.where(mk, y[s] - r[3, s] - r[:3, s].T @ c, 0.0)
        return res.ravel()

    sol = least_squares(
        fun,
        np.zeros(len(fit)),
        method="trf",
        x_scale=1.0,
        max_nfev=max_nfev,
        bounds=(np.full(len(fit), math.log(0.1)), np.full(len(fit), math.log(10.0))),
    )
    if not sol.success:
        raise RuntimeError(f"calibrate_linear did not converge: {sol.message}")
    return initial.replace(**{n: starts[n] * math.exp(t) for n, t in zip(fit, sol.x, strict=True)})
