"""Where the gap lies: flight condition and regime of every sample, the gap by channel, regime
and bins of pitch, angle of attack, airspeed and advance ratio, residual whiteness and
cross-correlations with candidate driving variables, and the headline."""
from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.stats import chi2

from tailsitter_opt.diagnosis.channels import REGIMES, channel_units, channels_for
from tailsitter_opt.model.dynamics import Model

__all__ = ["BINS", "flight_condition", "regime_labels", "subsets", "where", "headline"]

#: bin edges of the gap breakdown by flight condition
BINS = {
    "pitch_deg": [-180, 0, 20, 35, 50, 70, 80, 180],
    "alpha_deg": [-180, -30, -10, 0, 10, 30, 60, 180],
    "airspeed_mps": [0, 2, 4, 6, 8, 10, 13, 100],
    "advance_ratio": [-10, 0.05, 0.15, 0.3, 0.45, 0.6, 10],
}


def flight_condition(data, model: Model) -> dict:
    """Per-sample airspeed [m/s], alpha, pitch, roll [rad], mean advance ratio [-] (the model's outputs)."""
    N = data.N
    Xf = np.zeros((N, model.nx))
    Xf[:, :data.nxb] = data.X
    out = model.outputs.map(N)(Xf.T, data.U.T, data.W.T, ca.repmat(ca.DM(model.p0), 1, N))
    o = dict(zip(model.output_names, out))
    V = np.asarray(o["airspeed"]).ravel()
    alpha = np.asarray(o["alpha"]).ravel()
    J = np.asarray(o["advance_ratio"]).mean(axis=0)
    eul = np.asarray(o["euler_zxy"])
    return dict(airspeed=V, alpha=alpha, pitch=eul[0], roll=eul[1], advance_ratio=J)


def subsets(data, regimes, st) -> dict:
    """Where the gap test also looks (besides all data): each regime and near the ground."""
    reg_c = regimes[data.centres]
    out = {rg: np.flatnonzero(reg_c == rg) for rg in REGIMES}
    h = -data.X[data.centres, data.layout.index("p_d")]
    out["near_ground"] = np.flatnonzero(h < st.near_ground_m)
    return {k: v for k, v in out.items() if v.size >= 4 * (2 * data.K + 1) and v.size < reg_c.size}


def regime_labels(cond, st) -> np.ndarray:
    """Per-sample regime (hover / transition / cruise) from the pitch angle."""
    pitch = np.degrees(cond["pitch"])
    reg = np.full(pitch.size, "transition", dtype=object)
    reg[pitch >= st.hover_pitch_deg] = "hover"
    reg[pitch <= st.cruise_pitch_deg] = "cruise"
    return reg


def _whiteness(rn, data, chans):
    """Ljung-Box test of the residual decimated by the window (where noise is ~white)."""
    dec = rn[:: 2 * data.K + 1]
    nlag = 10
    out = {}
    for j, ch in enumerate(chans):
        x = dec[:, j] - dec[:, j].mean()
        v = np.dot(x, x)
        n = x.size
        if v <= 0 or n < 3 * nlag:
            continue
        rho = np.array([np.dot(x[:-lag], x[lag:]) / v for lag in range(1, nlag + 1)])
        Q = n * (n + 2) * np.sum(rho ** 2 / (n - np.arange(1, nlag + 1)))
        out[ch] = {"lag1_autocorrelation": float(rho[0]), "ljung_box_Q": float(Q),
                   "p_value": float(chi2.sf(Q, nlag)), "white": bool(chi2.sf(Q, nlag) > 0.01)}
    return out


def _best_lag(x, y, lags):
    best = (0.0, 0)
    for L in lags:
        a, b = (x[:len(x) - L], y[L:]) if L >= 0 else (x[-L:], y[:len(y) + L])
        den = np.linalg.norm(a) * np.linalg.norm(b)
        cc = float(np.dot(a, b) / den) if den > 0 else 0.0
        if abs(cc) > abs(best[0]):
            best = (cc, L)
    return best


