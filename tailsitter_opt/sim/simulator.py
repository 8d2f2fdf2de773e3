"""Closed-loop flight simulation: the paper's Simulink simulator, on the one CasADi model.

``simulate(vehicle, scenario)`` flies a :class:`Scenario` (command channels, wind, turbulence,
initial state) with the controller of :mod:`tailsitter_opt.controller` in the loop and returns a
:class:`SimResult`; with ``log_path`` it writes a flight log (:mod:`tailsitter_opt.flightlog`).

How it runs
-----------
The plant is the TRUTH model ``Model(vehicle, effects)`` with parameters ``p``; the controller
uses the NOMINAL model ``Model(vehicle)``.  One CasADi Function covers a whole control period:
the controller update (at ``control_rate``, default 250 Hz) followed by ``physics_rate /
control_rate`` fixed RK4 steps of the truth model's ``step_function`` (default 1 kHz), with the
duties held (ZOH) over the period and the wind given per physics step.  That period Function is
rolled out with ``mapaccum`` over chunks of ``chunk_s`` seconds (command samples precomputed;
the controller's filter and integrator states are carried in the accumulated state), and the
chunk is optionally compiled to C with gcc (cached on disk: ``$TAILSITTER_OPT_CACHE`` or
``~/.cache/tailsitter_opt``).  Live commands (joystick) and the live plot use a Python loop that
calls the same period Function once per control period.

After each chunk the states are checked: a NaN/inf, a quaternion off unit norm (> 1e-6), a
speed above ``limits['speed']`` (100 m/s), a body rate above ``limits['rate']`` (50 rad/s), a
rotor speed outside ``[-10, limits['rotor_speed']]`` rad/s or a position beyond
``limits['position']`` (10 km), or ground contact (``p_d`` above ``limits['ground']``, 0 m: the
NED origin is on the ground; ``None`` disables it) raise :class:`SimulationError` naming the time
and the state.  The simulator has no ground-contact model, so a flight into the ground ends there.

Log rows (``log_rate``, a divisor of the control rate) are taken at the start of control
periods: the state there, and the duty applied from that instant for one control period.

Reference-trajectory tracking
-----------------------------
``Scenario(reference=Reference(...))`` (or ``simulate(..., reference=...)``, which overrides the
scenario's) flies a :class:`~tailsitter_opt.commands.Reference` instead of the set points: the
reference is sampled at the start of every control period (ZOH over the period, like the
commands) and fed to the controller's tracking variant
(:attr:`~tailsitter_opt.controller.Controller.function_ref`: R_d, omega_d, omegadot_d straight
into eqs. 33-35, collective = thrust feed-forward + PID on the altitude error, optional
horizontal PD in ``mode="position"``).  The scenario's ``commands`` are then ignored; the
result's ``command`` columns hold the reference's ZXY angles and ``p_d``, ``SimResult.reference``
the sampled reference, and the metrics add ``tracking_*`` errors.  ``Scenario.initial_state``
(the truth model's full state, incl. body rates and rotor speeds) starts a flight exactly at a
given state, e.g. a cruise trim.
"""
from __future__ import annotations

import math
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt._jit import compile_function
from tailsitter_opt.sim.controller import DIAG_NAMES, Controller, ControllerGains
from tailsitter_opt.sim.setpoints import REFERENCE_LAYOUT, CommandSet, Reference, Schedule, Sine, Step
from tailsitter_opt.sim.turbulence import Dryden

__all__ = ["Scenario", "SimResult", "SimulationError", "simulate", "simulate_batch", "SCENARIOS",
           "get_scenario", "LIMITS", "Reference"]

#: truth-model outputs returned per control period (at its start), after u and the diagnostics
OUT_NAMES = ["airspeed", "alpha", "beta"] + [f"current_{i}" for i in range(1, 5)] + [f"thrust_{i}" for i in range(1, 5)]

LIMITS = {"speed": 100.0, "rate": 50.0, "rotor_speed": 3000.0, "position": 1.0e4, "quat_norm": 1e-6,
          "ground": 0.0}


class SimulationError(RuntimeError):
    """The simulation diverged.  ``t`` [s] and ``state`` name where; ``value`` the offending value;
    ``result`` the flight up to the last good sample (a :class:`SimResult`, or None)."""

    def __init__(self, message, t=None, state=None, value=None, result=None):
        super().__init__(message)
        self.t, self.state, self.value, self.result = t, state, value, result


