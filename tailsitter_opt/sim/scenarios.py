"""Flights to simulate: the :class:`Scenario` and the built-in named scenarios (:data:`SCENARIOS`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt.model.layout import BLOCKS, StateLayout
from tailsitter_opt.sim.reference import REFERENCE_BLOCKS, Reference
from tailsitter_opt.sim.setpoints import CommandSet, Schedule, Sine, Step
from tailsitter_opt.sim.turbulence import Dryden

__all__ = ["Scenario", "SCENARIOS", "get_scenario"]

#: the rigid-body blocks (position, velocity, quaternion, omega) that lead every model's state
_RIGID = StateLayout(tuple((name, labels, (unit,) * len(labels)) for name, labels, unit in BLOCKS))


@dataclass(frozen=True)
class Scenario:
    """A flight to simulate: set points (or a reference), start, wind and turbulence.

    Parameters
    ----------
    name : str
        Name of the flight (in results and logs).
    commands : CommandSet
        The set points (pitch, roll, yaw [rad], altitude ``p_d`` [m]); may be a live
        :class:`~tailsitter_opt.sim.setpoints.JoystickCommand`.
    duration : float
        Flight time [s].
    initial_euler_deg : tuple of 3 float
        Pitch, roll, yaw (ZXY) at t = 0 [deg].
    initial_position : tuple of 3 float
        Position at t = 0, NED [m].
    initial_velocity : tuple of 3 float
        Velocity at t = 0, NED [m/s].
    wind : tuple of 3 float
        Constant mean wind, NED [m/s] (the velocity of the air).
    turbulence : Dryden or None
        Gusts added to the wind (seeded by ``simulate(seed=...)``).
    description : str
        One line saying what the flight is.
    reference : Reference or None
        Reference trajectory to track instead of ``commands`` (see
        :mod:`tailsitter_opt.sim.simulator`); not with live commands.
    initial_state : tuple or None
        Full initial state of the truth model (position, velocity, quaternion, body rates
        [rad/s], rotor speeds [rad/s], then any dynamic-current/effect states); a state of the
        nominal model is accepted for a truth model with extra states (those start at their
        defaults).  It replaces ``initial_euler_deg``/``initial_position``/``initial_velocity`` and
        the default start (rotors at the mixer's speed, rates zero).  The size is checked by
        ``simulate``.

    Raises
    ------
    ValueError
        A non-positive duration, a vector field that is not 3 finite numbers, a reference that is
        not a :class:`Reference`, or an initial state of the wrong shape or quaternion norm.
    """
    name: str
    commands: CommandSet
    duration: float = 20.0
    initial_euler_deg: tuple = (90.0, 0.0, 0.0)
    initial_position: tuple = (0.0, 0.0, -10.0)
    initial_velocity: tuple = (0.0, 0.0, 0.0)
    wind: tuple = (0.0, 0.0, 0.0)
    turbulence: Dryden | None = None
    description: str = ""
    reference: Reference | None = None
    initial_state: tuple | None = None

    def __post_init__(self):
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"Scenario.duration must be positive, got {self.duration} s")
        for name in ("initial_euler_deg", "initial_position", "initial_velocity", "wind"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"Scenario.{name} must be 3 finite numbers, got {getattr(self, name)}")
        if self.reference is not None:
            if not isinstance(self.reference, Reference):
                raise ValueError(f"Scenario.reference must be a tailsitter_opt.sim.setpoints.Reference, "
                                 f"got {type(self.reference).__name__}")
            if getattr(self.commands, "live", False):
                raise ValueError("Scenario.reference cannot be combined with live commands (joystick)")
        if self.initial_state is not None:
            x0 = np.asarray(self.initial_state, float)
            if x0.ndim != 1 or x0.size < _RIGID.nx + 4 or not np.isfinite(x0).all():
                raise ValueError(f"Scenario.initial_state must be a finite 1-D state vector (>= {_RIGID.nx + 4} "
                                 f"entries), got shape {x0.shape}")
            qs = _RIGID.slice("quaternion")       # the rigid-body blocks lead every model's state
            qn = np.linalg.norm(x0[qs])
            if abs(qn - 1) > 1e-3:
                raise ValueError(f"Scenario.initial_state: quaternion q_w..q_z has norm {qn:.6g}, expected 1")
            x0[qs] /= qn
            object.__setattr__(self, "initial_state", tuple(float(v) for v in x0))

    @classmethod
    def from_reference(cls, reference: Reference, name: str = "reference", duration=None, tail_s: float = 0.0,
                       initial_state=None, **kw) -> Scenario:
        """A tracking scenario: fly ``reference`` from its first sample (initial position, velocity
        and attitude from it unless ``initial_state`` is given) for ``duration`` [s] (default: to
        the reference's end + ``tail_s``).  The reference's time axis is the simulation's."""
        if not isinstance(reference, Reference):
            raise ValueError(f"reference must be a Reference, got {type(reference).__name__}")
        r0 = REFERENCE_BLOCKS.unpack(reference.sample([0.0])[0])
        th, ph, ps = att.quat_to_zxy(r0["quaternion"])
        kw.setdefault("initial_euler_deg", tuple(float(v) for v in np.degrees([th, ph, ps])))
        kw.setdefault("initial_position", tuple(float(v) for v in r0["position"]))
        kw.setdefault("initial_velocity", tuple(float(v) for v in r0["velocity"]))
        if duration is None:
            duration = reference.t_end + float(tail_s)
        return cls(name, CommandSet(), duration=float(duration), reference=reference,
                   initial_state=initial_state, **kw)

    @classmethod
    def from_segments(cls, name, segments, duration=None, **kw) -> Scenario:
        """A scenario from command segments: a list of dicts ``{"t": start [s], "pitch_deg": ..,
        "roll_deg": .., "yaw_deg": .., "altitude": p_d [m]}`` (missing keys keep the previous
        segment's value; the first segment defaults to hover at -10 m).  Each value is held from
        its ``t`` to the next segment (the command filter smooths the steps).  ``duration``
        defaults to the last segment's start + 10 s."""
        if not segments:
            raise ValueError("from_segments: need at least one segment")
        cur = {"pitch_deg": 90.0, "roll_deg": 0.0, "yaw_deg": 0.0, "altitude": -10.0}
        ts, vals = [], []
        for i, seg in enumerate(segments):
            bad = set(seg) - set(cur) - {"t"}
            if bad:
                raise ValueError(f"segment {i}: unknown key(s) {sorted(bad)}; use t, {sorted(cur)}")
            if "t" not in seg:
                raise ValueError(f"segment {i}: missing 't'")
            if ts and seg["t"] <= ts[-1]:
                raise ValueError(f"segment {i}: 't' = {seg['t']} not after the previous segment ({ts[-1]})")
            cur = {**cur, **{k: float(v) for k, v in seg.items() if k != "t"}}
            ts.append(float(seg["t"]))
            vals.append(dict(cur))
        k = math.pi / 180
        sig = {ch: Schedule(tuple(ts), tuple(v[f"{ch}_deg"] * k for v in vals)) for ch in ("pitch", "roll", "yaw")}
        sig["altitude"] = Schedule(tuple(ts), tuple(v["altitude"] for v in vals))
        first = vals[0]
        kw.setdefault("initial_euler_deg", (first["pitch_deg"], first["roll_deg"], first["yaw_deg"]))
        kw.setdefault("initial_position", (0.0, 0.0, first["altitude"]))
        return cls(name, CommandSet(**sig), duration=duration or ts[-1] + 10.0, **kw)

    def settings(self) -> dict:
        """The scenario as a JSON-safe dict (what a flight log's sidecar records)."""
        return {"name": self.name, "description": self.description, "duration": self.duration,
                "commands": self.commands.describe(), "initial_euler_deg": list(self.initial_euler_deg),
                "initial_position": list(self.initial_position), "initial_velocity": list(self.initial_velocity),
                "wind": list(self.wind),
                "turbulence": None if self.turbulence is None else {
                    "model": "Dryden MIL-F-8785C low altitude", "intensity": self.turbulence.intensity,
                    **self.turbulence.parameters()},
                "reference": None if self.reference is None else self.reference.describe(),
                "initial_state": None if self.initial_state is None else list(self.initial_state)}


def _fig11():
    return Scenario("fig11", CommandSet.from_degrees(pitch=Step(90.0, 10.0, 1.0), altitude=-10.0),
                    duration=20.0, description="paper Fig. 11: from hover, pitch set point 90 -> 10 deg at "
                                               "t = 1 s, altitude hold at p_d = -10 m")


def _back():
    return Scenario("back_transition",
                    CommandSet.from_degrees(pitch=Schedule((0.0, 1.0, 15.0), (90.0, 10.0, 90.0)), altitude=-10.0),
                    duration=30.0, description="forward transition 90 -> 10 deg at 1 s, back-transition "
                                               "10 -> 90 deg at 15 s, altitude hold at -10 m")


def _sine():
    return Scenario("sine", CommandSet.from_degrees(pitch=Sine(70.0, 20.0, 8.0, 1.0) + Step(20.0, 0.0, 1.0),
                                                    altitude=-10.0),
                    duration=30.0, description="pitch set point 70 + 20 sin(2 pi (t-1)/8 s) deg after "
                                               "1 s of hover, altitude hold at -10 m")


def _hover():
    return Scenario("hover", CommandSet.from_degrees(), duration=10.0, description="hover at -10 m")


SCENARIOS = {"fig11": _fig11, "back_transition": _back, "sine": _sine, "hover": _hover}


def get_scenario(name: str) -> Scenario:
    """A built-in scenario by name (``fig11``, ``back_transition``, ``sine``, ``hover``)."""
    try:
        return SCENARIOS[name]()
    except KeyError:
        hint = (f" ({name!r} is a campaign scenario: tailsitter_opt.campaign.scenarios.campaign_scenario(vehicle, "
                f"{name!r}) builds it, or tailsitter-opt montecarlo --scenario {name})"
                if name in ("cruise", "transition") else "")
        raise ValueError(f"unknown scenario {name!r}; built-in: {sorted(SCENARIOS)}{hint}") from None
