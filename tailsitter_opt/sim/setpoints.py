"""Command sources of the closed-loop simulator: step, ramp, sine, CSV time table, USB joystick.

A command is four channels: pitch, roll, yaw set points (ZXY Euler angles, eq. 12) [rad] and
the altitude set point as the NED down coordinate ``p_d`` [m] (``-10`` is 10 m up).  Each channel
is a :class:`Signal` (a function of time); :class:`CommandSet` bundles four of them and samples
them on the controller's time grid (:meth:`CommandSet.sample`, shape ``(N, 4)``), which is what the
rolled-out simulation consumes.  Signals take their values in the unit the caller says:
``CommandSet.from_degrees(pitch=Step(90, 10, 1.0))`` converts the angle channels from degrees.

A :class:`JoystickCommand` is *live*: it is polled once per control period in the simulator's
Python-loop path (``pygame``, optional extra ``joystick``).

A :class:`Reference` is not a set of set points but a full reference trajectory (attitude,
body rates and accelerations, thrust feed-forward, position and velocity) for the simulator's
trajectory-tracking mode (``Scenario(reference=...)``): it bypasses the command filter.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Signal", "Constant", "Step", "Ramp", "Sine", "Table", "Schedule", "CommandSet", "JoystickCommand",
           "Reference", "CHANNELS", "REFERENCE_LAYOUT"]

CHANNELS = ("pitch", "roll", "yaw", "altitude")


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
        header = [h.strip() for h in rows[0]]
        known = {"t", "pitch", "roll", "yaw", "pitch_deg", "roll_deg", "yaw_deg", "altitude"}
        unknown = [h for h in header if h not in known]
        if unknown:
            raise ValueError(f"{path}: unknown column(s) {unknown}; expected t and any of {sorted(known - {'t'})}")
        if "t" not in header:
            raise ValueError(f"{path}: missing column 't'")
        for ch in ("pitch", "roll", "yaw"):
            if ch in header and f"{ch}_deg" in header:
                raise ValueError(f"{path}: both '{ch}' and '{ch}_deg' given")
        data = {h: [] for h in header}
        for lineno, r in enumerate(rows[1:], 2):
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
        t = np.asarray(data["t"])
        if np.any(np.diff(t) <= 0):
            i = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise ValueError(f"{path}: column 't' not strictly increasing at data row {i + 3}")
        for ch in ("pitch", "roll", "yaw"):
            v = np.asarray(data.get(ch, []))
            if v.size and np.max(np.abs(v)) > 2 * np.pi + 1e-9:
                raise ValueError(f"{path}: column '{ch}' exceeds 2 pi: degrees? use '{ch}_deg' for degrees")
        sig = {}
        for ch in CHANNELS:
            if ch in data:
                sig[ch] = Table(tuple(t), tuple(data[ch]))
            elif f"{ch}_deg" in data:
                sig[ch] = Table(tuple(t), tuple(np.radians(data[f"{ch}_deg"])))
        return cls(**sig)

    def sample(self, t) -> np.ndarray:
        """Commands at times ``t`` [s]: array ``(N, 4)`` = pitch, roll, yaw [rad], altitude [m]."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.column_stack([np.broadcast_to(self.signals[c](t), t.shape) for c in CHANNELS])
        if not np.isfinite(out).all():
            bad = CHANNELS[int(np.flatnonzero(~np.isfinite(out).all(0))[0])]
            raise ValueError(f"command channel '{bad}' is not finite")
        return out

    def describe(self) -> dict:
        return {k: repr(v) for k, v in self.signals.items()}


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


# ============================================================================ reference trajectory
#: layout of one sample of a :class:`Reference` as the controller consumes it (``Reference.sample``)
REFERENCE_LAYOUT = (["q_w", "q_x", "q_y", "q_z", "omega_x", "omega_y", "omega_z", "omegadot_x", "omegadot_y",
                     "omegadot_z", "thrust", "p_n", "p_e", "p_d", "v_n", "v_e", "v_d", "position_mode"])