# ============================================================================ scenarios
@dataclass(frozen=True)
class Scenario:
    """A flight to simulate.

    Parameters
    ----------
    name : str
    commands : CommandSet
        The set points (pitch, roll, yaw [rad], altitude ``p_d`` [m]); may be a live
        :class:`~tailsitter_opt.commands.JoystickCommand`.
    duration : float  [s]
    initial_euler_deg : (3,) [deg]   pitch, roll, yaw (ZXY) at t = 0.
    initial_position : (3,) [m]      NED.
    initial_velocity : (3,) [m/s]    NED.
    wind : (3,) [m/s]                constant mean wind, NED (the velocity of the air).
    turbulence : Dryden or None      gusts added to the wind (seeded by ``simulate(seed=...)``).
    description : str
    reference : Reference or None
        Reference trajectory to track instead of ``commands`` (see the module docstring); not
        with live commands.
    initial_state : (nx,) or None
        Full initial state of the truth model (position, velocity, quaternion, body rates
        [rad/s], rotor speeds [rad/s], then any dynamic-current/effect states); a 17-entry state
        is accepted for a truth model with extra states (those start at their defaults).  It
        replaces ``initial_euler_deg``/``initial_position``/``initial_velocity`` and the default
        start (rotors at the mixer's speed, rates zero).  The size is checked by ``simulate``.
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
                raise ValueError(f"Scenario.reference must be a tailsitter_opt.commands.Reference, "
                                 f"got {type(self.reference).__name__}")
            if getattr(self.commands, "live", False):
                raise ValueError("Scenario.reference cannot be combined with live commands (joystick)")
        if self.initial_state is not None:
            x0 = np.asarray(self.initial_state, float)
            if x0.ndim != 1 or x0.size < 17 or not np.isfinite(x0).all():
                raise ValueError(f"Scenario.initial_state must be a finite 1-D state vector (>= 17 entries), "
                                 f"got shape {x0.shape}")
            qn = np.linalg.norm(x0[6:10])
            if abs(qn - 1) > 1e-3:
                raise ValueError(f"Scenario.initial_state: quaternion q_w..q_z has norm {qn:.6g}, expected 1")
            x0[6:10] /= qn
            object.__setattr__(self, "initial_state", tuple(float(v) for v in x0))

    @classmethod
    def from_reference(cls, reference: Reference, name: str = "reference", duration=None, tail_s: float = 0.0,
                       initial_state=None, **kw) -> Scenario:
        """A tracking scenario: fly ``reference`` from its first sample (initial position, velocity
        and attitude from it unless ``initial_state`` is given) for ``duration`` [s] (default: to
        the reference's end + ``tail_s``).  The reference's time axis is the simulation's."""
        if not isinstance(reference, Reference):
            raise ValueError(f"reference must be a Reference, got {type(reference).__name__}")
        r0 = reference.sample([0.0])[0]
        th, ph, ps = att.quat_to_zxy(r0[0:4])
        kw.setdefault("initial_euler_deg", tuple(float(v) for v in np.degrees([th, ph, ps])))
        kw.setdefault("initial_position", tuple(float(v) for v in r0[11:14]))
        kw.setdefault("initial_velocity", tuple(float(v) for v in r0[14:17]))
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
        raise ValueError(f"unknown scenario {name!r}; built-in: {sorted(SCENARIOS)}") from None


# ============================================================================ result
@dataclass(frozen=True)
class SimResult:
    """A simulated flight, sampled at the control rate (start of each control period).

    Attributes
    ----------
    t : (N,) [s];  x : (N, nx) truth states;  u : (N, 4) PWM duties applied from ``t``;
    command : (N, 4) set points (pitch, roll, yaw [rad], altitude p_d [m]);
    wind : (N, 3) [m/s] NED at ``t``;  diag : dict of (N,) controller diagnostics
    (:data:`~tailsitter_opt.controller.DIAG_NAMES`);  outputs : dict of truth-model outputs
    (airspeed, alpha, beta, euler_zxy, current, thrust, ...) at the samples;  x_final : (nx,);
    metrics : dict (see :func:`flight_metrics`);  settings : dict;  log_path : str or None;
    reference : (N, 18) or None: in tracking mode the reference as sampled per control period
    (columns :data:`~tailsitter_opt.commands.REFERENCE_LAYOUT`; ``command`` then holds its ZXY
    angles and ``p_d``).
    """
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    command: np.ndarray
    wind: np.ndarray
    diag: dict
    outputs: dict
    x_final: np.ndarray
    state_names: list
    metrics: dict
    settings: dict
    wall_s: float
    log_path: str | None = None
    reference: np.ndarray | None = None

    @property
    def euler(self) -> np.ndarray:
        """(N, 3) pitch, roll, yaw [rad] (ZXY)."""
        return np.asarray(self.outputs["euler_zxy"])

    def __getitem__(self, name):
        if name in self.state_names:
            return self.x[:, self.state_names.index(name)]
        if name in self.diag:
            return self.diag[name]
        raise KeyError(f"no state or diagnostic '{name}'")

    def log_columns(self, decimate: int = 1) -> tuple:
        """``(t, columns)`` in the flight-log format (every ``decimate``-th sample)."""
        s = slice(None, None, decimate)
        cols = {}
        names = self.state_names
        for i, n in enumerate(names[:17]):
            cols[n] = self.x[s, i]
        for i in range(4):
            cols[f"pwm_{i + 1}"] = self.u[s, i]
        o = self.outputs
        cols["airspeed"], cols["alpha"], cols["beta"] = o["airspeed"][s], o["alpha"][s], o["beta"][s]
        e = self.euler[s]
        cols["pitch"], cols["roll"], cols["yaw"] = e[:, 0], e[:, 1], e[:, 2]
        for j, ch in enumerate(("pitch", "roll", "yaw")):
            cols[f"{ch}_cmd"] = self.command[s, j]
        cols["altitude_cmd"] = self.command[s, 3]
        for j, a in enumerate("ned"):
            cols[f"wind_{a}"] = self.wind[s, j]
        for i in range(4):
            cols[f"current_{i + 1}"] = o["current"][s, i]
        cols["battery_voltage"] = np.full(cols["pwm_1"].shape, self.settings["vehicle"]["battery_voltage"])
        for i in range(4):
            cols[f"thrust_{i + 1}"] = o["thrust"][s, i]
        for n in ("pitch_ref", "roll_ref", "yaw_ref", "T_x", "saturated"):
            cols[n] = self.diag[n][s]
        for i, n in enumerate(names[17:]):   # effect / current states of the truth model
            cols[n] = self.x[s, 17 + i]
        if self.reference is not None:       # tracking mode: the sampled reference
            Rf = self.reference[s]
            for j, n in enumerate(REFERENCE_LAYOUT[:17]):
                cols[f"{n}_ref"] = Rf[:, j]
        return self.t[s], cols

    def plot(self, path=None, **kw):
        """Fig. 11 layout (see :func:`tailsitter_opt.plots_sim.plot_fig11`)."""
        from tailsitter_opt.plots.sim import plot_fig11
        return plot_fig11(self, path=path, **kw)


def flight_metrics(t, x, u, command, euler, sat, dt_ctrl, names, wall_s) -> dict:
    """Summary numbers of a flight.

    ``altitude_drop_m``: largest descent below the initial altitude (max of ``p_d - p_d(0)``, >= 0)
    [m]; ``altitude_error_max_m``: max ``|p_d - p_d,cmd|``; ``pitch_final_deg`` etc.: the last sample;
    ``roll_max_abs_deg``/``yaw_max_abs_deg``: max ``|angle|``; ``pitch_settled_at_s``: the time after
    which ``|pitch - pitch_cmd|`` stays below 1 deg (NaN if it never does; None in JSON); ``saturated_s``: time the
    mixer reported saturation [s]; ``realtime_factor``: simulated seconds per wall-clock second
    (``simulate`` reports it without ``build_s``, the one-time symbolic build, cached per process).
    """
    pd = x[:, names.index("p_d")]
    deg = np.degrees
    err = np.abs(deg(np.angle(np.exp(1j * (euler[:, 0] - command[:, 0])))))
    out = np.flatnonzero(err > 1.0)
    if out.size == 0:
        settled = float(t[0])
    elif out[-1] == len(t) - 1:
        settled = float("nan")
    else:
        settled = float(t[out[-1] + 1])
    dur = float(t[-1] - t[0] + dt_ctrl)
    v = x[:, 3:6]
    return {
        "duration_s": dur,
        "altitude_drop_m": float(max(0.0, np.max(pd - pd[0]))),
        "altitude_rise_m": float(max(0.0, np.max(pd[0] - pd))),
        "altitude_error_max_m": float(np.max(np.abs(pd - command[:, 3]))),
        "pitch_final_deg": float(deg(euler[-1, 0])),
        "pitch_cmd_final_deg": float(deg(command[-1, 0])),
        "pitch_settled_at_s": settled,
        "roll_max_abs_deg": float(np.max(np.abs(deg(euler[:, 1])))),
        "yaw_max_abs_deg": float(np.max(np.abs(deg(euler[:, 2])))),
        "pwm_min": float(np.min(u)), "pwm_max": float(np.max(u)),
        "saturated_s": float(np.sum(sat > 0.5) * dt_ctrl),
        "speed_final_mps": float(np.linalg.norm(v[-1])),
        "speed_max_mps": float(np.max(np.linalg.norm(v, axis=1))),
        "wall_s": float(wall_s),
        "realtime_factor": float(dur / wall_s) if wall_s > 0 else float("inf"),
    }


def attitude_error_deg(q, q_ref) -> np.ndarray:
    """Rotation angle [deg] between attitudes ``q`` and ``q_ref`` ((N, 4) scalar-first unit
    quaternions): ``2 atan2(|vec(q_ref^* q)|, |w(q_ref^* q)|)``."""
    dq = att.quat_multiply(att.quat_conjugate(np.asarray(q_ref, float)), np.asarray(q, float))
    return np.degrees(2 * np.arctan2(np.linalg.norm(dq[..., 1:], axis=-1), np.abs(dq[..., 0])))


def tracking_metrics(x, ref) -> dict:
    """Tracking errors of states ``x`` (N, nx) against a sampled reference ``ref`` (N, 18):
    ``tracking_attitude_max_deg``/``_rms_deg`` (rotation angle to the reference attitude, before
    any position-mode tilt), ``tracking_altitude_max_m`` (max ``|p_d - p_d,ref|``),
    ``tracking_position_max_m`` (3-D), ``tracking_horizontal_max_m``, ``tracking_velocity_max_mps``."""
    ang = attitude_error_deg(x[:, 6:10], ref[:, 0:4])
    ep = x[:, 0:3] - ref[:, 11:14]
    return {"tracking_attitude_max_deg": float(ang.max()),
            "tracking_attitude_rms_deg": float(np.sqrt(np.mean(ang ** 2))),
            "tracking_altitude_max_m": float(np.abs(ep[:, 2]).max()),
            "tracking_position_max_m": float(np.linalg.norm(ep, axis=1).max()),
            "tracking_horizontal_max_m": float(np.linalg.norm(ep[:, :2], axis=1).max()),
            "tracking_velocity_max_mps": float(np.linalg.norm(x[:, 3:6] - ref[:, 14:17], axis=1).max())}


class _Engine:
    """The period Function and its rollouts for one (truth, controller, rates) combination."""

    def __init__(self, truth, ctrl: Controller, n_sub: int, dt_phys: float):
        self.truth, self.ctrl, self.n_sub, self.dt_phys = truth, ctrl, n_sub, dt_phys
        self.period = self._period(ctrl.function, ctrl.nr, "ts_period")
        self._period_ref = None
        self.ny = 4 + len(DIAG_NAMES) + len(OUT_NAMES)
        self._roll = {}

    @property
    def period_ref(self):
        """The period Function of the reference-tracking controller (built on first use)."""
        if self._period_ref is None:
            self._period_ref = self._period(self.ctrl.function_ref, self.ctrl.nref, "ts_period_ref")
        return self._period_ref

    def _period(self, ctrl_fun, nr, name):
        truth, ctrl, n_sub = self.truth, self.ctrl, self.n_sub
        step = truth.step_function(self.dt_phys)
        nx = truth.nx
        x = ca.SX.sym("x", nx)
        c = ca.SX.sym("c", ctrl.nc)
        r = ca.SX.sym("r", nr)
        W = ca.SX.sym("W", 3 * n_sub)
        we = ca.SX.sym("w_est", 3)
        p = ca.SX.sym("p", truth.np)
        g = ca.SX.sym("g", len(ctrl.gain_vector))
        u, cn, d = ctrl_fun(x[: ctrl.model.nx], c, r, we, g)
        o = dict(zip(truth.output_names, truth.outputs(x, u, W[0:3], p)))
        y_out = ca.vertcat(o["airspeed"], o["alpha"], o["beta"], o["current"], o["thrust"])
        xk = x
        for j in range(n_sub):
            xk = step(xk, u, W[3 * j: 3 * j + 3], p)
        args = ([x, c, r, W, we, p, g], [xk, cn, ca.vertcat(u, d, y_out)],
                ["x", "c", "r", "W", "w_est", "p", "g"], ["x_next", "c_next", "y"])
        try:   # common-subexpression elimination (~10 % fewer instructions)
            return ca.Function(name, *args, {"cse": True})
        except RuntimeError:
            return ca.Function(name, *args)

    def rollout(self, n: int, jit: bool, tracking: bool = False):
        """``mapaccum`` of the period Function over ``n`` periods (the tracking variant if ``tracking``)."""
        key = (n, bool(jit), bool(tracking))
        if key not in self._roll:
            P = self.period_ref if tracking else self.period
            F = P.mapaccum("ts_roll_ref" if tracking else "ts_roll", n, 2)
            if jit:
                F = compile_function(F)
            self._roll[key] = F
        return self._roll[key]

    def period_fn(self, jit: bool, tracking: bool = False):
        key = ("period", bool(jit), bool(tracking))
        if key not in self._roll:
            P = self.period_ref if tracking else self.period
            self._roll[key] = compile_function(P) if jit else P
        return self._roll[key]


_MODEL_CACHE: dict = {}
_ENGINE_CACHE: dict = {}


def _model(vehicle, effects=(), electrical="quasi-static"):
    from tailsitter_opt.model.dynamics import Model
    key = (repr(vehicle), tuple(repr(e) for e in effects), tuple(type(e).__name__ for e in effects), electrical)
    if key not in _MODEL_CACHE:
        if len(_MODEL_CACHE) > 16:
            _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = Model(vehicle, effects, electrical=electrical)
    return _MODEL_CACHE[key], key


def _engine(vehicle, effects, electrical, dt_ctrl, n_sub, filter_wn, newton_iters=4):
    truth, tkey = _model(vehicle, effects, electrical)
    nominal, nkey = _model(vehicle)
    key = (tkey, nkey, dt_ctrl, n_sub, filter_wn, newton_iters)
    if key not in _ENGINE_CACHE:
        ctrl = Controller(nominal, dt_ctrl, ControllerGains(filter_wn=filter_wn), newton_iters=newton_iters)
        _ENGINE_CACHE[key] = _Engine(truth, ctrl, n_sub, dt_ctrl / n_sub)
    return _ENGINE_CACHE[key]


# ============================================================================ checks
def _check_states(X, t, names, limits=LIMITS):
    """Index and message of the first divergent sample of ``X`` (rows = samples), or None."""
    bad_rows = []
    fin = np.isfinite(X)
    if not fin.all():
        i = int(np.argmax(~fin.all(1)))
        j = int(np.argmax(~fin[i]))
        bad_rows.append((i, names[j], X[i, j], "is not finite"))
    Xs = np.where(fin, X, 0.0)
    qn = np.linalg.norm(Xs[:, 6:10], axis=1)
    tests = [
        (np.abs(qn - 1) > limits["quat_norm"], lambda i: ("q_w..q_z", qn[i], "quaternion norm off 1")),
        (np.linalg.norm(Xs[:, 3:6], axis=1) > limits["speed"],
         lambda i: ("v_n..v_d", np.linalg.norm(Xs[i, 3:6]), f"speed above {limits['speed']} m/s")),
        (np.max(np.abs(Xs[:, 0:3]), axis=1) > limits["position"],
         lambda i: ("p_n..p_d", np.max(np.abs(Xs[i, 0:3])), f"position beyond {limits['position']} m")),
    ]
    if limits.get("ground") is not None:
        tests.append((Xs[:, 2] > limits["ground"],
                      lambda i: ("p_d", Xs[i, 2], f"below the ground at p_d = {limits['ground']} m: "
                                                  f"the vehicle hit the ground")))
    for k in range(3):
        tests.append((np.abs(Xs[:, 10 + k]) > limits["rate"],
                      lambda i, k=k: (names[10 + k], Xs[i, 10 + k], f"body rate above {limits['rate']} rad/s")))
    for k in range(4):
        s = Xs[:, 13 + k]
        tests.append(((s > limits["rotor_speed"]) | (s < -10.0),
                      lambda i, k=k: (names[13 + k], Xs[i, 13 + k],
                                      f"rotor speed outside [-10, {limits['rotor_speed']}] rad/s")))
    for mask, info in tests:
        if mask.any():
            i = int(np.argmax(mask))
            bad_rows.append((i, *info(i)))
    if not bad_rows:
        return None
    i, name, val, why = min(bad_rows, key=lambda r: r[0])
    return i, f"simulation diverged at t = {t[i]:.4f} s: state '{name}' = {val:.6g} ({why})", name, val, float(t[i])


# ============================================================================ simulate
def _resolve_vehicle(vehicle):
    from tailsitter_opt.model.vehicle import Vehicle, load_vehicle
    if vehicle is None or isinstance(vehicle, (str, Path)):
        return load_vehicle(vehicle)
    if not isinstance(vehicle, Vehicle):
        raise TypeError(f"vehicle must be a Vehicle, a path or None, got {type(vehicle).__name__}")
    return vehicle


def simulate(vehicle=None, scenario="fig11", *, effects=(), p=None, wind=None, turbulence=None, seed=0,
             duration=None, gains: ControllerGains | None = None, physics_rate=1000.0, control_rate=250.0,
             log_rate=None, log_path=None, overwrite=False, jit="auto", chunk_s=5.0,
             electrical="quasi-static", wind_known=True, live_plot=False, progress=False,
             limits=None, reference: Reference | None = None) -> SimResult:
    """Fly ``scenario`` with the controller in the loop.

    Parameters
    ----------
    vehicle : Vehicle, path or None
        The vehicle (None: the built-in default).
    scenario : Scenario or str
        A :class:`Scenario` or a built-in name (``fig11``, ``back_transition``, ``sine``, ``hover``).
    effects : sequence of Effect
        Extra physics of the TRUTH model ``Model(vehicle, effects)``; the controller always uses
        the nominal ``Model(vehicle)``.
    p : array, optional
        Truth-model effect parameters (default the effects' nominal values).
    wind : (3,) [m/s], optional
        Mean wind NED; overrides the scenario's.
    turbulence : Dryden, str or None, optional
        Overrides the scenario's (a string is a Dryden intensity; "none" switches it off).
    seed : int
        Turbulence seed.
    duration : float [s], optional
        Overrides the scenario's.
    gains : ControllerGains, optional
    physics_rate, control_rate : float [Hz]
        Fixed-step RK4 rate and controller rate; ``physics_rate / control_rate`` must be an integer.
    log_rate : float [Hz], optional
        Flight-log sample rate; ``control_rate / log_rate`` must be an integer.  Default: the
        control rate, so that each logged PWM duty holds over its whole log interval (what the
        sim-to-real diagnosis assumes of a log).
    log_path : path, optional
        Write the flight log (CSV + JSON sidecar) there; refuses to overwrite unless ``overwrite``.
    jit : bool or "auto"
        Compile the rollout to C (gcc, cached on disk; the first compile takes ~10-20 s).  "auto":
        compile when gcc is found and the flight is longer than 60 s simulated.
    chunk_s : float [s]
        Rollout chunk (the divergence check runs after each).
    electrical : str
        The truth model's electrical model ("quasi-static" or "dynamic").
    wind_known : bool
        If True (default) the controller's aerodynamic terms (the ``-M_a`` of eq. 35 and the
        ``r3^T f_a`` of eq. 41) use the scenario's mean wind, as a vehicle with air data (the
        paper's carries a pitot tube) or a wind estimator would; turbulence stays unknown to it.
        If False the controller assumes still air: it then takes ground speed for airspeed, and
        in a 3 m/s tailwind the Fig. 11 flight climbs 23 m with the collective at its floor.
    live_plot : bool
        Draw a live matplotlib plot (Python-loop path).
    limits : dict, optional
        Divergence limits (keys of :data:`LIMITS`).
    reference : Reference, optional
        Track this reference trajectory (overrides ``scenario.reference``; see the module
        docstring); the scenario's commands are then ignored.

    Returns
    -------
    SimResult

    Raises
    ------
    SimulationError
        On divergence (time and state named; ``err.result`` holds the flight up to then).
    """
    wall0 = time.perf_counter()
    vehicle = _resolve_vehicle(vehicle)
    if isinstance(scenario, str):
        scenario = get_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario or a name, got {type(scenario).__name__}")
    if duration is not None:
        scenario = replace(scenario, duration=float(duration))
    if reference is not None:
        scenario = replace(scenario, reference=reference)
    if wind is not None:
        scenario = replace(scenario, wind=tuple(float(v) for v in np.asarray(wind, float).ravel()))
    if turbulence is not None:
        if isinstance(turbulence, str):
            turbulence = None if turbulence == "none" else Dryden(turbulence, altitude=-scenario.initial_position[2])
        scenario = replace(scenario, turbulence=turbulence)
    lim = dict(LIMITS, **(limits or {}))
    if log_rate is None:
        log_rate = control_rate
    for name, rate in (("physics_rate", physics_rate), ("control_rate", control_rate), ("log_rate", log_rate)):
        if not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"{name} must be positive, got {rate} Hz")
    n_sub = physics_rate / control_rate
    if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
        raise ValueError(f"physics_rate / control_rate must be a positive integer, got {physics_rate}/{control_rate}")
    n_sub = int(round(n_sub))
    dec = control_rate / log_rate
    if abs(dec - round(dec)) > 1e-9 or round(dec) < 1:
        raise ValueError(f"control_rate / log_rate must be a positive integer, got {control_rate}/{log_rate}")
    dec = int(round(dec))
    if log_path is not None:
        lp = Path(log_path)
        for q in (lp, lp.with_suffix(".json")):
            if q.exists() and not overwrite:
                raise FileExistsError(f"{q} exists; pass overwrite=True (CLI: --force) to replace it")

    dt_c = 1.0 / control_rate
    gains = gains or ControllerGains()
    t_build = time.perf_counter()
    eng = _engine(vehicle, tuple(effects), electrical, dt_c, n_sub, gains.filter_wn)
    build_s = time.perf_counter() - t_build
    truth, ctrl = eng.truth, eng.ctrl
    g = gains.vector(vehicle.inertia)
    pv = truth.p0 if p is None else np.asarray(p, float).ravel()
    if pv.size != truth.np:
        raise ValueError(f"p must have {truth.np} entries ({truth.param_names}), got {pv.size}")

    N = int(round(scenario.duration * control_rate))
    if N < 2:
        raise ValueError(f"duration {scenario.duration} s is shorter than two control periods")
    t = np.arange(N) * dt_c
    # --- wind per physics step
    n_phys = N * n_sub
    Wm = np.asarray(scenario.wind, float)
    W = np.tile(Wm, (n_phys, 1))
    if scenario.turbulence is not None:
        W = W + scenario.turbulence.sample(n_phys, dt_c / n_sub, seed=seed, mean_wind=Wm)
    Wp = W.reshape(N, 3 * n_sub).T            # (3 n_sub, N)
    west = np.tile(Wm if wind_known else np.zeros(3), (N, 1)).T

    x0, c0 = _initial_states(scenario, truth, ctrl)
    tracking = scenario.reference is not None
    live = (getattr(scenario.commands, "live", False) or live_plot)
    X = np.empty((N, truth.nx))
    C = np.empty((N, ctrl.nc))
    Y = np.empty((N, eng.ny))
    Rcmd = np.empty((N, 4))
    Rref, Rin = None, Rcmd
    if tracking:
        Rref = scenario.reference.sample(t)
        Rcmd[:] = _reference_commands(Rref)
        Rin = Rref
    err = None
    xk, ck = x0, c0
    if not live:
        if not tracking:
            Rcmd[:] = scenario.commands.sample(t)
        nch = max(1, min(N, int(round(chunk_s * control_rate))))
        use_jit = _decide_jit(jit, eng, nch, N * dt_c)
        F = eng.rollout(nch, use_jit, tracking)
        it = range(0, N, nch)
        if progress:
            from tqdm import tqdm
            it = tqdm(it, desc=f"simulate {scenario.name}", unit="chunk", file=sys.stderr)
        for k0 in it:
            k1 = min(N, k0 + nch)
            m = k1 - k0
            pad = lambda A: A if m == nch else np.hstack([A, np.repeat(A[:, -1:], nch - m, axis=1)])
            Xn, Cn, Yk = F(xk, ck, pad(Rin[k0:k1].T), pad(Wp[:, k0:k1]), pad(west[:, k0:k1]), pv, g)
            Xn, Cn, Yk = np.asarray(Xn)[:, :m].T, np.asarray(Cn)[:, :m].T, np.asarray(Yk)[:, :m].T
            X[k0] = xk
            X[k0 + 1:k1] = Xn[:-1]
            C[k0] = ck
            C[k0 + 1:k1] = Cn[:-1]
            Y[k0:k1] = Yk
            chk = _check_states(np.vstack([X[k0:k1], Xn[-1:]]), np.append(t[k0:k1], t[k1 - 1] + dt_c),
                                truth.state_names, lim)
            if chk is not None:
                err, N_ok = chk, k0 + chk[0]
                break
            xk, ck = Xn[-1], Cn[-1]
    else:
        use_jit = _decide_jit(jit, eng, None, N * dt_c)
        P = eng.period_fn(use_jit, tracking)
        lp_ = None
        if live_plot:
            from tailsitter_opt.plots.sim import LivePlot
            lp_ = LivePlot(duration=N * dt_c)
        src = scenario.commands
        for k in range(N):
            if not tracking:
                Rcmd[k] = src.poll(t[k]) if getattr(src, "live", False) else src.sample(t[k])[0]
            X[k], C[k] = xk, ck
            xn_, cn_, yk = P(xk, ck, Rin[k], Wp[:, k], west[:, k], pv, g)
            Y[k] = np.asarray(yk).ravel()
            xk, ck = np.asarray(xn_).ravel(), np.asarray(cn_).ravel()
            chk = _check_states(xk[None, :], [t[k] + dt_c], truth.state_names, lim)
            if chk is not None:
                err, N_ok = chk, k + 1
                break
            if lp_ is not None and k % max(1, int(0.05 * control_rate)) == 0:
                lp_.update(t[: k + 1], X[: k + 1], Rcmd[: k + 1], Y[: k + 1, :4])
    if err is not None:
        N = max(N_ok, 0)
        X, C, Y, Rcmd, t, Wp = X[:N], C[:N], Y[:N], Rcmd[:N], t[:N], Wp[:, :N]
        Rref = None if Rref is None else Rref[:N]
        xk = X[-1] if N else x0
    wall = time.perf_counter() - wall0
    res = _assemble(scenario, vehicle, truth, ctrl, gains, t, X, Y, Rcmd, Wp, xk, pv, wall,
                    dict(build_s=build_s, physics_rate=physics_rate, control_rate=control_rate, log_rate=log_rate, seed=seed,
                         jit=use_jit, electrical=electrical, wind_known=wind_known, limits=lim,
                         effects=[repr(e) for e in effects], p=pv.tolist(), param_names=truth.param_names,
                         mode="tracking" if tracking else "commands"),
                    dt_c, Rref) if len(t) >= 2 else None
    if err is not None:
        _, msg, name, val, t_bad = err
        raise SimulationError(msg, t=t_bad, state=name, value=float(val), result=res)
    if log_path is not None:
        tl, cols = res.log_columns(dec)
        from tailsitter_opt.io.flightlog import write_log
        write_log(log_path, tl, cols, {"vehicle": res.settings["vehicle"], "settings": res.settings,
                                       "metrics": _json_safe(res.metrics),
                                       "notes": "pwm_i is applied from t for one control period (ZOH); "
                                                "altitude_cmd is the NED down set point"
                                                + ("; tracking mode: *_cmd are the reference's ZXY angles and "
                                                   "p_d, *_ref the sampled reference (thrust_ref: sum of rotor "
                                                   "thrusts [N])" if tracking else "")}, overwrite=overwrite)
        res = replace(res, log_path=str(log_path))
    return res


