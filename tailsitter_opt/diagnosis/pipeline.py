"""Sim-to-real gap diagnosis: where the model misses a flight log, which unmodelled effect
explains it, and how far the gap shrinks once that effect is added.

>>> import tailsitter_opt as tso
>>> res = tso.diagnose("flight.csv", tso.load_vehicle())      # doctest: +SKIP
>>> print(res.summary())                                        # doctest: +SKIP

Method
------
Equation error (where the gap lies, and the fits)
    The measured derivatives of velocity (NED), body rates and rotor speeds are taken with a
    *modulating function*: a Hann window ``h`` of width ``window_s`` (default 0.15 s, a low-pass
    with its first zero near 1 / (0.5 window) ~ 13 Hz): ``D_k = -sum_j h'(tau_j) x_{k+j} dt``.
    The model's derivatives ``f(x_j, u_j, w_j, p)`` (the model's own CasADi function, one call per
    sample) are smoothed by the same window, ``P_k = sum_j h(tau_j) f_j dt``.  By integration by
    parts ``D_k = P_k`` exactly for a perfect model and noise-free data (up to quadrature error),
    so no numerical differentiation of noisy data and no phase lag between the two.  The inputs
    are taken as held over each sample interval (zero-order hold): sample ``k`` uses the mean of
    ``u_{k-1}`` and ``u_k``, which is the trapezoid rule for the piecewise-constant input.
    The residuals are expressed as physical forces and moments:

    * ``F_x, F_y, F_z`` [N]: ``m R_k^T (D_v - P_v)``, body axes;
    * ``M_x, M_y, M_z`` [N m]: ``I (D_omega - P_omega)``, body axes;
    * ``Q_1..Q_4`` [N m]: ``I_r (D_sigma - P_sigma)``, the unexplained torque on each rotor.

Noise level and the "no significant gap" test
    The white-noise level of each logged state is estimated from its fourth difference (robust:
    median absolute deviation; a fourth difference removes any cubic trend).  A fresh draw of
    that noise is added to the logged states and pushed through the residual computation
    (``n_noise_draws`` times): the spread gives each channel's noise floor ``s_c`` [N or N m]
    and, from its autocorrelation, the effective number of independent samples ``n_eff``.
    A channel has a *significant gap* when ``F_c = mean(r_c^2) / s_c^2`` exceeds 1 by more than
    ``z_threshold`` standard errors (``sqrt(2 / n_eff)``, one-sided; default 4, i.e. p < 3e-5
    per channel, Bonferroni-safe over the ten channels) AND by more than ``min_excess`` (default
    0.15: the gap's mean square at least 15 % of the noise's, so that quadrature error and
    slightly coloured noise do not count).  The test runs on all data and again on each regime
    (hover, transition, cruise) and near the ground (CG below ``near_ground_m``), each subset
    with its own noise floor from the same draws (noise propagates differently in each regime).
    Assumption: the logged states' noise is white; an estimator's low-frequency error would be
    seen as gap.

Resolution floor (clean logs)
    The noise floor alone is ~0 for simulator logs and tiny for very clean ones, and the method
    has its own error: quadrature of the window integrals and dynamics within a sample interval
    (e.g. a rotor spinning up during one 8 ms hold).  That error is *measured*: the nominal model
    is re-integrated (its own RK4 step) from the logged states over short overlapping segments
    (``4 K + 1`` samples, restarted from the log so the copy stays on the flown trajectory) under
    the logged held inputs and winds; that synthetic copy is exactly consistent with the nominal
    model, and its residual after the same filtering is the method's resolution ``s_res``
    (:func:`_resolution_floor`).  The floor of every test, score and normalisation is
    ``s^2 = s_noise^2 + s_res^2`` (per channel, and per subset for the subset tests): a gap is
    significant only above both.  For noisy logs ``s_res`` is negligible.

Input timing
    The equation error assumes each logged input is held until the next row.  When the log's
    sidecar gives a control rate faster than the log's sample rate, the controller changed the
    inputs between rows, unlogged: the equation error is biased (mostly in ``Q_1..Q_4``) and a
    gap may be spurious.  The diagnosis then warns (``UserWarning`` and a note), records it in
    ``gap["input_hold"]`` and marks a significant verdict as unreliable.

Candidates, fits and scores
    The log is cut into blocks of ``segment_s`` (3 s); every third block is held out.  For each
    candidate effect a model ``Model(vehicle, effects=[candidate])`` is built and its parameters
    fitted on the training blocks: bounded nonlinear least squares on the floor-normalised
    residuals (scipy's trust-region-reflective solver) with the exact Jacobian from CasADi.
    Effect states (e.g. a motor lag) are propagated along the log with the model's own RK4 step.
    The parameter covariance is the heteroscedasticity and autocorrelation consistent
    (Newey-West) sandwich, so the intervals (95 %, +-1.96 sd) account for the correlation the
    window filter puts between neighbouring samples.  A parameter is flagged *not identifiable*
    when its interval is wider than half its bound range, or the scaled Jacobian is rank
    deficient.  Noise in the logged states biases the fit (errors in variables); this is
    estimated by SIMEX with one extra noise level (a fresh noise draw, one Gauss-Newton step;
    Cook & Stefanski 1994): the reported ``value`` is the bias-corrected estimate, ``fitted`` the
    least-squares one (used for re-simulation), and the bias is added to the interval's spread.
    Candidates are scored on the held-out blocks, in the *gap region* (the significant channels,
    on all data or, if the gap is local, in the subset where it is largest), and ranked by the
    normalised residual mean square there: ``share = 1 - RMSE_with / RMSE_without`` (the issue's
    measure) and the noise-corrected ``excess_explained = 1 - (MS_with - 1) / (MS_without - 1)``
    (capped at 1), MS the mean square of the floor-normalised residual.  A candidate *explains* the gap when
    the gap is significant and ``excess_explained >= explain_threshold`` (0.5).  When no single
    candidate does, pairs of the best ``n_pair_candidates`` are fitted jointly.  Each entry has an
    ``assessment``: ``explains``, ``explains part``, ``no improvement``, ``worsens the fit`` (held-out
    RMSE up by more than 1 % and MS up by more than ``min_excess`` floors) or, when there is no
    significant gap, ``no significant gap to explain``.  When most candidates worsen the fit, a
    note says the gap may be an artefact of the data rather than a missing effect.

Rollouts
    From logged states, the model is rolled out open loop under the logged inputs and winds
    for each horizon (0.1, 0.5, 1 s) from start points every ``rollout_stride_s`` in the
    held-out blocks; errors in position [m], velocity [m/s], attitude [rad] (angle of the
    error rotation), rates [rad/s] and rotor speeds [rad/s].  A tail-sitter is open-loop
    unstable, so long-horizon errors grow even for a perfect model with noisy initial states;
    they are reported before and after, not used for ranking.

Wind
    Wind columns ``wind_n/e/d`` are used when the log has them (the simulator writes the true
    wind); otherwise still air is assumed and the report says so.
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

import tailsitter_opt.model.attitude as att
from tailsitter_opt.io.flightlog import FlightLog, read_log
from tailsitter_opt.model.dynamics import Model
from tailsitter_opt.model.effects import Effect

__all__ = ["diagnose", "DiagnosisResult", "DiagnosisSettings",
           "CHANNELS", "REGIMES"]

CHANNELS = ["F_x", "F_y", "F_z", "M_x", "M_y", "M_z", "Q_1", "Q_2", "Q_3", "Q_4"]
CHANNEL_UNITS = {"F_x": "N", "F_y": "N", "F_z": "N", "M_x": "N m", "M_y": "N m", "M_z": "N m",
                 "Q_1": "N m", "Q_2": "N m", "Q_3": "N m", "Q_4": "N m"}
REGIMES = ("hover", "transition", "cruise")


@dataclass
class DiagnosisSettings:
    """Tuning of :func:`diagnose` (see the module docstring for the meaning of each)."""
    window_s: float = 0.15              # [s] Hann modulating window
    segment_s: float = 3.0              # [s] block length of the train / held-out split
    heldout_every: int = 3              # every n-th block is held out
    horizons_s: tuple = (0.1, 0.5, 1.0)  # [s] rollout horizons
    rollout_stride_s: float = 0.25      # [s] between rollout start points
    z_threshold: float = 4.0            # one-sided standard errors for a significant gap
    min_excess: float = 0.15            # least gap mean square / noise mean square
    explain_threshold: float = 0.5      # least noise-corrected share for "explains"
    n_pair_candidates: int = 3          # best singles tried in pairs when none explains
    pairs: bool = True
    n_noise_draws: int = 3
    hover_pitch_deg: float = 70.0       # pitch above: hover (unless fast)
    cruise_pitch_deg: float = 35.0      # pitch below: cruise
    near_ground_m: float = 2.0          # [m] CG height (above p_d = 0) counted as near the ground
    max_nfev: int = 30
    seed: int = 0


# ============================================================================ data preparation
class _Data:
    """A log turned into arrays, its contiguous pieces, filter matrices and splits."""

    def __init__(self, log: FlightLog, model: Model, st: DiagnosisSettings):
        self.log = log
        t = np.asarray(log.t, float)
        self.t = t
        self.N = N = t.size
        self.dt = dt = log.dt
        nb = 13 + model.vehicle.n_rotors
        self.nxb = nb
        self.X = log.states(model)[:, :nb].copy()
        self.U = log.inputs().astype(float)
        self.has_wind = all(f"wind_{a}" in log for a in "ned")
        self.W = log.wind().astype(float)
        # contiguous pieces (split at gaps and at any step > 1.5 dt)
        brk = np.flatnonzero(np.diff(t) > 1.5 * dt) + 1
        starts = np.r_[0, brk]
        ends = np.r_[brk, N]
        self.pieces = [(int(a), int(b)) for a, b in zip(starts, ends)]
        self.piece_id = np.zeros(N, int)
        self.reset = np.zeros(N)
        for i, (a, b) in enumerate(self.pieces):
            self.piece_id[a:b] = i
            self.reset[a] = 1.0
        Ub = self.U.copy()
        prev = np.vstack([self.U[:1], self.U[:-1]])
        inside = self.reset == 0
        Ub[inside] = 0.5 * (self.U[inside] + prev[inside])
        self.Ubar = Ub
        # modulating-function filter
        K = max(2, int(round(st.window_s / dt / 2)))
        self.K = K
        j = np.arange(-K, K + 1)
        Tw = 2 * (K + 1) * dt
        tau = j * dt
        h = np.cos(np.pi * tau / Tw) ** 2
        h /= h.sum() * dt
        dh = -np.pi / Tw * np.sin(2 * np.pi * tau / Tw)
        dh /= -(dh * tau).sum() * dt          # exact for a linear signal
        self.h, self.dh = h, dh
        centres = []
        for a, b in self.pieces:
            centres.extend(range(a + K, b - K))
        self.centres = c = np.asarray(centres, int)
        M = c.size
        if M < 20:
            raise ValueError(f"flight log too short for the diagnosis: {M} usable samples (need contiguous "
                             f"stretches longer than the {st.window_s} s window)")
        rows = np.repeat(np.arange(M), 2 * K + 1)
        cols = (c[:, None] + j[None, :]).ravel()
        self.Hs = sparse.csr_matrix((np.tile(h * dt, M), (rows, cols)), shape=(M, N))
        self.Ds = sparse.csr_matrix((np.tile(-dh * dt, M), (rows, cols)), shape=(M, N))
        q = self.X[:, 6:10]
        self.R = att.quat_to_dcm(q)                      # (N, 3, 3)
        self.Rc = self.R[c]
        # train / held-out split on blocks of segment_s
        lab = np.zeros(N, int)
        blk = 0
        for a, b in self.pieces:
            nblk = max(1, int(round((t[b - 1] - t[a]) / st.segment_s)))
            edges = np.linspace(a, b, nblk + 1).astype(int)
            for e0, e1 in zip(edges[:-1], edges[1:]):
                lab[e0:e1] = 1 if (blk % st.heldout_every) == st.heldout_every - 1 else 0
                blk += 1
        self.label = lab
        win = lab[cols].reshape(M, -1)
        self.train = np.flatnonzero(win.max(axis=1) == 0)
        self.test = np.flatnonzero(win.min(axis=1) == 1)
        if self.test.size < 10 or self.train.size < 10:
            # too short for blocks: alternate halves
            half = M // 2
            self.train, self.test = np.arange(half), np.arange(half + K, M)
        # measured derivatives (no parameter dependence)
        self.Dv = self.Ds @ self.X[:, 3:6]
        self.Dw = self.Ds @ self.X[:, 10:13]
        self.Dsig = self.Ds @ self.X[:, 13:nb]


def _measured_minus(data: _Data, model: Model, G: np.ndarray) -> np.ndarray:
    """Residual channels (M, 10) [N, N m] from per-sample model derivatives G (N, 10)."""
    veh = model.vehicle
    P = data.Hs @ G
    ra = data.Dv - P[:, 0:3]
    rF = veh.mass * np.einsum("kji,kj->ki", data.Rc, ra)
    rM = (data.Dw - P[:, 3:6]) @ np.asarray(veh.inertia).T
    rQ = veh.rotor_inertia * (data.Dsig - P[:, 6:])
    return np.hstack([rF, rM, rQ])


def _jac_channels(data: _Data, model: Model, JG: np.ndarray) -> np.ndarray:
    """d residual / d p, shape (M, 10, np), from per-sample dG/dp (N, 10, np)."""
    veh = model.vehicle
    N, nr, npar = JG.shape
    P = (data.Hs @ JG.reshape(N, nr * npar)).reshape(-1, nr, npar)
    JF = -veh.mass * np.einsum("kji,kjp->kip", data.Rc, P[:, 0:3])
    JM = -np.einsum("ij,kjp->kip", np.asarray(veh.inertia), P[:, 3:6])
    JQ = -veh.rotor_inertia * P[:, 6:]
    return np.concatenate([JF, JM, JQ], axis=1)


# ============================================================================ model evaluation
class _Evaluator:
    """CasADi functions of one model on one log: per-sample derivatives (and d/dp), effect states."""

    def __init__(self, model: Model, data: _Data):
        self.model = model
        self.data = data
        N, nb = data.N, data.nxb
        nz = model.nx - nb
        self.nz = nz
        npar = model.np
        rows = list(range(3, 6)) + list(range(10, 13)) + list(range(13, nb))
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
                z0[a] = m_steady(m, d.U[a], m.p0)[d.nxb:]
            # reset rows use steady states (may depend on p only weakly: fixed at p0)
            Z0 = z0.T
        else:
            Z0 = np.zeros((1, d.N))
        return [X.T, d.Ubar.T, d.U.T, d.W.T, Z0, d.reset[None, :]]

    def G(self, p, X=None):
        p = np.asarray(p, float)
        if self.nz:
            G, Z = self.fG(*self._args(X), p)
            return np.asarray(G).T, np.asarray(Z).T
        d = self.data
        X = d.X if X is None else X
        G = self.gmap(X.T, d.Ubar.T, d.W.T, np.repeat(p[:, None], d.N, axis=1))
        return np.asarray(G).T, np.zeros((d.N, 0))

    def GJ(self, p):
        d = self.data
        p = np.asarray(p, float)
        nr = 6 + self.model.vehicle.n_rotors
        if self.nz:
            G, J = self.fJ(*self._args(), p)
            return np.asarray(G).T, np.asarray(J).reshape(d.N, nr, -1)
        G, J = self.gjmap(d.X.T, d.Ubar.T, d.W.T, np.repeat(p[:, None], d.N, axis=1))
        # the map stacks per-sample (nr x np) blocks horizontally: (nr, N*np)
        return np.asarray(G).T, np.asarray(J).reshape(nr, d.N, p.size).transpose(1, 0, 2)


def m_steady(model: Model, u, p) -> np.ndarray:
    """A full state vector whose effect states are each effect's steady values at duty ``u``."""
    x = np.zeros(model.nx)
    k = 13 + model.vehicle.n_rotors + (model.vehicle.n_rotors if model.electrical == "dynamic" else 0)
    off = 0
    for e in model.effects:
        pe = {q.name: p[off + j] for j, q in enumerate(e.parameters)}
        off += len(e.parameters)
        ns = len(e.states)
        if ns:
            x[k:k + ns] = e.steady_states(u, pe)
            k += ns
    return x


