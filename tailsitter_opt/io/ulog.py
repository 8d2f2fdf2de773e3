"""PX4 ULog flight logs, read into the flight-log format.

PX4 ULog (optional extra ``ulog``: ``pip install tailsitter_opt[ulog]``, i.e. pyulog)
    :func:`read_ulog` reads ``vehicle_local_position`` (position, velocity NED),
    ``vehicle_attitude`` (quaternion), ``vehicle_angular_velocity`` (or ``sensor_combined``
    gyro), ``esc_status`` (rotor RPM), ``actuator_motors`` (normalised motor commands; else
    ``actuator_outputs`` PWM in microseconds, mapped with ``pwm_range``), and where present
    ``battery_status`` (voltage, current) and ``wind`` / ``wind_estimate``; everything is
    interpolated linearly onto a uniform grid (``rate``) over the span all the required topics
    cover (motor commands: their zero-order-hold mean over each row's interval), and returned as
    a :class:`~tailsitter_opt.io.flightlog.FlightLog`.  :func:`import_ulog` returns the same
    log with an :class:`ImportReport`: per signal, the topic and fields it came from, its rate,
    its gaps, and whether it was measured, mapped or is unavailable.

    Tail-sitter frames.  PX4 reports a tail-sitter's attitude and rates in its *multicopter*
    frame: ``x`` out of the belly (the direction of forward flight in hover), ``y`` right wing,
    ``z`` along the thrust axis pointing down in hover.  This package's body frame has ``x`` along
    the thrust axis (nose, up in hover), ``y`` right wing, ``z`` belly.  So
    ``x_pkg = -z_mc``, ``y_pkg = y_mc``, ``z_pkg = x_mc``: ``R_pkg = R_mc A`` and
    ``omega_pkg = A^T omega_mc`` with ``A = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]``.  Pass
    ``frame="fixed_wing"`` if the log's body frame is already nose-forward (x along the thrust
    axis, z belly), i.e. this package's frame.

    Rotor order and count.  ``motor_map[i]`` is the PX4 motor index of this package's rotor
    ``i + 1`` (default identity); check it against the vehicle file's rotor positions.  The rotor
    count is ``len(motor_map)``, else the vehicle's, else the log's ``CA_ROTOR_COUNT`` parameter,
    else its ESC count.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt._backend import to_jsonable
from tailsitter_opt.io.flightlog import FlightLog, validate

__all__ = ["read_ulog", "import_ulog", "ULogImport", "ImportReport", "SignalReport", "MC_TO_PKG"]

#: rows = this package's body axes in the PX4 multicopter frame of a tail-sitter (v_mc = A v_pkg)
MC_TO_PKG = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
_GAP_FACTOR = 5.0          # a step longer than this many median steps is a gap
_QUAT = ("q_w", "q_x", "q_y", "q_z")
_RATES = ("omega_x", "omega_y", "omega_z")


# ============================================================================ small records
@dataclass(frozen=True)
class ULogOptions:
    """What :func:`read_ulog` was asked (validated)."""
    rate: float | None
    frame: str
    motor_map: tuple | None
    pwm_range: tuple
    t_start: float | None
    t_end: float | None
    n_rotors_vehicle: int | None


@dataclass(frozen=True)
class Signal:
    """One imported signal: its columns' samples at their own times (log time [s])."""
    name: str
    columns: tuple
    topic: str | None
    fields: tuple
    t: np.ndarray | None = None              # (n,) sorted sample times [s]
    values: np.ndarray | None = None         # (n, len(columns))
    status: str = "measured"                 # measured | mapped | unavailable
    note: str = ""
    held: bool = False                       # a held command: averaged over each row
    state: bool = True                       # a state topic (sets the default row rate)
    required: bool = True


