"""The equation error: the model's smoothed derivatives against the log's modulating-function
derivatives, expressed as physical forces and moments (the residual channels).

:class:`Evaluator` wraps the model's own CasADi function for one log (per-sample derivatives
and their parameter Jacobian, effect states propagated along the log with the model's RK4 step);
:func:`residual_channels` and :func:`residual_jacobian` turn them into channels
(:func:`~tailsitter_opt.diagnosis.channels.channels_for`).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from tailsitter_opt.diagnosis.data import derivative_rows
from tailsitter_opt.model.dynamics import Model

__all__ = ["Evaluator", "residual_channels", "residual_jacobian", "steady_effect_states"]


def residual_channels(data, model: Model, G: np.ndarray) -> np.ndarray:
    """Residual channels (M, 6 + n_rotors) [N, N m] from per-sample model derivatives G (N, 6 + n_rotors).

    Parameters
    ----------
    data : LogData or DataView
        The prepared log (measured derivatives, attitudes at the centres).
    model : Model
        The model (its vehicle's mass and inertias).
    G : ndarray
        Model derivatives of velocity [m/s^2], body rates [rad/s^2], rotor speeds [rad/s^2].

    Returns
    -------
    ndarray
        ``m R^T (D_v - P_v)`` [N], ``I (D_omega - P_omega)`` [N m], ``I_r (D_sigma - P_sigma)`` [N m].
    """
    veh = model.vehicle
    P = data.Hs @ G
    ra = data.Dv - P[:, 0:3]
    rF = veh.mass * np.einsum("kji,kj->ki", data.Rc, ra)
    rM = (data.Dw - P[:, 3:6]) @ np.asarray(veh.inertia).T
    rQ = veh.rotor_inertia * (data.Dsig - P[:, 6:])
    return np.hstack([rF, rM, rQ]) * data.available      # unavailable channels (unmeasured rotor speeds): 0


def residual_jacobian(data, model: Model, JG: np.ndarray) -> np.ndarray:
    """d residual / d p, shape (M, channels, np), from per-sample dG/dp (N, channels, np)."""
    veh = model.vehicle
    N, nr, npar = JG.shape
    P = (data.Hs @ JG.reshape(N, nr * npar)).reshape(-1, nr, npar)
    JF = -veh.mass * np.einsum("kji,kjp->kip", data.Rc, P[:, 0:3])
    JM = -np.einsum("ij,kjp->kip", np.asarray(veh.inertia), P[:, 3:6])
    JQ = -veh.rotor_inertia * P[:, 6:]
    return np.concatenate([JF, JM, JQ], axis=1) * data.available[None, :, None]


def steady_effect_states(model: Model, u, p) -> np.ndarray:
    """A full state vector whose effect states are each effect's steady values at duty ``u``."""
    x = np.zeros(model.nx)
    lay = model.layout
    off = 0
    for e in model.effects:
        pe = {q.name: p[off + j] for j, q in enumerate(e.parameters)}
        off += len(e.parameters)
        if len(e.states):
            x[lay.slice(e.name)] = e.steady_states(u, pe)
    return x


class Evaluator:
    """CasADi functions of one model on one log: per-sample derivatives (and d/dp), effect states."""

    def __init__(self, model: Model, data):
        self.model = model
        self.data = data
        N, nb = data.N, data.nxb
        nz = model.nx - nb
        self.nz = nz
        npar = model.np
        rows = derivative_rows(model.layout)
        xs, us, ws, ps = model.sym.x, model.sym.u, model.sym.w, model.sym.p
        xd = model.f(xs, us, ws, ps)
        g = ca.Function("g", [xs, us, ws, ps], [xd[rows]])
        if npar:
            gj = ca.Function("gj", [xs, us, ws, ps], [xd[rows], ca.jacobian(xd[rows], ps)])
        X = ca.MX.sym("X", nb, N)
        Ub = ca.MX.sym("Ub", model.nu, N)
        Uk = ca.MX.sym("Uk", model.nu, N)
        Wm = ca.MX.sym("W", 3, N)
        P = ca.MX.sym("p", npar)
        Z0 = ca.MX.sym("Z0", max(nz, 1), N)
        Rs = ca.MX.sym("reset", 1, N)
        ins = [X, Ub, Uk, Wm, Z0, Rs, P]
        if nz:
            step = model.step_function(data.dt, substeps=2)
            xk, zk = ca.SX.sym("xk", nb), ca.SX.sym("zk", nz)
            uk, wk, pk = ca.SX.sym("uk", model.nu), ca.SX.sym("wk", 3), ca.SX.sym("pk", npar)
            rk, z0k = ca.SX.sym("rk"), ca.SX.sym("z0k", nz)
            zn = step(ca.vertcat(xk, zk), uk, wk, pk)[nb:]
            zn = rk * z0k + (1 - rk) * zn
            acc = ca.Function("acc", [zk, xk, uk, wk, rk, z0k, pk], [zn])
            macc = acc.mapaccum("macc", N - 1)
            Zr = macc(Z0[:, 0], X[:, :-1], Uk[:, :-1], Wm[:, :-1], Rs[:, 1:], Z0[:, 1:], ca.repmat(P, 1, N - 1))
            Z = ca.horzcat(Z0[:, 0], Zr)
            Xf = ca.vertcat(X, Z)
        else:
            Z = ca.MX(0, N)
            Xf = X
        G = g.map(N)(Xf, Ub, Wm, ca.repmat(P, 1, N))
        if nz:
            self.fG = ca.Function("G", ins, [G, Z])
            if npar:
                self.fJ = ca.Function("GJ", ins, [G, ca.jacobian(ca.vec(G), P)])
        else:
            # no effect states: call the mapped SX functions directly (no MX wrapper)
            self.gmap = g.map(N)
            if npar:
                self.gjmap = gj.map(N)

    def _args(self, X=None):
        d, m = self.data, self.model
        X = d.X if X is None else X
        if self.nz:
            z0 = np.zeros((d.N, self.nz))
            for a, _ in d.pieces:
                z0[a] = steady_effect_states(m, d.U[a], m.p0)[d.nxb:]
            # reset rows use steady states (may depend on p only weakly: fixed at p0)
            Z0 = z0.T
        else:
            Z0 = np.zeros((1, d.N))
        return [X.T, d.Ubar.T, d.U.T, d.W.T, Z0, d.reset[None, :]]

    def G(self, p, X=None):
        """Per-sample model derivatives (N, channels) and effect states (N, nz) at parameters ``p``."""
        p = np.asarray(p, float)
        if self.nz:
            G, Z = self.fG(*self._args(X), p)
            return np.asarray(G).T, np.asarray(Z).T
        d = self.data
        X = d.X if X is None else X
        G = self.gmap(X.T, d.Ubar.T, d.W.T, np.repeat(p[:, None], d.N, axis=1))
        return np.asarray(G).T, np.zeros((d.N, 0))

    def GJ(self, p):
        """Per-sample derivatives (N, channels) and their Jacobian in ``p`` (N, channels, np)."""
        d = self.data
        p = np.asarray(p, float)
        nr = 6 + self.model.layout.n_rotors
        if self.nz:
            G, J = self.fJ(*self._args(), p)
            return np.asarray(G).T, np.asarray(J).reshape(d.N, nr, -1)
        G, J = self.gjmap(d.X.T, d.Ubar.T, d.W.T, np.repeat(p[:, None], d.N, axis=1))
        # the map stacks per-sample (nr x np) blocks horizontally: (nr, N*np)
        return np.asarray(G).T, np.asarray(J).reshape(nr, d.N, p.size).transpose(1, 0, 2)