# ============================================================================ noise, test
def _state_noise(data: _Data) -> np.ndarray:
    """White-noise std of each base state column, from the 4th difference (MAD, per piece)."""
    d4 = []
    for a, b in data.pieces:
        if b - a > 8:
            d4.append(np.diff(data.X[a:b], n=4, axis=0))
    d4 = np.vstack(d4)
    mad = np.median(np.abs(d4 - np.median(d4, axis=0)), axis=0)
    return mad / 0.6745 / math.sqrt(70.0)


def _noise_floor(data, ev_base, r_base, st):
    """Per channel noise std s_c, effective sample count n_eff (on all centres)."""
    rng = np.random.default_rng(st.seed)
    sx = _state_noise(data)
    G0, _ = ev_base.G(ev_base.model.p0)
    draws = []
    for _ in range(st.n_noise_draws):
        Xn = data.X + rng.standard_normal(data.X.shape) * sx
        Xn[:, 6:10] /= np.linalg.norm(Xn[:, 6:10], axis=1, keepdims=True)
        dn = _DataView(data, Xn)
        Gn, _ = ev_base.G(ev_base.model.p0, X=Xn)
        rn = _measured_minus(dn, ev_base.model, Gn) - r_base
        draws.append(rn)
    D = np.stack(draws)                       # (nd, M, 10)
    s = np.sqrt(np.mean(D ** 2, axis=(0, 1)))
    s = np.where(s > 0, s, 1e-12)
    # effective sample size from the autocorrelation (per channel, averaged over draws)
    M = D.shape[1]
    L = min(4 * data.K + 4, M // 4)
    neff = np.zeros(D.shape[2])
    for c in range(D.shape[2]):
        acc = 0.0
        for dd in D[:, :, c]:
            x = dd - dd.mean()
            v = np.dot(x, x)
            rho = np.array([np.dot(x[:-l], x[l:]) / v for l in range(1, L)]) if v > 0 else np.zeros(1)
            acc += 1 + 2 * np.sum(rho ** 2)
        neff[c] = M / (acc / D.shape[0])
    return s, neff, sx, D


def _resolution_floor(data: _Data, model: Model) -> np.ndarray:
    """The residual channels (M, 10) [N, N m] the method itself produces on model-consistent data.

    The nominal model is re-integrated (its own RK4 step, sub-stepped to at most 2.5 ms) over
    short segments of the log, each from the logged state at the segment's start, under the
    logged inputs held over each sample interval and the logged winds: a synthetic copy of the
    log that the nominal model reproduces exactly (to integration error), on the log's own time
    grid and along its manoeuvre.  Each segment spans ``4 K + 1`` samples, so that the windows
    of ``2 K + 1`` centres fit inside it (segments are restarted from the log, so the copy never
    drifts far from the flown trajectory, even on an unstable airframe).  The copy is pushed
    through the same modulating-function derivative and model smoothing; what remains is the
    method's own resolution (quadrature error and dynamics within a sample interval), which a
    real gap must exceed as well as the noise floor.
    """
    nb, K, dt = data.nxb, data.K, data.dt
    veh = model.vehicle
    sub = max(1, int(math.ceil(dt / 2.5e-3 - 1e-9)))
    step = model.step_function(dt, substeps=sub)
    rows = list(range(3, 6)) + list(range(10, 13)) + list(range(13, nb))
    xs, us, ws, ps = model.sym.x, model.sym.u, model.sym.w, model.sym.p
    g = ca.Function("g_floor", [xs, us, ws, ps], [model.f(xs, us, ws, ps)[rows]])
    pos = np.full(data.N, -1, int)                      # sample index -> row of centres
    pos[data.centres] = np.arange(data.centres.size)
    out = np.zeros((data.centres.size, len(CHANNELS)))
    done = np.zeros(data.centres.size, bool)
    groups = {}                                         # segment length -> start indices
    for a, b in data.pieces:
        n = b - a
        if n < 2 * K + 1:
            continue
        Ls = min(4 * K + 1, n)
        st_ = list(range(a, b - Ls + 1, Ls - 2 * K))
        if st_[-1] != b - Ls:
            st_.append(b - Ls)
        groups.setdefault(Ls, []).extend(st_)
    for Ls, starts in groups.items():
        starts = np.asarray(starts, int)
        S = starts.size
        roll = step.mapaccum("roll_segment", Ls - 1).map(S)
        idx = starts[:, None] + np.arange(Ls)[None, :]           # (S, Ls)
        x0 = np.zeros((model.nx, S))
        x0[:nb] = data.X[starts].T
        Us = data.U[idx[:, :-1]].reshape(-1, model.nu).T
        Ws = data.W[idx[:, :-1]].reshape(-1, 3).T
        Xr = np.asarray(roll(x0, Us, Ws, np.zeros((model.np, S * (Ls - 1)))))
        Xs = np.concatenate([x0[:nb].T[:, None, :], Xr[:nb].reshape(nb, S, Ls - 1).transpose(1, 2, 0)], axis=1)
        Xa = np.zeros((model.nx, S * Ls))
        Xa[:nb] = Xs.reshape(S * Ls, nb).T
        G = np.asarray(g.map(S * Ls)(Xa, data.Ubar[idx].reshape(-1, model.nu).T, data.W[idx].reshape(-1, 3).T,
                                     np.zeros((model.np, S * Ls)))).T.reshape(S, Ls, -1)
        # windows of the centres inside each segment: (S, Ls - 2K, channel, 2K + 1)
        Gw = np.lib.stride_tricks.sliding_window_view(G, 2 * K + 1, axis=1)
        Xw = np.lib.stride_tricks.sliding_window_view(Xs[:, :, rows], 2 * K + 1, axis=1)
        P = np.einsum("j,sncj->snc", data.h * dt, Gw)
        Dm = np.einsum("j,sncj->snc", -data.dh * dt, Xw)
        Rc = att.quat_to_dcm(Xs[:, K:Ls - K, 6:10].reshape(-1, 4)).reshape(S, Ls - 2 * K, 3, 3)
        e = Dm - P
        rF = veh.mass * np.einsum("snji,snj->sni", Rc, e[..., 0:3])
        rM = e[..., 3:6] @ np.asarray(veh.inertia).T
        rQ = veh.rotor_inertia * e[..., 6:]
        r = np.concatenate([rF, rM, rQ], axis=-1)
        ci = pos[idx[:, K:Ls - K]]                               # (S, Ls - 2K) centre rows
        for srow in range(S):
            m = (ci[srow] >= 0) & ~done[np.maximum(ci[srow], 0)]
            out[ci[srow][m]] = r[srow][m]
            done[ci[srow][m]] = True
    return np.where(np.isfinite(out), out, 0.0)


class _DataView:
    """The same log with other state values (for the noise draws)."""

    def __init__(self, data, X):
        self.__dict__.update(data.__dict__)
        self.X = X
        self.Dv = data.Ds @ X[:, 3:6]
        self.Dw = data.Ds @ X[:, 10:13]
        self.Dsig = data.Ds @ X[:, 13:data.nxb]
        self.Rc = att.quat_to_dcm(X[data.centres, 6:10])


def _gap_stats(r, s, neff, idx, st, D=None, Rr=None):
    """Per channel mean-square ratio F, z score, significance.  ``s`` is the floor (noise and
    resolution combined); where the noise draws ``D`` and the resolution residual ``Rr`` are
    given, the floor of the subset ``idx`` is taken from them instead (the noise propagates
    differently in each regime, and the method's resolution differs too)."""
    if D is not None:
        sn2 = np.mean(D[:, idx] ** 2, axis=(0, 1))
        sr2 = np.mean(Rr[idx] ** 2, axis=0) if Rr is not None else 0.0
        s = np.sqrt(sn2 + sr2)
        s = np.where(s > 0, s, 1e-12)
    rn = r[idx] / s
    F = np.mean(rn ** 2, axis=0)
    frac = idx.size / r.shape[0]
    se = np.sqrt(2.0 / np.maximum(neff * frac, 1.0) * (1 + 1.0 / st.n_noise_draws))
    z = (F - 1) / se
    sig = (z > st.z_threshold) & (F > 1 + st.min_excess)
    return F, z, sig


# ============================================================================ fitting
@dataclass
class _Fit:
    names: list
    effects: list
    model: Model
    evaluator: _Evaluator
    p: np.ndarray
    sd: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    identifiable: np.ndarray
    at_bound: np.ndarray
    status: str
    nfev: int
    r: np.ndarray           # residual channels (M, 10) at the fit
    train_ms: float
    test_ms: float
    test_rmse: float
    fit_s: float
    correlation: np.ndarray | None = None
    p_corrected: np.ndarray | None = None
    bias: np.ndarray | None = None


def _fit(effects, vehicle, data, s, st, x0=None, noise=None) -> _Fit:
    t0 = time.perf_counter()
    model = Model(vehicle, effects=list(effects))
    ev = _Evaluator(model, data)
    tr = data.train
    lo, hi = model.p_lower.copy(), model.p_upper.copy()
    p0 = np.clip(model.p0 if x0 is None else x0, lo, hi)
    span = np.where(hi > lo, hi - lo, 1.0)
    cache = {}

    def evaluate(p, need_jac):
        key = p.tobytes()
        if key not in cache or (need_jac and cache[key][1] is None):
            if key not in cache:
                cache.clear()
            if need_jac:
                G, J = ev.GJ(p)
                cache[key] = (_measured_minus(data, model, G), _jac_channels(data, model, J))
            else:
                G, _ = ev.G(p)
                cache[key] = (_measured_minus(data, model, G), None)
        return cache[key]

    def fun(p):
        r, _ = evaluate(p, True)      # trf asks for the Jacobian at most accepted points
        return (r[tr] / s).ravel()

    def jac(p):
        _, Jr = evaluate(p, True)
        return (Jr[tr] / s[None, :, None]).reshape(-1, p.size)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = least_squares(fun, p0, jac=jac, bounds=(lo, hi), method="trf", x_scale=span,
                            max_nfev=st.max_nfev, xtol=1e-7, ftol=1e-8, gtol=1e-8)
    p = sol.x
    r, Jr = evaluate(p, True)
    # Newey-West sandwich covariance on the training residuals
    Jt = Jr[tr] / s[None, :, None]           # (Mt, 10, np)
    rt = r[tr] / s                           # (Mt, 10)
    A = np.einsum("kcp,kcq->pq", Jt, Jt)
    g = np.einsum("kcp,kc->kp", Jt, rt)     # per-sample scores
    g = g - g.mean(axis=0)
    L = 2 * data.K + 2
    Om = g.T @ g
    for l in range(1, L + 1):
        w = 1 - l / (L + 1)
        C = g[:-l].T @ g[l:]
        Om += w * (C + C.T)
    Sc = np.diag(1 / span)
    As = Sc @ A @ Sc
    sv = np.linalg.svd(As, compute_uv=False)
    rank_def = sv.min() < 1e-9 * sv.max() if sv.size else False
    Ainv = np.linalg.pinv(A)
    cov = Ainv @ Om @ Ainv
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    corr = cov / np.outer(sd, sd) if sd.size and np.all(sd > 0) else None
    # errors-in-variables bias (noise in the logged states): SIMEX with one extra noise level.
    # A fresh noise draw doubles the noise variance; the Gauss-Newton step it causes is the bias
    # increment b, and the linear extrapolation to zero noise is p - b (Cook & Stefanski 1994).
    b = np.zeros_like(p)
    if noise is not None and p.size:
        sx, rng = noise
        steps = []
        for _ in range(st.n_noise_draws):
            Xn = data.X + rng.standard_normal(data.X.shape) * sx
            Xn[:, 6:10] /= np.linalg.norm(Xn[:, 6:10], axis=1, keepdims=True)
            dn = _DataView(data, Xn)
            Gn, _ = ev.G(p, X=Xn)
            rn = (_measured_minus(dn, model, Gn)[tr] / s).ravel()
            Jf = Jt.reshape(-1, p.size)
            steps.append(-np.linalg.lstsq(Jf, rn, rcond=None)[0])
        b = np.mean(steps, axis=0)
    pc = np.clip(p - b, lo, hi)
    sd = np.sqrt(sd ** 2 + b ** 2)
    half = 1.96 * sd
    ident = (half < 0.5 * span) & (not rank_def)
    atb = (p - lo < 1e-6 * span) | (hi - p < 1e-6 * span)
    ms_tr = float(np.mean((r[tr] / s) ** 2))
    ms_te = float(np.mean((r[data.test] / s) ** 2))
    return _Fit([e.name for e in effects], list(effects), model, ev, p, sd, pc - half, pc + half, ident, atb,
                f"{sol.status}: {sol.message}", int(sol.nfev), r, ms_tr, ms_te, math.sqrt(ms_te),
                time.perf_counter() - t0, corr, pc, b)


# ============================================================================ regimes, rollouts
def _flight_condition(data: _Data, model: Model):
    """Per-sample airspeed, alpha, pitch, mean advance ratio, from the model's outputs."""
    N = data.N
    out = model.outputs.map(N)(data.X.T, data.U.T, data.W.T, ca.repmat(ca.DM(model.p0), 1, N))
    o = dict(zip(model.output_names, out))
    V = np.asarray(o["airspeed"]).ravel()
    alpha = np.asarray(o["alpha"]).ravel()
    J = np.asarray(o["advance_ratio"]).mean(axis=0)
    eul = np.asarray(o["euler_zxy"])
    return dict(airspeed=V, alpha=alpha, pitch=eul[0], roll=eul[1], advance_ratio=J)


def _subsets(data, regimes, st):
    """Where the gap test also looks (besides all data): each regime and near the ground."""
    reg_c = regimes[data.centres]
    out = {rg: np.flatnonzero(reg_c == rg) for rg in REGIMES}
    h = -data.X[data.centres, 2]
    out["near_ground"] = np.flatnonzero(h < st.near_ground_m)
    return {k: v for k, v in out.items() if v.size >= 4 * (2 * data.K + 1) and v.size < reg_c.size}


def _regime(cond, st):
    pitch = np.degrees(cond["pitch"])
    reg = np.full(pitch.size, "transition", dtype=object)
    reg[pitch >= st.hover_pitch_deg] = "hover"
    reg[pitch <= st.cruise_pitch_deg] = "cruise"
    return reg


_BINS = {
    "pitch_deg": [-180, 0, 20, 35, 50, 70, 80, 180],
    "alpha_deg": [-180, -30, -10, 0, 10, 30, 60, 180],
    "airspeed_mps": [0, 2, 4, 6, 8, 10, 13, 100],
    "advance_ratio": [-10, 0.05, 0.15, 0.3, 0.45, 0.6, 10],
}


def _rollouts(model, p, data, st, z_of=None):
    """Open-loop rollout errors at each horizon from held-out start points."""
    dt = data.dt
    out = {}
    step = model.step_function(dt, substeps=2)
    nb = data.nxb
    stride = max(1, int(round(st.rollout_stride_s / dt)))
    for hs in st.horizons_s:
        H = max(1, int(round(hs / dt)))
        starts = [k for k in range(0, data.N - H, stride)
                  if data.label[k] == 1 and data.piece_id[k] == data.piece_id[k + H]
                  and data.label[k:k + H + 1].min() == 1]
        if not starts:
            out[f"{hs:g}"] = None
            continue
        S = len(starts)
        roll = step.mapaccum("roll", H)
        x0 = np.zeros((model.nx, S))
        x0[:nb] = data.X[starts].T
        for i, k in enumerate(starts):
            x0[nb:, i] = (z_of[k] if z_of is not None and z_of.shape[1] else m_steady(model, data.U[k], p)[nb:])
        idx = np.array(starts)[:, None] + np.arange(H)[None, :]
        Us = data.U[idx].reshape(-1, model.nu).T        # (nu, S*H), start-major
        Ws = data.W[idx].reshape(-1, 3).T
        F = roll.map(S)
        Xr = np.asarray(F(x0, Us, Ws, np.tile(np.asarray(p, float)[:, None], (1, S * H))))
        xe = Xr.reshape(model.nx, S, H)[:, :, -1].T          # (S, nx) state at t_k + H dt
        xt = data.X[np.array(starts) + H]
        ok = np.isfinite(xe).all(axis=1)
        e = {}
        if ok.any():
            xe, xt2 = xe[ok], xt[ok]
            e["position_m"] = float(np.sqrt(np.mean(np.sum((xe[:, 0:3] - xt2[:, 0:3]) ** 2, axis=1))))
            e["velocity_mps"] = float(np.sqrt(np.mean(np.sum((xe[:, 3:6] - xt2[:, 3:6]) ** 2, axis=1))))
            dq = np.abs(np.sum(xe[:, 6:10] * xt2[:, 6:10], axis=1)) / np.linalg.norm(xe[:, 6:10], axis=1)
            e["attitude_rad"] = float(np.sqrt(np.mean((2 * np.arccos(np.clip(dq, -1, 1))) ** 2)))
            e["rates_radps"] = float(np.sqrt(np.mean(np.sum((xe[:, 10:13] - xt2[:, 10:13]) ** 2, axis=1))))
            e["rotor_speed_radps"] = float(np.sqrt(np.mean((xe[:, 13:nb] - xt2[:, 13:nb]) ** 2)))
        e["n_starts"] = int(S)
        e["n_diverged"] = int((~ok).sum())
        out[f"{hs:g}"] = e
    return out


# ============================================================================ where
def _where(data, r, s, cond, regimes, sig_channels, st):
    """Gap broken down by channel, regime and bins; whiteness and cross-correlations."""
    c = data.centres
    rn = r / s
    res = {"by_channel": {}, "by_regime": {}, "bins": {}, "whiteness": {}, "cross_correlation": {}}
    for j, ch in enumerate(CHANNELS):
        res["by_channel"][ch] = {"rms": float(np.sqrt(np.mean(r[:, j] ** 2))), "mean": float(np.mean(r[:, j])),
                                 "noise": float(s[j]), "ms_ratio": float(np.mean(rn[:, j] ** 2)),
                                 "unit": CHANNEL_UNITS[ch], "significant": bool(sig_channels[j])}
    reg_c = regimes[c]
    for rg in REGIMES:
        m = reg_c == rg
        if m.sum() < 10:
            continue
        res["by_regime"][rg] = {"n": int(m.sum()), "seconds": float(m.sum() * data.dt),
                                "ms_ratio": {ch: float(np.mean(rn[m, j] ** 2)) for j, ch in enumerate(CHANNELS)},
                                "rms": {ch: float(np.sqrt(np.mean(r[m, j] ** 2))) for j, ch in enumerate(CHANNELS)},
                                "mean": {ch: float(np.mean(r[m, j])) for j, ch in enumerate(CHANNELS)}}
    var = {"pitch_deg": np.degrees(cond["pitch"]), "alpha_deg": np.degrees(cond["alpha"]),
           "airspeed_mps": cond["airspeed"], "advance_ratio": cond["advance_ratio"]}
    for name, edges in _BINS.items():
        v = var[name][c]
        rows = []
        for a, b in zip(edges[:-1], edges[1:]):
            m = (v >= a) & (v < b)
            if m.sum() < 10:
                continue
            rows.append({"low": a, "high": b, "n": int(m.sum()),
                         "ms_ratio": {ch: float(np.mean(rn[m, j] ** 2)) for j, ch in enumerate(CHANNELS)}})
        res["bins"][name] = rows
    # whiteness: autocorrelation of the residual decimated by the window (where noise is ~white)
    dec = rn[:: 2 * data.K + 1]
    nlag = 10
    for j, ch in enumerate(CHANNELS):
        x = dec[:, j] - dec[:, j].mean()
        v = np.dot(x, x)
        n = x.size
        if v <= 0 or n < 3 * nlag:
            continue
        rho = np.array([np.dot(x[:-l], x[l:]) / v for l in range(1, nlag + 1)])
        Q = n * (n + 2) * np.sum(rho ** 2 / (n - np.arange(1, nlag + 1)))
        from scipy.stats import chi2
        res["whiteness"][ch] = {"lag1_autocorrelation": float(rho[0]), "ljung_box_Q": float(Q),
                                "p_value": float(chi2.sf(Q, nlag)), "white": bool(chi2.sf(Q, nlag) > 0.01)}
    # cross-correlation with candidate variables (smoothed with the same window)
    Hs = data.Hs
    sig_dot = data.Dsig.mean(axis=1)
    cand = {"airspeed": Hs @ cond["airspeed"], "alpha": Hs @ cond["alpha"],
            "advance_ratio": Hs @ cond["advance_ratio"], "pitch": Hs @ cond["pitch"],
            "rotor_acceleration": sig_dot, "rotor_speed": Hs @ data.X[:, 13:data.nxb].mean(axis=1),
            "pwm_mean": Hs @ data.U.mean(axis=1),
            "body_rate_x": Hs @ data.X[:, 10], "body_rate_y": Hs @ data.X[:, 11], "body_rate_z": Hs @ data.X[:, 12],
            "height": Hs @ (-data.X[:, 2])}
    if "battery_voltage" in data.log:
        cand["voltage"] = Hs @ data.log["battery_voltage"]
    lags = range(-int(round(0.1 / data.dt)), int(round(0.1 / data.dt)) + 1)
    for j, ch in enumerate(CHANNELS):
        row = {}
        y = rn[:, j] - rn[:, j].mean()
        for nm, x in cand.items():
            x = x - x.mean()
            den = np.linalg.norm(x) * np.linalg.norm(y)
            row[nm] = float(np.dot(x, y) / den) if den > 0 else 0.0
        # time lag of the best correlation with the rotor acceleration (a delay indicator)
        x = cand["rotor_acceleration"] - cand["rotor_acceleration"].mean()
        best = (0.0, 0)
        for L in lags:
            a, b = (x[:len(x) - L], y[L:]) if L >= 0 else (x[-L:], y[:len(y) + L])
            den = np.linalg.norm(a) * np.linalg.norm(b)
            cc = float(np.dot(a, b) / den) if den > 0 else 0.0
            if abs(cc) > abs(best[0]):
                best = (cc, L)
        row["rotor_acceleration_best_lag_s"] = best[1] * data.dt
        row["rotor_acceleration_best_corr"] = best[0]
        res["cross_correlation"][ch] = row
    return res


def _headline(where, sig):
    """The channel and regime with the largest gap (noise-normalised excess mean square)."""
    chans = [(v["ms_ratio"] - 1, ch) for ch, v in where["by_channel"].items()]
    chans.sort(reverse=True)
    top = [ch for ex, ch in chans if where["by_channel"][ch]["significant"]] or [chans[0][1]]
    best_rg, best_ex = None, -np.inf
    for rg, v in where["by_regime"].items():
        ex = np.mean([v["ms_ratio"][ch] - 1 for ch in top[:2]])
        if ex > best_ex:
            best_rg, best_ex = rg, ex
    return {"channels": top[:3], "channel": top[0], "regime": best_rg,
            "regime_excess_ms_ratio": float(best_ex) if best_rg else None}


# ============================================================================ result
@dataclass
class DiagnosisResult:
    """What :func:`diagnose` found.  ``to_dict()`` has the JSON report (``gap``, ``where``,
    ``ranking``, ``gap_after``, ``verdict``, ``settings``)."""
    gap: dict
    where: dict
    ranking: list
    gap_after: dict
    verdict: str
    explained: bool
    winner: list
    settings: dict
    timing: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    fits: dict = field(default_factory=dict, repr=False)
    extra: dict = field(default_factory=dict, repr=False)

    @property
    def significant(self) -> bool:
        return bool(self.gap["significant"])

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "explained": self.explained, "winner": self.winner,
                "gap": self.gap, "where": self.where, "ranking": self.ranking, "gap_after": self.gap_after,
                "settings": self.settings, "timing": self.timing, "notes": self.notes}

    def to_json(self, **kw) -> str:
        return json.dumps(_clean(self.to_dict()), **kw)

    def summary(self) -> str:
        lines = [self.verdict]
        g = self.gap
        lines.append(f"gap: normalised RMSE {g['rmse_normalised']:.3g} (1 = noise and resolution floor); "
                     f"significant channels: "
                     f"{', '.join(g['significant_channels']) or 'none'}")
        h = self.where.get("headline", {})
        if h:
            lines.append(f"where: channel {h['channel']} ({', '.join(h['channels'])}), regime {h['regime']}")
        if self.significant:
            lines.append("ranking (held-out):")
        else:
            lines.append("candidates (held-out; there is no significant gap, so any change a fit makes "
                         "below the floor is fitting noise, not evidence):")
        for e in self.ranking[:10]:
            if self.significant:
                lines.append(f"  {'+'.join(e['effects']):32s} share {e['share']:+.3f}  excess explained "
                             f"{e['excess_explained']:+.3f}  ({e.get('assessment', '')})")
            else:       # relative shares of a sub-floor residual mean nothing: show the mean squares
                lines.append(f"  {'+'.join(e['effects']):32s} held-out mean square {e['gap_region_ms_without']:.3g} "
                             f"-> {e['gap_region_ms_with']:.3g} (floor = 1)  ({e.get('assessment', '')})")
        for n in self.notes:
            lines.append(f"note: {n}")
        return "\n".join(lines)

    def report(self, directory, force: bool = False):
        """Write ``report.md``, ``diagnosis.json`` and PNG plots into ``directory``."""
        from tailsitter_opt.diagnosis.report import write_report
        return write_report(self, directory, force=force)


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