@dataclass(frozen=True)
class SignalReport:
    """What one signal of the flight log is and where it came from.

    Attributes
    ----------
    signal : str
        What it is (``position``, ``attitude``, ``rotor_speed``, ``motor_commands``, ...).
    columns : tuple of str
        The flight-log columns it fills (none if unavailable).
    topic : str or None
        The PX4 topic it was read from.
    fields : tuple of str
        The topic's fields.
    status : str
        ``measured`` (read as logged, unit-converted), ``mapped`` (converted through the log's
        own parameters, see ``note``) or ``unavailable`` (not in the log; not filled in).
    rate_hz : float or None
        Median sample rate [Hz].
    n_samples : int
        Samples in the topic.
    n_gaps : int
        Steps longer than five median steps.
    largest_gap_s : float
        Longest step between samples [s].
    note : str
        How it was converted, or why it is unavailable.
    """
    signal: str
    columns: tuple
    topic: str | None
    fields: tuple
    status: str
    rate_hz: float | None
    n_samples: int
    n_gaps: int
    largest_gap_s: float | None
    note: str = ""

    @classmethod
    def of(cls, s: Signal) -> SignalReport:
        rate, gaps, largest, n = None, 0, None, 0
        if s.t is not None and s.t.size:
            n = int(s.t.size)
            d = np.diff(s.t)
            d = d[d > 0]
            if d.size:
                med = float(np.median(d))
                rate = 1.0 / med
                gaps = int(np.count_nonzero(d > _GAP_FACTOR * med))
                largest = float(d.max())
        return cls(s.name, tuple(s.columns) if s.status != "unavailable" else (), s.topic, tuple(s.fields),
                   s.status, rate, n, gaps, largest, s.note)


# ============================================================================ the import report
@dataclass(frozen=True)
class ImportReport:
    """What a ULog import found: per signal, its source topic, rate, gaps and status.

    Attributes
    ----------
    path : str
        The ``.ulg`` file.
    signals : tuple of SignalReport
        One row per signal.
    rate_hz : float
        Row rate of the flight log [Hz].
    span_s : tuple of float
        ``(t0, t1)`` of the rows in log time [s].
    n_rotors : int
        Rotors imported.
    motor_map : tuple of int
        PX4 motor index of each rotor.
    frame : str
        The log's body frame convention (``multicopter`` or ``fixed_wing``).
    notes : tuple of str
        Anything else the import had to decide (stated).
    """
    path: str
    signals: tuple
    rate_hz: float
    span_s: tuple
    n_rotors: int
    motor_map: tuple
    frame: str
    notes: tuple = ()

    def to_dict(self) -> dict:
        """JSON-safe dict of every field (signals as a list of dicts)."""
        return to_jsonable(self)

    def table(self) -> str:
        """The per-signal table as aligned text lines (the CLI prints it)."""
        head = ("signal", "topic", "rate [Hz]", "gaps", "status", "note")
        rows = []
        for s in self.signals:
            rate = f"{s.rate_hz:.4g}" if s.rate_hz else "-"
            gaps = f"{s.n_gaps} (max {s.largest_gap_s:.3g} s)" if s.n_gaps else "0"
            rows.append((s.signal, s.topic or "-", rate, gaps if s.n_samples else "-", s.status, s.note))
        w = [max(len(r[i]) for r in [head, *rows]) for i in range(5)]
        fmt = "  ".join(f"{{:<{k}}}" for k in w) + "  {}"
        return "\n".join(fmt.format(*r).rstrip() for r in [head, *rows])

    def summary(self) -> str:
        """A few lines: file, rows, rotors, then the per-signal table."""
        lines = [f"PX4 ULog {Path(self.path).name}: rows at {self.rate_hz:.4g} Hz over "
                 f"{self.span_s[1] - self.span_s[0]:.3g} s of log time, {self.n_rotors} rotor(s) "
                 f"(PX4 motors {list(self.motor_map)}), {self.frame} frame", self.table()]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)

    def plot(self, ax=None):
        """Bar chart of the signals' rates (see :func:`tailsitter_opt.plots.flightlog.plot_import_report`)."""
        import importlib  # plots sit above io in the layers: resolved at call time only
        return importlib.import_module("tailsitter_opt.plots.flightlog").plot_import_report(self, ax=ax)


@dataclass(frozen=True)
class ULogImport:
    """A PX4 ULog converted: the flight log and the report of what was found.

    Attributes
    ----------
    log : FlightLog
    report : ImportReport
    """
    log: FlightLog
    report: ImportReport

    def to_dict(self) -> dict:
        """The report's dict and the log's description (no samples)."""
        return {"report": self.report.to_dict(), "log": self.log.to_dict()}

    def summary(self) -> str:
        """The report's summary."""
        return self.report.summary()

    def plot(self, ax=None):
        """The flight log's plot."""
        return self.log.plot(ax=ax)


