"""Linear models and stability of the tail-sitter about a trim point.

:func:`linearize` differentiates the model's ``xdot = f(x, u, w, p)`` (the one CasADi model)
exactly, with CasADi's symbolic Jacobians, and returns a ``control.StateSpace`` with named
signals.

Attitude as a three-parameter error
    The quaternion (4 numbers, unit norm) is replaced by the rotation error ``dtheta`` in body
    axes, ``R = R0 exp(hat(dtheta))``: the state ``(p, v, dtheta, omega, sigma, ...)`` has one
    entry fewer than the model's and the linear model has no spurious mode along the unit-norm
    constraint.  Its kinematics ``dtheta_dot = omega + dtheta x omega / 2`` are the right-Jacobian
    expansion of ``Rdot = R hat(omega)`` to the first order in ``dtheta``, which is all a Jacobian
    at ``dtheta = 0`` sees.  The quaternion is built from ``dtheta`` as
    ``q = q0 (1, dtheta/2)`` normalised, which agrees with ``q0 exp(dtheta/2)`` to first order.
    Only trims without turning (``omega0 = 0``) are supported: a steady turn is not an
    equilibrium of the earth-frame state.

Subsets
    ``subset="longitudinal"`` keeps the motion in the plane of symmetry (body x-z; north-down for
    the trims of :func:`~tailsitter_opt.trim`), ``"lateral"`` the lateral-directional motion.  To
    decouple them exactly, the rotor speeds and duties are first changed into the sums and
    differences of mirror pairs (rotor i and its mirror image j in the x-z plane, which spins the
    other way): ``sigma_sym_ij = (sigma_i + sigma_j)/2`` and ``pwm_sym_ij`` belong to the
    longitudinal motion, ``sigma_anti_ij = (sigma_i - sigma_j)/2`` and ``pwm_anti_ij`` to the
    lateral one.  The split needs a symmetric trim (no roll, sideslip or side wind); otherwise a
    ValueError says so.

Motor states
    ``motor_states=False`` residualises the rotor speeds quasi-statically (singular perturbation,
    ``sigma_dot = 0`` solved for the rotor speeds): ``A_r = A11 - A12 A22^-1 A21``,
    ``B_r = B1 - A12 A22^-1 B2`` (and likewise ``C``, ``D``), the linearisation of the model with
    the rotor speeds at their steady value for each duty.  The rotor time constant (~50 ms) is
    the fastest mode that this removes.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt.analysis.trim import TrimCurve, TrimPoint, _model_of

__all__ = ["linearize", "as_iosystem", "modal_analysis", "ModalAnalysis",
           "attitude_error_maps", "eigenvalues_along_curve"]

_LIN_CACHE: dict = {}


def _lin_function(model):
    """CasADi Function (x0, u0, w0, p) -> (A, B, Bw, C, D, Dw) on the attitude-error state."""
    hit = _LIN_CACHE.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    nx, nu = model.nx, model.nu
    ne = nx - 1
    x0 = ca.SX.sym("x0", nx)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", 3)
    p = ca.SX.sym("p", model.np)
    dz = ca.SX.sym("dz", ne)
    dth = dz[6:9]
    qe = ca.vertcat(1, dth / 2)
    q = att.quat_multiply(x0[6:10], qe)
    q = q / ca.norm_2(q)
    x = ca.vertcat(x0[0:6] + dz[0:6], q, x0[10:] + dz[9:])
    xd = model.f(x, u, w, p)
    om = x[10:13]
    fz = ca.vertcat(xd[0:6], om + 0.5 * ca.cross(dth, om), xd[10:])
    outs = model.outputs(x, u, w, p)
    on = model.output_names
    yx = ca.vertcat(outs[on.index("airspeed")], outs[on.index("alpha")], outs[on.index("beta")])
    y = ca.vertcat(dz, yx)
    mats = [ca.jacobian(fz, dz), ca.jacobian(fz, u), ca.jacobian(fz, w),
            ca.jacobian(y, dz), ca.jacobian(y, u), ca.jacobian(y, w)]
    zero = ca.DM.zeros(ne)
    mats = [ca.substitute(M, dz, zero) for M in mats]
    F = ca.Function("linearize", [x0, u, w, p], mats, ["x0", "u0", "w0", "p"], ["A", "B", "Bw", "C", "D", "Dw"])
    _LIN_CACHE[id(model)] = (model, F)
    return F


def error_state_names(model):
    """Names of the attitude-error state: the model's with ``q_w..q_z`` -> ``dtheta_x..z``."""
    s = model.state_names
    return s[0:6] + ["dtheta_x", "dtheta_y", "dtheta_z"] + s[10:]