REFERENCE_MODES = ("altitude", "position")


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference trajectory for the simulator's tracking mode (``Scenario(reference=...)``).

    Samples on a time grid, interpolated linearly in between (the quaternion by normalised
    linear interpolation, after flipping signs so consecutive samples lie in one hemisphere).
    Before ``t[0]`` the first sample is held; after ``t[-1]`` the attitude, thrust and velocity
    are held with zero body rates and accelerations, and the position moves on with the held
    velocity (``p(t) = p[-1] + v[-1] (t - t[-1])``: a steady end state, hover or cruise).

    Parameters
    ----------
    t : (n,) [s]             strictly increasing sample times (n >= 1).
    quaternion : (n, 4)      desired attitude R_d, body -> earth, scalar first (normalised here).
    omega_d : (n, 3) [rad/s]        desired body rates.
    omegadot_d : (n, 3) [rad/s^2]   desired body angular accelerations.
    thrust : (n,) [N]        collective thrust feed-forward: the SUM of the rotor thrusts (as
        ``Trajectory.feedforward`` gives it); the controller's body-x collective is
        ``thrust * mean(a_ix)`` (exact when all rotor axes share their x-component, as on the
        default vehicle with 5 deg tilted rotors).
    position : (n, 3) [m]    NED.
    velocity : (n, 3) [m/s]  NED.
    mode : "altitude" or "position"
        "altitude": the collective corrects ``p_d - p_d,ref`` and ``v_d - v_d,ref`` (PID);
        "position": in addition a horizontal PD tilts R_d (see :mod:`tailsitter_opt.controller`).

    Raises
    ------
    ValueError
        A field of the wrong shape, non-finite, a zero quaternion, negative thrust, times not
        increasing, or an unknown mode (the message names the field).
    """
    t: np.ndarray
    quaternion: np.ndarray
    omega_d: np.ndarray
    omegadot_d: np.ndarray
    thrust: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    mode: str = "altitude"

    def __post_init__(self):
        t = np.asarray(self.t, float)
        if t.ndim != 1 or t.size < 1:
            raise ValueError(f"Reference.t must be a 1-D array of sample times [s], got shape {t.shape}")
        if not np.isfinite(t).all():
            raise ValueError("Reference.t must be finite")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            i = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise ValueError(f"Reference.t must be strictly increasing (sample {i + 1}: {t[i + 1]} after {t[i]})")
        n = t.size
        shapes = {"quaternion": (n, 4), "omega_d": (n, 3), "omegadot_d": (n, 3), "thrust": (n,),
                  "position": (n, 3), "velocity": (n, 3)}
        vals = {"t": t}
        for name, shp in shapes.items():
            v = np.asarray(getattr(self, name), float)
            if v.shape != shp:
                raise ValueError(f"Reference.{name} must have shape {shp} (n = {n} samples of t), got {v.shape}")
            if not np.isfinite(v).all():
                raise ValueError(f"Reference.{name} must be finite")
            vals[name] = v.copy()
        qn = np.linalg.norm(vals["quaternion"], axis=1)
        if np.any(qn < 1e-6):
            raise ValueError(f"Reference.quaternion: zero quaternion at sample {int(np.argmin(qn))}")
        q = vals["quaternion"] / qn[:, None]
        for i in range(1, n):           # one hemisphere: q and -q are the same rotation
            if np.dot(q[i], q[i - 1]) < 0:
                q[i] = -q[i]
        vals["quaternion"] = q
        if np.any(vals["thrust"] < 0):
            raise ValueError(f"Reference.thrust must be >= 0 N, got {vals['thrust'].min()} N")
        if self.mode not in REFERENCE_MODES:
            raise ValueError(f"Reference.mode must be one of {REFERENCE_MODES}, got {self.mode!r}")
        for name, v in vals.items():
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    @classmethod
    def from_trajectory(cls, traj, t=None, dt: float = 0.002, mode: str = "altitude") -> Reference:
        """The reference of an optimised transition (duck-typed: anything with ``t`` [s] and
        ``feedforward(t)`` returning ``quaternion`` (or ``R_d``), ``omega_d``, ``omegadot_d``,
        ``thrust``, ``position``, ``velocity``, like :meth:`tailsitter_opt.transition.Trajectory.feedforward`).

        Sampled at ``t`` if given, else on the trajectory's nodes merged with a uniform grid of
        step ``dt`` [s] from its start to its end."""
        if t is None:
            tn = np.asarray(traj.t, float)
            if not dt > 0:
                raise ValueError(f"dt must be positive, got {dt}")
            t = np.union1d(tn, np.arange(tn[0], tn[-1], dt))
        t = np.asarray(t, float)
        ff = traj.feedforward(t)
        if "quaternion" in ff:
            q = ff["quaternion"]
        else:
            from tailsitter_opt.model.attitude import dcm_to_quat
            q = dcm_to_quat(np.asarray(ff["R_d"], float))
        return cls(t=t, quaternion=q, omega_d=ff["omega_d"], omegadot_d=ff["omegadot_d"], thrust=ff["thrust"],
                   position=ff["position"], velocity=ff["velocity"], mode=mode)

    @classmethod
    def hold(cls, quaternion, thrust, position, velocity=(0.0, 0.0, 0.0), mode: str = "altitude") -> Reference:
        """A steady reference (one sample at t = 0): constant attitude and thrust [N], position
        [m] moving with the constant ``velocity`` [m/s] (zero: a hover hold)."""
        return cls(t=np.zeros(1), quaternion=np.atleast_2d(quaternion), omega_d=np.zeros((1, 3)),
                   omegadot_d=np.zeros((1, 3)), thrust=np.atleast_1d(float(thrust)),
                   position=np.atleast_2d(position), velocity=np.atleast_2d(velocity), mode=mode)

    def sample(self, t) -> np.ndarray:
        """The reference at times ``t`` [s] as the controller's input: ``(N, 18)`` in the order
        of :data:`REFERENCE_LAYOUT` (unit quaternion, rates, thrust, position, velocity, mode flag)."""
        t = np.atleast_1d(np.asarray(t, float))
        ts = self.t
        lerp = (lambda A: np.column_stack([np.interp(t, ts, A[:, j]) for j in range(A.shape[1])])) if ts.size > 1 \
            else (lambda A: np.repeat(A[:1], t.size, axis=0))
        q = lerp(self.quaternion)
        q /= np.linalg.norm(q, axis=1)[:, None]
        om, omd = lerp(self.omega_d), lerp(self.omegadot_d)
        outside = (t > ts[-1]) | (t < ts[0])
        om[outside] = 0.0
        omd[outside] = 0.0
        thr = np.interp(t, ts, self.thrust) if ts.size > 1 else np.full(t.size, self.thrust[0])
        pos, vel = lerp(self.position), lerp(self.velocity)
        after = t > ts[-1]
        pos[after] = self.position[-1] + np.outer(t[after] - ts[-1], self.velocity[-1])
        flag = np.full(t.size, 1.0 if self.mode == "position" else 0.0)
        return np.column_stack([q, om, omd, thr, pos, vel, flag])

    def describe(self) -> dict:
        return {"n_samples": int(self.t.size), "t_start": float(self.t[0]), "t_end": float(self.t[-1]),
                "mode": self.mode, "thrust_range_N": [float(self.thrust.min()), float(self.thrust.max())]}