# ============================================================================ stage 0: options, file
def _options(rate, frame, motor_map, pwm_range, t_start, t_end, vehicle) -> ULogOptions:
    if frame not in ("multicopter", "fixed_wing"):
        raise ValueError(f"frame must be 'multicopter' or 'fixed_wing', got {frame!r}")
    if rate is not None and not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive finite number [Hz], got {rate!r}")
    if motor_map is not None:
        motor_map = tuple(int(m) for m in motor_map)
        if not motor_map or len(set(motor_map)) != len(motor_map) or min(motor_map) < 0:
            raise ValueError(f"motor_map needs distinct non-negative PX4 motor indices, got {list(motor_map)}")
        if vehicle is not None and len(motor_map) != vehicle.n_rotors:
            raise ValueError(f"motor_map has {len(motor_map)} entries, the vehicle {vehicle.n_rotors} rotors")
    lo, hi = (float(v) for v in pwm_range)
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"pwm_range needs min < max [us], got {pwm_range!r}")
    return ULogOptions(None if rate is None else float(rate), frame, motor_map, (lo, hi), t_start, t_end,
                       None if vehicle is None else int(vehicle.n_rotors))


def _open_ulog(path: Path):
    """The parsed ULog (pyulog), or a one-line error naming why the file is not one."""
    try:
        from pyulog import ULog
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("reading PX4 ULog files needs pyulog: pip install 'tailsitter_opt[ulog]'") from e
    if not path.is_file():
        raise FileNotFoundError(f"ULog file not found: {path}")
    return ULog(str(path))


# ============================================================================ stage 1: topics
def _topic(ulog, name, multi=0):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == multi:
            return d
    return None


def _times(d):
    """Sample times [s] of a topic: ``timestamp_sample`` (when the sensor sample was taken) where
    the topic has it and it is set, else ``timestamp`` (publication time)."""
    ts = d.data.get("timestamp_sample")
    if ts is not None and np.all(ts > 0):
        return np.asarray(ts, float) * 1e-6
    return np.asarray(d.data["timestamp"], float) * 1e-6


class _Reader:
    """Field access on one ULog with errors that name the file, topic and field."""

    def __init__(self, ulog, path: Path):
        self.ulog, self.path = ulog, path
        self.params = dict(getattr(ulog, "initial_parameters", {}) or {})

    def topic(self, name, multi=0):
        return _topic(self.ulog, name, multi)

    def need(self, *names):
        for name in names:
            d = self.topic(name)
            if d is not None:
                return d
        alt = " or ".join(f"'{n}'" for n in names)
        raise ValueError(f"{self.path}: ULog has no topic {alt} (needed for the flight log)")

    def col(self, d, name, what):
        if name not in d.data:
            raise ValueError(f"{self.path}: {d.name} has no field '{name}' ({what})")
        return np.asarray(d.data[name], float)

    def cols(self, d, names, what):
        return np.column_stack([self.col(d, n, what) for n in names])


def _sorted(t, v):
    o = np.argsort(t, kind="stable")
    return t[o], v[o]


def _signal(name, columns, d, fields, t, values, **kw) -> Signal:
    t, values = _sorted(np.asarray(t, float), np.asarray(values, float).reshape(len(t), -1))
    topic = d.name if d.multi_id == 0 else f"{d.name}[{d.multi_id}]"
    return Signal(name, tuple(columns), topic, tuple(fields), t, values, **kw)


# ============================================================================ stage 2: the signals
def _position_velocity(r: _Reader):
    lp = r.need("vehicle_local_position")
    t = _times(lp)
    pos = ("x", "y", "z")
    vel = ("vx", "vy", "vz")
    return (_signal("position", ("p_n", "p_e", "p_d"), lp, pos, t, r.cols(lp, pos, "NED position")),
            _signal("velocity", ("v_n", "v_e", "v_d"), lp, vel, t, r.cols(lp, vel, "NED velocity")))


def _continuous_quaternions(q):
    """Flip the signs of the rows of ``q`` (N, 4) so that consecutive quaternions lie in the same
    hemisphere (q and -q are the same attitude; linear interpolation needs them on one side)."""
    q = np.array(q, float)
    s = np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]))
    s[s == 0] = 1.0
    q[1:] *= np.cumprod(s)[:, None]
    return q