def attitude_error_maps(model, x0):
    """Linear maps between the quaternion state and the attitude-error state at ``x0``.

    Returns ``(G, H)``: ``G = dx/dz`` (nx x nx-1) and ``H = dz/dx`` (nx-1 x nx) with ``H G = I``,
    so that a quaternion-state Jacobian ``A_x`` (e.g. from finite differences) maps to the error
    state as ``H A_x G`` (exact for trims with zero body rates).
    """
    x0 = np.asarray(x0, float).ravel()
    nx = model.nx
    q0 = x0[6:10]
    G = np.zeros((nx, nx - 1))
    H = np.zeros((nx - 1, nx))
    for i in range(6):
        G[i, i] = H[i, i] = 1.0
    for k in range(3):
        e = np.zeros(4)
        e[1 + k] = 0.5
        G[6:10, 6 + k] = att.quat_multiply(q0, e)
    # dtheta = 2 vec(q0^* dq) to first order
    qc = att.quat_conjugate(q0)
    for j in range(4):
        e = np.zeros(4)
        e[j] = 1.0
        H[6:9, 6 + j] = 2.0 * np.asarray(att.quat_multiply(qc, e))[1:]
    for i in range(10, nx):
        G[i, i - 1] = H[i - 1, i] = 1.0
    return G, H


def _mirror_pairs(vehicle):
    rot = vehicle.rotors
    pairs, used = [], set()
    for i, r in enumerate(rot):
        if i in used:
            continue
        for j in range(i + 1, len(rot)):
            if j in used:
                continue
            pi, pj = np.asarray(r.position), np.asarray(rot[j].position)
            if np.allclose(pi * [1, -1, 1], pj, atol=1e-9) and r.spin == -rot[j].spin:
                pairs.append((i, j))
                used |= {i, j}
                break
    if len(used) != len(rot):
        raise ValueError("subset: the rotors do not come in mirror pairs about the x-z plane, so the "
                         "longitudinal/lateral split is not defined for this vehicle")
    return pairs


def linearize(vehicle, trim_point, *, subset: str = "full", motor_states: bool = True,
              position: bool = True, wind_inputs: bool = False, name: str | None = None):
    """Linear model about a trim point, from the model's exact Jacobians.

    Parameters
    ----------
    vehicle : Vehicle or Model
        The same vehicle/model the trim was solved on.
    trim_point : TrimPoint or TrimCurve
        A feasible trim without turning.  A TrimCurve gives a list (``None`` for infeasible points).
    subset : {"full", "longitudinal", "lateral"}
        Which motion to keep (see the module docstring).
    motor_states : bool
        Keep the rotor speeds as states [rad/s]; if False they are residualised quasi-statically.
    position : bool
        Keep the position states [m] (pure integrators of the velocity).
    wind_inputs : bool
        Append the wind NED [m/s] as inputs ``wind_n, wind_e, wind_d``.
    name : str, optional
        System name.

    Returns
    -------
    control.StateSpace
        States ``p_n..p_d`` [m], ``v_n..v_d`` [m/s], ``dtheta_x..z`` [rad] (body-axis attitude
        error), ``omega_x..z`` [rad/s], rotor speeds [rad/s] (deviations from the trim); inputs the
        duty deviations [-] (and wind [m/s]); outputs the states and ``airspeed`` [m/s],
        ``alpha``, ``beta`` [rad].
    """
    if isinstance(trim_point, TrimCurve):
        return [linearize(vehicle, tp, subset=subset, motor_states=motor_states, position=position,
                          wind_inputs=wind_inputs, name=name) if tp.feasible else None for tp in trim_point]
    if not isinstance(trim_point, TrimPoint):
        raise TypeError(f"trim_point must be a TrimPoint or TrimCurve, got {type(trim_point).__name__}")
    if subset not in ("full", "longitudinal", "lateral"):
        raise ValueError(f"subset must be 'full', 'longitudinal' or 'lateral', got {subset!r}")
    if not trim_point.feasible:
        raise ValueError(f"trim point at pitch {trim_point.pitch_deg} deg is infeasible ({trim_point.reason}); "
                         "nothing to linearise")
    if abs(trim_point.turn_rate_dps) > 0:
        raise ValueError("trim_point: linearisation about a steady turn (turn_rate_dps != 0) is not supported "
                         "(a turn is not an equilibrium of the earth-frame state)")
    model = _model_of(vehicle)
    if trim_point.state.size != model.nx:
        raise ValueError(f"trim_point has {trim_point.state.size} states, the model {model.nx}: "
                         "was it solved on another model?")
    A, B, Bw, C, D, Dw = (np.asarray(M) for M in _lin_function(model)(
        trim_point.state, trim_point.input, trim_point.wind_ned, trim_point.params))
    return _assemble(model, trim_point, A, B, Bw, C, D, Dw, subset, motor_states, position, wind_inputs, name)


