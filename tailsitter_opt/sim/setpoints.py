"""Command sources of the closed-loop simulator: step, ramp, sine, CSV time table, USB joystick.

A command is four channels: pitch, roll, yaw set points (ZXY Euler angles, eq. 12) [rad] and
the altitude set point as the NED down coordinate ``p_d`` [m] (``-10`` is 10 m up).  Each channel
is a :class:`Signal` (a function of time); :class:`CommandSet` bundles four of them and samples
them on the controller's time grid (:meth:`CommandSet.sample`, shape ``(N, 4)``), which is what the
rolled-out simulation consumes.  Signals take their values in the unit the caller says:
``CommandSet.from_degrees(pitch=Step(90, 10, 1.0))`` converts the angle channels from degrees.

A :class:`JoystickCommand` is *live*: it is polled once per control period in the simulator's
Python-loop path (``pygame``, optional extra ``joystick``).

A :class:`~tailsitter_opt.sim.reference.Reference` (in :mod:`tailsitter_opt.sim.reference`, re-exported
here) is not a set of set points but a full reference trajectory for the tracking mode.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tailsitter_opt.sim.reference import REFERENCE_LAYOUT, REFERENCE_MODES, Reference  # noqa: F401 (re-export)

__all__ = ["Signal", "Constant", "Step", "Ramp", "Sine", "Table", "Schedule", "CommandSet", "JoystickCommand",
           "Reference", "COMMAND_CHANNELS", "ALTITUDE_ROW", "REFERENCE_LAYOUT"]

#: the four set-point channels of a :class:`CommandSet`, in the order of :meth:`CommandSet.sample`
COMMAND_CHANNELS = ("pitch", "roll", "yaw", "altitude")
#: the row of the altitude set point (NED down [m]) in a command sample (:meth:`CommandSet.sample`)
ALTITUDE_ROW = COMMAND_CHANNELS.index("altitude")


class Signal:
    """A scalar function of time ``t`` [s] (vectorised over numpy arrays)."""

    def __call__(self, t):
        raise NotImplementedError

    def scaled(self, factor: float) -> Signal:
        return _Scaled(self, float(factor))

    def __add__(self, other):
        return _Sum(self, as_signal(other))


def as_signal(v) -> Signal:
    if isinstance(v, Signal):
        return v
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"command value must be finite, got {v}")
    return Constant(v)


@dataclass(frozen=True)
class _Scaled(Signal):
    base: Signal
    factor: float

    def __call__(self, t):
        return self.factor * self.base(t)


@dataclass(frozen=True)
class _Sum(Signal):
    a: Signal
    b: Signal

    def __call__(self, t):
        return self.a(t) + self.b(t)


@dataclass(frozen=True)
class Constant(Signal):
    """``value`` for all time."""
    value: float

    def __call__(self, t):
        return np.full(np.shape(t), float(self.value))


@dataclass(frozen=True)
class Step(Signal):
    """``before`` until ``t_step`` [s], then ``after``."""
    before: float
    after: float
    t_step: float = 0.0

    def __call__(self, t):
        return np.where(np.asarray(t) >= self.t_step, float(self.after), float(self.before))


@dataclass(frozen=True)
class Ramp(Signal):
    """``start`` until ``t0``, linear to ``end`` at ``t1`` [s], then ``end``."""
    start: float
    end: float
    t0: float
    t1: float

    def __post_init__(self):
        if not self.t1 > self.t0:
            raise ValueError(f"Ramp: t1 ({self.t1}) must be after t0 ({self.t0})")

    def __call__(self, t):
        f = np.clip((np.asarray(t, float) - self.t0) / (self.t1 - self.t0), 0.0, 1.0)
        return self.start + f * (self.end - self.start)


@dataclass(frozen=True)
class Sine(Signal):
    """``offset + amplitude sin(2 pi (t - t0) / period)`` for ``t >= t0`` [s], ``offset`` before."""
    offset: float
    amplitude: float
    period: float
    t0: float = 0.0

    def __post_init__(self):
        if not self.period > 0:
            raise ValueError(f"Sine: period must be positive, got {self.period}")

    def __call__(self, t):
        t = np.asarray(t, float)
        s = self.amplitude * np.sin(2 * np.pi * (t - self.t0) / self.period)
        return self.offset + np.where(t >= self.t0, s, 0.0)


@dataclass(frozen=True)
class Table(Signal):
    """Piecewise-linear interpolation of samples ``(times [s], values)``; held at the ends."""
    times: tuple
    values: tuple

    def __post_init__(self):
        t = np.asarray(self.times, float)
        v = np.asarray(self.values, float)
        if t.ndim != 1 or t.size < 1 or t.shape != v.shape:
            raise ValueError(f"Table: times and values must be 1-D of equal length, got {t.shape}, {v.shape}")
        if not (np.isfinite(t).all() and np.isfinite(v).all()):
            raise ValueError("Table: times and values must be finite")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("Table: times must be strictly increasing")

    def __call__(self, t):
        return np.interp(np.asarray(t, float), np.asarray(self.times, float), np.asarray(self.values, float))


@dataclass(frozen=True)
class Schedule(Signal):
    """Piecewise constant: ``values[i]`` from ``times[i]`` [s] until ``times[i+1]``; ``values[0]``
    before ``times[0]``."""
    times: tuple
    values: tuple

    def __post_init__(self):
        Table.__post_init__(self)

    def __call__(self, t):
        tt = np.asarray(self.times, float)
        i = np.clip(np.searchsorted(tt, np.asarray(t, float), side="right") - 1, 0, tt.size - 1)
        return np.asarray(self.values, float)[i]


class CommandSet:
    """Four command channels: pitch, roll, yaw [rad] and altitude set point ``p_d`` [m, down].

    Parameters
    ----------
    pitch, roll, yaw : Signal or float  [rad]
    altitude : Signal or float  [m]  NED down coordinate of the set point (negative above ground).
    """

    live = False

    def __init__(self, pitch=math.pi / 2, roll=0.0, yaw=0.0, altitude=-10.0):
        self.signals = {"pitch": as_signal(pitch), "roll": as_signal(roll), "yaw": as_signal(yaw),
                        "altitude": as_signal(altitude)}

    @classmethod
    def from_degrees(cls, pitch=90.0, roll=0.0, yaw=0.0, altitude=-10.0) -> CommandSet:
        """Angle channels given in degrees (converted to radians); altitude in metres (down)."""
        k = math.pi / 180
        return cls(as_signal(pitch).scaled(k), as_signal(roll).scaled(k), as_signal(yaw).scaled(k), altitude)

    @classmethod
    def from_csv(cls, path) -> CommandSet:
        """A time table from a CSV file with a header line: column ``t`` [s] and any of
        ``pitch``, ``roll``, ``yaw`` [rad] or ``pitch_deg``, ``roll_deg``, ``yaw_deg`` [deg], and
        ``altitude`` [m, NED down].  Values are interpolated linearly and held at the ends; missing
        channels default to hover (pitch 90 deg, roll 0, yaw 0, altitude -10 m).  Lines starting with
        ``#`` are comments.  A malformed file raises ValueError naming the column and line."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"command table not found: {path}")
        with path.open(newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
        if len(rows) < 2:
            raise ValueError(f"{path}: needs a header line and at least one data row")
        header = _csv_header(path, rows[0])
        data = _csv_columns(path, header, rows[1:])
        t = np.asarray(data["t"])
        if np.any(np.diff(t) <= 0):
            i = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise ValueError(f"{path}: column 't' not strictly increasing at data row {i + 3}")
        for ch in ("pitch", "roll", "yaw"):
            v = np.asarray(data.get(ch, []))
            if v.size and np.max(np.abs(v)) > 2 * np.pi + 1e-9:
                raise ValueError(f"{path}: column '{ch}' exceeds 2 pi: degrees? use '{ch}_deg' for degrees")
        sig = {}
        for ch in COMMAND_CHANNELS:
            if ch in data:
                sig[ch] = Table(tuple(t), tuple(data[ch]))
            elif f"{ch}_deg" in data:
                sig[ch] = Table(tuple(t), tuple(np.radians(data[f"{ch}_deg"])))
        return cls(**sig)

    def sample(self, t) -> np.ndarray:
        """Commands at times ``t`` [s]: array ``(N, 4)`` = pitch, roll, yaw [rad], altitude [m]."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.column_stack([np.broadcast_to(self.signals[c](t), t.shape) for c in COMMAND_CHANNELS])
        if not np.isfinite(out).all():
            bad = COMMAND_CHANNELS[int(np.flatnonzero(~np.isfinite(out).all(0))[0])]
            raise ValueError(f"command channel '{bad}' is not finite")
        return out

    def describe(self) -> dict:
        return {k: repr(v) for k, v in self.signals.items()}


def _csv_header(path, row) -> list:
    """The checked header of a command table (see :meth:`CommandSet.from_csv`)."""
    header = [h.strip() for h in row]
    known = {"t", "pitch", "roll", "yaw", "pitch_deg", "roll_deg", "yaw_deg", "altitude"}
    unknown = [h for h in header if h not in known]
    if unknown:
        raise ValueError(f"{path}: unknown column(s) {unknown}; expected t and any of {sorted(known - {'t'})}")
    if "t" not in header:
        raise ValueError(f"{path}: missing column 't'")
    for ch in ("pitch", "roll", "yaw"):
        if ch in header and f"{ch}_deg" in header:
            raise ValueError(f"{path}: both '{ch}' and '{ch}_deg' given")
    return header


def _csv_columns(path, header, rows) -> dict:
    """Column name -> list of finite floats; a bad cell raises ValueError naming row and column."""
    data = {h: [] for h in header}
    for lineno, r in enumerate(rows, 2):
        if len(r) != len(header):
            raise ValueError(f"{path}: data row {lineno}: {len(r)} fields, header has {len(header)}")
        for h, cell in zip(header, r):
            try:
                v = float(cell)
            except ValueError:
                raise ValueError(f"{path}: data row {lineno}: column '{h}': bad value {cell!r}") from None
            if not math.isfinite(v):
                raise ValueError(f"{path}: data row {lineno}: column '{h}': non-finite value {cell!r}")
            data[h].append(v)
    return data


class JoystickCommand(CommandSet):
    """Live commands from a USB joystick (pygame).  Polled once per control period.

    Mapping (axis values in [-1, 1]): pitch = ``pitch0 + pitch_range * axis[pitch_axis]``, roll =
    ``roll_range * axis[roll_axis]``, yaw = ``yaw0 + yaw_rate * integral(axis[yaw_axis])`` (a rate
    command), altitude = ``altitude0 + climb_rate * integral(axis[throttle_axis])`` (positive axis =
    descend, NED).  Axis values inside ``deadband`` read as zero.

    Parameters
    ----------
    joystick : object, optional
        Anything with ``get_axis(i)`` (a ``pygame.joystick.Joystick``); by default the first joystick
        pygame finds (``ValueError`` if none is connected, ``ImportError`` without pygame).
    pitch0, pitch_range, roll_range, yaw_rate : float  [rad], [rad], [rad], [rad/s]
    altitude0, climb_rate : float  [m], [m/s]
    """

    live = True

    def __init__(self, joystick=None, pitch_axis=1, roll_axis=0, yaw_axis=3, throttle_axis=2,
                 pitch0=math.pi / 2, pitch_range=math.radians(80), roll_range=math.radians(30),
                 yaw_rate=math.radians(45), altitude0=-10.0, climb_rate=1.0, deadband=0.05):
        self._pygame = None
        if joystick is None:
            try:
                import pygame
            except ImportError as e:
                raise ImportError("JoystickCommand needs pygame (pip install 'tailsitter_opt[joystick]')") from e
            pygame.init()
            pygame.joystick.init()
            if pygame.joystick.get_count() < 1:
                raise ValueError("JoystickCommand: no joystick connected (pygame found 0)")
            joystick = pygame.joystick.Joystick(0)
            joystick.init()
            self._pygame = pygame
        self.joystick = joystick
        self.axes = dict(pitch=pitch_axis, roll=roll_axis, yaw=yaw_axis, throttle=throttle_axis)
        self.pitch0, self.pitch_range, self.roll_range = pitch0, pitch_range, roll_range
        self.yaw_rate, self.climb_rate, self.deadband = yaw_rate, climb_rate, deadband
        self.altitude0 = altitude0
        self.reset()
        super().__init__(pitch0, 0.0, 0.0, altitude0)

    def reset(self):
        self._yaw, self._alt, self._t = 0.0, float(self.altitude0), None

    def _axis(self, name):
        try:
            v = float(self.joystick.get_axis(self.axes[name]))
        except Exception:  # axis not present on this device
            return 0.0
        return 0.0 if abs(v) < self.deadband else max(-1.0, min(1.0, v))

    def poll(self, t: float) -> np.ndarray:
        """The command at time ``t`` [s]: ``[pitch, roll, yaw, altitude]``."""
        if self._pygame is not None:
            self._pygame.event.pump()
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        self._yaw += self.yaw_rate * self._axis("yaw") * dt
        self._alt += self.climb_rate * self._axis("throttle") * dt
        pitch = self.pitch0 - self.pitch_range * max(0.0, -self._axis("pitch"))  # stick forward = tilt
        return np.array([pitch, self.roll_range * self._axis("roll"), self._yaw, self._alt])

    def sample(self, t):
        raise TypeError("JoystickCommand is live: it is polled during the run, not sampled ahead")
