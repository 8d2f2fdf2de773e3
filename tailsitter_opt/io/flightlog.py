"""The flight-log format: what the simulator writes and the sim-to-real diagnosis reads.

A log is a CSV file plus a JSON sidecar (``<name>.json`` beside ``<name>.csv``).

CSV: one header line of column names, then one row per sample, comma separated, SI units,
angles in RADIANS.  Required columns:

=========================  ======  ==========================================================
column                     unit    meaning
=========================  ======  ==========================================================
t                          s       time, strictly increasing
p_n, p_e, p_d              m       position NED
v_n, v_e, v_d              m/s     velocity NED (ground speed)
q_w, q_x, q_y, q_z         -       attitude quaternion body-to-earth, scalar first
omega_x, omega_y, omega_z  rad/s   body rates
sigma_1 .. sigma_4         rad/s   rotor speeds
pwm_1 .. pwm_4             -       PWM duties in [0, 1]
=========================  ======  ==========================================================

Optional columns (written by the simulator; a user's own data may omit them): ``airspeed``
[m/s], ``alpha``, ``beta`` [rad], ``pitch``, ``roll``, ``yaw`` [rad] (ZXY), ``pitch_cmd``,
``roll_cmd``, ``yaw_cmd`` [rad], ``wind_n``, ``wind_e``, ``wind_d`` [m/s], ``battery_voltage``
[V], ``current_1..4`` [A], ``altitude_cmd`` [m, down], and any other column (kept as is).

JSON sidecar: ``{"format": "tailsitter_opt.flightlog/1", "units": {...}, "vehicle": {...},
"settings": {...}}``; free-form beyond ``format`` and ``units``.

:func:`read_log` validates: a missing required column, a NaN, time not increasing or an angle
column that looks like degrees raises ``ValueError`` naming the column (and row).  A gap in time
(a dropped stretch of samples) is kept, with a warning, and reported in ``FlightLog.gaps``.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tailsitter_opt._backend import to_jsonable

__all__ = ["FlightLog", "read_log", "write_log", "read_csv_columns", "REQUIRED", "UNITS", "FORMAT"]

FORMAT = "tailsitter_opt.flightlog/1"
REQUIRED = (["t", "p_n", "p_e", "p_d", "v_n", "v_e", "v_d", "q_w", "q_x", "q_y", "q_z",
             "omega_x", "omega_y", "omega_z"]
            + [f"sigma_{i}" for i in range(1, 5)] + [f"pwm_{i}" for i in range(1, 5)])
UNITS = {"t": "s", "p_n": "m", "p_e": "m", "p_d": "m", "v_n": "m/s", "v_e": "m/s", "v_d": "m/s",
         "q_w": "-", "q_x": "-", "q_y": "-", "q_z": "-", "omega_x": "rad/s", "omega_y": "rad/s",
         "omega_z": "rad/s", "airspeed": "m/s", "alpha": "rad", "beta": "rad", "pitch": "rad",
         "roll": "rad", "yaw": "rad", "pitch_cmd": "rad", "roll_cmd": "rad", "yaw_cmd": "rad",
         "wind_n": "m/s", "wind_e": "m/s", "wind_d": "m/s", "battery_voltage": "V",
         "altitude_cmd": "m"}
UNITS.update({f"sigma_{i}": "rad/s" for i in range(1, 5)})
UNITS.update({f"pwm_{i}": "-" for i in range(1, 5)})
UNITS.update({f"current_{i}": "A" for i in range(1, 5)})
_ANGLES = ("alpha", "beta", "pitch", "roll", "yaw", "pitch_cmd", "roll_cmd", "yaw_cmd")
_RATES = ("omega_x", "omega_y", "omega_z")


@dataclass
class FlightLog:
    """A validated flight log: ``t`` [s] and named columns (1-D arrays, SI, radians)."""
    t: np.ndarray
    columns: dict
    meta: dict = field(default_factory=dict)
    gaps: list = field(default_factory=list)   # (t_before, t_after) pairs of time gaps
    path: str | None = None

    def __getitem__(self, name) -> np.ndarray:
        if name == "t":
            return self.t
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"flight log has no column '{name}'; it has {sorted(self.columns)}") from None

    def __contains__(self, name):
        return name == "t" or name in self.columns

    def __len__(self):
        return self.t.size

    @property
    def dt(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t)))

    def stack(self, names) -> np.ndarray:
        """Columns side by side, shape (N, len(names))."""
        return np.column_stack([self[n] for n in names])

    def states(self, model) -> np.ndarray:
        """The model's base state trajectory (N, nx) from the logged columns (effect states 0)."""
        base = REQUIRED[1:-4]
        X = np.zeros((len(self), model.nx))
        X[:, :len(base)] = self.stack(base)
        return X

    def inputs(self) -> np.ndarray:
        return self.stack([f"pwm_{i}" for i in range(1, 5)])

    def wind(self) -> np.ndarray:
        if all(f"wind_{a}" in self for a in "ned"):
            return self.stack(["wind_n", "wind_e", "wind_d"])
        return np.zeros((len(self), 3))

    def slice(self, t0=None, t1=None) -> FlightLog:
        """The samples with ``t0 <= t < t1``."""
        m = np.ones(len(self), bool)
        if t0 is not None:
            m &= self.t >= t0
        if t1 is not None:
            m &= self.t < t1
        return FlightLog(self.t[m], {k: v[m] for k, v in self.columns.items()}, dict(self.meta),
                         [g for g in self.gaps if (t0 is None or g[0] >= t0) and (t1 is None or g[1] < t1)],
                         self.path)