def _attitude_rates(r: _Reader, frame: str):
    """Attitude and body rates in this package's body frame (converted from ``frame``)."""
    va = r.need("vehicle_attitude")
    qf = tuple(f"q[{i}]" for i in range(4))
    q = r.cols(va, qf, "attitude quaternion, scalar first")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    av = r.topic("vehicle_angular_velocity")
    if av is not None:
        wf = tuple(f"xyz[{i}]" for i in range(3))
        w = r.cols(av, wf, "body rates")
    else:
        av = r.need("vehicle_angular_velocity", "sensor_combined")
        wf = tuple(f"gyro_rad[{i}]" for i in range(3))
        w = r.cols(av, wf, "gyro rates")
    note = ""
    if frame == "multicopter":
        q = att.dcm_to_quat(att.quat_to_dcm(q) @ MC_TO_PKG)
        w = w @ MC_TO_PKG          # omega_pkg = A^T omega_mc, row-wise
        note = "PX4 multicopter frame of a tail-sitter -> package frame (x thrust axis)"
    ta, q = _sorted(_times(va), q)
    q = _continuous_quaternions(q)
    return (_signal("attitude", _QUAT, va, qf, ta, q, note=note),
            _signal("body_rates", _RATES, av, wf, _times(av), w, note=note))


def _esc_index(es, motor):
    """ESC slot of PX4 motor index ``motor`` (0-based): the slot whose ``actuator_function`` is
    Motor<motor+1> (PX4 code 101 + motor) where the log reports the functions, else ``motor``."""
    for k in range(8):
        f = es.data.get(f"esc[{k}].actuator_function")
        if f is None:
            return motor
        if f.size and int(np.median(f)) == 101 + motor:
            return k
    return motor


def _rotor_speed(r: _Reader, motor_map):
    es = r.need("esc_status")
    slots = [_esc_index(es, m) for m in motor_map]
    fields = tuple(f"esc[{k}].esc_rpm" for k in slots)
    rpm = np.column_stack([r.col(es, f, f"rotor speed of rotor {i + 1}, PX4 motor {m}")
                           for i, (f, m) in enumerate(zip(fields, motor_map))])
    cols = tuple(f"sigma_{i + 1}" for i in range(len(motor_map)))
    return _signal("rotor_speed", cols, es, fields, _times(es), np.abs(rpm) * 2 * math.pi / 60,
                   note="|rpm| * 2 pi / 60")


def _commands(r: _Reader, motor_map, pwm_range):
    cols = tuple(f"pwm_{i + 1}" for i in range(len(motor_map)))
    am = r.topic("actuator_motors")
    if am is not None:
        fields = tuple(f"control[{m}]" for m in motor_map)
        c = np.column_stack([r.col(am, f, f"normalised command of rotor {i + 1}") for i, f in enumerate(fields)])
        return _signal("motor_commands", cols, am, fields, _times(am), np.clip(np.nan_to_num(c, nan=0.0), 0, 1),
                       held=True, state=False, note="normalised 0..1 (NaN: stopped -> 0)")
    ao = r.need("actuator_motors", "actuator_outputs")
    lo, hi = pwm_range
    fields = tuple(f"output[{m}]" for m in motor_map)
    c = np.column_stack([r.col(ao, f, f"PWM [us] of rotor {i + 1}") for i, f in enumerate(fields)])
    duty = np.clip((np.nan_to_num(c, nan=lo) - lo) / (hi - lo), 0, 1)
    return _signal("motor_commands", cols, ao, fields, _times(ao), duty, held=True, state=False,
                   status="mapped", note=f"PWM {lo:g}..{hi:g} us -> 0..1")


def _optional(r: _Reader):
    """Battery and wind, where the log has them."""
    out = []
    bs = r.topic("battery_status")
    if bs is not None:
        out.append(_signal("battery_voltage", ("battery_voltage",), bs, ("voltage_v",), _times(bs),
                           r.col(bs, "voltage_v", "battery voltage"), state=False, required=False))
        if "current_a" in bs.data:
            out.append(_signal("battery_current", ("battery_current",), bs, ("current_a",), _times(bs),
                               r.col(bs, "current_a", "battery current"), state=False, required=False))
    wd = r.topic("wind") or r.topic("wind_estimate")
    if wd is not None:
        f = ("windspeed_north", "windspeed_east")
        v = r.cols(wd, f, "wind estimate")
        out.append(_signal("wind", ("wind_n", "wind_e", "wind_d"), wd, f, _times(wd),
                           np.column_stack([v, np.zeros(len(v))]), state=False, required=False,
                           note="wind_d = 0 (PX4 estimates horizontal wind only)"))
    return out