def _assemble(model, tp, A, B, Bw, C, D, Dw, subset, motor_states, position, wind_inputs, name):
    import control
    n = model.nu
    snames = error_state_names(model)
    inames = list(model.input_names)
    onames = snames + ["airspeed", "alpha", "beta"]
    nz = len(snames)
    sig0 = 12  # first rotor speed in the error state
    if subset != "full":
        if abs(tp.roll_deg) > 1e-6 or (np.isfinite(tp.sideslip_deg) and abs(tp.sideslip_deg) > 1e-6) \
                or abs(tp.wind_ned[1]) > 0 or abs(tp.yaw_deg) > 1e-6:
            raise ValueError(f"subset={subset!r} needs a symmetric trim (roll, yaw, sideslip and side wind "
                             f"zero); this one has roll {tp.roll_deg:.3g} deg, yaw {tp.yaw_deg:.3g} deg, "
                             f"sideslip {tp.sideslip_deg:.3g} deg")
        pairs = _mirror_pairs(model.vehicle)
        T = np.zeros((n, n))
        sn, an, sin_, ain = [], [], [], []
        for k, (i, j) in enumerate(pairs):
            T[k, i] = T[k, j] = 0.5
            T[len(pairs) + k, i], T[len(pairs) + k, j] = 0.5, -0.5
            sn.append(f"sigma_sym_{i + 1}{j + 1}")
            an.append(f"sigma_anti_{i + 1}{j + 1}")
            sin_.append(f"pwm_sym_{i + 1}{j + 1}")
            ain.append(f"pwm_anti_{i + 1}{j + 1}")
        Ti = np.linalg.inv(T)
        S = np.eye(nz)
        S[sig0:sig0 + n, sig0:sig0 + n] = T
        Si = np.linalg.inv(S)
        So = np.eye(len(onames))
        So[sig0:sig0 + n, sig0:sig0 + n] = T
        A, B, Bw = S @ A @ Si, S @ B @ Ti, S @ Bw
        C, D = So @ C @ Si, So @ D @ Ti
        Dw = So @ Dw
        snames = snames[:sig0] + sn + an + snames[sig0 + n:]
        onames = snames + ["airspeed", "alpha", "beta"]
        inames = sin_ + ain
        if subset == "longitudinal":
            keep = ["p_n", "p_d", "v_n", "v_d", "dtheta_y", "omega_y"] + sn
            keep_u = sin_
            keep_y_extra = ["airspeed", "alpha"]
        else:
            keep = ["p_e", "v_e", "dtheta_x", "dtheta_z", "omega_x", "omega_z"] + an
            keep_u = ain
            keep_y_extra = ["beta"]
        keep += [s for s in snames[sig0 + n:]]  # further states (effects) stay with both
    else:
        keep = list(snames)
        keep_u = list(inames)
        keep_y_extra = ["airspeed", "alpha", "beta"]
    if not position:
        keep = [s for s in keep if s not in ("p_n", "p_e", "p_d")]
    ix = [snames.index(s) for s in keep]
    iu = [inames.index(s) for s in keep_u]
    iy = ix + [onames.index(s) for s in keep_y_extra]
    A2, B2, Bw2 = A[np.ix_(ix, ix)], B[np.ix_(ix, iu)], Bw[ix, :]
    C2 = C[np.ix_(iy, ix)]
    D2, Dw2 = D[np.ix_(iy, iu)], Dw[iy, :]
    states = keep
    if not motor_states:
        r = [k for k, s in enumerate(states) if s.startswith("sigma_")]
        o = [k for k in range(len(states)) if k not in r]
        A22inv = np.linalg.inv(A2[np.ix_(r, r)])
        A12, A21 = A2[np.ix_(o, r)], A2[np.ix_(r, o)]
        An = A2[np.ix_(o, o)] - A12 @ A22inv @ A21
        Bn = B2[o] - A12 @ A22inv @ B2[r]
        Bwn = Bw2[o] - A12 @ A22inv @ Bw2[r]
        C12 = C2[:, r]
        Cn = C2[:, o] - C12 @ A22inv @ A21
        Dn = D2 - C12 @ A22inv @ B2[r]
        Dwn = Dw2 - C12 @ A22inv @ Bw2[r]
        yk = [k for k in range(C2.shape[0]) if k >= len(states) or k in o]
        A2, B2, Bw2, C2, D2, Dw2 = An, Bn, Bwn, Cn[yk], Dn[yk], Dwn[yk]
        states = [states[k] for k in o]
    outputs = states + keep_y_extra
    inputs = [inames[k] for k in iu]
    if wind_inputs:
        B2 = np.hstack([B2, Bw2])
        D2 = np.hstack([D2, Dw2])
        inputs = inputs + list(model.disturbance_names)
    nm = name or f"tailsitter_{subset}_pitch{tp.pitch_deg:g}"
    return control.ss(A2, B2, C2, D2, states=states, inputs=inputs, outputs=outputs, name=nm)