def _initial_states(scenario, truth, ctrl):
    """``(x0, c0)``: the truth state at t = 0 and the matching controller state."""
    if scenario.initial_state is not None:
        xs = np.asarray(scenario.initial_state, float)
        nb = ctrl.model.nx
        if xs.size == truth.nx:
            x0 = xs.copy()
        elif xs.size == nb and truth.nx > nb:
            x0 = truth.make_state(position=xs[0:3], velocity=xs[3:6], quaternion=xs[6:10], omega=xs[10:13],
                                  rotor_speed=xs[13:17])
        else:
            raise ValueError(f"Scenario.initial_state has {xs.size} entries; the truth model has {truth.nx} "
                             f"states ({', '.join(truth.state_names)})"
                             + (f" (or give the first {nb})" if truth.nx > nb else ""))
        return x0, ctrl.initial_state(x0)
    # default: attitude, rotors at the speed the mixer commands there
    x0 = truth.make_state(position=scenario.initial_position, velocity=scenario.initial_velocity,
                          euler_zxy_deg=scenario.initial_euler_deg, rotor_speed=600.0)
    xn = x0[: ctrl.model.nx].copy()
    x0[13:17] = ctrl.hover_rotor_speed(xn)
    return x0, ctrl.initial_state(x0)


def _reference_commands(Rref):
    """(N, 4) command columns of a sampled reference: ZXY angles of its attitude (pitch unwrapped
    over the flight) and its ``p_d``."""
    th, ph, ps = att.quat_to_zxy(Rref[:, 0:4])
    return np.column_stack([np.unwrap(th), ph, np.unwrap(ps), Rref[:, 13]])