# ============================================================================ main entry
def _as_log(log) -> FlightLog:
    if isinstance(log, FlightLog):
        return log
    if isinstance(log, (str, Path)):
        p = Path(log)
        if p.suffix.lower() == ".ulg":
            from tailsitter_opt.io.ulog import read_ulog
            return read_ulog(p)
        return read_log(p)
    raise TypeError(f"log must be a FlightLog or a path, got {type(log).__name__}")


def _as_vehicle(vehicle, log):
    from tailsitter_opt.model.vehicle import Vehicle, load_vehicle
    if vehicle is None:
        return load_vehicle()
    if isinstance(vehicle, Vehicle):
        return vehicle
    return load_vehicle(vehicle)


def _input_hold(log: FlightLog, dt: float):
    """Are the logged inputs held over each log interval, as the equation error assumes?  From the
    control rate the log's sidecar gives (``settings.control_rate`` [Hz]) and the log's own sample
    interval ``dt`` [s] (the rate the rows actually have, which the sidecar's ``log_rate`` should
    match).  None when the sidecar does not say."""
    sett = (log.meta or {}).get("settings") or {}
    try:
        cr = float(sett.get("control_rate"))
    except (TypeError, ValueError):
        return None
    if not (cr > 0 and dt > 0):
        return None
    lr = 1.0 / dt
    held = cr * dt <= 1 + 1e-3
    out = {"control_rate": cr, "log_rate": lr, "sidecar_log_rate": sett.get("log_rate"), "held": bool(held),
           "message": None}
    if not held:
        out["message"] = (f"the log's sidecar says control_rate {cr:g} Hz but the log has {lr:.4g} Hz: the logged "
                          f"inputs hold for only {lr / cr:.2g} of each log interval (the controller changed them "
                          f"between log rows, unlogged), so the equation error is biased (most in the rotor "
                          f"torques Q_1..Q_4) and a gap found may be spurious; log at the control rate "
                          f"(tailsitter-opt simulate --log-rate {cr:g})")
    return out


