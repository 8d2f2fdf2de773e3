"""Noise and resolution floors of the residual channels, and the per-channel gap test.

The white-noise level of each logged state is estimated from its fourth difference (MAD); fresh
noise draws pushed through the residual give each channel's noise floor and effective sample
count; the nominal model re-integrated over short segments of the log gives the method's own
resolution.  A channel's gap is significant when its mean square over the floor's exceeds 1 by
``z_threshold`` standard errors and by ``min_excess`` (see :mod:`tailsitter_opt.diagnosis.pipeline`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt.diagnosis.data import DataView, derivative_rows
from tailsitter_opt.diagnosis.equation_error import residual_channels, steady_effect_states
from tailsitter_opt.model.dynamics import Model

__all__ = ["Floors", "state_noise", "noise_floor", "resolution_floor", "gap_stats", "compute_floors"]


@dataclass(frozen=True)
class Floors:
    """The floors of each channel: noise ``s_noise``, resolution ``s_res``, combined ``s`` [N or N m],
    effective sample count ``neff``, the state noise ``sx`` and the raw noise draws ``D`` and
    resolution residual ``Rr`` (for subset floors)."""
    s_noise: np.ndarray
    s_res: np.ndarray
    s: np.ndarray
    neff: np.ndarray
    sx: np.ndarray
    D: np.ndarray
    Rr: np.ndarray


def state_noise(data) -> np.ndarray:
    """White-noise std of each base state column, from the 4th difference (MAD, per piece)."""
    d4 = []
    for a, b in data.pieces:
        if b - a > 8:
            d4.append(np.diff(data.X[a:b], n=4, axis=0))
    d4 = np.vstack(d4)
    mad = np.median(np.abs(d4 - np.median(d4, axis=0)), axis=0)
    return mad / 0.6745 / math.sqrt(70.0)


def noise_floor(data, ev_base, r_base, st):
    """Per channel noise std s_c, effective sample count n_eff (on all centres), state noise, draws."""
    rng = np.random.default_rng(st.seed)
    sx = state_noise(data)
    draws = []
    for _ in range(st.n_noise_draws):
        Xn = data.noisy_states(sx, rng)
        dn = DataView(data, Xn)
        Gn, _ = ev_base.G(ev_base.model.p0, X=Xn)
        rn = residual_channels(dn, ev_base.model, Gn) - r_base
        draws.append(rn)
    D = np.stack(draws)                       # (nd, M, channels)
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
            rho = np.array([np.dot(x[:-lag], x[lag:]) / v for lag in range(1, L)]) if v > 0 else np.zeros(1)
            acc += 1 + 2 * np.sum(rho ** 2)
        neff[c] = M / (acc / D.shape[0])
    return s, neff, sx, D


def _segment_starts(data, K):
    """Segment length -> start indices of the re-integrated segments (``4 K + 1`` samples each)."""
    groups = {}
    for a, b in data.pieces:
        n = b - a
        if n < 2 * K + 1:
            continue
        Ls = min(4 * K + 1, n)
        st_ = list(range(a, b - Ls + 1, Ls - 2 * K))
        if st_[-1] != b - Ls:
            st_.append(b - Ls)
        groups.setdefault(Ls, []).extend(st_)
    return groups


def resolution_floor(data, model: Model) -> np.ndarray:
    """The residual channels (M, channels) [N, N m] the method itself produces on model-consistent data.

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
    lay = model.layout
    veh = model.vehicle
    sub = max(1, int(math.ceil(dt / 2.5e-3 - 1e-9)))
    step = model.step_function(dt, substeps=sub)
    rows = derivative_rows(lay)
    xs, us, ws, ps = model.sym.x, model.sym.u, model.sym.w, model.sym.p
    g = ca.Function("g_floor", [xs, us, ws, ps], [model.f(xs, us, ws, ps)[rows]])
    pos = np.full(data.N, -1, int)                      # sample index -> row of centres
    pos[data.centres] = np.arange(data.centres.size)
    out = np.zeros((data.centres.size, 6 + lay.n_rotors))
    done = np.zeros(data.centres.size, bool)
    for Ls, starts in _segment_starts(data, K).items():
        starts = np.asarray(starts, int)
        S = starts.size
        roll = step.mapaccum("roll_segment", Ls - 1).map(S)
        idx = starts[:, None] + np.arange(Ls)[None, :]           # (S, Ls)
        x0 = np.zeros((model.nx, S))
        x0[:nb] = data.X[starts].T
        for i, k in enumerate(starts):       # effects the vehicle carries: their own states start steady
            x0[nb:, i] = steady_effect_states(model, data.U[k], model.p0)[nb:]
        Us = data.U[idx[:, :-1]].reshape(-1, model.nu).T
        Ws = data.W[idx[:, :-1]].reshape(-1, 3).T
        Xr = np.asarray(roll(x0, Us, Ws, np.zeros((model.np, S * (Ls - 1)))))
        Xs = np.concatenate([x0[:nb].T[:, None, :], Xr[:nb].reshape(nb, S, Ls - 1).transpose(1, 2, 0)], axis=1)
        nx = model.nx
        Xa = np.concatenate([x0.T[:, None, :], Xr.reshape(nx, S, Ls - 1).transpose(1, 2, 0)], axis=1)
        Xa = Xa.reshape(S * Ls, nx).T            # base states and any effect states along the copy
        G = np.asarray(g.map(S * Ls)(Xa, data.Ubar[idx].reshape(-1, model.nu).T, data.W[idx].reshape(-1, 3).T,
                                     np.zeros((model.np, S * Ls)))).T.reshape(S, Ls, -1)
        # windows of the centres inside each segment: (S, Ls - 2K, channel, 2K + 1)
        Gw = np.lib.stride_tricks.sliding_window_view(G, 2 * K + 1, axis=1)
        Xw = np.lib.stride_tricks.sliding_window_view(Xs[:, :, rows], 2 * K + 1, axis=1)
        P = np.einsum("j,sncj->snc", data.h * dt, Gw)
        Dm = np.einsum("j,sncj->snc", -data.dh * dt, Xw)
        Rc = att.quat_to_dcm(Xs[:, K:Ls - K, lay.quaternion].reshape(-1, 4)).reshape(S, Ls - 2 * K, 3, 3)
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


def gap_stats(r, s, neff, idx, st, D=None, Rr=None):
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


def compute_floors(data, ev0, r0, st) -> Floors:
    """Noise floor (from noise draws) and resolution floor (re-integrated copy), combined."""
    s_noise, neff, sx, D = noise_floor(data, ev0, r0, st)
    Rr = resolution_floor(data, ev0.model) * data.available
    s_res = np.sqrt(np.mean(Rr ** 2, axis=0))
    s = np.sqrt(s_noise ** 2 + s_res ** 2)           # the floor a real gap must exceed
    s = np.where(data.available, s, 1.0)             # unavailable channels: residual 0, normalised 0
    return Floors(s_noise, s_res, s, neff, sx, D, Rr)
