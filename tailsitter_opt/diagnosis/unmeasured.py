"""Logs without rotor-speed telemetry: the rotor speeds estimated through the motor model, and the
channels that need a measured rotor speed marked unavailable.

Most PX4 logs have no ESC rpm (:mod:`tailsitter_opt.io.ulog` then lists ``sigma_i`` as
unavailable).  The diagnosis then

* estimates the rotor speeds the nominal model gives under the logged commands and battery
  voltage: the model's own rotor equation ``sigma_dot(x, u V_log / V_b)`` integrated along the
  log (implicit trapezoid rule, A-stable at any log rate; each row's duty held to the next row;
  the logged rigid-body states fixed) from its steady state (``sigma_dot = 0``, Newton) at the
  first row of each contiguous piece; the first ``SETTLE`` = 5 rotor time constants of each
  piece, while the estimate still remembers its unknown initial rotor speed, are not used (the
  initial error has decayed to e^-5 there).  The model applies ``u V_b`` to the motor, so scaling the
  duty by ``V_log / V_b`` applies the logged voltage; without a voltage column the vehicle's
  nominal ``V_b`` is used, stated.  The noise floors then carry the estimate's own white-noise
  level (the logged commands' and voltage's noise propagated through the motor model, estimated
  from its fourth difference like every logged state); an error of the motor model itself is not
  a floor: it shows as a gap in the body channels (and may be what a candidate explains);
* marks the rotor-torque channels ``Q_1..Q_n`` unavailable: their residual would compare the
  model with itself.  They are zero in every residual, draw and floor (floor 1 so that normalised
  residuals are exactly 0), never significant, and carry no weight in the fits; the body
  force and moment channels ``F_x..M_z`` locate the gap.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["RotorSpeedEstimate", "estimate_rotor_speeds", "channel_mask"]

SUBSTEPS = 4       # implicit trapezoid steps per log interval
SETTLE = 5.0       # rotor time constants dropped at the start of each piece (initial error < e^-5 = 0.7 %)


@dataclass(frozen=True)
class RotorSpeedEstimate:
    """Rotor speeds estimated from the commands: ``sigma`` (N, n) [rad/s], the voltage used, a note,
    the largest ``|sigma_dot|`` the steady-state solve left [rad/s^2], the rotor time constant
    ``tau_s`` [s] (median over the log) and ``settle_s`` = ``SETTLE`` time constants [s]."""
    sigma: np.ndarray
    voltage: str
    note: str
    max_residual: float
    tau_s: float
    settle_s: float

    def settled(self, pieces, dt) -> list:
        """The contiguous pieces (row ranges) without their first ``settle_s`` (while the estimate
        still remembers its unknown initial rotor speed); pieces left shorter than that are dropped."""
        k = int(np.ceil(self.settle_s / dt))
        return [(a + k, b) for a, b in pieces if b - (a + k) > k]


def _rotor_equation(model):
    """CasADi g(x, u, w, p): the rotor-speed rows of xdot and their diagonal d/dsigma."""
    lay = model.layout
    x, u, w, p = model.sym.x, model.sym.u, model.sym.w, model.sym.p
    rs = lay.rotor_speed
    g = model.f(x, u, w, p)[rs.start:rs.stop]
    dg = ca.diag(ca.jacobian(g, x[rs.start:rs.stop]))
    return ca.Function("rotor_eq", [x, u, w, p], [g, dg])


def _steady(model, X, Ue, W, P, iterations=30):
    """Per-sample steady rotor speeds (sigma_dot = 0) by Newton's method: (N, n), the largest
    residual [rad/s^2] and the median rotor time constant -1 / (d sigma_dot / d sigma) [s]."""
    veh, rs = model.vehicle, model.layout.rotor_speed
    fun = _rotor_equation(model).map(len(Ue))
    Xk = np.array(X, float)
    top = np.maximum(Ue * float(veh.battery_voltage) / float(veh.back_emf_constant), 1.0)  # no-load speed
    Xk[:, rs] = 0.7 * top
    for _ in range(iterations):
        g, dg = (np.asarray(a).T for a in fun(Xk.T, Ue.T, W.T, P))
        step = np.where(dg < 0, -g / np.where(dg < 0, dg, -1.0), 0.0)
        Xk[:, rs] = np.clip(Xk[:, rs] + step, 0.0, top)
        if np.max(np.abs(step)) < 1e-9:
            break
    g, dg = (np.asarray(a).T for a in fun(Xk.T, Ue.T, W.T, P))
    tau = float(np.median(-1.0 / dg[dg < 0])) if np.any(dg < 0) else 0.0
    return Xk[:, rs].copy(), float(np.max(np.abs(g))), tau


def _trapezoid_step(model, dt, newton=4, substeps=SUBSTEPS):
    """One log interval of the rotor equation under its held input: ``substeps`` implicit trapezoid
    steps (A-stable, so any log rate works), the rigid-body state and wind linear in between;
    reset to the steady state at the first row of each piece."""
    lay, n = model.layout, model.layout.n_rotors
    rs = lay.rotor_speed
    gfun = _rotor_equation(model)
    s0, sss = ca.SX.sym("s0", n), ca.SX.sym("sss", n)
    xa, xb = ca.SX.sym("xa", model.nx), ca.SX.sym("xb", model.nx)
    u, wa, wb = ca.SX.sym("u", model.nu), ca.SX.sym("wa", 3), ca.SX.sym("wb", 3)
    p, reset = ca.SX.sym("p", model.np), ca.SX.sym("reset")

    def with_sigma(x, s):
        return ca.vertcat(x[:rs.start], s, x[rs.stop:])

    h = dt / substeps
    s = s0
    for j in range(substeps):
        c0, c1 = j / substeps, (j + 1) / substeps
        x0, x1 = (1 - c0) * xa + c0 * xb, (1 - c1) * xa + c1 * xb
        w0, w1 = (1 - c0) * wa + c0 * wb, (1 - c1) * wa + c1 * wb
        sj = s
        ga, _ = gfun(with_sigma(x0, sj), u, w0, p)
        s = sj + h * ga
        for _ in range(newton):
            gb, dgb = gfun(with_sigma(x1, s), u, w1, p)
            s = ca.fmax(s - (s - sj - 0.5 * h * (ga + gb)) / (1 - 0.5 * h * dgb), 0)
    s = reset * sss + (1 - reset) * s
    return ca.Function("rotor_step", [s0, xa, xb, u, wa, wb, reset, sss, p], [s])


def _with_effect_states(model, states, Ue, W, P, r, dt):
    """``states`` with the effects' own states integrated along the log (the model's step, under
    the logged commands, from their steady values at each piece's first row), the rotor speeds
    at their per-row steady values meanwhile.  Exact for states driven by the duty alone (motor
    lag, input delay); an approximation for states that depend on the rotor speed."""
    nb, N = model.layout.rotor_speed.stop, len(Ue)
    X = np.array(states, float)
    z0 = np.array([model.steady_effect_states(Ue[k], model.p0)[nb:] for k in range(N)])
    X[:, nb:] = z0
    X[:, model.layout.rotor_speed] = _steady(model, X, Ue, W, P)[0]
    step = model.step_function(dt, substeps=2)
    xk, zk = ca.SX.sym("xk", nb), ca.SX.sym("zk", model.nx - nb)
    uk, wk, pk = ca.SX.sym("uk", model.nu), ca.SX.sym("wk", 3), ca.SX.sym("pk", model.np)
    rk, z0k = ca.SX.sym("rk"), ca.SX.sym("z0k", model.nx - nb)
    zn = rk * z0k + (1 - rk) * step(ca.vertcat(xk, zk), uk, wk, pk)[nb:]
    acc = ca.Function("effect_states", [zk, xk, uk, wk, rk, z0k, pk], [zn]).mapaccum("effect_run", N - 1)
    Z = np.asarray(acc(z0[0], X[:-1, :nb].T, Ue[:-1].T, W[:-1].T, r[None, 1:], z0[1:].T, P[:, 1:])).T
    X[:, nb:] = np.vstack([z0[:1], Z])
    return X


def estimate_rotor_speeds(model, log, states, U, W, reset=None) -> RotorSpeedEstimate:
    """Rotor speeds the nominal model gives under the logged commands (and voltage).

    From the steady state at the first row of each contiguous piece, the model's rotor equation
    is integrated along the log (implicit trapezoid rule, each row's duty held to the next row,
    the logged rigid-body states fixed), so the motor's lag is in the estimate.

    Parameters
    ----------
    model : Model
        The nominal model.
    log : FlightLog
        For the ``battery_voltage`` column [V] where it has one.
    states : ndarray (N, nx)
        Logged states (rotor-speed block ignored).
    U : ndarray (N, n)
        Logged duties [-].
    W : ndarray (N, 3)
        Wind NED [m/s].
    reset : ndarray (N,), optional
        1 at the first row of each contiguous piece (default: row 0 only).

    Returns
    -------
    RotorSpeedEstimate
    """
    Vb = float(model.vehicle.battery_voltage)
    N = len(U)
    if "battery_voltage" in log and np.all(np.asarray(log["battery_voltage"]) > 0):
        scale = np.asarray(log["battery_voltage"], float) / Vb
        volt = "the logged battery_voltage"
    else:
        scale = np.ones(N)
        volt = f"the vehicle's nominal {Vb:g} V (the log has no battery voltage)"
    Ue = U * scale[:, None]
    P = np.repeat(np.asarray(model.p0, float)[:, None], N, axis=1)
    r = np.zeros(N) if reset is None else np.asarray(reset, float)
    r[0] = 1.0
    dt = float(np.median(np.diff(np.asarray(log.t, float))))
    states = np.array(states, float)
    nb = model.layout.rotor_speed.stop
    if model.nx > nb:       # effects with states of their own (a carried motor lag): along the log first
        states = _with_effect_states(model, states, Ue, W, P, r, dt)
    sss, res, tau = _steady(model, states, Ue, W, P)
    acc = _trapezoid_step(model, dt).mapaccum("rotor_run", N - 1)
    before, after = states[:-1].T, states[1:].T          # each log interval's two rows
    S = np.asarray(acc(sss[0], before, after, Ue[:-1].T, W[:-1].T, W[1:].T, r[None, 1:], sss[1:].T,
                       P[:, 1:])).T
    sigma = np.vstack([sss[:1], S])
    settle = SETTLE * tau
    note = (f"rotor speeds not measured: estimated through the motor model (its rotor equation integrated "
            f"along the log under the logged commands and {volt}; the first {settle:.2g} s of each piece, "
            f"{SETTLE:g} rotor time constants, unused); channels Q_1..Q_{model.layout.n_rotors} unavailable, "
            f"the body force and moment channels locate the gap")
    return RotorSpeedEstimate(sigma, volt, note, res, tau, settle)


def channel_mask(n_rotors: int, rotor_speed_measured: bool) -> np.ndarray:
    """Which residual channels (``F_x..M_z``, ``Q_1..Q_n``) the log supports."""
    return np.r_[np.ones(6, bool), np.full(int(n_rotors), bool(rotor_speed_measured))]