def _region_ms(r, s, region):
    rows, cols = region
    return float(np.mean((r[np.ix_(rows, cols)] / s[cols]) ** 2))


#: held-out RMSE change [fraction] below which a candidate counts as changing nothing
_NO_CHANGE = 0.01


def _assessment(share, excess, explains, significant, ms_with, ms_without, min_excess):
    """A candidate's effect on the held-out gap, in words.  It *worsens the fit* when the held-out
    RMSE grows (by more than 1 %) and the growth of the mean square is itself a detectable amount
    of the floor (more than ``min_excess``, the least gap the significance test counts); a change
    far below the floor is no change at all."""
    if share < -_NO_CHANGE and ms_with - ms_without > min_excess:
        return "worsens the fit"
    if not significant:
        return "no significant gap to explain"
    if explains:
        return "explains"
    if share > _NO_CHANGE and excess > 0:
        return "explains part"
    return "no improvement"


def _ranking_entry(fit: _Fit, base_ms_test, base_r, data, s, st, region, significant=True):
    te = data.test
    ms_w = _region_ms(fit.r, s, region)
    ms_b = _region_ms(base_r, s, region)
    share = 1 - math.sqrt(ms_w) / math.sqrt(ms_b)
    exc_b = ms_b - 1
    excess_raw = 1 - (ms_w - 1) / exc_b if exc_b > 0 else 0.0
    excess = min(excess_raw, 1.0)      # above 1: the fit went below the noise estimate (noise)
    # per-channel held-out mean-square ratio before/after
    ch = {c: {"before": float(np.mean((base_r[te, j] / s[j]) ** 2)),
              "after": float(np.mean((fit.r[te, j] / s[j]) ** 2))} for j, c in enumerate(CHANNELS)}
    params = []
    for i, nm in enumerate(fit.model.param_names):
        q = fit.model.params[i]
        params.append({"name": nm, "value": float(fit.p_corrected[i]), "fitted": float(fit.p[i]),
                       "noise_bias": float(fit.bias[i]), "sd": float(fit.sd[i]),
                       "ci95": [float(fit.ci_low[i]), float(fit.ci_high[i])],
                       "bounds": [q.lower, q.upper], "unit": q.unit, "identifiable": bool(fit.identifiable[i]),
                       "at_bound": bool(fit.at_bound[i])})
    return {"effects": fit.names, "share": float(share), "excess_explained": float(excess),
            "excess_explained_raw": float(excess_raw),
            "gap_region_ms_without": ms_b, "gap_region_ms_with": ms_w,
            "heldout_rmse_without": math.sqrt(base_ms_test), "heldout_rmse_with": fit.test_rmse,
            "train_ms": fit.train_ms, "heldout_ms": ms_w,
            "explains": bool(significant and excess >= st.explain_threshold),
            "assessment": _assessment(share, excess, significant and excess >= st.explain_threshold, significant,
                                      ms_w, ms_b, st.min_excess),
            "parameters": params, "identifiable": bool(np.all(fit.identifiable)), "channels": ch,
            "solver_status": fit.status, "nfev": fit.nfev, "fit_s": fit.fit_s}


