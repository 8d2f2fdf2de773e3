"""Steady flight (trim) of the tail-sitter, solved with IPOPT on the symbolic model.

A trim point is a state and four PWM duties for which the model's ``xdot = f(x, u, w, p)``
(:attr:`tailsitter_opt.Model.f`, the one model) equals the derivative that the requested
steady motion needs: no linear acceleration (or the centripetal one of a turn), no angular
acceleration, constant rotor speeds.

The nonlinear program (built once per model, :class:`TrimSolver`)
-----------------------------------------------------------------
NLP parameters ``P`` (changing them needs no rebuild; angles held in degrees)
    pitch ``theta`` [deg] (ZXY Euler pitch, 90 deg = hover), air-path angle ``gamma`` [deg]
    (climb positive; equal to the flight-path angle in still air), turn rate ``Omega`` [deg/s]
    (about earth down, positive = right turn), sideslip ``beta`` [deg], wind NED (3) [m/s],
    the model's effect parameters.
Decision variables
    speed ``V`` [m/s] along the air-path direction ``d = (cos gamma, 0, -sin gamma)`` (north; a
    negative ``V`` is tail-first flight, which lets IPOPT work with an interior point at hover),
    roll ``phi`` and yaw ``psi`` [rad] (ZXY), the four PWM duties in [0, 1], the four rotor
    speeds [rad/s] (scaled by 1/1000 inside the NLP), and any further model states (dynamic
    currents, effect states), which must then be steady too.
State built from them
    position 0, velocity ``V d + wind``, attitude ``Rz(psi) Rx(phi) Ry(theta)``, body rates
    ``R^T (0, 0, Omega)`` (a steady turn), the rotor speeds.
Constraints (all residuals of forces and moments, so that the residual norm has units)
    ``m (vdot - Omega e_z x V d) = 0`` [N]; ``I omegadot = 0`` [N m]; ``I_r sigmadot = 0`` [N m]
    per rotor; ``xdot = 0`` for the further states; and ``(R^T d)_y = sin(beta)``, which makes the
    model's sideslip exactly ``beta`` and stays well posed in hover (it fixes the yaw there).
Counting
    eleven equations (3 forces, 3 moments, 4 rotor torques, sideslip) in eleven unknowns (speed,
    roll, yaw, 4 duties, 4 rotor speeds): the trim is a square system, and for a symmetric flight
    condition the roll and the differential thrusts come out as zero by symmetry rather than
    being imposed.  The objective, the battery power over 100 W, therefore does not shape an
    isolated solution; it only chooses among solutions where several exist (and steers IPOPT
    toward the low-power branch).

Infeasibility
    A point is flagged ``feasible=False`` with its ``reason`` when IPOPT does not converge (its
    return status is quoted), when a duty ends within ``saturation_tol`` of 0 or 1 (the motor
    cannot hold the condition with margin), when the speed reaches its search limit, or when the
    residual norm exceeds ``residual_tol``.  The numbers of an infeasible point are NaN, so that
    they cannot be mistaken for a valid trim; the last iterate stays in ``TrimPoint.last_iterate``
    for diagnosis.
"""
from __future__ import annotations

import csv
import math
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import casadi as ca
import numpy as np

import tailsitter_opt.model.attitude as att

__all__ = ["trim", "trim_curve", "TrimPoint", "TrimCurve", "TrimSolver"]

_V_MAX = 60.0            # [m/s] search limit of the speed
_PHI_MAX = math.radians(85.0)
_SIGMA_SCALE = 1000.0    # [rad/s] scaling of the rotor speeds inside the NLP
_P_REF = 100.0           # [W] scaling of the objective


