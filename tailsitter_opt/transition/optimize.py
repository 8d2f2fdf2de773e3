"""Optimal hover-to-cruise and back transitions on the full symbolic model.

:func:`optimize_transition` poses the transition of the tail-sitter between two trim points (or
states) as an optimal-control problem on the one model of :mod:`tailsitter_opt.dynamics`: the
6-DOF rigid body with the quaternion attitude and the rotor-speed dynamics (17 states), the four
PWM duties as controls.  The problem is transcribed either by direct collocation (Legendre,
degree 2 by default) or by multiple shooting (explicit RK4 steps of ``model.f``), and solved with
IPOPT.  The result is a :class:`Trajectory`; :meth:`Trajectory.closed_loop` flies it in the
closed-loop simulator (:mod:`tailsitter_opt.simulation`) and reports the tracking error, and
:func:`step_command_transition` flies the plain step command of the paper's Fig. 11 on the same
vehicle for comparison.

The optimal-control problem
---------------------------
State ``x`` (17, :attr:`Model.state_names`), control ``u`` = PWM duties (4, piecewise constant on
the ``N`` intervals), free final time ``T`` (bounded by ``duration``).  The dynamics are augmented
by two quadrature states, the electrical energy ``E = int P dt`` [J] (``P`` = the model's battery
power output) and ``H = int (p_d - p_d0)^2 dt`` [m^2 s]; both transcriptions integrate them with
the state, so objective and report agree with the discretised dynamics.

Objectives (``objective``):

* ``"min-time"``: ``T`` [s];
* ``"min-energy"``: ``E`` [J];
* ``"min-altitude"`` (minimum altitude deviation): ``H`` [m^2 s];
* a weighted mix: a dict ``{"time": w_T, "energy": w_E, "altitude": w_H}`` giving
  ``w_T T + w_E E + w_H H``.

A small smoothing term ``smoothing * sum_k |u_{k+1} - u_k|^2`` is always added (default 1e-3;
it regularises the singular arcs of minimum-time control and is reported separately).

Constraints: PWM in [0, 1]; the initial state equals ``start`` exactly; at the final time the
velocity, attitude (3 components of the error quaternion), body rates and rotor speeds equal
those of ``end`` (position free; at a hover end the velocity is zero); the height stays within
``altitude_band`` of the start height at every node (and collocation point); roll and yaw near
zero (``|q_x|, |q_z| <= sin(max_roll_yaw_deg / 2)``, default 5 deg); optionally
``|omega_y| <= pitch_rate_max`` (the body pitch rate), a PWM range narrower than [0, 1]
(``pwm_bounds``: headroom for the tracking controller) and ``alpha`` within ``alpha_bounds``
(posed smoothly as a cone on the body air velocity, so it is harmless at zero airspeed).
Without a pitch-rate bound the minimum-time solutions are aggressive (bang-bang PWM; the
back-transition flares past the vertical at several hundred deg/s).

Speed: the decision variables are scaled (positions and velocities by 10, rates by 2, rotor
speeds by 600 rad/s, energy by 200 J, time by 2 s), so IPOPT sees quantities of order one.  The
derivatives are structured: the constraints of one interval, their Jacobian and the Hessian of
their Lagrangian term are small SX Functions of the interval's own variables, mapped over the
grid and scattered into the sparse NLP Jacobian and Hessian (given to ``nlpsol`` as ``jac_g`` and
``hess_lag``); nothing of the size of the whole NLP is expanded to SX, so building takes a fraction
of a second (it took 15 s with ``expand`` at N = 100) and the Hessian is still exact.  The NLP is
built once per grid and set of options (start and end points are NLP parameters) and cached in
the process, so sweeps over the end pitch rebuild nothing.  IPOPT: MUMPS with its own scaling
off (the NLP is scaled already), adaptive barrier, ``tol`` 1e-6 (the default), ``mu_init`` 1e-3
on a warm start.  ``stats["solve_s"]`` is IPOPT's own wall time (``t_wall_total`` of
``solver.stats()``), summed over the stages.
``jit=True`` compiles the final grid's per-interval Jacobian and Hessian with gcc (cached on
disk): shooting at N = 100 then takes 1.4 s of IPOPT time instead of 3.1 s, after a cold compile
of ~100 s (collocation: 1.3 s -> 1.0 s after ~13 s; measured on 2 shared cores, load ~1).
An optional wind (constant NED vector or a CasADi-compatible function of time and position)
enters the model's disturbance input.

Initial guess and refinement
----------------------------
The guess is a quasi-steady pitch schedule along the trim curve (:func:`tso.trim_curve`): pitch
moves smoothly from the start to the end pitch; airspeed, rotor speeds and PWM follow the
level-flight trim at the current pitch.  The problem is first solved on a coarse grid
(12 intervals, always by collocation, also for ``method="shooting"``: it only makes the warm
start) and its solution interpolated to the requested grid as the warm start.

Failure
-------
If IPOPT does not converge, :class:`TransitionError` is raised (``on_failure="raise"``, the
default) with the IPOPT status, iteration count and constraint violation in its message; the
unconverged trajectory is attached as ``err.trajectory`` (``success`` False).  With
``on_failure="return"`` that trajectory is returned instead.  A trajectory is never returned as a
success when it breaks its constraints: after IPOPT reports success the constraints are
re-checked independently (bounds, end conditions, and the dynamics by a fine RK4 integration of
``model.f`` over every interval).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

import tailsitter_opt.model.attitude as att

__all__ = ["optimize_transition", "Trajectory", "TransitionError", "step_command_transition", "OBJECTIVES"]

OBJECTIVES = ("min-time", "min-energy", "min-altitude")
_OBJ_ALIASES = {"min-time": {"time": 1.0}, "time": {"time": 1.0},
                "min-energy": {"energy": 1.0}, "energy": {"energy": 1.0},
                "min-altitude": {"altitude": 1.0}, "min-altitude-deviation": {"altitude": 1.0},
                "altitude": {"altitude": 1.0}}
_G = 9.81
_WARM = {"ipopt.mu_init": 1e-3}


class TransitionError(RuntimeError):
    """IPOPT did not converge (or the solution failed the independent constraint check).

    Attributes
    ----------
    status : str
        IPOPT return status.
    iterations : int
        IPOPT iterations (last stage).
    constraint_violation : float
        Largest violation of the NLP constraints (scaled units, as IPOPT sees them).
    trajectory : Trajectory
        The unconverged result (``success`` False), for inspection.
    """

    def __init__(self, message, status="", iterations=0, constraint_violation=float("nan"), trajectory=None):
        super().__init__(message)
        self.status = status
        self.iterations = iterations
        self.constraint_violation = constraint_violation
        self.trajectory = trajectory


# =============================================================================================
# End points
# =============================================================================================
@dataclass(frozen=True)
class _Point:
    x: np.ndarray            # full state (position as given; replaced for the start)
    u: np.ndarray | None     # PWM of the trim (None for a raw state)
    pitch: float             # [rad] ZXY pitch
    airspeed: float          # [m/s]
    label: str
    hover: bool


def _trim(vehicle, pitch_deg, model):
    import tailsitter_opt.analysis.trim as trimming
    return trimming.trim(model, float(pitch_deg))


def _trim_fields(tp):
    """(pitch [rad], airspeed [m/s], pwm (4), rotor speeds (4) [rad/s]) of a TrimPoint."""
    return (math.radians(float(tp.pitch_deg)), float(tp.airspeed_mps), np.asarray(tp.input, float).ravel(),
            np.asarray(tp.state, float).ravel()[13:17])


def _point_from_trim(model, tp, label):
    if not tp.feasible:
        raise ValueError(f"{label}: the trim point at pitch {tp.pitch_deg} deg is not feasible ({tp.reason})")
    pitch, V, pwm, sig = _trim_fields(tp)
    x = np.asarray(tp.state, float).ravel()[:model.nx].copy()
    x[0:3] = 0.0
    return _Point(x, pwm, pitch, V, label, hover=V < 0.05)


def _resolve_point(spec, model, vehicle, label):
    """A start/end specification -> _Point.  ``"hover"``, a pitch [deg], a TrimPoint or a state."""
    if isinstance(spec, str):
        if spec.strip().lower() != "hover":
            raise ValueError(f"{label}: expected 'hover', a pitch in degrees, a TrimPoint or a state vector, got {spec!r}")
        spec = 90.0
    if isinstance(spec, (int, float, np.integer, np.floating)):
        th = float(spec)
        if not 0.0 < th <= 90.0 + 1e-9:
            raise ValueError(f"{label}: pitch must lie in (0, 90] deg (level flight or hover), got {th}")
        return _point_from_trim(model, _trim(vehicle, th, model), label)
    if hasattr(spec, "pwm") and hasattr(spec, "airspeed_mps"):
        return _point_from_trim(model, spec, label)
    x = np.asarray(spec, dtype=float).ravel()
    if x.size != model.nx:
        raise ValueError(f"{label}: a state needs {model.nx} entries ({model.state_names}), got {x.size}")
    if not np.isfinite(x).all():
        raise ValueError(f"{label}: state has NaN/inf entries")
    q = x[6:10]
    if abs(np.linalg.norm(q) - 1) > 1e-6:
        raise ValueError(f"{label}: quaternion q_w..q_z must be unit, norm is {np.linalg.norm(q):.6f}")
    th = float(att.quat_to_zxy(q)[0])
    ua = att.quat_to_dcm(q).T @ x[3:6]
    return _Point(x.copy(), None, th, float(np.linalg.norm(ua)), label, hover=np.linalg.norm(x[3:6]) < 0.05)


def _trim_table(vehicle, model, pitch_lo_deg, pitch_hi_deg, n=7):
    """Trim curve between two pitches: arrays pitch [rad], airspeed, pwm (n,4), sigma (n,4)."""
    import tailsitter_opt.analysis.trim as trimming
    grid = np.linspace(pitch_lo_deg, pitch_hi_deg, n)
    curve = trimming.trim_curve(model, pitch_deg=grid)
    rows = [_trim_fields(tp) for tp in curve.points if tp.feasible]
    if len(rows) < 2:
        raise ValueError(f"trim curve between {pitch_lo_deg} and {pitch_hi_deg} deg has fewer than two feasible "
                         f"points: no initial guess")
    rows.sort(key=lambda r: r[0])
    th = np.array([r[0] for r in rows])
    return th, np.array([r[1] for r in rows]), np.vstack([r[2] for r in rows]), np.vstack([r[3] for r in rows])


# =============================================================================================
# Trajectory
# =============================================================================================
@dataclass(eq=False)
class Trajectory:
    """An optimised transition (all SI, angles in radians unless the name ends in ``_deg``).

    Attributes
    ----------
    t : ndarray (N+1,)
        Node times [s].
    x : ndarray (N+1, nx)
        States at the nodes (:attr:`state_names`).
    u : ndarray (N, 4)
        PWM duties [-], constant on each interval ``[t_k, t_k+1)``.
    euler_zxy : ndarray (N+1, 3)
        ZXY attitude (pitch, roll, yaw) [rad].
    airspeed, alpha : ndarray (N+1,)
        [m/s], [rad].
    power : ndarray (N+1,)
        Battery power [W] (node ``k`` with the control of interval ``k``; the last node with the last control).
    energy_J : float
        Electrical energy over the transition [J] (quadrature of the transcription).
    altitude_change_m : float
        Final minus initial height [m].
    max_altitude_deviation_m : float
        Largest ``|h - h0|`` over the nodes [m].
    duration_s : float
    success : bool
        IPOPT converged and the independent check passed.
    status : str
        IPOPT return status (or the reason the check failed).
    stats : dict
        ``iterations``, ``solve_s`` (IPOPT wall time, all stages), ``constraint_violation``,
        ``max_defect`` (fine-integration defect, state units), ``stages`` (per refinement stage), ...
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    state_names: list
    input_names: list
    euler_zxy: np.ndarray
    airspeed: np.ndarray
    alpha: np.ndarray
    power: np.ndarray
    thrust: np.ndarray
    energy_J: float
    altitude_change_m: float
    max_altitude_deviation_m: float
    duration_s: float
    objective: dict
    objective_value: float
    method: str
    success: bool
    status: str
    stats: dict
    problem: dict
    wind: np.ndarray
    _model: object = field(default=None, repr=False)

    # ------------------------------------------------------------------ conveniences
    @property
    def N(self) -> int:
        return self.u.shape[0]

    @property
    def pitch_deg(self) -> np.ndarray:
        return np.degrees(self.euler_zxy[:, 0])

    @property
    def height(self) -> np.ndarray:
        """Height above the NED origin, ``-p_d`` [m]."""
        return -self.x[:, 2]

    @property
    def iterations(self) -> int:
        return int(self.stats.get("iterations", 0))

    @property
    def solve_s(self) -> float:
        return float(self.stats.get("solve_s", float("nan")))

    def summary(self) -> dict:
        """Key figures as a JSON-ready dict."""
        return {"status": self.status, "success": bool(self.success), "method": self.method,
                "N": self.N, "duration_s": float(self.duration_s),
                "altitude_change_m": float(self.altitude_change_m),
                "max_altitude_deviation_m": float(self.max_altitude_deviation_m),
                "energy_J": float(self.energy_J), "solve_s": self.solve_s, "iterations": self.iterations,
                "constraint_violation": float(self.stats.get("constraint_violation", float("nan"))),
                "max_defect": float(self.stats.get("max_defect", float("nan"))),
                "start_pitch_deg": float(self.pitch_deg[0]), "end_pitch_deg": float(self.pitch_deg[-1]),
                "end_airspeed_mps": float(self.airspeed[-1])}

    def control_at(self, t) -> np.ndarray:
        """PWM duties at times ``t`` [s] (zero-order hold; the last control after the end)."""
        t = np.atleast_1d(np.asarray(t, float))
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.N - 1)
        return self.u[k]

    def state_at(self, t) -> np.ndarray:
        """States at times ``t`` [s]: linear interpolation between nodes, quaternion renormalised;
        held at the end values outside ``[0, duration]``."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), self.t[0], self.t[-1])
        X = np.column_stack([np.interp(t, self.t, self.x[:, j]) for j in range(self.x.shape[1])])
        X[:, 6:10] /= np.linalg.norm(X[:, 6:10], axis=1, keepdims=True)
        return X

    def feedforward(self, t, rotor_steady: bool = False) -> dict:
        """Reference for a tracking controller at times ``t`` [s].

        Returns a dict of arrays: ``R_d`` (n,3,3) body-to-earth, ``quaternion`` (n,4),
        ``omega_d`` (n,3) [rad/s] and ``omegadot_d`` (n,3) [rad/s^2] (body, from ``model.f`` at
        the nodes, interpolated), ``thrust`` (n,) total rotor thrust [N], ``position`` (n,3) [m],
        ``velocity`` (n,3) [m/s], ``pwm`` (n,4).  After the end, the end values are held with
        zero rates.

        With ``rotor_steady`` also ``thrust_cmd`` (n,) [N] and ``omegadot_cmd`` (n,3) [rad/s^2]:
        the total thrust and the angular acceleration the vehicle would have at the trajectory's
        state and PWM if the rotors ran at the STEADY speeds of that PWM (the rotor-speed rows of
        ``model.f`` solved for zero by Newton's method, speeds >= 0).  A controller that inverts
        a steady rotor model (thrust -> speed -> duty, as the simulator's mixer does) then
        commands the trajectory's PWM, so the rotor lag (~50 ms) is compensated instead of
        being tracked as an error.  After the end: the end thrust, zero angular acceleration.
        """
        t = np.atleast_1d(np.asarray(t, float))
        X = self.state_at(t)
        after = t > self.t[-1]
        od = self.stats.get("_omegadot")
        omd = np.column_stack([np.interp(t, self.t, od[:, j]) for j in range(3)])
        om = X[:, 10:13].copy()
        om[after] = 0.0
        omd[after] = 0.0
        thr = np.interp(t, self.t, self.thrust)
        out = {"R_d": att.quat_to_dcm(X[:, 6:10]), "omega_d": om, "omegadot_d": omd, "thrust": thr,
               "position": X[:, 0:3], "velocity": X[:, 3:6], "pwm": self.control_at(t),
               "quaternion": X[:, 6:10]}
        if rotor_steady:
            U = out["pwm"]
            W = self.wind_at(t)
            thr_c, omd_c = _steady_rotor_channels(self._model, X, U, W)
            thr_c[after] = thr[after]
            omd_c[after] = 0.0
            out["thrust_cmd"], out["omegadot_cmd"] = thr_c, omd_c
        return out

    def wind_at(self, t) -> np.ndarray:
        """Wind NED [m/s] at times ``t`` [s] (n,3), as the optimiser saw it at the nodes."""
        t = np.atleast_1d(np.asarray(t, float))
        if self.wind.ndim == 1:
            return np.tile(self.wind, (t.size, 1))
        return np.column_stack([np.interp(t, self.t, self.wind[:, j]) for j in range(3)])

    def to_log(self, path, overwrite: bool = False, dt: float | None = None):
        """Write the trajectory in the flight-log format (CSV + JSON sidecar).

        ``dt`` [s]: resample on a uniform grid (states linearly interpolated, PWM held); default
        the node times.  Refuses to overwrite an existing file unless ``overwrite``.
        """
        from tailsitter_opt.io.flightlog import write_log
        if dt is None:
            t = self.t
            X = self.x
            U = np.vstack([self.u, self.u[-1:]])
        else:
            if not dt > 0:
                raise ValueError(f"dt must be positive, got {dt}")
            t = np.arange(0.0, self.t[-1] + 0.5 * dt, dt)
            X = self.state_at(t)
            U = self.control_at(t)
        cols = {n: X[:, i] for i, n in enumerate(self.state_names[:17])}
        cols.update({f"pwm_{i + 1}": np.clip(U[:, i], 0.0, 1.0) for i in range(4)})
        if dt is None:
            eul, V, al = self.euler_zxy, self.airspeed, self.alpha
        else:
            eul = np.column_stack([np.interp(t, self.t, np.unwrap(self.euler_zxy[:, j])) for j in range(3)])
            V = np.interp(t, self.t, self.airspeed)
            al = np.interp(t, self.t, self.alpha)
        cols.update({"pitch": eul[:, 0], "roll": eul[:, 1], "yaw": eul[:, 2], "airspeed": V, "alpha": al})
        for i, a in enumerate("ned"):
            cols[f"wind_{a}"] = np.full(t.size, float(self.wind[i])) if self.wind.ndim == 1 else \
                np.interp(t, self.t, self.wind[:, i])
        meta = {"settings": {"source": "tailsitter_opt.transition", **self.summary(),
                             "objective": self.objective, "problem": self.problem}}
        return write_log(path, t, cols, meta, overwrite=overwrite)

    def closed_loop(self, vehicle=None, mode: str = "altitude", dt: float = 0.002, tail_s: float = 1.0,
                    rotor_compensation: str = "steady", **kwargs) -> dict:
        """Fly this trajectory in the closed-loop simulator; see :func:`closed_loop_check`."""
        return closed_loop_check(self, vehicle=vehicle, mode=mode, dt=dt, tail_s=tail_s,
                                 rotor_compensation=rotor_compensation,
                                 **kwargs)


# =============================================================================================
# Transcription
# =============================================================================================
def _objective_weights(objective):
    if isinstance(objective, str):
        key = objective.strip().lower()
        if key not in _OBJ_ALIASES:
            raise ValueError(f"objective: expected one of {OBJECTIVES} or a dict of weights "
                             f"{{'time', 'energy', 'altitude'}}, got {objective!r}")
        return dict(_OBJ_ALIASES[key])
    if isinstance(objective, dict):
        bad = set(objective) - {"time", "energy", "altitude"}
        if bad:
            raise ValueError(f"objective weights: unknown key(s) {sorted(bad)}; use 'time' [1/s], "
                             f"'energy' [1/J], 'altitude' [1/(m^2 s)]")
        w = {k: float(v) for k, v in objective.items()}
        if any(v < 0 or not math.isfinite(v) for v in w.values()) or not any(v > 0 for v in w.values()):
            raise ValueError(f"objective weights must be finite, >= 0 and not all zero, got {objective}")
        return w
    raise ValueError(f"objective: expected a name {OBJECTIVES} or a dict of weights, got {type(objective).__name__}")


def _wind_fn(wind):
    """-> (function (t SX, pos SX) -> w SX (3), description for the report)."""
    if wind is None:
        return (lambda t, pos: ca.DM.zeros(3)), np.zeros(3)
    if callable(wind):
        ts, ps = ca.SX.sym("t"), ca.SX.sym("p", 3)
        try:
            w = ca.vertcat(wind(ts, ps))
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"wind: a wind profile must be a function wind(t [s], position NED [m]) -> 3 NED "
                             f"components [m/s] written with CasADi-compatible operations ({e})") from None
        if w.shape != (3, 1):
            raise ValueError(f"wind: the profile must return 3 components (NED) [m/s], got shape {w.shape}")
        F = ca.Function("wind", [ts, ps], [w])
        return (lambda t, pos: F(t, pos)), F
    w = np.asarray(wind, float).ravel()
    if w.size != 3 or not np.isfinite(w).all():
        raise ValueError(f"wind: expected a constant NED vector of 3 finite values [m/s] or a function, got {wind!r}")
    return (lambda t, pos: ca.DM(w)), w


class _Problem:
    """The transcribed NLP for one grid size.  Variables are scaled: z = physical / scale."""

    def __init__(self, model, x0, xend_spec, N, method, degree, substeps, weights, smoothing,
                 T_bounds, band, pitch_rate_max, alpha_bounds, wind_fn, hessian, ipopt_options,
                 max_iter, tol, verbose, warm=False, u_bounds=(0.0, 1.0),
                 lateral=None, derivatives="structured", jit=False):
        t_build = time.perf_counter()
        self.model, self.N, self.method, self.degree, self.substeps = model, N, method, degree, substeps
        nx, nu = model.nx, model.nu
        na = nx + 2
        self.nx, self.nu, self.na = nx, nu, na
        # --- scales
        sx = np.ones(na)
        sx[0:3] = 10.0
        sx[3:6] = 10.0
        sx[10:13] = 2.0
        sx[13:17] = 600.0
        sx[nx] = 200.0          # energy [J]
        sx[nx + 1] = 1.0        # int dh^2 [m^2 s]
        self.sx = sx
        self.sT = 2.0
        # --- augmented dynamics in normalised time s in [0, 1]
        xs, us, Ts, ss = ca.SX.sym("x", na), ca.SX.sym("u", nu), ca.SX.sym("T"), ca.SX.sym("s")
        pds = ca.SX.sym("pd0")
        X = xs[:nx]
        tt = Ts * ss
        w = wind_fn(tt, X[0:3])
        p = ca.DM(model.p0) if model.np else ca.DM.zeros(0)
        xdot = model.f(X, us, w, p)
        outs = model.outputs(X, us, w, p)
        on = model.output_names
        power = outs[on.index("power")]
        fa = ca.vertcat(xdot, power, (X[2] - pds) ** 2)
        self.f_aug = ca.Function("f_aug", [xs, us, Ts, ss, pds], [Ts * fa])  # d/ds
        # --- per-interval functions on scaled variables
        Sx = ca.DM(sx)
        h = 1.0 / N
        zk, uk, zT, sk = ca.SX.sym("zk", na), ca.SX.sym("uk", nu), ca.SX.sym("zT"), ca.SX.sym("sk")
        pk = ca.SX.sym("pd0")
        xk = zk * Sx
        T = zT * self.sT
        if method == "collocation":
            tau = [0.0] + ca.collocation_points(degree, "legendre")
            C = np.zeros((degree + 1, degree + 1))
            D = np.zeros(degree + 1)
            for j in range(degree + 1):
                coeff = np.poly1d([1.0])
                for r in range(degree + 1):
                    if r != j:
                        coeff *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
                D[j] = coeff(1.0)
                dp = np.polyder(coeff)
                for r in range(degree + 1):
                    C[j, r] = dp(tau[r])
            self.tau = np.array(tau)
            zc = ca.SX.sym("zc", na, degree)
            xc = [xk] + [zc[:, j] * Sx for j in range(degree)]
            defects = []
            for j in range(1, degree + 1):
                xp = sum((C[r, j] * xc[r] for r in range(degree + 1)), ca.SX.zeros(na))
                fj = self.f_aug(xc[j], uk, T, sk + h * tau[j], pk)
                defects.append((h * fj - xp) / Sx)
            xend = sum((D[r] * xc[r] for r in range(degree + 1)), ca.SX.zeros(na))
            F = ca.Function("interval", [zk, ca.reshape(zc, -1, 1), uk, zT, sk, pk],
                            [ca.vertcat(*defects), xend / Sx])
        elif method == "shooting":
            M = substeps
            hh = h / M
            xi = xk
            for i in range(M):
                si = sk + i * hh
                k1 = self.f_aug(xi, uk, T, si, pk)
                k2 = self.f_aug(xi + hh / 2 * k1, uk, T, si + hh / 2, pk)
                k3 = self.f_aug(xi + hh / 2 * k2, uk, T, si + hh / 2, pk)
                k4 = self.f_aug(xi + hh * k3, uk, T, si + hh, pk)
                xi = xi + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            F = ca.Function("interval", [zk, ca.SX.sym("zc", 0), uk, zT, sk, pk], [ca.SX.zeros(0), xi / Sx])
        else:
            raise ValueError(f"method must be 'collocation' or 'shooting', got {method!r}")
        self.F = F
        # path constraint: alpha cone at the nodes
        self.alpha_bounds = alpha_bounds
        if alpha_bounds is not None:
            ua = outs[on.index("air_velocity_body")]
            lo, hi = alpha_bounds
            cone = ca.vertcat(ua[2] * math.cos(hi) - ua[0] * math.sin(hi),
                              ua[2] * math.cos(lo) - ua[0] * math.sin(lo)) / 10.0
            self.cone = ca.Function("cone", [xs, us, Ts, ss], [cone])
        # --- NLP, structured: per-interval SX functions (constraints, their Jacobian and the
        # Hessian of their Lagrangian term) mapped over the grid and scattered into the global
        # sparse matrices.  Nothing of the size of the whole NLP is ever built in SX, so the
        # build takes about a second; the exact Hessian is still exact.
        nc = na * degree if method == "collocation" else 0
        self.nc = nc
        self.nP = nx + 14       # start state, end v (3), q (4), omega (3), sigma (4)
        nz = 1 + na * (N + 1) + nc * N + nu * N
        self.nz = nz
        oX, oC, oU = 1, 1 + na * (N + 1), 1 + na * (N + 1) + nc * N
        # local variables of interval k: w = [zT, zx_k, zc_k, u_k, zx_k+1]
        IDX = np.array([np.concatenate([[0], oX + na * k + np.arange(na), oC + nc * k + np.arange(nc),
                                        oU + nu * k + np.arange(nu), oX + na * (k + 1) + np.arange(na)])
                        for k in range(N)], dtype=np.int64).T           # (nw, N)
        nw = IDX.shape[0]
        ws, s_s, pd_s = ca.SX.sym("w", nw), ca.SX.sym("s"), ca.SX.sym("pd0")
        zT_l, zx_l = ws[0], ws[1:1 + na]
        zc_l = ws[1 + na:1 + na + nc]
        u_l = ws[1 + na + nc:1 + na + nc + nu]
        zn_l = ws[1 + na + nc + nu:]
        dfc_l, xe_l = F(zx_l, zc_l, u_l, zT_l, s_s, pd_s)
        gk = [zn_l - xe_l, dfc_l]
        lbk = [np.zeros(na), np.zeros(nc)]
        ubk = [np.zeros(na), np.zeros(nc)]
        if alpha_bounds is not None:       # the alpha cone at node k (control of interval k)
            gk.append(self.cone(zx_l * Sx, u_l, zT_l * self.sT, s_s))
            lbk.append(np.array([-np.inf, 0.0]))
            ubk.append(np.array([0.0, np.inf]))
        gk = ca.vertcat(*gk)
        mg = gk.numel()
        lam_s = ca.SX.sym("lam", mg)
        Gf = ca.Function("G_k", [ws, s_s, pd_s], [gk])
        Jf = ca.Function("J_k", [ws, s_s, pd_s], [ca.jacobian(gk, ws)])
        Hf = ca.Function("H_k", [ws, s_s, pd_s, lam_s], [ca.hessian(ca.dot(lam_s, gk), ws)[0]])
        if jit:     # gcc -O1, cached on disk (cold: ~100 s for the shooting H_k + J_k at N >= 40)
            from tailsitter_opt._jit import compile_function
            Jf = compile_function(Jf, flags=("-O1",))
            Hf = compile_function(Hf, flags=("-O1",))
        # global, small part in SX over the whole z: objective, end conditions, last-node cone
        zs, Ps = ca.SX.sym("z", nz), ca.SX.sym("P", self.nP)
        zxN = zs[oX + na * N:oX + na * (N + 1)]
        xN = zxN[:nx] * ca.DM(sx[:nx])
        o = nx
        qe = Ps[o + 3:o + 7]
        qconj = ca.vertcat(qe[0], -qe[1], -qe[2], -qe[3])
        qerr = att.quat_multiply(qconj, xN[6:10])
        ge = [xN[3:6] - Ps[o:o + 3], qerr[1:4] * 10.0, xN[10:13] - Ps[o + 7:o + 10],
              (xN[13:17] - Ps[o + 10:o + 14]) / 100.0]
        lbe, ube = [np.zeros(13)], [np.zeros(13)]
        self.n_end = 13
        if alpha_bounds is not None:
            ge.append(self.cone(zxN * Sx, zs[oU + nu * (N - 1):oU + nu * N], zs[0] * self.sT, 1.0))
            lbe.append(np.array([-np.inf, 0.0]))
            ube.append(np.array([0.0, np.inf]))
        ge = ca.vertcat(*ge)
        EN = zxN[nx] * sx[nx]
        HN = zxN[nx + 1] * sx[nx + 1]
        Jobj = weights.get("time", 0.0) * zs[0] * self.sT + weights.get("energy", 0.0) * EN \
            + weights.get("altitude", 0.0) * HN
        ZUs = ca.reshape(zs[oU:oU + nu * N], nu, N)
        Jsm = smoothing * ca.sumsqr(ZUs[:, 1:] - ZUs[:, :-1])
        self._J_fun = ca.Function("Jparts", [zs], [Jobj, Jsm])
        lf_s, le_s = ca.SX.sym("lam_f"), ca.SX.sym("lam_e", ge.numel())
        Eg = ca.Function("E", [zs, Ps], [ge])
        Ej = ca.Function("E_jac", [zs, Ps], [ca.jacobian(ge, zs)])
        Lg = lf_s * (Jobj + Jsm) + ca.dot(le_s, ge)
        Eh = ca.Function("E_hess", [zs, Ps, lf_s, le_s], [ca.triu(ca.hessian(Lg, zs)[0])])
        fF = ca.Function("f", [zs], [Jobj + Jsm])
        gfF = ca.Function("grad_f", [zs], [Jobj + Jsm, ca.gradient(Jobj + Jsm, zs)])
        ng = mg * N + ge.numel()
        self.lbg = np.concatenate([np.tile(np.concatenate(lbk), N)] + lbe)
        self.ubg = np.concatenate([np.tile(np.concatenate(ubk), N)] + ube)
        # --- MX assembly
        z, P = ca.MX.sym("z", nz), ca.MX.sym("P", self.nP)
        lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        W = ca.reshape(z[IDX.ravel("F").tolist()], nw, N)
        svec = ca.DM(np.arange(N) / N).T
        PD = ca.repmat(P[2], 1, N)
        g_all = ca.vertcat(ca.vec(Gf.map(N, "serial")(W, svec, PD)), Eg(z, P))

        def scatter(nrow, blocks):
            """blocks: (values MX dense column, rows, cols) -> sparse MX summing duplicates."""
            rows = np.concatenate([b[1] for b in blocks]).astype(np.int64)
            cols = np.concatenate([b[2] for b in blocks]).astype(np.int64)
            sp, mp = ca.Sparsity.triplet(nrow, nz, rows.tolist(), cols.tolist(), True)
            keep = [b[3] for b in blocks]
            vals = ca.vertcat(*[b[0] for b in blocks])
            sel = np.concatenate(keep)
            A = ca.DM(ca.Sparsity.triplet(sp.nnz(), vals.numel(), list(map(int, mp)), sel.tolist()),
                      1.0)
            return ca.MX(sp, ca.mtimes(A, vals))

        # Jacobian
        spJ = Jf.sparsity_out(0)
        rJ, cJ = (np.asarray(a) for a in spJ.get_triplet())
        Jm = Jf.map(N, "serial")(W, svec, PD)
        kk = np.repeat(np.arange(N), rJ.size)
        nnzJ = rJ.size
        blk_J = (Jm.nz[:], np.tile(rJ, N) + mg * kk, IDX[np.tile(cJ, N), kk], np.arange(nnzJ * N))
        spE = Ej.sparsity_out(0)
        rE, cE = (np.asarray(a) for a in spE.get_triplet())
        blk_E = (Ej(z, P).nz[:], rE + mg * N, cE, nnzJ * N + np.arange(rE.size))
        jac = scatter(ng, [blk_J, blk_E])
        # Hessian of the Lagrangian (upper triangle)
        spH = Hf.sparsity_out(0)
        rH, cH = (np.asarray(a) for a in spH.get_triplet())
        LAM = ca.reshape(lg[:mg * N], mg, N)
        Hm = Hf.map(N, "serial")(W, svec, PD, LAM)
        kk = np.repeat(np.arange(N), rH.size)
        gr, gc = IDX[np.tile(rH, N), kk], IDX[np.tile(cH, N), kk]
        up = np.flatnonzero(gr <= gc)
        blk_H = (Hm.nz[:], gr[up], gc[up], up)
        spEh = Eh.sparsity_out(0)
        rEh, cEh = (np.asarray(a) for a in spEh.get_triplet())
        blk_Eh = (Eh(z, P, lf, lg[mg * N:]).nz[:], rEh, cEh, rH.size * N + np.arange(rEh.size))
        hess = scatter(nz, [blk_H, blk_Eh])
        self.n_dyn = (na + nc) * N
        self._bound_args = (T_bounds, band, pitch_rate_max, lateral, u_bounds)
        self.set_points(x0, xend_spec)
        nlp = {"x": z, "p": P, "f": fF(z), "g": g_all}
        fun_opts = {}
        jac_fun = ca.Function("nlp_jac_g", [z, P], [g_all, jac], ["x", "p"], ["g", "jac_g_x"], fun_opts)
        gf_fun = ca.Function("nlp_grad_f", [z, P], list(gfF(z)), ["x", "p"], ["f", "grad_f_x"], fun_opts)
        opts = {"print_time": False, "record_time": True, "ipopt.print_level": 5 if verbose else 0,
                "ipopt.sb": "yes", "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol),
                "ipopt.linear_solver": "mumps", "ipopt.mu_strategy": "adaptive",
                # MUMPS' own scaling/permutation hurts here (the NLP is scaled already): measured
                # 10 vs 450 iterations on the same problem
                "ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0,
                "jac_g": jac_fun, "grad_f": gf_fun}
        if warm:
            opts.update(_WARM)
        if hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        elif hessian == "exact":
            opts["hess_lag"] = ca.Function("nlp_hess_l", [z, P, lf, lg], [hess],
                                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"], fun_opts)
        else:
            raise ValueError(f"hessian must be 'exact' or 'limited-memory', got {hessian!r}")
        if derivatives == "expand":     # the flat alternative (benchmark baseline): whole NLP in SX
            for k in ("jac_g", "grad_f", "hess_lag"):
                opts.pop(k, None)
            opts["expand"] = True
        elif derivatives != "structured":
            raise ValueError(f"derivatives must be 'structured' or 'expand', got {derivatives!r}")
        for k, v in (ipopt_options or {}).items():
            opts[k if k.startswith("ipopt.") or k in ("print_time",) else f"ipopt.{k}"] = v
        self.solver = ca.nlpsol("transition", "ipopt", nlp, opts)
        self.build_s = time.perf_counter() - t_build

    def set_points(self, x0, xend_spec):
        """Start state and end condition (NLP parameters and bounds; no rebuild)."""
        T_bounds, band, pitch_rate_max, lateral, u_bounds = self._bound_args
        N, na, nu, sx, nc, degree = self.N, self.na, self.nu, self.sx, self.nc, self.degree
        pd0 = float(x0[2])
        self.pd0 = pd0
        self.pval = np.concatenate([x0, xend_spec["v"], xend_spec["q"], xend_spec["omega"], xend_spec["sigma"]])
        lbx_X = np.full((na, N + 1), -np.inf)
        ubx_X = np.full((na, N + 1), np.inf)
        hlo, hhi = band
        # height h = -p_d; h - h0 in [-hlo, hhi]  <=>  p_d in [pd0 - hhi, pd0 + hlo]
        lbx_X[2, :] = (pd0 - hhi) / sx[2]
        ubx_X[2, :] = (pd0 + hlo) / sx[2]
        lbx_X[13:17, :] = 0.0
        if pitch_rate_max is not None:
            lbx_X[11, :] = -pitch_rate_max / sx[11]
            ubx_X[11, :] = pitch_rate_max / sx[11]
        if lateral is not None:
            for j in (7, 9):
                lbx_X[j, :] = -lateral / sx[j]
                ubx_X[j, :] = lateral / sx[j]
        z0 = np.concatenate([x0, [0.0, 0.0]]) / sx
        lbx_X[:, 0] = z0
        ubx_X[:, 0] = z0
        lbx_C = np.tile(lbx_X[:, 1:2], (degree, N)) if nc else np.zeros((0, N))
        ubx_C = np.tile(ubx_X[:, 1:2], (degree, N)) if nc else np.zeros((0, N))
        self.lbx = np.concatenate([[T_bounds[0] / self.sT], lbx_X.ravel("F"), lbx_C.ravel("F"),
                                   np.full(nu * N, u_bounds[0])])
        self.ubx = np.concatenate([[T_bounds[1] / self.sT], ubx_X.ravel("F"), ubx_C.ravel("F"),
                                   np.full(nu * N, u_bounds[1])])

    # pack / unpack -----------------------------------------------------------
    def pack(self, T, X, C, U):
        """Physical T [s], X (N+1, na), C (N, degree, na) or None, U (N, nu) -> scaled z."""
        N = self.N
        zX = (X / self.sx).T.ravel("F")
        if self.nc:
            zC = (C / self.sx).reshape(N, -1).T.ravel("F")
        else:
            zC = np.zeros(0)
        return np.concatenate([[T / self.sT], zX, zC, U.T.ravel("F")])

    def unpack(self, z):
        N, na, nu = self.N, self.na, self.nu
        z = np.asarray(z, float).ravel()
        T = z[0] * self.sT
        i = 1
        X = z[i:i + na * (N + 1)].reshape(N + 1, na) * self.sx
        i += na * (N + 1)
        C = None
        if self.nc:
            C = z[i:i + self.nc * N].reshape(N, self.degree, na) * self.sx
            i += self.nc * N
        U = z[i:i + nu * N].reshape(N, nu)
        return T, X, C, U

    def solve(self, z0):
        t0 = time.perf_counter()
        r = self.solver(x0=np.clip(z0, self.lbx, self.ubx), p=self.pval, lbx=self.lbx, ubx=self.ubx,
                        lbg=self.lbg, ubg=self.ubg)
        wall = time.perf_counter() - t0
        st = self.solver.stats()
        z = np.asarray(r["x"]).ravel()
        gv = np.asarray(r["g"]).ravel()
        viol_g = np.maximum(0, np.maximum(self.lbg - gv, gv - self.ubg))
        viol_x = np.maximum(0, np.maximum(self.lbx - z, z - self.ubx))
        viol = float(max(viol_g.max(initial=0.0), viol_x.max(initial=0.0)))
        return z, {"status": st.get("return_status", "unknown"), "success": bool(st.get("success", False)),
                   "iterations": int(st.get("iter_count", -1)),
                   "solve_s": float(st.get("t_wall_total", wall)), "wall_s": wall,
                   "constraint_violation": viol, "objective": float(r["f"]), "N": self.N}


_PROBLEM_CACHE: dict = {}


def _get_problem(model, x0, xend_spec, N, method, degree, substeps, **kw):
    """A built _Problem for these settings (cached: start/end points are NLP parameters)."""
    wind_key = kw.pop("wind_key")
    key = (id(model), N, method, degree, substeps, wind_key,
           repr(sorted((k, repr(v)) for k, v in kw.items() if k != "wind_fn")))
    hit = _PROBLEM_CACHE.get(key)
    if hit is not None and hit[0] is model:
        prob = hit[1]
        prob.set_points(x0, xend_spec)
        prob.build_s = 0.0
        return prob
    prob = _Problem(model, x0, xend_spec, N, method, degree, substeps, **kw)
    if len(_PROBLEM_CACHE) >= 12:
        _PROBLEM_CACHE.pop(next(iter(_PROBLEM_CACHE)))
    _PROBLEM_CACHE[key] = (model, prob)
    return prob


def _interp_guess(prob, T, X, C, U, N_new, degree_new, method_new):
    """Interpolate a solution (nodes X, optional collocation C) onto a new uniform grid."""
    N = U.shape[0]
    s_old = np.linspace(0, 1, N + 1)
    if C is not None:
        tau = prob.tau[1:]
        s_pts = np.concatenate([s_old[:-1, None] + tau[None, :] / N, s_old[:-1, None]], axis=1).ravel()
        pts = np.concatenate([C, X[:-1, None, :]], axis=1).reshape(-1, X.shape[1])
        order = np.argsort(s_pts)
        s_all = np.concatenate([s_pts[order], [1.0]])
        x_all = np.vstack([pts[order], X[-1:]])
    else:
        s_all, x_all = s_old, X

    def at(s):
        return np.column_stack([np.interp(s, s_all, x_all[:, j]) for j in range(x_all.shape[1])])

    s_new = np.linspace(0, 1, N_new + 1)
    Xn = at(s_new)
    Cn = None
    if method_new == "collocation":
        tau_new = np.array(ca.collocation_points(degree_new, "legendre"))
        Cn = at((s_new[:-1, None] + tau_new[None, :] / N_new).ravel()).reshape(N_new, degree_new, -1)
    k = np.clip(np.floor((s_new[:-1] + 0.5 / N_new) * N).astype(int), 0, N - 1)
    Un = U[k]
    return T, Xn, Cn, Un


def _quasi_steady_guess(model, vehicle, p_start, p_end, x0, T0, N, method, degree):
    """Guess from the trim curve: a smooth pitch schedule with the trim state at each pitch."""
    th0, th1 = p_start.pitch, p_end.pitch
    lo, hi = sorted((math.degrees(th0), math.degrees(th1)))
    lo, hi = max(lo, 1.0), min(hi, 90.0)
    if hi - lo > 0.5:
        th_tab, V_tab, u_tab, s_tab = _trim_table(vehicle, model, lo, hi, n=7)
    else:
        th_tab = np.array([th0, th0 + 1e-6])
        V_tab = np.array([p_start.airspeed] * 2)
        u_tab = np.vstack([p_start.u if p_start.u is not None else np.full(4, 0.5)] * 2)
        s_tab = np.vstack([p_start.x[13:17]] * 2)
    n_fine = 40 * N + 1
    s = np.linspace(0, 1, n_fine)
    blend = 0.5 - 0.5 * np.cos(np.pi * s)
    th = th0 + (th1 - th0) * blend
    thdot = (th1 - th0) * 0.5 * np.pi * np.sin(np.pi * s) / T0
    V = np.interp(th, th_tab, V_tab)
    # end points exactly: the start/end airspeeds
    V = V + (1 - blend) * (p_start.airspeed - np.interp(th0, th_tab, V_tab)) + \
        blend * (p_end.airspeed - np.interp(th1, th_tab, V_tab))
    sig = np.column_stack([np.interp(th, th_tab, s_tab[:, i]) for i in range(4)])
    sig = sig + np.outer(1 - blend, p_start.x[13:17] - sig[0]) + np.outer(blend, p_end.x[13:17] - sig[-1])
    U = np.column_stack([np.interp(th, th_tab, u_tab[:, i]) for i in range(4)])
    t = s * T0
    pn = x0[0] + np.concatenate([[0.0], np.cumsum(0.5 * (V[1:] + V[:-1]) * np.diff(t))])
    Xf = np.zeros((n_fine, model.nx + 2))
    Xf[:, 0] = pn
    Xf[:, 1] = x0[1]
    Xf[:, 2] = x0[2]
    Xf[:, 3] = V
    q = att.zxy_to_quat(th, np.zeros_like(th), np.zeros_like(th))
    Xf[:, 6:10] = q
    Xf[:, 11] = thdot
    Xf[:, 13:17] = sig
    Xf[:, model.nx] = 0.0
    Xf[:, model.nx + 1] = 0.0
    Xf[0, :model.nx] = x0
    idx = np.arange(0, n_fine, 40)
    X = Xf[idx]
    C = None
    if method == "collocation":
        tau = np.array(ca.collocation_points(degree, "legendre"))
        sc = (np.arange(N)[:, None] + tau[None, :]) / N
        C = np.stack([np.column_stack([np.interp(sc.ravel(), s, Xf[:, j]) for j in range(Xf.shape[1])])
                      .reshape(N, degree, -1)], 0)[0]
    Uk = np.clip(U[idx[:-1] + 20], 0.0, 1.0)
    return T0, X, C, Uk


def _fine_defects(model, T, X, U, wind_fn, M=20):
    """Max |x_{k+1} - RK4_fine(x_k, u_k)| per state over all intervals (physical units)."""
    N = U.shape[0]
    xs, us, ts, hs = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("t"), ca.SX.sym("h")
    p = ca.DM(model.p0) if model.np else ca.DM.zeros(0)

    def f(x, t):
        return model.f(x, us, wind_fn(t, x[0:3]), p)

    xi = xs
    for i in range(M):
        ti = ts + i * hs
        k1 = f(xi, ti)
        k2 = f(xi + hs / 2 * k1, ti + hs / 2)
        k3 = f(xi + hs / 2 * k2, ti + hs / 2)
        k4 = f(xi + hs * k3, ti + hs)
        xi = xi + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    F = ca.Function("fine", [xs, us, ts, hs], [xi]).map(N)
    dt = T / N
    Xe = np.asarray(F(X[:-1, :model.nx].T, U.T, np.arange(N) * dt, np.full(N, dt / M))).T
    return np.abs(Xe - X[1:, :model.nx])


_STEADY_CACHE: dict = {}


def _steady_rotor_channels(model, X, U, W):
    """Total thrust [N] and angular acceleration [rad/s^2] at the steady rotor speeds of the PWM.

    For each sample, the rotor speeds solve ``sigma_dot = 0`` (rows 13:17 of ``model.f``) at the
    sample's state, PWM and wind (Newton, started at the sample's rotor speeds), clipped at 0;
    then ``thrust`` (model output) and ``omega_dot`` (``model.f``) are evaluated there.
    """
    hit = _STEADY_CACHE.get(id(model))
    if hit is None or hit[0] is not model:
        xs, us, ws, sg = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("w", 3), ca.SX.sym("s", 4)
        p = ca.DM(model.p0) if model.np else ca.DM.zeros(0)
        res = model.f(ca.vertcat(xs[:13], sg, xs[17:]), us, ws, p)[13:17]
        rf = ca.rootfinder("steady_rotors", "newton", {"x": sg, "p": ca.vertcat(xs, us, ws), "g": res},
                           {"abstol": 1e-9, "error_on_fail": False})
        hit = (model, rf)
        _STEADY_CACHE[id(model)] = hit
    rf = hit[1]
    n = X.shape[0]
    P = np.tile(np.asarray(model.p0, float).reshape(-1, 1), (1, n))
    S = np.asarray(rf.map(n)(X[:, 13:17].T, np.vstack([X.T, U.T, W.T]))).T
    Xs = X.copy()
    Xs[:, 13:17] = np.maximum(S, 0.0)
    outs = model.outputs.map(n)(Xs.T, U.T, W.T, P)
    thr = np.maximum(np.asarray(outs[model.output_names.index("thrust")]), 0.0).sum(axis=0).ravel()
    omd = np.asarray(model.f.map(n)(Xs.T, U.T, W.T, P))[10:13].T
    return thr, omd


# =============================================================================================
# Public entry point
# =============================================================================================
def optimize_transition(vehicle, start="hover", end=12.0, objective="min-time", *, method="collocation",
                        N=100, degree=2, substeps=None, duration=None, altitude_band=(1.0, 1.0),
                        pitch_rate_max_deg=None, alpha_bounds_deg=None, wind=None, smoothing=1e-3,
                        pwm_bounds=(0.0, 1.0), max_roll_yaw_deg=5.0, start_altitude=10.0, refine=True, N_coarse=None, initial_guess=None,
                        hessian="exact", max_iter=1000, tol=1e-6, ipopt_options=None, effects=(),
                        model=None, on_failure="raise", defect_tol=1e-2,
                        verbose=False, jit=False) -> Trajectory:
    """Optimise a transition between two trim points (or states) on the full model.

    Parameters
    ----------
    vehicle : Vehicle
        The aircraft (:func:`tailsitter_opt.load_vehicle`).
    start, end : "hover", float, TrimPoint or array (nx,)
        End points: ``"hover"`` (the hover trim, pitch 90 deg), a level-flight pitch [deg] in
        (0, 90] (trimmed with :func:`tso.trim`), a :class:`TrimPoint`, or a full state vector.
        The start position is ``(0, 0, -start_altitude)`` for trim points (a state keeps its own);
        the end position is free (its height within ``altitude_band``).
    objective : {"min-time", "min-energy", "min-altitude"} or dict
        See the module docstring; a dict ``{"time": w_T [1/s], "energy": w_E [1/J],
        "altitude": w_H [1/(m^2 s)]}`` is the weighted mix.
    method : {"collocation", "shooting"}
        Direct collocation (Legendre, ``degree``) or multiple shooting (``substeps`` RK4 steps per
        interval).
    N : int
        Number of control intervals (PWM constant on each).
    degree : int
        Collocation polynomial degree (Legendre points), default 2.
    substeps : int or None
        RK4 steps per shooting interval; None: 1 for ``N >= 40``, else 2.  (The independent
        fine-integration check below guards the accuracy either way.)
    duration : None, float or (float, float)
        Duration [s]: free in (0.2, 30) s (None), fixed (float) or bounded (tuple).
    altitude_band : float or (float, float)
        Allowed height loss and gain from the start height [m] (a float: symmetric).
    pitch_rate_max_deg : float, optional
        Bound on the body pitch rate ``|omega_y|`` [deg/s].
    alpha_bounds_deg : (float, float), optional
        Bounds on the angle of attack [deg] (span < 180 deg), applied at the nodes.
    wind : None, array (3,) or callable
        Constant wind NED [m/s] or ``wind(t [s], position NED [m]) -> 3 components`` written with
        CasADi-compatible operations (e.g. ``casadi.if_else``, ``casadi.interpolant``).
    smoothing : float
        Weight of the PWM-increment penalty (>= 0).
    max_roll_yaw_deg : float or None
        Keep the flight near the vertical plane: ``|q_x|, |q_z| <= sin(max/2)`` at every node and
        collocation point (about the roll and yaw angles, [deg]).  Without it the lateral motion
        is left free, and minimum-time solutions wander in roll and yaw (measured: 33 deg) with no
        gain the tracking controller could reproduce.  None disables it.
    pwm_bounds : (float, float)
        PWM range allowed to the optimiser, within [0, 1] (a ceiling below 1 leaves the tracking
        controller headroom).
    start_altitude : float
        Start height [m] for trim-point starts.
    refine : bool
        Solve a coarse grid first (``N_coarse``, default ``min(12, N // 2)``, at least 4) and warm-start
        (measured at N = 100: 12 coarse intervals give the lowest total IPOPT time, 1.4 s vs 1.6 s
        with 25 and 2.7 s without the coarse stage).  The coarse stage is collocated whatever
        ``method`` is (for shooting at N = 100 that cut IPOPT from 4.3 s to 3.1 s).
    initial_guess : Trajectory, optional
        Warm start from a previous result (interpolated to this grid); skips the coarse stage.
    hessian : {"exact", "limited-memory"}
    max_iter, tol : IPOPT iteration limit and tolerance.
    ipopt_options : dict, optional
        Extra IPOPT options (e.g. ``{"print_level": 5}``).
    effects, model : the physics (a :class:`Model` to reuse; else built from ``vehicle`` and ``effects``).
    on_failure : {"raise", "return"}
    defect_tol : float
        Tolerance of the independent dynamics check: the largest difference between a node and the
        fine RK4 integration (20 steps) of ``model.f`` from the previous node over one interval,
        relative to reference magnitudes 1 m (position), 1 m/s (velocity), 0.1 (quaternion),
        1 rad/s (rates) and 100 rad/s (rotor speeds).  The default 1e-2 is 1 % of those per interval.
    verbose : bool
        Print the IPOPT log.
    jit : bool
        Compile the per-interval constraint Jacobian and Lagrangian Hessian with gcc (-O1, cached
        on disk by the hash of the generated code, see :func:`tailsitter_opt._jit.compile_function`).
        Applies to the final grid only (the coarse stage stays interpreted).  Off by default: a
        cold compile takes ~100 s for shooting and ~13 s for collocation (N = 100, measured) per
        vehicle and grid settings, for ~2x faster Hessian and ~4x faster Jacobian evaluations
        (IPOPT at N = 100: shooting 3.1 -> 1.4 s, collocation 1.3 -> 1.0 s).

    Returns
    -------
    Trajectory

    Raises
    ------
    TransitionError
        IPOPT did not converge or the solution failed the independent constraint check.
    ValueError
        Bad input (names the argument).
    """
    from tailsitter_opt.model.dynamics import Model
    if method not in ("collocation", "shooting"):
        raise ValueError(f"method must be 'collocation' or 'shooting', got {method!r}")
    if on_failure not in ("raise", "return"):
        raise ValueError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
    N = int(N)
    if N < 4:
        raise ValueError(f"N (number of intervals) must be >= 4, got {N}")
    if not 1 <= int(degree) <= 9:
        raise ValueError(f"degree must be in 1..9, got {degree}")
    if substeps is not None and int(substeps) < 1:
        raise ValueError(f"substeps must be >= 1 or None, got {substeps}")

    def steps(n):   # RK4 steps per shooting interval
        return int(substeps) if substeps is not None else (1 if n >= 40 else 2)
    if smoothing < 0:
        raise ValueError(f"smoothing must be >= 0, got {smoothing}")
    weights = _objective_weights(objective)
    ulo, uhi = (float(b) for b in pwm_bounds)
    if not 0.0 <= ulo < uhi <= 1.0:
        raise ValueError(f"pwm_bounds: need 0 <= low < high <= 1, got {pwm_bounds}")
    if np.isscalar(altitude_band):
        band = (float(altitude_band), float(altitude_band))
    else:
        band = tuple(float(b) for b in altitude_band)
        if len(band) != 2:
            raise ValueError(f"altitude_band: expected a number or (loss, gain) [m], got {altitude_band!r}")
    if min(band) < 0 or not all(math.isfinite(b) for b in band):
        raise ValueError(f"altitude_band: allowed loss and gain must be finite and >= 0 m, got {band}")
    if duration is None:
        T_bounds = (0.2, 30.0)
    elif np.isscalar(duration):
        if not float(duration) > 0:
            raise ValueError(f"duration must be positive [s], got {duration}")
        T_bounds = (float(duration), float(duration))
    else:
        T_bounds = tuple(float(d) for d in duration)
        if len(T_bounds) != 2 or not 0 < T_bounds[0] <= T_bounds[1]:
            raise ValueError(f"duration: expected (min, max) with 0 < min <= max [s], got {duration!r}")
    prm = None
    if pitch_rate_max_deg is not None:
        if not pitch_rate_max_deg > 0:
            raise ValueError(f"pitch_rate_max_deg must be positive, got {pitch_rate_max_deg}")
        prm = math.radians(pitch_rate_max_deg)
    ab = None
    if alpha_bounds_deg is not None:
        lo, hi = (float(a) for a in alpha_bounds_deg)
        if not (hi > lo and hi - lo < 180.0 and -180 <= lo and hi <= 180):
            raise ValueError(f"alpha_bounds_deg: need lo < hi, hi - lo < 180 deg within -180..180, got {alpha_bounds_deg}")
        ab = (math.radians(lo), math.radians(hi))
    wind_fn, wind_desc = _wind_fn(wind)
    if model is None:
        model = Model(vehicle, effects=effects)
    elif model.vehicle is not vehicle and vehicle is not None:
        vehicle = model.vehicle if vehicle is None else vehicle
    if model.nx != 17:
        raise ValueError(f"optimize_transition supports the 17-state model (quasi-static electrical, effects "
                         f"without states); this model has {model.nx} states")

    p_start = _resolve_point(start, model, vehicle, "start")
    p_end = _resolve_point(end, model, vehicle, "end")
    x0 = p_start.x.copy()
    if p_start.u is not None:
        x0[0:3] = (0.0, 0.0, -float(start_altitude))
    for nm, pt in (("start", p_start), ("end", p_end)):
        if pt.hover and pt.u is None and np.linalg.norm(pt.x[3:6]) > 0.05:
            raise ValueError(f"{nm}: inconsistent state")
    xend_spec = {"v": p_end.x[3:6], "q": p_end.x[6:10], "omega": p_end.x[10:13], "sigma": p_end.x[13:17]}
    if p_end.u is not None and not p_end.hover:
        # level flight along the start heading (north): velocity (V, 0, 0) as in the trim state
        pass

    if max_roll_yaw_deg is not None and not 0 < max_roll_yaw_deg <= 180:
        raise ValueError(f"max_roll_yaw_deg must be in (0, 180] deg or None, got {max_roll_yaw_deg}")
    lat = None if max_roll_yaw_deg is None else math.sin(math.radians(max_roll_yaw_deg) / 2)
    common = dict(u_bounds=(ulo, uhi), lateral=lat, weights=weights, smoothing=float(smoothing), T_bounds=T_bounds, band=band,
                  pitch_rate_max=prm, alpha_bounds=ab, wind_fn=wind_fn, hessian=hessian,
                  wind_key=("const", tuple(np.asarray(wind_desc).ravel())) if isinstance(wind_desc, np.ndarray)
                  else ("fn", id(wind)),
                  ipopt_options=ipopt_options, max_iter=max_iter, tol=tol, verbose=verbose)

    # ---- initial guess
    dV = abs(p_end.airspeed - p_start.airspeed)
    T0 = float(np.clip(max(1.5, dV / (0.45 * _G)), *T_bounds))
    stages = []
    t_all = time.perf_counter()
    if initial_guess is not None:
        g = initial_guess
        Xg = np.column_stack([g.x, g.stats["_quad"]])
        T, X, C, U = _interp_guess(None, g.duration_s, Xg, None, g.u, N, degree, method)
        X[0, :model.nx] = x0
        guess = (T, X, C, U)
    else:
        Nc = int(N_coarse) if N_coarse else max(4, min(12, N // 2))
        if refine and Nc < N:
            # the coarse stage is always collocated: it only makes the warm start, and the shooting
            # Hessian (2 RK4 steps per coarse interval) is 4x dearer (measured at N = 100, shooting:
            # IPOPT 4.3 s with a shooting coarse stage, 3.1 s with a collocated one, same solution)
            mc = "collocation"
            guess_c = _quasi_steady_guess(model, vehicle, p_start, p_end, x0, T0, Nc, mc, degree)
            pc = _get_problem(model, x0, xend_spec, Nc, mc, degree, steps(Nc), **common)
            zc, stc = pc.solve(pc.pack(*guess_c))
            stc["build_s"] = pc.build_s
            stages.append(stc)
            T, X, C, U = pc.unpack(zc)
            if stc["success"]:
                guess = _interp_guess(pc, T, X, C, U, N, degree, method)
            else:
                guess = _quasi_steady_guess(model, vehicle, p_start, p_end, x0, T0, N, method, degree)
        else:
            guess = _quasi_steady_guess(model, vehicle, p_start, p_end, x0, T0, N, method, degree)
    prob = _get_problem(model, x0, xend_spec, N, method, degree, steps(N),
                        warm=len(stages) > 0 or initial_guess is not None, jit=bool(jit), **common)
    z, st = prob.solve(prob.pack(*guess))
    st["build_s"] = prob.build_s
    stages.append(st)
    total_s = time.perf_counter() - t_all
    T, X, C, U = prob.unpack(z)

    # ---- post-processing
    traj = _make_trajectory(model, prob, T, X, C, U, weights, method, st, stages, wind_desc, wind_fn, band,
                            dict(start=p_start.label, end=p_end.label, start_pitch_deg=math.degrees(p_start.pitch),
                                 end_pitch_deg=math.degrees(p_end.pitch), end_airspeed_mps=p_end.airspeed,
                                 N=N, method=method, degree=degree if method == "collocation" else None,
                                 substeps=steps(N) if method == "shooting" else None,
                                 altitude_band_m=list(band), duration_bounds_s=list(T_bounds),
                                 pitch_rate_max_deg=pitch_rate_max_deg,
                                 alpha_bounds_deg=None if ab is None else list(alpha_bounds_deg),
                                 smoothing=smoothing, hessian=hessian, pwm_bounds=[ulo, uhi],
                                 max_roll_yaw_deg=max_roll_yaw_deg), total_s, defect_tol)
    if not traj.success:
        msg = (f"transition optimisation failed: IPOPT status '{st['status']}' after {st['iterations']} "
               f"iterations, constraint violation {st['constraint_violation']:.3g}"
               + ("" if st["success"] else "") + (f"; {traj.status}" if traj.status != st["status"] else ""))
        if on_failure == "raise":
            raise TransitionError(msg, st["status"], st["iterations"], st["constraint_violation"], traj)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return traj


def _make_trajectory(model, prob, T, X, C, U, weights, method, st, stages, wind_desc, wind_fn, band, problem,
                     total_s, defect_tol):
    nx = model.nx
    N = U.shape[0]
    t = np.linspace(0.0, T, N + 1)
    Xs = X[:, :nx]
    Uex = np.vstack([U, U[-1:]])
    p = model.p0
    on = model.output_names
    ts_, ps_ = ca.SX.sym("t"), ca.SX.sym("p", 3)
    wf = ca.Function("w", [ts_, ps_], [ca.vertcat(wind_fn(ts_, ps_)) + ca.SX.zeros(3)]).map(N + 1)
    W = np.asarray(wf(t, Xs[:, 0:3].T)).T
    outs = model.outputs.map(N + 1)(Xs.T, Uex.T, W.T, np.tile(p.reshape(-1, 1), (1, N + 1)))
    od = {k: np.asarray(v) for k, v in zip(on, outs)}
    xdot = np.asarray(model.f.map(N + 1)(Xs.T, Uex.T, W.T, np.tile(p.reshape(-1, 1), (1, N + 1)))).T
    eul = od["euler_zxy"].T
    eul[:, 0] = np.unwrap(eul[:, 0])
    V = od["airspeed"].ravel()
    alpha = od["alpha"].ravel()
    power = od["power"].ravel()
    thrust = od["thrust"].sum(axis=0).ravel()
    h = -Xs[:, 2]
    dh_nodes = h - h[0]
    if C is not None:
        dh_all = np.concatenate([dh_nodes, -C[:, :, 2].ravel() - h[0]])
    else:
        dh_all = dh_nodes
    # independent checks
    problems = []
    dfx = _fine_defects(model, T, X, U, wind_fn)
    wscale = np.ones(nx)       # reference magnitudes: 1 m, 1 m/s, 0.1 (quaternion), 1 rad/s, 100 rad/s
    wscale[6:10] = 0.1
    wscale[13:17] = 100.0
    max_def = float((dfx / wscale).max())
    if max_def > defect_tol:
        problems.append(f"dynamics defect {max_def:.3g} > {defect_tol:.3g} (fine RK4 of model.f over an interval)")
    if U.min() < -1e-7 or U.max() > 1 + 1e-7:
        problems.append(f"PWM outside [0, 1] ({U.min():.4f}..{U.max():.4f})")
    tolh = 1e-4
    if dh_all.min() < -band[0] - tolh or dh_all.max() > band[1] + tolh:
        problems.append(f"height change {dh_all.min():.3f}..{dh_all.max():.3f} m outside the band "
                        f"-{band[0]}..+{band[1]} m")
    if st["constraint_violation"] > 1e-4:
        problems.append(f"NLP constraint violation {st['constraint_violation']:.3g}")
    success = bool(st["success"]) and not problems
    status = st["status"] if not problems else st["status"] + "; check failed: " + "; ".join(problems)
    stats = {"iterations": int(sum(s["iterations"] for s in stages)),
             "iterations_final": int(st["iterations"]),
             "solve_s": float(sum(s["solve_s"] for s in stages)),
             "solve_final_s": float(st["solve_s"]),
             "build_s": float(sum(s.get("build_s", 0.0) for s in stages)),
             "total_s": float(total_s),
             "constraint_violation": float(st["constraint_violation"]),
             "max_defect": max_def,
             "max_defect_per_state": dict(zip(model.state_names, (dfx.max(axis=0)).tolist())),
             "max_quaternion_norm_error": float(np.abs(np.linalg.norm(Xs[:, 6:10], axis=1) - 1).max()),
             "stages": [{k: v for k, v in s.items()} for s in stages],
             "n_variables": int(prob.nz), "n_constraints": int(prob.lbg.size),
             "_quad": X[:, nx:], "_omegadot": xdot[:, 10:13]}
    J, Jsm = (float(v) for v in prob._J_fun(prob.pack(T, X, C, U)))
    stats["smoothing_term"] = Jsm
    return Trajectory(t=t, x=Xs, u=U, state_names=list(model.state_names), input_names=list(model.input_names),
                      euler_zxy=eul, airspeed=V, alpha=alpha, power=power, thrust=thrust,
                      energy_J=float(X[-1, nx]), altitude_change_m=float(dh_nodes[-1]),
                      max_altitude_deviation_m=float(np.abs(dh_all).max()), duration_s=float(T),
                      objective=weights, objective_value=J, method=method, success=success, status=status,
                      stats=stats, problem=problem, wind=W if W.std(axis=0).max() > 0 else W[0], _model=model)


# =============================================================================================
# Closed loop
# =============================================================================================
def _rotation_angle(Ra, Rb):
    """Angle [rad] of the rotation Ra^T Rb, batched (n,3,3)."""
    tr = np.einsum("nji,nji->n", Ra, Rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def _settled_time(t, ok):
    """Earliest time after which ``ok`` holds to the end (NaN if it does not hold at the end)."""
    ok = np.asarray(ok, bool)
    if not ok[-1]:
        return float("nan")
    bad = np.flatnonzero(~ok)
    return float(t[0]) if bad.size == 0 else float(t[bad[-1] + 1])


def _cruise_reached(t, pitch, speed, target_pitch, target_speed, start_speed, pitch_tol_deg, speed_tol):
    """Time of reaching the end condition: pitch within ``pitch_tol_deg`` of the target and the
    speed within ``speed_tol`` (relative) of the target (at a hover target: below ``speed_tol``
    times the start speed), held to the end of the record."""
    ok_p = np.abs(np.degrees(pitch - target_pitch)) <= pitch_tol_deg
    ref = target_speed if target_speed > 0.5 else max(start_speed, 1.0)
    ok_v = np.abs(speed - target_speed) <= speed_tol * ref
    return _settled_time(t, ok_p & ok_v)


def closed_loop_check(traj: Trajectory, vehicle=None, mode: str = "altitude", dt: float = 0.002, tail_s: float = 1.0,
                      gains=None, rotor_compensation: str = "steady", rotor_lead_s: float = 0.04,
                      band=None) -> dict:
    """Fly an optimised trajectory in the closed-loop simulator and measure the tracking.

    The trajectory is handed to the simulator as a reference (:class:`tailsitter_opt.commands.Reference`,
    from :meth:`Trajectory.feedforward`): the SO(3) attitude controller gets the trajectory's
    attitude ``R_d``, body rates ``omega_d`` and angular accelerations ``omegadot_d`` as
    feed-forward (the command filter is bypassed), the collective gets the trajectory's total
    rotor thrust plus a PID correction on the altitude error (``mode="altitude"``) or, with
    ``mode="position"``, also a horizontal PD on the position error (along the thrust axis into
    the collective, normal to it by tilting ``R_d``).  The flight starts exactly at the
    trajectory's initial state, body rates and rotor speeds included.  After the end, the end
    attitude and thrust are held for ``tail_s`` and the position reference moves on at the end
    velocity.

    Parameters
    ----------
    traj : Trajectory
    vehicle : Vehicle, optional
        Default: the trajectory's model's vehicle.
    mode : {"altitude", "position"}
        Altitude hold only, or full position tracking.
    dt : float
        Physics step [s] (control at 250 Hz); also the sampling step of the reference.
    tail_s : float
        Simulated time after the end of the trajectory [s].
    gains : ControllerGains, optional
        Default: the simulator's gains.
    rotor_compensation : {"steady", "lead", "none"}
        How the ``thrust`` and ``omegadot_d`` channels account for the rotor lag (~50 ms: the
        controller commands PWM for STEADY rotor speeds, the rotors follow with a lag).
        ``"steady"`` (default): the thrust and angular acceleration the vehicle would have at
        the trajectory's PWM with the rotors at their steady speeds
        (:meth:`Trajectory.feedforward` with ``rotor_steady``), so the controller's inversion
        returns the trajectory's PWM; ``"lead"``: the trajectory's own thrust and angular
        acceleration sampled ``rotor_lead_s`` ahead (a cruder fix, suggested by the simulator
        notes); ``"none"``: the trajectory's own values at ``t`` (the rotor lag shows as
        tracking error).  Measured figures for the three are in ``benchmarks/bench_transition.py``.
    rotor_lead_s : float
        Advance [s] of the two channels for ``rotor_compensation="lead"``.
    band : (loss, gain) [m], optional
        Altitude band to check (default: the trajectory's).

    Returns
    -------
    dict
        ``max_altitude_error_m`` (max ``|p_d - p_d,ref(t)|`` over the trajectory), ``max_altitude_deviation_m``
        (max ``|h - h0|`` over trajectory + tail), ``altitude_change_min_m``/``_max_m``, ``inside_band`` (bool),
        ``band_margin_m`` (smallest distance to the band's edges, negative if it leaves it),
        ``attitude_rms_deg`` (RMS of the rotation angle between flown and reference attitude over
        the trajectory), ``attitude_max_deg``, ``max_position_error_m`` (3-D, over the trajectory),
        ``final_speed_error_mps`` (ground speed at the trajectory's end minus the reference),
        ``final_pitch_error_deg``, ``time_to_cruise_s`` (see :func:`step_command_transition`),
        ``pwm_min``, ``pwm_max``, ``pwm_saturated_fraction`` (share of control samples with a
        duty at 0 or 1), ``mode``, ``rotor_compensation`` and ``sim`` (the :class:`SimResult`).
    """
    import tailsitter_opt.sim.simulator as sim
    from tailsitter_opt.sim.setpoints import Reference
    if mode not in ("altitude", "position"):
        raise ValueError(f"mode must be 'altitude' or 'position', got {mode!r}")
    if rotor_compensation not in ("steady", "lead", "none"):
        raise ValueError(f"rotor_compensation must be 'steady', 'lead' or 'none', got {rotor_compensation!r}")
    if not (math.isfinite(rotor_lead_s) and 0.0 <= rotor_lead_s <= 0.5):
        raise ValueError(f"rotor_lead_s must lie in [0, 0.5] s, got {rotor_lead_s}")
    if not dt > 0:
        raise ValueError(f"dt must be positive [s], got {dt}")
    vehicle = vehicle if vehicle is not None else traj._model.vehicle
    T = traj.duration_s
    tr = np.union1d(traj.t, np.arange(0.0, T, dt))
    ff = traj.feedforward(tr, rotor_steady=rotor_compensation == "steady")
    thrust, omd = ff["thrust"], ff["omegadot_d"]
    if rotor_compensation == "steady":
        thrust, omd = ff["thrust_cmd"], ff["omegadot_cmd"]
    elif rotor_compensation == "lead":
        ahead = traj.feedforward(tr + rotor_lead_s)
        thrust, omd = ahead["thrust"], ahead["omegadot_d"]
    ref = Reference(t=tr, quaternion=ff["quaternion"], omega_d=ff["omega_d"], omegadot_d=omd, thrust=thrust,
                    position=ff["position"], velocity=ff["velocity"], mode=mode)
    x0 = traj.x[0]
    scen = sim.Scenario.from_reference(ref, name="optimised_transition", tail_s=tail_s, initial_state=x0,
                                       wind=tuple(np.atleast_2d(traj.wind)[0]),
                                       description=f"optimised transition flown as a reference ({mode} mode)")
    res = sim.simulate(vehicle, scen, gains=gains, physics_rate=round(1.0 / dt), control_rate=250.0,
                       log_rate=125.0)
    t = res.t
    inside = t <= T + 1e-9
    Xref = traj.state_at(t)
    Rref = att.quat_to_dcm(Xref[:, 6:10])
    Rfl = att.quat_to_dcm(res.x[:, 6:10])
    ang = np.degrees(_rotation_angle(Rref, Rfl))
    alt_err = np.abs(res.x[:, 2] - Xref[:, 2])
    pos_err = np.linalg.norm(res.x[:, 0:3] - Xref[:, 0:3], axis=1)
    dh = -(res.x[:, 2] - x0[2])
    band = tuple(traj.problem["altitude_band_m"]) if band is None else band
    k_end = min(int(np.searchsorted(t, T)), len(t) - 1)
    sp_fl = np.linalg.norm(res.x[k_end, 3:6])
    sp_ref = np.linalg.norm(traj.x[-1, 3:6])
    eul = res.euler
    th_end = traj.euler_zxy[-1, 0]
    V_end = float(np.linalg.norm(traj.x[-1, 3:6]))
    V_start = float(np.linalg.norm(traj.x[0, 3:6]))
    tcr = _cruise_reached(t, eul[:, 0], np.linalg.norm(res.x[:, 3:6], axis=1), th_end, V_end, V_start, 1.0, 0.05)
    u = np.asarray(res.u)
    return {"mode": mode, "rotor_compensation": rotor_compensation,
            "rotor_lead_s": float(rotor_lead_s) if rotor_compensation == "lead" else 0.0,
            "max_altitude_error_m": float(alt_err[inside].max()),
            "max_position_error_m": float(pos_err[inside].max()),
            "max_altitude_deviation_m": float(np.abs(dh).max()),
            "altitude_change_min_m": float(dh.min()), "altitude_change_max_m": float(dh.max()),
            "inside_band": bool(dh.min() >= -band[0] and dh.max() <= band[1]),
            "band_margin_m": float(min(dh.min() + band[0], band[1] - dh.max())),
            "attitude_rms_deg": float(np.sqrt(np.mean(ang[inside] ** 2))),
            "attitude_max_deg": float(ang[inside].max()),
            "final_speed_error_mps": float(sp_fl - sp_ref),
            "final_pitch_error_deg": float(np.degrees(eul[k_end, 0] - th_end)),
            "time_to_cruise_s": tcr, "pwm_min": float(u.min()), "pwm_max": float(u.max()),
            "pwm_saturated_fraction": float(np.mean(np.any((u <= 1e-6) | (u >= 1 - 1e-6), axis=1))),
            "sim": res}


def step_command_transition(vehicle, to_pitch_deg: float = 12.0, back: bool = False, duration: float = 30.0,
                            gains=None, altitude: float = 10.0, pitch_tol_deg: float = 1.0,
                            speed_tol: float = 0.05, model=None) -> dict:
    """The plain step command (the paper's Fig. 11) on the same vehicle, for comparison.

    Forward: from hover, the pitch set point steps from 90 deg to ``to_pitch_deg`` at t = 0 with
    altitude hold at ``altitude`` [m].  Back (``back=True``): from the level-flight trim at
    ``to_pitch_deg`` (its airspeed as initial velocity) the set point steps to 90 deg.  The
    simulator's default gains are used unless ``gains`` is given.

    *Reaching cruise* is defined as: pitch within ``pitch_tol_deg`` of the target and the ground
    speed within ``speed_tol`` (relative) of the target trim airspeed, held to the end of the
    flight; for a hover target the speed must stay below ``speed_tol`` times the start airspeed.

    Returns
    -------
    dict
        ``time_to_cruise_s`` [s] (NaN if not reached within ``duration``), ``altitude_drop_m``,
        ``altitude_rise_m``, ``max_altitude_deviation_m`` [m], ``target_airspeed_mps``, ``sim``.
    """
    import tailsitter_opt.sim.simulator as sim
    from tailsitter_opt.model.dynamics import Model
    from tailsitter_opt.sim.setpoints import CommandSet, Step
    model = model if model is not None else Model(vehicle)
    tp = _trim(vehicle, to_pitch_deg, model)
    if not tp.feasible:
        raise ValueError(f"to_pitch_deg: no feasible trim at {to_pitch_deg} deg ({tp.reason})")
    V = float(tp.airspeed_mps)
    if back:
        cmds = CommandSet.from_degrees(pitch=Step(to_pitch_deg, 90.0, 0.0), altitude=-altitude)
        scen = sim.Scenario("step_back", cmds, duration=duration, initial_euler_deg=(to_pitch_deg, 0.0, 0.0),
                            initial_position=(0.0, 0.0, -altitude), initial_velocity=(V, 0.0, 0.0))
        th_t, V_t, V0 = math.pi / 2, 0.0, V
    else:
        cmds = CommandSet.from_degrees(pitch=Step(90.0, to_pitch_deg, 0.0), altitude=-altitude)
        scen = sim.Scenario("step_forward", cmds, duration=duration, initial_position=(0.0, 0.0, -altitude))
        th_t, V_t, V0 = math.radians(to_pitch_deg), V, 0.0
    res = sim.simulate(vehicle, scen, gains=gains)
    sp = np.linalg.norm(res.x[:, 3:6], axis=1)
    tcr = _cruise_reached(res.t, res.euler[:, 0], sp, th_t, V_t, V0, pitch_tol_deg, speed_tol)
    dh = -(res.x[:, 2] + altitude)
    return {"time_to_cruise_s": tcr, "altitude_drop_m": float(max(0.0, -dh.min())),
            "altitude_rise_m": float(max(0.0, dh.max())), "max_altitude_deviation_m": float(np.abs(dh).max()),
            "target_pitch_deg": float(math.degrees(th_t)), "target_airspeed_mps": V_t, "sim": res}


# =============================================================================================
# CLI
# =============================================================================================