def diagnose(log, vehicle=None, candidates=None, *, settings: DiagnosisSettings | None = None,
             rollouts: bool = True, progress: bool = False, **kw) -> DiagnosisResult:
    """Diagnose the sim-to-real gap of a flight log.

    Parameters
    ----------
    log : FlightLog or path
        A flight log in the documented format (:mod:`tailsitter_opt.flightlog`), or a ``.ulg``
        PX4 log (converted with :func:`tailsitter_opt.importers.read_ulog`).
    vehicle : Vehicle or path, optional
        The nominal vehicle (default: the built-in one).
    candidates : sequence of Effect or str, optional
        The candidate effects (instances, or library names); default the whole library
        (:func:`tailsitter_opt.effects_library.library`).  Any user :class:`Effect` works.
    settings : DiagnosisSettings, optional
        Tuning; keyword arguments ``**kw`` override its fields.
    rollouts : bool
        Compute the multi-step rollout errors (before and after).
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    DiagnosisResult
    """
    from tailsitter_opt.model.effects_library import library
    st = settings or DiagnosisSettings()
    if kw:
        bad = [k for k in kw if not hasattr(st, k)]
        if bad:
            raise TypeError(f"diagnose() got unknown setting(s) {bad}")
        st = DiagnosisSettings(**{**st.__dict__, **kw})
    T0 = time.perf_counter()
    log = _as_log(log)
    vehicle = _as_vehicle(vehicle, log)
    if candidates is None:
        candidates = library(vehicle=vehicle)
    cands = []
    for c in candidates:
        if isinstance(c, str):
            cands.extend(library([c], vehicle=vehicle))
        elif isinstance(c, Effect):
            cands.append(c)
        else:
            raise TypeError(f"candidates must be Effect instances or library names, got {type(c).__name__}")
    names = [c.name for c in cands]
    if len(set(names)) != len(names):
        raise ValueError(f"candidate names must be unique, got {names}")
    base = Model(vehicle)
    data = _Data(log, base, st)
    notes = []
    hold = _input_hold(log, data.dt)
    if hold is not None and not hold["held"]:
        warnings.warn(hold["message"], UserWarning, stacklevel=2)
        notes.append(hold["message"])
    if not data.has_wind:
        notes.append("the log has no wind columns: still air assumed")
    if len(data.pieces) > 1:
        notes.append(f"{len(data.pieces) - 1} gap(s) in time: the log is treated as {len(data.pieces)} "
                     f"separate pieces (no window or rollout spans a gap)")
    ev0 = _Evaluator(base, data)
    G0, _ = ev0.G(base.p0)
    r0 = _measured_minus(data, base, G0)
    s_noise, neff, sx, Dn = _noise_floor(data, ev0, r0, st)
    # the method's own resolution: the residual of a model-consistent synthetic copy of the log
    Rr = _resolution_floor(data, base)
    s_res = np.sqrt(np.mean(Rr ** 2, axis=0))
    s = np.sqrt(s_noise ** 2 + s_res ** 2)           # the floor a real gap must exceed
    allidx = np.arange(r0.shape[0])
    cond = _flight_condition(data, base)
    regimes = _regime(cond, st)
    subsets = _subsets(data, regimes, st)
    F, z, sig = _gap_stats(r0, s, neff, allidx, st)
    sub_sig = {}
    for nm, idx in subsets.items():
        Fs, zs, sgs = _gap_stats(r0, s, neff, idx, st, Dn, Rr)
        sub_sig[nm] = {"significant_channels": [c for c, g in zip(CHANNELS, sgs) if g],
                       "ms_ratio": {c: float(v) for c, v in zip(CHANNELS, Fs)},
                       "z": {c: float(v) for c, v in zip(CHANNELS, zs)}, "n": int(idx.size)}
        sig = sig | sgs
    where = _where(data, r0, s, cond, regimes, sig, st)
    where["headline"] = _headline(where, sig)
    base_ms_test = float(np.mean((r0[data.test] / s) ** 2))
    significant = bool(sig.any())
    # the gap region: the significant channels, on the held-out samples of the data subsets
    # where they are significant (all data if significant there); scores are taken there
    F_all, _, sig_all = _gap_stats(r0, s, neff, allidx, st)
    gch = np.flatnonzero(sig) if significant else np.arange(len(CHANNELS))
    if sig_all.any() or not significant:
        rows = allidx
        region_name = ["all"]
    else:
        # the subset where the significant channels' excess is largest
        cand = [(max(v["ms_ratio"][c] for c in v["significant_channels"]), nm)
                for nm, v in sub_sig.items() if v["significant_channels"]]
        region_name = [max(cand)[1]]
        rows = subsets[region_name[0]]
    rows = np.intersect1d(rows, data.test)
    if rows.size < 10:
        rows = data.test
    region = (rows, gch)
    gap = {"significant": significant,
           "significant_channels": [c for c, g in zip(CHANNELS, sig) if g],
           "rmse_normalised": float(math.sqrt(np.mean((r0 / s) ** 2))),
           "heldout_rmse_normalised": math.sqrt(base_ms_test),
           "channels": {c: {"rms": float(np.sqrt(np.mean(r0[:, j] ** 2))), "noise": float(s_noise[j]),
                            "resolution": float(s_res[j]), "floor": float(s[j]),
                            "ms_ratio": float(F[j]), "z": float(z[j]), "significant": bool(sig[j]),
                            "unit": CHANNEL_UNITS[c]} for j, c in enumerate(CHANNELS)},
           "test": (f"per channel, on all data and on each regime and near the ground: F = mean(r^2)/s^2 "
                    f"against the floor s^2 = s_noise^2 + s_res^2 (noise from {st.n_noise_draws} noise draws; "
                    f"resolution from the residual of a model-consistent re-integrated copy of the log); "
                    f"significant if (F-1)/se > {st.z_threshold} (se = sqrt(2/n_eff)) and F > 1 + {st.min_excess}"),
           "subsets": sub_sig,
           "gap_region": {"channels": [CHANNELS[j] for j in gch], "subsets": region_name,
                          "n_heldout": int(rows.size)},
           "state_noise_estimate": {n: float(v) for n, v in zip(base.state_names[:data.nxb], sx)},
           "filter": f"Hann modulating window, {2 * data.K + 1} samples ({(2 * data.K + 2) * data.dt:.3f} s)",
           "n_samples": int(data.N), "n_centres": int(r0.shape[0]), "dt": data.dt,
           "n_train": int(data.train.size), "n_heldout": int(data.test.size),
           "input_hold": hold}
    timing = {"prepare_s": time.perf_counter() - T0}

    # ---- fits
    fits = {}
    it = cands
    if progress:
        from tqdm import tqdm
        it = tqdm(cands, desc="candidates", file=__import__("sys").stderr)
    for c in it:
        fits[(c.name,)] = _fit([c], vehicle, data, s, st, noise=(sx, np.random.default_rng(st.seed + 1)))
    singles = sorted(fits.values(), key=lambda f: _region_ms(f.r, s, region))
    ranking = [_ranking_entry(f, base_ms_test, r0, data, s, st, region, significant) for f in singles]
    best_single = ranking[0] if ranking else None
    if st.pairs and significant and ranking and not best_single["explains"] and len(singles) > 1:
        top = singles[:st.n_pair_candidates]
        for i in range(len(top)):
            for j in range(i + 1, len(top)):
                a, b = top[i], top[j]
                effs = [a.effects[0], b.effects[0]]
                x0 = np.r_[a.p, b.p]
                fits[(a.names[0], b.names[0])] = f = _fit(effs, vehicle, data, s, st, x0=x0,
                                                          noise=(sx, np.random.default_rng(st.seed + 2)))
                ranking.append(_ranking_entry(f, base_ms_test, r0, data, s, st, region, significant))
        ranking.sort(key=lambda e: e["gap_region_ms_with"])
    timing["fits_s"] = time.perf_counter() - T0 - timing["prepare_s"]

    # ---- verdict and gap after
    explained = bool(significant and ranking and ranking[0]["explains"])
    top = ranking[0] if ranking else None
    head = where["headline"]
    if not significant:
        verdict = ("no significant gap: the model matches the log to within the noise level and the "
                   "method's resolution")
        winner = []
    elif explained:
        winner = top["effects"]
        verdict = (f"gap explained by {' + '.join(winner)}: {100 * top['excess_explained']:.0f}% of the held-out "
                   f"excess gap (share {100 * top['share']:.0f}% of the RMSE); largest in {head['channel']} during "
                   f"{head['regime']}")
    else:
        winner = []
        verdict = (f"no candidate explains the gap (best: {'+'.join(top['effects'])}, "
                   f"{100 * top['excess_explained']:.0f}% of the excess); the gap lies in "
                   f"{', '.join(head['channels'])}, mostly during {head['regime']}")
    if explained:
        # another candidate (not a superset of the winner) that also explains the excess almost as well
        rivals = [e for e in ranking[1:] if e["explains"] and not set(winner) <= set(e["effects"])
                  and top["share"] > 0 and e["share"] >= 0.8 * top["share"]]
        if rivals:
            names = ", ".join("+".join(e["effects"]) for e in rivals[:2])
            verdict += f"; {names} explains it nearly as well (share {100 * rivals[0]['share']:.0f}%): " \
                       f"this log does not clearly tell them apart"
            notes.append(f"ambiguous: {names} also explains the held-out excess gap; a log that exercises the "
                         f"conditions where they differ (e.g. the effect's driving variable over a wider range) "
                         f"would separate them")
    n_worse = sum(e["assessment"] == "worsens the fit" for e in ranking)
    if significant and ranking and n_worse > len(ranking) / 2:
        notes.append(f"{n_worse} of {len(ranking)} candidates worsen the held-out fit: the gap may be an artefact "
                     f"of the data or its timing rather than a missing effect (the fits chase something that "
                     f"does not generalise)")
    if significant and ranking and ranking[0]["gap_region_ms_without"] < 1 + st.min_excess:
        notes.append(f"the held-out blocks hardly contain the gap (held-out mean square "
                     f"{ranking[0]['gap_region_ms_without']:.3g} of the floor's in the gap region): the candidates' "
                     f"held-out scores cannot tell them apart; a longer log with the gap's conditions repeated "
                     f"would")
    if significant and hold is not None and not hold["held"]:
        verdict += " [unreliable: the inputs are not held over the log interval; see notes]"
    gap_after = {}
    fwin = fits.get(tuple(top["effects"])) if top else None
    if fwin is not None:
        te = data.test
        reg_c = regimes[data.centres]
        per_reg = {}
        for rg in REGIMES:
            m = np.zeros(r0.shape[0], bool)
            m[te] = True
            m &= reg_c == rg
            if m.sum() < 10:
                continue
            per_reg[rg] = {"before": {c: float(np.mean((r0[m, j] / s[j]) ** 2)) for j, c in enumerate(CHANNELS)},
                           "after": {c: float(np.mean((fwin.r[m, j] / s[j]) ** 2)) for j, c in enumerate(CHANNELS)}}
        gap_after = {"effects": top["effects"], "applied": explained,
                     "heldout_rmse_before": math.sqrt(base_ms_test), "heldout_rmse_after": fwin.test_rmse,
                     "share": top["share"], "excess_explained": top["excess_explained"],
                     "by_channel": {c: {"before_rms": float(np.sqrt(np.mean(r0[te, j] ** 2))),
                                        "after_rms": float(np.sqrt(np.mean(fwin.r[te, j] ** 2))),
                                        "unit": CHANNEL_UNITS[c]} for j, c in enumerate(CHANNELS)},
                     "by_regime_ms_ratio": per_reg}
        # significance after
        Fa, za, siga = _gap_stats(fwin.r, s, neff, allidx, st)
        gap_after["significant_channels_after"] = [c for c, g in zip(CHANNELS, siga) if g]
        if rollouts:
            t1 = time.perf_counter()
            gap_after["rollout_before"] = _rollouts(base, base.p0, data, st)
            z_of = None
            if fwin.evaluator.nz:
                _, z_of = fwin.evaluator.G(fwin.p)
            gap_after["rollout_after"] = _rollouts(fwin.model, fwin.p, data, st, z_of=z_of)
            where["rollout"] = gap_after["rollout_before"]
            timing["rollouts_s"] = time.perf_counter() - t1
    timing["total_s"] = time.perf_counter() - T0
    res = DiagnosisResult(gap=gap, where=where, ranking=ranking, gap_after=gap_after, verdict=verdict,
                          explained=explained, winner=winner, settings=dict(st.__dict__), timing=timing,
                          notes=notes, fits=fits,
                          extra={"residual": r0, "noise": s, "centres": data.centres, "t": data.t,
                                 "regimes": regimes, "test": data.test,
                                 "residual_after": fwin.r if fwin is not None else None})
    return res


# ============================================================================ CLI