# ---------------------------------------------------------------------------------------------
def as_iosystem(vehicle, *, p=None, name: str = "tailsitter"):
    """The nonlinear model as a ``control.NonlinearIOSystem``.

    States are the model's (quaternion attitude, :attr:`Model.state_names`), inputs the four
    duties and the wind NED (``wind_n, wind_e, wind_d``) [m/s], outputs the states.  The update
    function calls the model's CasADi function ``f``; ``params={"p": ...}`` sets effect
    parameters.
    """
    import control
    model = _model_of(vehicle)
    nu = model.nu
    f = model.f
    p0 = model.p0 if p is None else np.asarray(p, float).ravel()

    def upd(t, x, u, params):
        pp = params.get("p", p0) if params else p0
        return np.asarray(f(x, u[:nu], u[nu:nu + 3], pp)).ravel()

    return control.NonlinearIOSystem(upd, None, states=list(model.state_names),
                      inputs=list(model.input_names) + list(model.disturbance_names),
                      outputs=list(model.state_names), name=name, params={"p": p0})


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ModalAnalysis:
    """Modes of a linear model.

    Attributes
    ----------
    eigenvalues : ndarray (complex)
        [1/s], sorted by real part (one entry per eigenvalue; conjugates both listed).
    wn : ndarray
        Natural frequency |lambda| [rad/s].
    zeta : ndarray
        Damping ratio -Re(lambda)/|lambda| [-] (NaN for a zero eigenvalue).
    names : list of str
        Each mode named by its dominant states (participation factors >= 30% of the largest).
    participation : ndarray (n_modes, n_states)
        Normalised participation factors |v_ki w_ik|.
    controllable : ndarray of bool
        PBH test of each eigenvalue with the inputs.
    controllability_rank : int
        Rank of the controllability matrix (from the PBH test: n minus the uncontrollable modes).
    states : list of str
    stable : bool
        All eigenvalues in the open left half-plane (tolerance 1e-9 1/s): asymptotic stability.
    stability : str
        "asymptotically stable", "marginally stable (n zero modes: ...)" when the only
        eigenvalues off the open left half-plane are zeros (position and heading integrators,
        |lambda| < 1e-6 1/s), or "unstable (n modes with Re > 0: ...)".
    """
    eigenvalues: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray
    names: list
    participation: np.ndarray
    controllable: np.ndarray
    controllability_rank: int
    states: list
    stable: bool
    stability: str = ""

    def table(self) -> str:
        rows = [f"{'eigenvalue [1/s]':>26} {'wn [rad/s]':>10} {'zeta':>7} {'ctrb':>5}  mode"]
        for lam, wn, z, c, nm in zip(self.eigenvalues, self.wn, self.zeta, self.controllable, self.names):
            rows.append(f"{lam.real:12.4f} {lam.imag:+12.4f}j {wn:10.4f} {z:7.3f} {str(bool(c)):>5}  {nm}")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        def fin(v):
            return None if not np.isfinite(v) else float(v)
        return {"eigenvalues": [[float(l.real), float(l.imag)] for l in self.eigenvalues],
                "modes": [{"eigenvalue": [float(l.real), float(l.imag)], "wn_rad_s": fin(w), "zeta": fin(z),
                           "name": nm, "controllable": bool(c)}
                          for l, w, z, nm, c in zip(self.eigenvalues, self.wn, self.zeta, self.names, self.controllable)],
                "controllability_rank": self.controllability_rank, "n_states": len(self.states),
                "stable": self.stable, "stability": self.stability}