def _model_of(vehicle_or_model):
    """A :class:`Model` for a Vehicle (cached per vehicle object) or the Model itself."""
    from tailsitter_opt.model.dynamics import Model
    if isinstance(vehicle_or_model, Model):
        return vehicle_or_model
    from tailsitter_opt.model.vehicle import Vehicle
    if not isinstance(vehicle_or_model, Vehicle):
        raise TypeError(f"vehicle must be a Vehicle or a Model, got {type(vehicle_or_model).__name__}")
    key = id(vehicle_or_model)
    hit = _MODEL_CACHE.get(key)
    if hit is not None and hit[0] is vehicle_or_model:
        return hit[1]
    model = Model(vehicle_or_model)
    if len(_MODEL_CACHE) >= 8:
        _MODEL_CACHE.pop(next(iter(_MODEL_CACHE)))
    _MODEL_CACHE[key] = (vehicle_or_model, model)
    return model


_MODEL_CACHE: dict = {}
_SOLVER_CACHE: dict = {}


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TrimPoint:
    """One steady flight condition (SI units; angles in degrees where the name ends in ``_deg``).

    Attributes
    ----------
    pitch_deg, flight_path_deg, turn_rate_dps, sideslip_cmd_deg : float
        The requested condition: pitch [deg], air-path angle [deg], turn rate [deg/s] and
        sideslip [deg].
    wind_ned : ndarray (3,)
        Steady wind [m/s], NED.
    feasible : bool
        True if the vehicle can hold the condition (see the module docstring).
    reason : str
        Why not (empty if feasible).
    status : str
        IPOPT's return status.
    residual_norm : float
        Largest residual force [N] or moment [N m] at the solution (NaN if IPOPT failed).
    airspeed_mps : float
        Airspeed [m/s].
    aoa_deg, sideslip_deg : float
        Angle of attack and sideslip [deg] (NaN in still air, where they are undefined).
    roll_deg, yaw_deg : float
        Roll and yaw [deg] (ZXY) of the trim attitude.
    thrust_N, rpm, pwm, advance_ratio, current_A : ndarray (4,)
        Per rotor: thrust [N], speed [rpm], duty [-], advance ratio [-], motor current [A].
    thrust_total_N : float
        Sum of the rotor thrusts [N].
    power_W : float
        Battery-side electrical power [W].
    state, input : ndarray
        The model state ``x`` and input ``u`` of the trim (NaN if infeasible).
    wind, params : ndarray
        The wind [m/s] and model parameters the trim was solved with.
    iterations : int
        IPOPT iterations.
    solve_s : float
        Wall time of the solve [s].
    last_iterate : ndarray
        IPOPT's final iterate (speed, roll, yaw, duties, rotor speeds/1000, further states),
        kept also for infeasible points.
    """
    pitch_deg: float
    flight_path_deg: float
    turn_rate_dps: float
    sideslip_cmd_deg: float
    wind_ned: np.ndarray
    feasible: bool
    reason: str
    status: str
    residual_norm: float
    airspeed_mps: float
    aoa_deg: float
    sideslip_deg: float
    roll_deg: float
    yaw_deg: float
    thrust_N: np.ndarray
    rpm: np.ndarray
    pwm: np.ndarray
    advance_ratio: np.ndarray
    current_A: np.ndarray
    thrust_total_N: float
    power_W: float
    state: np.ndarray
    input: np.ndarray
    params: np.ndarray
    iterations: int
    solve_s: float
    last_iterate: np.ndarray = field(repr=False)

    @property
    def wind(self) -> np.ndarray:
        return self.wind_ned

    @property
    def turn_rate(self) -> float:
        """Turn rate [rad/s]."""
        return math.radians(self.turn_rate_dps)

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN -> None; no state vector)."""
        def c(v):
            if isinstance(v, np.ndarray):
                return [None if not np.isfinite(e) else float(e) for e in v.ravel()]
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v
        skip = {"state", "input", "params", "last_iterate"}
        return {f.name: c(getattr(self, f.name)) for f in fields(self) if f.name not in skip}


_CSV_SCALARS = ["pitch_deg", "flight_path_deg", "turn_rate_dps", "sideslip_cmd_deg", "feasible", "reason",
                "status", "residual_norm", "airspeed_mps", "aoa_deg", "sideslip_deg", "roll_deg", "yaw_deg",
                "thrust_total_N", "power_W", "iterations"]
_CSV_VECTORS = ["thrust_N", "rpm", "pwm", "advance_ratio", "current_A"]


@dataclass(frozen=True, eq=False)
class TrimCurve:
    """Trim points along a sweep of pitch (the paper's Fig. 12).

    Attributes
    ----------
    points : tuple of TrimPoint
        In the order of the requested pitches.
    build_s : float
        Time to build the NLP solver [s] (0 if it was cached).
    solve_s : float
        Time for all the solves [s].
    """
    points: tuple
    build_s: float
    solve_s: float

    def __len__(self):
        return len(self.points)

    def __iter__(self):
        return iter(self.points)

    def __getitem__(self, i):
        return self.points[i]

    def _arr(self, name):
        return np.array([getattr(p, name) for p in self.points])

    @property
    def pitch_deg(self):
        return self._arr("pitch_deg")

    @property
    def airspeed_mps(self):
        return self._arr("airspeed_mps")

    @property
    def thrust_total_N(self):
        return self._arr("thrust_total_N")

    @property
    def power_W(self):
        return self._arr("power_W")

    @property
    def aoa_deg(self):
        return self._arr("aoa_deg")

    @property
    def feasible(self):
        return self._arr("feasible").astype(bool)

    @property
    def pwm(self):
        return np.array([p.pwm for p in self.points])

    @property
    def rpm(self):
        return np.array([p.rpm for p in self.points])

    def minimum_thrust(self):
        """(pitch [deg], thrust [N]) of the lowest total thrust among the feasible points."""
        ok = self.feasible
        if not ok.any():
            raise ValueError("no feasible trim point on this curve")
        i = int(np.nanargmin(np.where(ok, self.thrust_total_N, np.inf)))
        return float(self.pitch_deg[i]), float(self.thrust_total_N[i])

    def to_dict(self) -> dict:
        return {"points": [p.to_dict() for p in self.points], "solve_s": self.solve_s, "build_s": self.build_s}

    def to_csv(self, path, overwrite: bool = False) -> Path:
        """Write one row per point; refuses to overwrite an existing file unless ``overwrite``."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists (use overwrite=True / --force)")
        head = list(_CSV_SCALARS) + [f"{v}_{i + 1}" for v in _CSV_VECTORS for i in range(4)]
        with open(path, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(head)
            for p in self.points:
                row = [getattr(p, k) for k in _CSV_SCALARS]
                for v in _CSV_VECTORS:
                    row += list(np.asarray(getattr(p, v)).ravel())
                wr.writerow(row)
        return path

    def plot(self, ax=None, **kw):
        """Fig. 12: speed and total thrust against pitch (see :func:`tailsitter_opt.plots_trim.plot_trim_curve`)."""
        from tailsitter_opt.plots.trim import plot_trim_curve
        return plot_trim_curve(self, ax=ax, **kw)


# ---------------------------------------------------------------------------------------------
# The solver
# ---------------------------------------------------------------------------------------------
class TrimSolver:
    """The trim NLP of a model, built once; :meth:`solve` warm-starts from a previous solution.

    Parameters
    ----------
    model : Model
    residual_tol : float
        Largest residual force [N] / moment [N m] accepted as a trim.
    saturation_tol : float
        A duty within this of 0 or 1 counts as saturated [-].
    ipopt_options : dict, optional
        Extra IPOPT options (``{"print_level": 5}`` to see its log).
    """

    def __init__(self, model, residual_tol: float = 1e-6, saturation_tol: float = 1e-3,
                 ipopt_options: dict | None = None):
        t0 = time.perf_counter()
        self.model = model
        self.residual_tol = float(residual_tol)
        self.saturation_tol = float(saturation_tol)
        veh = model.vehicle
        n, nx = model.nu, model.nx
        self.n_extra = ne = nx - 13 - n
        self.nz = 3 + 2 * n + ne
        self.npar = 7 + model.np

        z = ca.SX.sym("z", self.nz)
        P = ca.SX.sym("P", self.npar)
        V, phi, psi = z[0], z[1], z[2]
        u = z[3:3 + n]
        sig = _SIGMA_SCALE * z[3 + n:3 + 2 * n]
        extra = z[3 + 2 * n:]
        deg = math.pi / 180.0  # the NLP parameters hold angles in degrees (exact round trip)
        theta, gam, Om, beta = P[0] * deg, P[1] * deg, P[2] * deg, P[3] * deg
        w = P[4:7]
        pm = P[7:]
        d = ca.vertcat(ca.cos(gam), 0, -ca.sin(gam))
        q = att.zxy_to_quat(theta, phi, psi)
        R = att.quat_to_dcm(q)
        om_e = ca.vertcat(0, 0, Om)
        omega = R.T @ om_e
        x = ca.vertcat(ca.SX.zeros(3), V * d + w, q, omega, sig, extra)
        xd = model.f(x, u, w, pm)
        a_req = ca.cross(om_e, V * d)
        I = ca.DM(veh.inertia)
        g = ca.vertcat(veh.mass * (xd[3:6] - a_req),
                       I @ xd[10:13],
                       veh.rotor_inertia * xd[13:13 + n],
                       xd[13 + n:],
                       (R.T @ d)[1] - ca.sin(beta))
        self.ng = g.numel()
        power = model.outputs(x, u, w, pm)[model.output_names.index("power")]
        nlp = {"x": z, "p": P, "f": power / _P_REF, "g": g}
        opts = {"print_level": 0, "sb": "yes", "tol": 1e-10, "constr_viol_tol": 1e-9,
                "acceptable_tol": 1e-7, "acceptable_constr_viol_tol": 1e-8, "max_iter": 150,
                "mu_strategy": "adaptive"}
        opts.update(ipopt_options or {})
        self.solver = ca.nlpsol("trim", "ipopt", nlp, {"ipopt": opts, "print_time": False, "verbose": False})
        self.state_of = ca.Function("trim_state", [z, P], [x])
        self.g_of = ca.Function("trim_residual", [z, P], [g])
        big = 1e20
        self.lbz = np.r_[-_V_MAX, -_PHI_MAX, -2 * math.pi, model.u_lower, np.zeros(n), -big * np.ones(ne)]
        self.ubz = np.r_[_V_MAX, _PHI_MAX, 2 * math.pi, model.u_upper, 3.0 * np.ones(n), big * np.ones(ne)]
        self.lbg = np.zeros(self.ng)
        self.ubg = np.zeros(self.ng)
        self.build_s = time.perf_counter() - t0

    # -- helpers
    def hover_guess(self) -> np.ndarray:
        """An initial iterate near hover: thrust = weight shared equally, from the model's propeller."""
        m = self.model
        n = m.nu
        W = m.vehicle.weight
        sig = 300.0
        for _ in range(60):  # fixed point on T(sigma) = W/n (static thrust ~ sigma^2)
            T, _ = m.propeller.thrust_torque(sig, 0.0, m.vehicle.air_density)
            sig *= math.sqrt((W / n) / max(float(T), 1e-6))
        veh = m.vehicle
        _, Q = m.propeller.thrust_torque(sig, 0.0, veh.air_density)
        i = (float(Q) + veh.damping * sig) / veh.torque_constant
        u = (veh.resistance * i + veh.back_emf_constant * sig) / veh.battery_voltage
        return np.r_[0.0, 0.0, 0.0, np.full(n, min(max(u, 0.05), 0.95)), np.full(n, sig / _SIGMA_SCALE),
                     np.zeros(self.n_extra)]

    def params(self, pitch_deg, flight_path_deg=0.0, turn_rate_dps=0.0, sideslip_deg=0.0, wind=None, p=None):
        w = np.zeros(3) if wind is None else np.asarray(wind, float).reshape(-1)
        if w.size != 3 or not np.isfinite(w).all():
            raise ValueError(f"wind must be a finite NED 3-vector [m/s], got {wind!r}")
        pm = self.model.p0 if p is None else np.asarray(p, float).reshape(-1)
        if pm.size != self.model.np:
            raise ValueError(f"p must have {self.model.np} entries ({self.model.param_names}), got {pm.size}")
        for name, val, lim in (("pitch_deg", pitch_deg, (-30.0, 150.0)), ("flight_path_deg", flight_path_deg, (-89.0, 89.0)),
                               ("turn_rate_dps", turn_rate_dps, (-360.0, 360.0)), ("sideslip_deg", sideslip_deg, (-80.0, 80.0))):
            if not (np.isfinite(val) and lim[0] <= val <= lim[1]):
                raise ValueError(f"{name} must lie in [{lim[0]}, {lim[1]}], got {val!r}")
        return np.r_[float(pitch_deg), float(flight_path_deg), float(turn_rate_dps), float(sideslip_deg), w, pm]

    def solve(self, P, z0, lam_g0=None, lam_x0=None):
        """Solve at NLP parameters ``P`` from iterate ``z0`` -> (TrimPoint, warm-start tuple)."""
        t0 = time.perf_counter()
        args = dict(x0=z0, p=P, lbx=self.lbz, ubx=self.ubz, lbg=self.lbg, ubg=self.ubg)
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        sol = self.solver(**args)
        st = self.solver.stats()
        dt = time.perf_counter() - t0
        zs = np.asarray(sol["x"]).ravel()
        pt = self._point(P, zs, st, dt)
        return pt, (zs, np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel())

    def _point(self, P, z, st, dt):
        m = self.model
        n = m.nu
        status = str(st.get("return_status", "unknown"))
        ok_ipopt = bool(st.get("success", False)) or status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        res = float(np.max(np.abs(np.asarray(self.g_of(z, P)).ravel())))
        u = z[3:3 + n]
        V = z[0]
        reasons = []
        if not ok_ipopt:
            reasons.append(f"ipopt: {status}")
        sat = [i for i in range(n)
               if u[i] <= m.u_lower[i] + self.saturation_tol or u[i] >= m.u_upper[i] - self.saturation_tol]
        if ok_ipopt:
            reasons += [f"motor {i + 1} saturated at PWM {u[i]:.3f}" for i in sat]
        elif sat:
            reasons.append("at the last iterate " + ", ".join(f"motor {i + 1} at its PWM limit {u[i]:.3f}" for i in sat))
        if abs(V) >= _V_MAX - 1e-3:
            reasons.append(f"airspeed at the search limit {_V_MAX:g} m/s")
        if abs(z[1]) >= _PHI_MAX - 1e-4:
            reasons.append(f"roll at the search limit {math.degrees(_PHI_MAX):g} deg")
        if ok_ipopt and not res <= self.residual_tol:
            reasons.append(f"residual {res:.3g} exceeds tolerance {self.residual_tol:g}")
        feasible = not reasons
        nan4 = np.full(n, np.nan)
        common = dict(pitch_deg=float(P[0]), flight_path_deg=float(P[1]),
                      turn_rate_dps=float(P[2]), sideslip_cmd_deg=float(P[3]),
                      wind_ned=np.array(P[4:7]), feasible=feasible, reason="; ".join(reasons), status=status,
                      residual_norm=res if ok_ipopt else float("nan"), params=np.array(P[7:]),
                      iterations=int(st.get("iter_count", -1)), solve_s=dt, last_iterate=z.copy())
        if not feasible:
            return TrimPoint(airspeed_mps=np.nan, aoa_deg=np.nan, sideslip_deg=np.nan, roll_deg=np.nan,
                             yaw_deg=np.nan, thrust_N=nan4, rpm=nan4, pwm=nan4, advance_ratio=nan4,
                             current_A=nan4, thrust_total_N=np.nan, power_W=np.nan,
                             state=np.full(m.nx, np.nan), input=nan4, **common)
        x = np.asarray(self.state_of(z, P)).ravel()
        out = m.eval_outputs(x, u, P[4:7], P[7:])
        still = abs(V) < 1e-3
        sig = x[13:13 + n]
        return TrimPoint(airspeed_mps=abs(float(V)),
                         aoa_deg=np.nan if still else math.degrees(out["alpha"]),
                         sideslip_deg=np.nan if still else math.degrees(out["beta"]),
                         roll_deg=math.degrees(z[1]), yaw_deg=math.degrees(z[2]),
                         thrust_N=out["thrust"], rpm=sig * 60.0 / (2 * math.pi), pwm=u.copy(),
                         advance_ratio=out["advance_ratio"], current_A=out["current"],
                         thrust_total_N=float(np.sum(out["thrust"])), power_W=out["power"],
                         state=x, input=u.copy(), **common)

    def solve_from_hover(self, P, steps: int = 6, refine: bool = True):
        """Cold solve: continuation in all parameters from hover (pitch 90 deg, still air) to ``P``."""
        P = np.asarray(P, float)
        P_h = P.copy()
        P_h[0:7] = [90.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        warm = (self.hover_guess(), None, None)
        t0 = time.perf_counter()
        pt = None
        if np.allclose(P[0:7], P_h[0:7]):
            steps = 1
        for k in range(steps + 1):
            Pk = P_h + (P - P_h) * (k / steps)
            pt, w = self.solve(Pk, *warm)
            if pt.feasible or k == 0:
                warm = w
        if not pt.feasible and refine and steps > 1:
            # refine the homotopy once before giving up
            pt, warm = self.solve_from_hover(P, steps=steps * 4, refine=False)
        return _with_time(pt, time.perf_counter() - t0), warm


def _with_time(pt, dt):
    import dataclasses
    return dataclasses.replace(pt, solve_s=dt)


def get_solver(vehicle, **kw) -> TrimSolver:
    """The (cached) :class:`TrimSolver` of a vehicle or model."""
    model = _model_of(vehicle)
    key = (id(model), tuple(sorted(kw.items())))
    hit = _SOLVER_CACHE.get(key)
    if hit is not None and hit.model is model:
        return hit
    s = TrimSolver(model, **{k: v for k, v in kw.items()})
    if len(_SOLVER_CACHE) >= 8:
        _SOLVER_CACHE.pop(next(iter(_SOLVER_CACHE)))
    _SOLVER_CACHE[key] = s
    return s


# ---------------------------------------------------------------------------------------------
# Public functions
# ---------------------------------------------------------------------------------------------
def trim(vehicle, pitch_deg: float, *, flight_path_deg: float = 0.0, turn_rate_dps: float = 0.0,
         sideslip_deg: float = 0.0, wind=None, p=None, initial=None, residual_tol: float = 1e-6,
         saturation_tol: float = 1e-3) -> TrimPoint:
    """Solve one steady flight condition.

    Parameters
    ----------
    vehicle : Vehicle or Model
        The vehicle (a default :class:`~tailsitter_opt.Model` is built and cached) or a model
        with effects.
    pitch_deg : float
        Pitch [deg] (ZXY Euler angle; 90 = hover, nose up).
    flight_path_deg : float
        Air-path angle [deg], climb positive (the flight-path angle in still air).
    turn_rate_dps : float
        Steady turn rate about the earth vertical [deg/s], positive to the right.
    sideslip_deg : float
        Sideslip [deg] (the model's beta, positive with the wind from the right).
    wind : array_like (3,), optional
        Steady wind NED [m/s].
    p : array_like, optional
        Effect parameters (default ``model.p0``).
    initial : TrimPoint, optional
        Warm start from this point (else a continuation from hover).
    residual_tol : float
        Largest residual force [N] / moment [N m] accepted.
    saturation_tol : float
        Duty margin to 0 and 1 below which a motor counts as saturated [-].

    Returns
    -------
    TrimPoint
        ``feasible`` says whether the condition can be held; if not, ``reason`` says why.
    """
    s = get_solver(vehicle, residual_tol=residual_tol, saturation_tol=saturation_tol)
    P = s.params(pitch_deg, flight_path_deg, turn_rate_dps, sideslip_deg, wind, p)
    if initial is not None and np.isfinite(initial.last_iterate).all():
        pt, _ = s.solve(P, initial.last_iterate)
        if pt.feasible:
            return pt
    pt, _ = s.solve_from_hover(P)
    return pt


def trim_curve(vehicle, pitch_deg=None, *, flight_path_deg: float = 0.0, turn_rate_dps: float = 0.0,
               sideslip_deg: float = 0.0, wind=None, p=None, progress: bool = False,
               residual_tol: float = 1e-6, saturation_tol: float = 1e-3) -> TrimCurve:
    """Trim along a sweep of pitch, by continuation on one NLP (the paper's Fig. 12).

    The points are solved from the highest pitch down (hover is the easy end), each warm-started
    from the last feasible neighbour (primal and dual iterate); the NLP is built once.  A point
    that fails after a warm start is retried once with a finer continuation from the last
    feasible point.  Other parameters as for :func:`trim`.

    Parameters
    ----------
    pitch_deg : array_like, optional
        Pitches [deg]; default 0..90 in steps of 1.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    TrimCurve
        The points in the order of ``pitch_deg``.
    """
    pitch = np.arange(0.0, 91.0) if pitch_deg is None else np.atleast_1d(np.asarray(pitch_deg, float))
    if pitch.ndim != 1 or pitch.size == 0:
        raise ValueError(f"pitch_deg must be a non-empty 1-D array [deg], got shape {pitch.shape}")
    t_b = time.perf_counter()
    key_known = any(isinstance(v, TrimSolver) and v.model is _model_of(vehicle) for v in _SOLVER_CACHE.values())
    s = get_solver(vehicle, residual_tol=residual_tol, saturation_tol=saturation_tol)
    build_s = 0.0 if key_known else time.perf_counter() - t_b
    Ps = [s.params(th, flight_path_deg, turn_rate_dps, sideslip_deg, wind, p) for th in pitch]
    order = np.argsort(-pitch, kind="stable")
    out = [None] * pitch.size
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=pitch.size, file=sys.stderr, desc="trim", unit="pt")
    t0 = time.perf_counter()
    warm = None
    warm_P = None
    prev_ok = False
    for i in order:
        P = Ps[i]
        if warm is None:
            pt, w = s.solve_from_hover(P)
        else:
            pt, w = s.solve(P, *warm)
            if not pt.feasible and prev_ok:
                # one finer continuation from the last feasible point
                t1 = time.perf_counter()
                wk = warm
                for k in range(1, 5):
                    pk, wkk = s.solve(warm_P + (P - warm_P) * (k / 4), *wk)
                    if not pk.feasible:
                        break
                    wk = wkk
                if pk.feasible:  # reached the target (k == 4)
                    pt, w = _with_time(pk, pt.solve_s + time.perf_counter() - t1), wkk
                else:
                    pt = _with_time(pt, pt.solve_s + time.perf_counter() - t1)
        if pt.feasible:
            warm, warm_P = w, P
        prev_ok = pt.feasible
        out[i] = pt
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return TrimCurve(points=tuple(out), build_s=build_s, solve_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