def _json_safe(d: dict) -> dict:
    """Non-finite floats -> None (JSON has no NaN)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _decide_jit(jit, eng, nch, sim_seconds):
    if jit == "auto":
        if shutil.which("gcc") is None:
            return False
        return sim_seconds > 60.0
    if jit and shutil.which("gcc") is None and shutil.which("cc") is None:
        raise RuntimeError("jit=True needs gcc; use jit=False")
    return bool(jit)


def _vehicle_meta(vehicle):
    d = {"name": vehicle.name, "path": vehicle.path, "mass": vehicle.mass, "battery_voltage": vehicle.battery_voltage,
         "inertia": np.asarray(vehicle.inertia).tolist(), "propeller_table": vehicle.propeller_table,
         "aero_table": vehicle.aero_table}
    return d


def _assemble(scenario, vehicle, truth, ctrl, gains, t, X, Y, Rcmd, Wp, x_final, pv, wall, extra, dt_c, Rref=None):
    N = len(t)
    u = Y[:, :4]
    nd = len(DIAG_NAMES)
    diag = {n: Y[:, 4 + i] for i, n in enumerate(DIAG_NAMES)}
    wind = Wp[:3, :N].T
    Yo = Y[:, 4 + nd:]
    outputs = {"airspeed": Yo[:, 0], "alpha": Yo[:, 1], "beta": Yo[:, 2], "current": Yo[:, 3:7],
               "thrust": Yo[:, 7:11],
               "euler_zxy": np.column_stack(att.quat_to_zxy(X[:, 6:10])) if N else np.zeros((0, 3))}
    metrics = flight_metrics(t, X, u, Rcmd, outputs["euler_zxy"], diag["saturated"], dt_c, truth.state_names, wall)
    if Rref is not None and N:
        metrics.update(tracking_metrics(X, Rref))
    build_s = float(extra.get("build_s", 0.0)) if isinstance(extra, dict) else 0.0
    # the symbolic build is done once per process and vehicle (cached); the factor counts the flight
    metrics["build_s"] = build_s
    metrics["realtime_factor"] = metrics["duration_s"] / max(wall - build_s, 1e-12)
    settings = {"scenario": scenario.settings(), "vehicle": _vehicle_meta(vehicle),
                "controller": {"gains": gains.as_dict(vehicle.inertia), "saturation_priority":
                               "attitude moments before collective thrust (see tailsitter_opt.controller)",
                               "nominal_model": "Model(vehicle) without effects"}, **extra}
    return SimResult(t=t, x=X, u=u, command=Rcmd, wind=wind, diag=diag, outputs=outputs,
                     x_final=np.asarray(x_final, float), state_names=list(truth.state_names), metrics=metrics,
                     settings=settings, wall_s=wall, reference=Rref)


# ============================================================================ batch
def simulate_batch(vehicle=None, scenario="hover", *, n_runs=100, seeds=None, turbulence="light", duration=None,
                   effects=(), p=None, gains=None, physics_rate=1000.0, control_rate=250.0, jit=True,
                   n_threads=2) -> dict:
    """Many seeded turbulence runs at once: the whole-flight rollout mapped over runs
    (``Function.map(n_runs, 'thread', n_threads)``).

    Returns a dict with ``x_final`` (n_runs, nx), ``altitude_error_rms_m`` (n_runs,),
    ``attitude_error_max_deg`` (n_runs,: largest ZXY angle error against the filtered reference), ``diverged`` (n_runs, bool: any non-finite or
    out-of-limit sample), ``sim_seconds``, ``wall_s`` and ``throughput`` (simulated seconds per
    wall-clock second, all runs together).
    """
    wall0 = time.perf_counter()
    vehicle = _resolve_vehicle(vehicle)
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if duration is not None:
        sc = replace(sc, duration=float(duration))
    seeds = list(range(n_runs)) if seeds is None else list(seeds)
    if len(seeds) != n_runs:
        raise ValueError(f"seeds has {len(seeds)} entries, n_runs is {n_runs}")
    if turbulence == "none":
        turbulence = None
    turb = Dryden(turbulence, altitude=-sc.initial_position[2]) if isinstance(turbulence, str) else turbulence
    n_sub = int(round(physics_rate / control_rate))
    dt_c = 1.0 / control_rate
    gains = gains or ControllerGains()
    eng = _engine(vehicle, tuple(effects), "quasi-static", dt_c, n_sub, gains.filter_wn)
    truth, ctrl = eng.truth, eng.ctrl
    N = int(round(sc.duration * control_rate))
    t = np.arange(N) * dt_c
    tracking = sc.reference is not None
    if tracking:
        R = sc.reference.sample(t).T
        pd_ref = R[13]
    else:
        R = sc.commands.sample(t).T
        pd_ref = R[3]
    Wm = np.asarray(sc.wind, float)
    Ws = []
    for s in seeds:
        W = np.tile(Wm, (N * n_sub, 1))
        if turb is not None:
            W = W + turb.sample(N * n_sub, dt_c / n_sub, seed=s, mean_wind=Wm)
        Ws.append(np.asarray(W).reshape(N, 3 * n_sub).T)
    x0, c0 = _initial_states(sc, truth, ctrl)
    pv = truth.p0 if p is None else np.asarray(p, float)
    F = eng.rollout(N, jit, tracking).map(n_runs, "thread", n_threads)
    wall1 = time.perf_counter()
    Xn, Cn, Yk = F(np.tile(x0[:, None], (1, n_runs)), np.tile(c0[:, None], (1, n_runs)), np.tile(R, (1, n_runs)),
                   np.hstack(Ws), np.zeros((3, N * n_runs)), pv, gains.vector(vehicle.inertia))
    wall_roll = time.perf_counter() - wall1
    Xn = np.asarray(Xn).reshape(truth.nx, n_runs, N)
    Yk = np.asarray(Yk).reshape(eng.ny, n_runs, N)
    pd_err = Xn[2] - pd_ref[None, :]
    diverged = np.array([_check_states(Xn[:, i].T, t + dt_c, truth.state_names) is not None for i in range(n_runs)])
    q = np.moveaxis(Xn[6:10], 0, -1)
    th, ph, ps = att.quat_to_zxy(q)
    ref = Yk[4:7]                  # the command filter's output (tracking: the R_d used) (pitch, roll, yaw)
    wrap = lambda a: np.angle(np.exp(1j * a))
    att_err = np.degrees(np.nanmax(np.abs(np.stack([wrap(th - ref[0]), wrap(ph - ref[1]), wrap(ps - ref[2])])),
                                   axis=(0, 2)))
    wall = time.perf_counter() - wall0
    return {"n_runs": n_runs, "seeds": seeds, "x_final": Xn[:, :, -1].T,
            "altitude_error_rms_m": np.sqrt(np.nanmean(pd_err ** 2, axis=1)),
            "attitude_error_max_deg": att_err, "diverged": diverged, "pwm_min": float(np.nanmin(Yk[:4])),
            "pwm_max": float(np.nanmax(Yk[:4])), "sim_seconds": n_runs * N * dt_c, "wall_s": wall,
            "wall_rollout_s": wall_roll, "throughput": n_runs * N * dt_c / wall,
            "throughput_rollout": n_runs * N * dt_c / wall_roll}


# ============================================================================ CLI