def modal_analysis(sys, zero_tol: float = 1e-9, pbh_tol: float = 1e-9) -> ModalAnalysis:
    """Eigenvalues, natural frequencies, damping, mode names and controllability of a StateSpace.

    Parameters
    ----------
    sys : control.StateSpace
        From :func:`linearize` (named states).
    zero_tol : float
        |lambda| below this [1/s] counts as zero (wn = 0, zeta NaN).
    pbh_tol : float
        An eigenvalue is uncontrollable if the smallest singular value of ``[A - lambda I, B]``
        is below ``pbh_tol`` times the norm of ``[A, B]``.
    """
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    n = A.shape[0]
    states = list(sys.state_labels) if hasattr(sys, "state_labels") else [f"x{i}" for i in range(n)]
    lam, V = np.linalg.eig(A)
    order = np.lexsort((np.abs(lam.imag), lam.real))
    lam, V = lam[order], V[:, order]
    try:
        W = np.linalg.inv(V)  # rows: left eigenvectors
        P = np.abs(V * W.T)   # P[i, k] state i in mode k
    except np.linalg.LinAlgError:
        P = np.abs(V)
    P = (P / np.maximum(P.sum(axis=0, keepdims=True), 1e-300)).T
    wn = np.abs(lam)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn > zero_tol, -lam.real / np.where(wn > 0, wn, 1.0), np.nan)
    wn = np.where(wn > zero_tol, wn, 0.0)
    for k in range(n):  # a conjugate pair shares one participation vector (exact in theory)
        if lam[k].imag < 0:
            j = int(np.argmin(np.abs(lam - np.conj(lam[k]))))
            P[k] = P[j]
    names = []
    for k in range(n):
        pk = P[k]
        idx = [i for i in np.argsort(-pk) if pk[i] >= 0.3 * pk.max()][:3]
        names.append("+".join(states[i] for i in idx))
    scale = np.linalg.norm(np.hstack([A, B]), 2) if B.size else np.linalg.norm(A, 2)
    ctrb = np.zeros(n, dtype=bool)
    for k in range(n):
        M = np.hstack([A - lam[k] * np.eye(n), B.astype(complex)])
        s = np.linalg.svd(M, compute_uv=False)
        ctrb[k] = s[-1] > pbh_tol * max(scale, 1e-300)
    # controllability rank = n - (number of distinct uncontrollable eigen-directions)
    rank = int(n - np.count_nonzero(~ctrb))
    stable = bool(np.all(lam.real < -zero_tol))
    zero = np.abs(lam) < 1e-6
    growing = (lam.real >= -zero_tol) & ~zero
    if stable:
        stability = "asymptotically stable"
    elif not growing.any():
        stability = (f"marginally stable ({int(zero.sum())} zero modes: "
                     f"{', '.join(names[k] for k in np.flatnonzero(zero))})")
    else:
        stability = (f"unstable ({int(growing.sum())} modes with Re >= 0: "
                     f"{', '.join(sorted(set(names[k] for k in np.flatnonzero(growing))))})")
    return ModalAnalysis(eigenvalues=lam, wn=wn, zeta=zeta, names=names, participation=P,
                         controllable=ctrb, controllability_rank=rank, states=states, stable=stable,
                         stability=stability)


# ---------------------------------------------------------------------------------------------


def eigenvalues_along_curve(vehicle, curve, **lin_kw):
    """(pitch [deg], eigenvalues [1/s]) of the linear models along a trim curve (feasible points)."""
    pitches, eigs = [], []
    for tp, sys_ in zip(curve, linearize(vehicle, curve, **lin_kw)):
        if sys_ is None:
            continue
        pitches.append(tp.pitch_deg)
        eigs.append(np.linalg.eigvals(np.asarray(sys_.A)))
    return np.array(pitches), eigs