# ============================================================================ stage 3: rows
@dataclass(frozen=True)
class _Grid:
    t: np.ndarray
    rate: float
    topic_rates: dict


def _topic_rates(signals) -> dict:
    rates = {}
    for s in signals:
        if s.required and s.t is not None and s.topic not in rates:
            d = np.diff(s.t)
            med = np.median(d) if d.size else 0.0
            rates[s.topic] = float(1.0 / med) if med > 0 else 0.0
    return rates


def _grid(signals, opts: ULogOptions, path: Path) -> _Grid:
    req = [s for s in signals if s.required and s.t is not None]
    t0 = max(s.t[0] for s in req)
    t1 = min(s.t[-1] for s in req)
    if opts.t_start is not None:
        t0 = max(t0, opts.t_start)
    if opts.t_end is not None:
        t1 = min(t1, opts.t_end)
    rates = _topic_rates(signals)
    state_rates = {s.topic: rates[s.topic] for s in req if s.state}
    rate = opts.rate
    if rate is None:
        if not [v for v in state_rates.values() if v > 0]:
            raise ValueError(f"{path}: cannot tell the state topics' sample rates; pass rate=")
        rate = min(v for v in state_rates.values() if v > 0)
    if not t1 > t0 + 1.0 / rate:
        raise ValueError(f"{path}: the required topics overlap for no time ({t0:.2f}..{t1:.2f} s)")
    slow = {k: v for k, v in state_rates.items() if v < rate / 1.05}
    if slow:
        warnings.warn(f"{path}: rate {rate:g} Hz is faster than topic(s) " +
                      ", ".join(f"{k} ({v:.3g} Hz)" for k, v in slow.items()) +
                      ": their rows in between are interpolated, not measured, so their noise is correlated "
                      "from row to row (the diagnosis' noise floor assumes independent rows); "
                      "prefer rate <= the slowest state topic's", stacklevel=4)
    return _Grid(np.arange(t0, t1, 1.0 / rate), float(rate), rates)


def _held_mean(ts, v, t, dt):
    """Mean over ``[t_k, t_k + dt]`` of the command ``v`` held from each sample time ``ts`` to the
    next (zero-order hold; before the first sample the first value).  ``ts`` sorted [s]."""
    c = np.concatenate([[0.0], np.cumsum(v[:-1] * np.diff(ts))])     # integral from ts[0] to ts[j]

    def integral(tq):
        j = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, ts.size - 1)
        return c[j] + v[j] * (tq - ts[j])

    return (integral(t + dt) - integral(t)) / dt


def _resample(signals, g: _Grid) -> dict:
    cols = {}
    for s in signals:
        if s.status == "unavailable":
            continue
        for j, n in enumerate(s.columns):
            if s.held:     # held commands: row k gets their mean over [t_k, t_k+1/rate)
                cols[n] = np.clip(_held_mean(s.t, s.values[:, j], g.t, 1.0 / g.rate), 0, 1)
            else:
                cols[n] = np.interp(g.t, s.t, s.values[:, j])
    qn = np.sqrt(sum(cols[c] ** 2 for c in _QUAT))
    for c in _QUAT:
        cols[c] = cols[c] / qn
    return cols


# ============================================================================ the entry points
def _rotor_map(r: _Reader, opts: ULogOptions) -> tuple:
    if opts.motor_map is not None:
        return opts.motor_map
    if opts.n_rotors_vehicle is not None:
        return tuple(range(opts.n_rotors_vehicle))
    n = int(r.params.get("CA_ROTOR_COUNT") or 0)
    es = r.topic("esc_status")
    if not n and es is not None and "esc_count" in es.data and es.data["esc_count"].size:
        n = int(np.median(es.data["esc_count"]))
    am = r.topic("actuator_motors")
    if not n and am is not None:      # PX4 logs NaN for the motors the airframe does not have
        n = sum(1 for k in range(16) if f"control[{k}]" in am.data and np.any(np.isfinite(am.data[f"control[{k}]"])))
    if not n:
        raise ValueError(f"{r.path}: cannot tell the number of rotors (no CA_ROTOR_COUNT parameter, no ESC "
                         f"count, no actuator_motors); pass motor_map= or vehicle=")
    return tuple(range(n))