def validate(t, columns, source="flight log", gap_factor=5.0):
    """Check a log's columns; returns the list of time gaps.  Raises ValueError naming the column."""
    missing = [c for c in REQUIRED if c != "t" and c not in columns]
    if missing:
        raise ValueError(f"{source}: missing required column(s) {missing}")
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{source}: column 't' needs at least two samples")
    for name, col in [("t", t), *columns.items()]:
        col = np.asarray(col)
        if col.shape != t.shape:
            raise ValueError(f"{source}: column '{name}' has {col.size} rows, 't' has {t.size}")
        if np.issubdtype(col.dtype, np.number):
            bad = np.flatnonzero(~np.isfinite(col))
            if bad.size:
                raise ValueError(f"{source}: column '{name}' has NaN/inf at row {bad[0]} (t index {bad[0]}); "
                                 f"{bad.size} bad value(s) in all")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise ValueError(f"{source}: column 't' is not strictly increasing at row {bad[0] + 1} "
                         f"(t = {t[bad[0]]} then {t[bad[0] + 1]})")
    for name in _ANGLES:
        if name in columns and np.nanmax(np.abs(columns[name])) > 2 * np.pi + 1e-6:
            raise ValueError(f"{source}: column '{name}' exceeds 2 pi in magnitude "
                             f"(max {np.nanmax(np.abs(columns[name])):.1f}): it looks like degrees; "
                             f"the format wants radians")
    for name in _RATES:
        if np.nanmax(np.abs(columns[name])) > 100.0:
            raise ValueError(f"{source}: column '{name}' exceeds 100 rad/s: degrees per second? "
                             f"the format wants rad/s")
    qn = np.sqrt(sum(np.asarray(columns[c], float) ** 2 for c in ("q_w", "q_x", "q_y", "q_z")))
    bad = np.flatnonzero(np.abs(qn - 1) > 1e-3)
    if bad.size:
        raise ValueError(f"{source}: columns 'q_w..q_z' are not a unit quaternion at row {bad[0]} "
                         f"(norm {qn[bad[0]]:.4f})")
    for i in range(1, 5):
        c = np.asarray(columns[f"pwm_{i}"], float)
        if c.min() < -1e-9 or c.max() > 1 + 1e-9:
            raise ValueError(f"{source}: column 'pwm_{i}' outside [0, 1] (range {c.min():.3g}..{c.max():.3g}); "
                             f"PWM duties are fractions, not microseconds or percent")
    med = np.median(dt)
    gaps = [(float(t[i]), float(t[i + 1])) for i in np.flatnonzero(dt > gap_factor * med)]
    if gaps:
        warnings.warn(f"{source}: {len(gaps)} gap(s) in time (largest {max(b - a for a, b in gaps):.3g} s, "
                      f"median step {med:.3g} s); kept as is, segments will not span them", stacklevel=3)
    return gaps


def read_csv_columns(path, kind: str = "flight log", required=()) -> dict:
    """Columns of a numeric CSV file with one header line (``#`` comment lines allowed anywhere).

    Returns ``{name: 1-D float array}``; raises ValueError naming the file for a missing
    ``required`` column (checked on the header, before the rows are parsed), a duplicate column,
    or a row that is not numeric or whose field count differs from the header's.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{kind} not found: {path}")
    with path.open() as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{path}: no header line")
    names = [h.strip() for h in lines[0].strip().split(",")]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"{path}: duplicate column(s) {dup}")
    missing = [c for c in required if c not in names]
    if missing:
        raise ValueError(f"{path}: missing required column(s) {missing}; is this a {kind}? "
                         f"(header starts {names[:6]})")
    if len(lines) < 2:
        raise ValueError(f"{path}: no data rows")
    try:
        data = np.atleast_2d(np.genfromtxt(lines[1:], delimiter=",", dtype=float))
    except ValueError as e:
        first = str(e).strip().splitlines()[-1].strip()
        raise ValueError(f"{path}: rows do not match the {len(names)}-column header ({first}); "
                         f"a {kind} is plain numeric CSV") from None
    if data.shape[1] != len(names):
        raise ValueError(f"{path}: rows have {data.shape[1]} fields, header has {len(names)}")
    return {n: data[:, i] for i, n in enumerate(names)}


def read_log(path) -> FlightLog:
    """Read and validate a flight log CSV (and its JSON sidecar, if present)."""
    path = Path(path)
    cols = read_csv_columns(path, "flight log", required=REQUIRED)
    t = cols.pop("t")
    gaps = validate(t, cols, source=str(path))
    meta = {}
    side = path.with_suffix(".json")
    if side.is_file():
        meta = json.loads(side.read_text())
    return FlightLog(t, cols, meta, gaps, str(path))


def write_log(path, t, columns: dict, meta: dict | None = None, overwrite: bool = False) -> Path:
    """Write a flight log CSV and its JSON sidecar; refuses to overwrite unless ``overwrite``."""
    path = Path(path)
    side = path.with_suffix(".json")
    for p in (path, side):
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; pass overwrite=True (CLI: --force) to replace it")
    t = np.asarray(t, dtype=float)
    validate(t, columns, source=str(path))
    names = ["t"] + list(columns)
    data = np.column_stack([t] + [np.asarray(columns[n], float) for n in columns])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    sidecar = {"format": FORMAT, "units": {n: UNITS.get(n, "") for n in names}, **(meta or {})}
    side.write_text(json.dumps(to_jsonable(sidecar), indent=1))
    return path
