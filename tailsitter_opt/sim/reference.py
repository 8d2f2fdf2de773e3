"""A reference trajectory for the simulator's tracking mode (``Scenario(reference=...)``).

Not a set of set points but a full reference (attitude, body rates and accelerations, thrust
feed-forward, position and velocity): it bypasses the command filter and feeds the controller's
tracking law directly.  One sample is laid out as :data:`REFERENCE_BLOCKS` (named slices, the
controller indexes it only through them).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tailsitter_opt.model.attitude import dcm_to_quat
from tailsitter_opt.model.layout import StateLayout

__all__ = ["Reference", "REFERENCE_LAYOUT", "REFERENCE_MODES", "REFERENCE_BLOCKS"]

#: layout of one sample of a :class:`Reference` as the controller consumes it (``Reference.sample``)
REFERENCE_LAYOUT = (["q_w", "q_x", "q_y", "q_z", "omega_x", "omega_y", "omega_z", "omegadot_x", "omegadot_y",
                     "omegadot_z", "thrust", "p_n", "p_e", "p_d", "v_n", "v_e", "v_d", "position_mode"])
REFERENCE_MODES = ("altitude", "position")
#: the same sample as named blocks (``quaternion``, ``omega``, ``omegadot``, ``thrust``, ``position``,
#: ``velocity``, ``position_mode``): ``REFERENCE_BLOCKS.slice("position")`` etc.
REFERENCE_BLOCKS = StateLayout(tuple((name, tuple(REFERENCE_LAYOUT[a:b]), units) for name, a, b, units in (
    ("quaternion", 0, 4, ("-",) * 4), ("omega", 4, 7, ("rad/s",) * 3), ("omegadot", 7, 10, ("rad/s^2",) * 3),
    ("thrust", 10, 11, ("N",)), ("position", 11, 14, ("m",) * 3), ("velocity", 14, 17, ("m/s",) * 3),
    ("position_mode", 17, 18, ("-",)))))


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
        "position": in addition a horizontal PD tilts R_d (see :mod:`tailsitter_opt.sim.controller`).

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