def import_ulog(path, rate: float | None = None, frame: str = "multicopter", motor_map=None,
                pwm_range=(1000.0, 2000.0), t_start=None, t_end=None, vehicle=None) -> ULogImport:
    """Convert a PX4 ULog file into a flight log, with a report of what was found.

    Parameters are those of :func:`read_ulog`.

    Returns
    -------
    ULogImport
        ``.log`` the :class:`~tailsitter_opt.io.flightlog.FlightLog`, ``.report`` the
        :class:`ImportReport` (per signal: topic, fields, rate, gaps, status).
    """
    opts = _options(rate, frame, motor_map, pwm_range, t_start, t_end, vehicle)
    path = Path(path)
    r = _Reader(_open_ulog(path), path)
    mmap = _rotor_map(r, opts)
    signals = [*_position_velocity(r), *_attitude_rates(r, opts.frame), _rotor_speed(r, mmap),
               _commands(r, mmap, opts.pwm_range), *_optional(r)]
    g = _grid(signals, opts, path)
    cols = _resample(signals, g)
    gaps = validate(g.t, cols, source=str(path))
    report = ImportReport(str(path), tuple(SignalReport.of(s) for s in signals), g.rate,
                          (float(g.t[0]), float(g.t[-1])), len(mmap), mmap, opts.frame)
    meta = {"source": f"PX4 ULog {path.name}", "frame": opts.frame, "motor_map": list(mmap),
            "log_time_offset_s": float(g.t[0]), "rate_hz": g.rate, "topic_rates_hz": g.topic_rates,
            "import": report.to_dict()}
    return ULogImport(FlightLog(g.t - g.t[0], cols, meta, gaps, str(path)), report)


def read_ulog(path, rate: float | None = None, frame: str = "multicopter", motor_map=None,
              pwm_range=(1000.0, 2000.0), t_start=None, t_end=None, vehicle=None) -> FlightLog:
    """Convert a PX4 ULog file into a flight log (see the module docstring).

    Sample times are each topic's ``timestamp_sample`` where it has one (attitude, rates,
    position), else ``timestamp``.  States are interpolated linearly; the motor commands, which
    PX4 holds from one output to the next, are averaged over each row's interval
    ``[t_k, t_k + 1/rate)`` (the flight-log format holds row k's input until row k+1; a linear
    interpolation at ``t_k`` would bias the rotor dynamics when PX4 commands faster than ``rate``).
    Quaternion signs are made continuous before interpolation.
    ESC slots are matched to motors by ``esc[k].actuator_function`` where the log has it.
    ``actuator_motors.control`` NaN (PX4: motor stopped / disarmed) is read as 0.

    Parameters
    ----------
    path : str or Path
        A ``.ulg`` file.
    rate : float, optional
        Output sample rate [Hz]; default: the slowest state topic's rate (position, attitude,
        rates, ESC), so that every row is measured, not interpolated.
    frame : {"multicopter", "fixed_wing"}
        The log's body frame (tail-sitter convention, see the module docstring).
    motor_map : sequence of int, optional
        PX4 motor index of rotors 1..n (default: identity over the rotor count).
    pwm_range : (float, float)
        PWM [us] mapped to duty 0..1 (``actuator_outputs`` only).
    t_start, t_end : float, optional
        Time window [s] in log time (ULog timestamps in seconds).
    vehicle : Vehicle, optional
        Gives the rotor count when ``motor_map`` is not given.

    Returns
    -------
    FlightLog
        ``t`` [s] from 0; ``meta["log_time_offset_s"]`` is the log time of row 0 [s],
        ``meta["topic_rates_hz"]`` the median sample rate [Hz] of each topic used,
        ``meta["import"]`` the :class:`ImportReport` as a dict.

    Warns
    -----
    UserWarning
        ``rate`` is faster than a state topic (position, attitude, rates, ESC): those rows are
        interpolated, their noise correlated from row to row.

    Raises
    ------
    ImportError
        pyulog is not installed.
    FileNotFoundError
        No such file.
    ValueError
        A required topic or field is missing (named), or the file is not a usable ULog.
    """
    return import_ulog(path, rate, frame, motor_map, pwm_range, t_start, t_end, vehicle).log