def _cross_correlation(rn, data, cond, chans):
    """Correlation of each channel with candidate driving variables (smoothed with the same window)."""
    lay = data.layout
    Hs = data.Hs
    sig_dot = data.Dsig.mean(axis=1)
    om = data.X[:, lay.omega]
    cand = {"airspeed": Hs @ cond["airspeed"], "alpha": Hs @ cond["alpha"],
            "advance_ratio": Hs @ cond["advance_ratio"], "pitch": Hs @ cond["pitch"],
            "rotor_acceleration": sig_dot, "rotor_speed": Hs @ data.X[:, lay.rotor_speed].mean(axis=1),
            "pwm_mean": Hs @ data.U.mean(axis=1),
            "body_rate_x": Hs @ om[:, 0], "body_rate_y": Hs @ om[:, 1], "body_rate_z": Hs @ om[:, 2],
            "height": Hs @ (-data.X[:, lay.index("p_d")])}
    if "battery_voltage" in data.log:
        cand["voltage"] = Hs @ data.log["battery_voltage"]
    lags = range(-int(round(0.1 / data.dt)), int(round(0.1 / data.dt)) + 1)
    out = {}
    for j, ch in enumerate(chans):
        row = {}
        y = rn[:, j] - rn[:, j].mean()
        for nm, x in cand.items():
            x = x - x.mean()
            den = np.linalg.norm(x) * np.linalg.norm(y)
            row[nm] = float(np.dot(x, y) / den) if den > 0 else 0.0
        # time lag of the best correlation with the rotor acceleration (a delay indicator)
        x = cand["rotor_acceleration"] - cand["rotor_acceleration"].mean()
        best = _best_lag(x, y, lags)
        row["rotor_acceleration_best_lag_s"] = best[1] * data.dt
        row["rotor_acceleration_best_corr"] = best[0]
        out[ch] = row
    return out


def where(data, r, s, cond, regimes, sig_channels, st) -> dict:
    """Gap broken down by channel, regime and bins; whiteness and cross-correlations."""
    c = data.centres
    chans = channels_for(data.n_rotors)
    units = channel_units(data.n_rotors)
    rn = r / s
    res = {"by_channel": {}, "by_regime": {}, "bins": {}, "whiteness": {}, "cross_correlation": {}}
    for j, ch in enumerate(chans):
        res["by_channel"][ch] = {"rms": float(np.sqrt(np.mean(r[:, j] ** 2))), "mean": float(np.mean(r[:, j])),
                                 "noise": float(s[j]), "ms_ratio": float(np.mean(rn[:, j] ** 2)),
                                 "unit": units[ch], "significant": bool(sig_channels[j])}
    reg_c = regimes[c]
    for rg in REGIMES:
        m = reg_c == rg
        if m.sum() < 10:
            continue
        res["by_regime"][rg] = {"n": int(m.sum()), "seconds": float(m.sum() * data.dt),
                                "ms_ratio": {ch: float(np.mean(rn[m, j] ** 2)) for j, ch in enumerate(chans)},
                                "rms": {ch: float(np.sqrt(np.mean(r[m, j] ** 2))) for j, ch in enumerate(chans)},
                                "mean": {ch: float(np.mean(r[m, j])) for j, ch in enumerate(chans)}}
    var = {"pitch_deg": np.degrees(cond["pitch"]), "alpha_deg": np.degrees(cond["alpha"]),
           "airspeed_mps": cond["airspeed"], "advance_ratio": cond["advance_ratio"]}
    for name, edges in BINS.items():
        v = var[name][c]
        rows = []
        for a, b in zip(edges[:-1], edges[1:]):
            m = (v >= a) & (v < b)
            if m.sum() < 10:
                continue
            rows.append({"low": a, "high": b, "n": int(m.sum()),
                         "ms_ratio": {ch: float(np.mean(rn[m, j] ** 2)) for j, ch in enumerate(chans)}})
        res["bins"][name] = rows
    res["whiteness"] = _whiteness(rn, data, chans)
    res["cross_correlation"] = _cross_correlation(rn, data, cond, chans)
    return res


def headline(where_: dict, sig) -> dict:
    """The channel and regime with the largest gap (noise-normalised excess mean square)."""
    chans = [(v["ms_ratio"] - 1, ch) for ch, v in where_["by_channel"].items()]
    chans.sort(reverse=True)
    top = [ch for ex, ch in chans if where_["by_channel"][ch]["significant"]] or [chans[0][1]]
    best_rg, best_ex = None, -np.inf
    for rg, v in where_["by_regime"].items():
        ex = np.mean([v["ms_ratio"][ch] - 1 for ch in top[:2]])
        if ex > best_ex:
            best_rg, best_ex = rg, ex
    return {"channels": top[:3], "channel": top[0], "regime": best_rg,
            "regime_excess_ms_ratio": float(best_ex) if best_rg else None}
