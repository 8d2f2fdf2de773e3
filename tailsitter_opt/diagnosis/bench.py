"""Bench diagnosis: a propulsion bench log against the vehicle's propeller and motor model alone.

Model
-----
At a steady operating point (tunnel speed ``V``, rotor speed ``sigma``, supply voltage ``U``) the
propeller table gives thrust ``T`` and torque ``Q`` (:class:`~tailsitter_opt.model.propulsion.PropellerModel`,
the model's own), and the steady motor (paper eqs. 14-15, the model's
:func:`~tailsitter_opt.model.propulsion.rotor_acceleration` set to zero) the winding current
``i = (Q + b sigma + Q_f) / K_t`` and the duty ``u = (K_v sigma + R i) / U``.  The current a
bench logs is, by default, the DC *supply* current; the model predicts it from the electrical
power balance with ESC losses: ``I_supply = (u U i / eta_ESC + P_0) / U`` (ESC efficiency
``eta_ESC``, quiescent power ``P_0``; nominal: the vehicle file's ``[esc]`` section, by default a
lossless ESC; thrust and torque scales and the friction torque: the vehicle file's effects, see
:func:`_carried_nominal`).  With ``current_kind="motor"`` it
predicts ``i``.

Candidates (:data:`BENCH_CANDIDATES`): thrust and torque scales, a tunnel-speed (blockage)
factor, a motor resistance change, a back-EMF scale, bearing (Coulomb) friction, and ESC losses.
Each parameter has hard bounds (a negative friction, an efficiency above 1 are impossible) and a
plausible range with its reason; a fit outside the plausible range is reported as *implausible*
and is no explanation.  A parameter whose sensitivity in the measured channels is zero (e.g.
thrust scale without a thrust sensor, back-EMF without a duty) is reported *not identifiable*.

Method
------
Steady points (:mod:`tailsitter_opt.diagnosis.bench_data`), residual channels normalised by
their own noise floor (the robust spread of the differences between neighbouring points), a
significance test per channel (mean square over the floor's, ``z_threshold`` standard errors and
``min_excess``), each candidate fitted by bounded least squares with the exact CasADi Jacobian on
the training folds and scored on the held-out folds (by default one tunnel-speed level held out
at a time), then forward selection: the candidate that lowers the held-out score most (the mean
over channels of each channel's held-out mean square over its floor: no channel swamps another)
is added while it improves it and its parameters stay plausible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from tailsitter_opt._backend import ReportView
from tailsitter_opt.diagnosis.bench_data import BenchPoints, BenchSettings, bench_split, prepare_bench
from tailsitter_opt.diagnosis.fit import NO_CHANGE, at_bound, closest_words
from tailsitter_opt.io.bench_log import BenchLog
from tailsitter_opt.model.dynamics import Model
from tailsitter_opt.model.vehicle import load_vehicle
from tailsitter_opt.plots.diagnosis import plot_bench

__all__ = ["BENCH_CANDIDATES", "BENCH_PARAMETERS", "BenchDiagnosis", "BenchEntry", "BenchSettings",
           "diagnose_bench", "check_bench_magnitudes"]


@dataclass(frozen=True)
class BenchParameter:
    """A bench-model parameter: neutral value, hard bounds, plausible range (with the reason), unit."""
    name: str
    neutral: float
    lower: float
    upper: float
    plausible: tuple
    unit: str
    reason: str


def _carried_nominal(vehicle) -> dict:
    """Bench nominals the vehicle file's effects carry (what ``--write-fitted`` wrote from a bench
    fit): a ``rotor_scale`` with the same thrust (torque) scale on every rotor -> ``k_T`` (``k_Q``);
    a constant load torque on every rotor (``residual`` effects on each ``Q_i`` with only a
    ``const`` term), the same on all -> ``Q_f``.  Scales that differ between rotors are not used
    (a bench log does not say which rotor it is)."""
    out = {}
    n = vehicle.n_rotors
    for e in vehicle.effects:
        if e.name == "rotor_scale":
            for key, pre in (("k_T", "thrust_scale_"), ("k_Q", "torque_scale_")):
                vals = {e.values[f"{pre}{i + 1}"] for i in range(n)}
                if len(vals) == 1:
                    out[key] = vals.pop()
    qf = [e.values["const"] for e in vehicle.effects
          if e.kind == "residual" and e.effect.channel.startswith("Q_") and set(e.values) == {"const"}]
    chans = {e.effect.channel for e in vehicle.effects if e.kind == "residual" and e.effect.channel.startswith("Q_")}
    if len(qf) == n and len(chans) == n and len(set(qf)) == 1:
        out["Q_f"] = qf[0]
    return out


def _bench_parameters(vehicle) -> dict:
    R = vehicle.resistance
    P = BenchParameter
    c = _carried_nominal(vehicle)
    return {
        "k_T": P("k_T", c.get("k_T", 1.0), 0.5, 1.5, (0.85, 1.15), "-",
                 "a propeller table within 15 % of the real thrust"),
        "k_Q": P("k_Q", c.get("k_Q", 1.0), 0.5, 1.5, (0.85, 1.15), "-",
                 "a propeller table within 15 % of the real torque"),
        "k_V": P("k_V", 1.0, 0.5, 1.5, (0.9, 1.1), "-", "tunnel blockage and speed calibration of a few %"),
        "dR": P("dR", 0.0, -0.9 * R, 1.0, (-0.5 * R, 2.0 * R), "ohm",
                "winding, wiring and ESC on-resistance within -50 %..+200 % of the vehicle file's"),
        "k_E": P("k_E", 1.0, 0.8, 1.2, (0.9, 1.1), "-", "a motor KV within 10 % of its rating"),
        "Q_f": P("Q_f", c.get("Q_f", 0.0), 0.0, 0.05, (0.0, 0.02), "N m",
                 "friction torque is not negative (hard) and a few per cent of the load torque (plausible)"),
        "eta": P("eta", vehicle.esc_efficiency, 0.5, 1.0, (0.8, 1.0), "-", "ESC efficiency is at most 1 (hard), "
                 "80-99 % for hobby ESCs (plausible)"),
        "P_0": P("P_0", vehicle.esc_quiescent_power, 0.0, 10.0, (0.0, 3.0), "W",
                 "ESC and sensor quiescent power, not negative"),
    }


#: bench candidates: name -> its parameters (names of :func:`_bench_parameters`)
BENCH_CANDIDATES = {
    "thrust_scale": ["k_T"],
    "torque_scale": ["k_Q"],
    "tunnel_speed_factor": ["k_V"],
    "motor_resistance": ["dR"],
    "back_emf": ["k_E"],
    "bearing_friction": ["Q_f"],
    "esc_losses": ["eta", "P_0"],
}
#: measured / predicted ratios of a wrong unit, per channel: (ratio, the unit it suggests)
UNIT_RATIOS = {
    "thrust": ((1 / 9.80665e-3, "gram-force (g)"), (1 / 9.80665, "kilogram-force (kgf)"), (1000.0, "millinewtons"),
               (1 / 4.4482216152605, "pound-force (lbf)"), (1 / 0.27801385, "ounce-force (ozf)")),
    "torque": ((1000.0, "N mm"), (1 / 7.0615518e-3, "ounce-force inches (oz-in)"),
               (1 / 0.1129848290276167, "pound-force inches (in-lbf)"), (1 / 0.0980665, "kgf cm"),
               (1 / 9.80665e-5, "gf cm")),
    "current": ((1000.0, "milliamperes (mA)"),),
}

#: a measured channel more than this factor above or below the vehicle's model is refused
MAGNITUDE_FACTOR = 3.0


def check_bench_magnitudes(vehicle, prop, pts: BenchPoints, current_kind: str, src: str) -> None:
    """Refuse a bench log whose thrust, torque or current is off the vehicle's model by more than
    :data:`MAGNITUDE_FACTOR` (least-squares ratio of measured to predicted), naming the unit that
    ratio suggests (:data:`UNIT_RATIOS`: 101.97 is gram-force).  The candidates' plausible ranges
    are within 15 % of the model, so such a log can only give an "unexplained gap"."""
    neutral = {k: v.neutral for k, v in _bench_parameters(vehicle).items()}
    T, Q, cur, _ = bench_prediction(vehicle, prop, pts.airspeed, pts.sigma, pts.voltage, neutral, current_kind)
    unit = {"thrust": "N", "torque": "N m", "current": "A"}
    for ch, meas, pred in (("thrust", pts.thrust, T), ("torque", pts.torque, Q), ("current", pts.current, cur)):
        if meas is None:
            continue
        meas, pred = np.asarray(meas, float), np.asarray(pred, float)
        den = float(np.dot(pred, pred))
        if not den > 0 or not float(np.sqrt(np.mean(meas ** 2))) > 0:
            continue
        k = float(np.dot(meas, pred)) / den
        if 1 / MAGNITUDE_FACTOR <= k <= MAGNITUDE_FACTOR:
            continue
        hint = next((f"; it looks like {u} (x {r:.5g}): convert to {unit[ch]} or name the unit in the "
                     f"column (e.g. '{ch} [g]', see tailsitter_opt.io.bench_log)"
                     for r, u in UNIT_RATIOS[ch] if abs(k / r - 1) < 0.1), "")
        fallback = f"; check its unit ({unit[ch]}) and that the bench is this vehicle"
        raise ValueError(f"{src}: column '{ch}' is {k:.4g} x the model of the vehicle {vehicle.name!r} "
                         f"({float(np.max(np.abs(meas))):.4g} measured at most, {float(np.max(np.abs(pred))):.4g} "
                         f"{unit[ch]} predicted){hint or fallback}")


#: the parameter names, in the order of the bench model's parameter vector
BENCH_PARAMETERS = ("k_T", "k_Q", "k_V", "dR", "k_E", "Q_f", "eta", "P_0")


def bench_prediction(vehicle, prop, V, sig, volt, p: dict, current_kind: str):
    """Predicted (thrust [N], torque [N m], current [A], duty [-]) at steady state (CasADi or numpy)."""
    rho = vehicle.air_density
    Kv, Kt, Ra, b = vehicle.back_emf_constant, vehicle.torque_constant, vehicle.resistance, vehicle.damping
    T, Q = prop.thrust_torque(sig, p["k_V"] * V, rho)
    T, Q = p["k_T"] * T, p["k_Q"] * Q
    i = (Q + b * sig + p["Q_f"]) / Kt                 # steady motor: K_t i = Q + b sigma + Q_f
    u = (p["k_E"] * Kv * sig + (Ra + p["dR"]) * i) / volt
    if current_kind == "supply":
        cur = (u * volt * i / p["eta"] + p["P_0"]) / volt   # electrical power balance with ESC losses
    else:
        cur = i
    return T, Q, cur, u


@dataclass(frozen=True)
class BenchEntry:
    """One row of the bench ranking: a fit of one bench candidate (or of the selection, jointly)
    scored on the held-out folds.  Its fields, in order, are the row of the JSON report's
    ``ranking`` (and of ``selection.entry``).

    Mean squares are of the residual divided by its channel's noise floor (1 = the floor).

    Parameters
    ----------
    effects : list of str
        The bench candidates fitted.
    share : float
        Held-out RMSE share explained, ``1 - sqrt(score_with / score_without)``.
    excess_explained : float
        Held-out excess over the floor explained, ``1 - (score_with - 1) / (score_without - 1)``
        (0 when there is no excess).
    explains : bool
        The gap is significant, ``excess_explained`` reaches ``explain_threshold``, every
        parameter is plausible and no channel stays significant on held-out data.
    assessment : str
        In words (``explains``, ``explains part``, ``worsens the fit``, ``no improvement``,
        ``no significant gap to explain``, ``implausible fit (not an explanation)``).
    plausible : bool
        Every parameter lies in its plausible range.
    heldout_score : float
        The held-out score: mean over channels of the held-out mean square [floor units].
    remaining : list of str
        Channels still significant on held-out data.
    channels : dict
        Per channel: ``heldout_ms_ratio_before`` and ``heldout_ms_ratio_after`` [floor units].
    parameters : list of dict
        Per parameter: ``name``, ``value``, ``sd``, ``ci95``, ``unit``, ``bounds``,
        ``plausible_range``, ``plausible``, ``plausible_reason``, ``identifiable``,
        ``not_identifiable_reason``, ``at_bound`` (values in the parameter's ``unit``).
    status : str
        The least-squares solver's status.
    """
    effects: list
    share: float
    excess_explained: float
    explains: bool
    assessment: str
    plausible: bool
    heldout_score: float
    remaining: list
    channels: dict
    parameters: list
    status: str

    def to_dict(self) -> dict:
        """The row of the JSON report."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class BenchDiagnosis(ReportView):
    """What :func:`diagnose_bench` found.  ``to_dict()`` is the JSON report (``verdict``,
    ``verdict_kind``, ``significant``, ``channels``, ``current_kind``, ``gap``, ``heldout``,
    ``ranking``, ``explained_by``, ``split``, ``steady``, ...); ``result[key]`` reads the same
    fields (the 0.1 dict interface)."""
    report: dict

    @property
    def verdict(self) -> str:
        return self.report["verdict"]

    @property
    def ranking(self) -> list:
        """The bench ranking rows (:class:`BenchEntry`), best (lowest held-out score) first."""
        return self.report["ranking"]

    def summary(self) -> str:
        """The verdict, the held-out errors and the ranking, one line each."""
        r = self.report
        lines = [r["verdict"], f"current compared: {r['current_kind']}; split: {r['split']['description']}"]
        for c, v in r.get("heldout", {}).items():
            lines.append(f"  held-out {c}: RMSE {v['rmse_before']:.4g} -> {v['rmse_after']:.4g} "
                         f"(mean |measured| {v['mean_abs_measured']:.4g})")
        for e in r["ranking"]:
            pars = ", ".join(f"{q['name']} = {q['value']:.4g} {q['unit']}" + ("" if q["identifiable"] else " (n.i.)")
                             + ("" if q["plausible"] else " (implausible)") for q in e.parameters)
            share = e.share if e.share is not None else float("nan")
            lines.append(f"  {'+'.join(e.effects):<22} share {share:+.3f}  {e.assessment}  {pars}")
        lines += [f"note: {n}" for n in r.get("notes", [])]
        return "\n".join(lines)

    def plot(self, ax=None):
        """Held-out share of each bench candidate; returns the Axes."""
        return plot_bench(self, ax=ax)


class _BenchModel:
    """The bench model on the steady points: residuals and Jacobian for a set of free parameters."""

    def __init__(self, vehicle, prop, pts: BenchPoints, current_kind: str):
        self.params = _bench_parameters(vehicle)
        self.pts = pts
        self.vehicle, self.prop = vehicle, prop
        meas = {"thrust": pts.thrust, "torque": pts.torque, "current": pts.current, "duty": pts.pwm}
        self.channels = [c for c in ("thrust", "torque", "current", "duty") if meas[c] is not None]
        self.M = np.column_stack([meas[c] for c in self.channels])
        V, S, E = ca.SX.sym("V"), ca.SX.sym("s"), ca.SX.sym("E")
        P = ca.SX.sym("p", len(BENCH_PARAMETERS))
        pr = {k: P[j] for j, k in enumerate(BENCH_PARAMETERS)}
        T, Q, cur, u = bench_prediction(vehicle, prop, V, S, E, pr, current_kind)
        out = ca.vertcat(*[{"thrust": T, "torque": Q, "current": cur, "duty": u}[c] for c in self.channels])
        n = len(pts)
        self.f = ca.Function("bench", [V, S, E, P], [out, ca.jacobian(out, P)]).map(n)
        self.neutral = np.array([self.params[k].neutral for k in BENCH_PARAMETERS])

    def residual(self, p_full):
        pts = self.pts
        n = len(pts)
        Y, J = self.f(pts.airspeed[None, :], pts.sigma[None, :], pts.voltage[None, :],
                      np.repeat(np.asarray(p_full, float)[:, None], n, axis=1))
        Y = np.asarray(Y).T
        J = np.asarray(J).reshape(len(self.channels), n, -1).transpose(1, 0, 2)
        return self.M - Y, -J

    def full(self, free, x):
        p = self.neutral.copy()
        for k, v in zip(free, x):
            p[BENCH_PARAMETERS.index(k)] = v
        return p


@dataclass(frozen=True)
class _BenchFit:
    names: tuple
    free: tuple
    x: np.ndarray
    sd: np.ndarray
    r: np.ndarray              # residual at the all-data fit (n, channels)
    r_heldout: np.ndarray      # pooled held-out residual (each point predicted by the fold without it)
    sens: np.ndarray           # sensitivity norm of each free parameter in the measured channels
    corr: np.ndarray | None
    status: str


def _solve(bm: _BenchModel, free, scale, rows, x0=None):
    idx = [BENCH_PARAMETERS.index(k) for k in free]
    lo = np.array([bm.params[k].lower for k in free])
    hi = np.array([bm.params[k].upper for k in free])
    x0 = np.array([bm.params[k].neutral for k in free]) if x0 is None else np.clip(x0, lo, hi)
    if not free:
        return x0, "no parameters"

    def fun(x):
        return (bm.residual(bm.full(free, x))[0][rows] / scale).ravel()

    def jac(x):
        return (bm.residual(bm.full(free, x))[1][rows][:, :, idx] / scale[None, :, None]).reshape(-1, len(free))

    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale=hi - lo, max_nfev=60)
    return sol.x, f"{sol.status}: {sol.message}"


def _clusters(pts: BenchPoints, st: BenchSettings) -> np.ndarray:
    """Runs of neighbouring points at one operating condition (the residual is correlated within one)."""
    rpm = pts.sigma * 60 / (2 * np.pi)
    new = np.r_[True, (np.abs(np.diff(rpm)) > st.steady_rpm_jump) | (np.diff(pts.level) != 0)]
    return np.cumsum(new) - 1


def _fit(bm, names, free, scale, folds, clusters, x0=None) -> _BenchFit:
    n = len(bm.pts)
    allrows = np.arange(n)
    x, status = _solve(bm, free, scale, allrows, x0)
    r, J = bm.residual(bm.full(free, x))
    rh = np.full_like(r, np.nan)
    for _, tr, te in folds:
        xf, _ = _solve(bm, free, scale, np.flatnonzero(tr), x)
        rf, _ = bm.residual(bm.full(free, xf))
        rh[te] = rf[te]
    idx = [BENCH_PARAMETERS.index(k) for k in free]
    Jn = J[:, :, idx] / scale[None, :, None]                      # (n, ch, np)
    sens = np.sqrt(np.sum(Jn ** 2, axis=(0, 1))) if free else np.zeros(0)
    sd = np.zeros(len(free))
    corr = None
    if free:
        A = np.einsum("kcp,kcq->pq", Jn, Jn)
        g = np.einsum("kcp,kc->kp", Jn, r / scale)
        G = np.zeros((clusters.max() + 1, len(free)))
        np.add.at(G, clusters, g)                                  # cluster-robust scores
        Ai = np.linalg.pinv(A)
        cov = Ai @ (G.T @ G) @ Ai
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
        if np.all(sd > 0):
            corr = cov / np.outer(sd, sd)
    return _BenchFit(tuple(names), tuple(free), x, sd, r, rh, sens, corr, status)


def _ms(r, scale, rows=None):
    rr = r if rows is None else r[rows]
    return np.nanmean((rr / scale) ** 2, axis=0)


def _param_rows(bm, fit: _BenchFit):
    rows = []
    for j, k in enumerate(fit.free):
        q = bm.params[k]
        v, e = float(fit.x[j]), float(fit.sd[j])
        reason = None
        if fit.sens[j] < 1e-9:
            reason = f"no effect on the measured channels ({', '.join(bm.channels)})"
        elif 1.96 * e > 0.5 * (q.upper - q.lower):
            reason = "interval wider than half the bound range"
        elif fit.corr is not None:
            others = [fit.free[i] for i in range(len(fit.free)) if i != j and abs(fit.corr[j, i]) > 0.995]
            if others:
                reason = f"not separately identifiable from {', '.join(others)} (correlation > 0.995)"
        plausible = bool(q.plausible[0] - 1e-12 <= v <= q.plausible[1] + 1e-12)
        cand = next(c for c, ps in BENCH_CANDIDATES.items() if k in ps)
        rows.append({"name": f"{cand}.{k}", "value": v, "sd": e, "ci95": [v - 1.96 * e, v + 1.96 * e],
                     "unit": q.unit, "bounds": [q.lower, q.upper], "plausible_range": list(q.plausible),
                     "plausible": plausible, "plausible_reason": q.reason, "identifiable": reason is None,
                     "not_identifiable_reason": reason,
                     "at_bound": bool(at_bound(v, q.lower, q.upper))})
    return rows


def _score(ms):
    """Held-out score: the mean over channels of each channel's mean square over its own floor."""
    return float(np.mean(ms))


def _sig_heldout(r_heldout, scale, clusters, st):
    """Per-channel significance of a pooled held-out residual (its own effective sample count)."""
    rows = np.isfinite(r_heldout[:, 0])
    return _significance(r_heldout[rows], scale, float(np.unique(clusters[rows]).size), st)[2]


def _entry(bm, fit, base_ms, scale, sig, st, clusters):
    ms = _ms(fit.r_heldout, scale)
    left = _sig_heldout(fit.r_heldout, scale, clusters, st)
    sb, sw = _score(base_ms), _score(ms)
    share = 1 - math.sqrt(sw / sb) if sb > 0 else 0.0
    excess = 1 - (sw - 1) / (sb - 1) if sb > 1 else 0.0
    params = _param_rows(bm, fit)
    plausible = all(q["plausible"] for q in params)
    explains = bool(sig.any() and excess >= st.explain_threshold and plausible and not left.any())
    if not plausible:
        assessment = "implausible fit (not an explanation)"
    elif not sig.any():
        assessment = "no significant gap to explain"
    elif explains:
        assessment = "explains"
    elif share > NO_CHANGE and plausible:
        assessment = "explains part"
    elif share < -NO_CHANGE:
        assessment = "worsens the fit"
    else:
        assessment = "no improvement"
    return BenchEntry(effects=list(fit.names), share=share, excess_explained=excess, explains=explains,
                      assessment=assessment, plausible=plausible, heldout_score=sw,
                      remaining=[c for c, g in zip(bm.channels, left) if g],
                      channels={c: {"heldout_ms_ratio_before": float(base_ms[j]),
                                    "heldout_ms_ratio_after": float(ms[j])} for j, c in enumerate(bm.channels)},
                      parameters=params, status=fit.status)


def _noise_scale(r0, clusters):
    """White-noise spread of each channel's residual and the number of differences it rests on.

    From second differences (``var(d2 e) = 6 sigma^2`` for white noise; a linear trend cancels)
    of points at one operating condition (within a cluster) when there are enough of them, else
    of all neighbouring points; root mean square, not a median, so it is unbiased."""
    same = (clusters[2:] == clusters[1:-1]) & (clusters[1:-1] == clusters[:-2])
    d2 = r0[2:] - 2 * r0[1:-1] + r0[:-2]
    if same.sum() >= 20:
        d2 = d2[same]
    return np.sqrt(np.mean(d2 ** 2, axis=0) / 6.0) + 1e-12, int(d2.shape[0])


def _significance(r, scale, n_eff, st, n_floor=None):
    """Per-channel mean square over the floor's, z score and significance; the standard error
    includes the uncertainty of the floor itself (estimated from ``n_floor`` differences)."""
    F = _ms(r, scale)
    se2 = 2.0 / max(n_eff, 1.0) + (2.0 / max(n_floor, 1.0) if n_floor else 0.0)
    z = (F - 1) / np.sqrt(se2)
    return F, z, (z > st.z_threshold) & (F > 1 + st.min_excess)


def _select(bm, singles, scale, folds, clusters, base_ms, st):
    """Forward selection: add the candidate that lowers the held-out score most, while it helps and is plausible."""
    chosen, path = [], []
    current = None
    score = _score(base_ms)
    remaining = [n for n, f in singles.items() if all(q["plausible"] for q in _param_rows(bm, f))
                 and _score(_ms(f.r_heldout, scale)) < 0.99 * score]
    while remaining and len(chosen) < st.max_effects:
        best = None
        for nm in remaining:
            names = chosen + [nm]
            free = [k for c in names for k in BENCH_CANDIDATES[c]]
            x0 = np.r_[current.x, singles[nm].x] if current is not None else singles[nm].x
            f = singles[nm] if current is None else _fit(bm, names, free, scale, folds, clusters, x0=x0)
            sc = _score(_ms(f.r_heldout, scale))
            plaus = all(q["plausible"] for q in _param_rows(bm, f))
            if plaus and (best is None or sc < best[0]):
                best = (sc, nm, f)
        if best is None or best[0] > score * 0.95:        # less than 5 % better held out: stop
            break
        score = best[0]
        chosen.append(best[1])
        current = best[2]
        remaining.remove(best[1])
        path.append({"added": best[1], "heldout_score": score})
    return chosen, current, path


def diagnose_bench(bench: BenchLog, vehicle=None, candidates=None, heldout_every: int = 3, n_blocks: int = 12,
                   *, settings: BenchSettings | None = None, **kw) -> BenchDiagnosis:
    """Diagnose a bench log against the vehicle's propeller and motor model alone.

    Parameters
    ----------
    bench : BenchLog
        The bench log (:func:`tailsitter_opt.io.bench_log.read_bench_log`); its ``current_kind``
        says whether the current is the supply or the motor current.
    vehicle : Vehicle, optional
        The vehicle whose propeller table and motor constants are tested (default built-in).
    candidates : sequence of str, optional
        Names of :data:`BENCH_CANDIDATES` (default all).
    heldout_every, n_blocks : int
        The ``blocks`` split (every ``heldout_every``-th of ``n_blocks`` row blocks held out).
    settings : BenchSettings, optional
        Tuning; keyword arguments override its fields (e.g. ``heldout_by="airspeed"``,
        ``heldout_level=15.0``).

    Returns
    -------
    BenchDiagnosis
    """
    st = replace(settings or BenchSettings(), n_blocks=n_blocks, heldout_every=heldout_every)
    bad = [k for k in kw if not hasattr(st, k)]
    if bad:
        raise TypeError(f"diagnose_bench() got unknown setting(s) {bad}")
    st = replace(st, **kw)
    vehicle = vehicle or load_vehicle()
    names = list(BENCH_CANDIDATES) if candidates is None else list(candidates)
    unknown = [n for n in names if n not in BENCH_CANDIDATES]
    if unknown:
        raise ValueError(f"unknown bench candidate(s) {unknown}; known: {list(BENCH_CANDIDATES)}")
    prop = Model(vehicle).propeller
    pts = prepare_bench(bench, prop, st)
    check_bench_magnitudes(vehicle, prop, pts, bench.current_kind, (bench.meta or {}).get("source", "bench log"))
    folds, split = bench_split(pts, st)
    bm = _BenchModel(vehicle, prop, pts, bench.current_kind)
    clusters = _clusters(pts, st)
    r0, _ = bm.residual(bm.neutral)
    scale, n_floor = _noise_scale(r0, clusters)
    n_eff = float(clusters.max() + 1)
    F, z, sig = _significance(r0, scale, n_eff, st, n_floor)
    test_rows = np.zeros(len(pts), bool)
    for _, _, te in folds:
        test_rows |= te
    base_ms = _ms(r0[test_rows], scale)              # the nominal model on the held-out points
    singles = {nm: _fit(bm, [nm], BENCH_CANDIDATES[nm], scale, folds, clusters) for nm in names}
    ranking = sorted((_entry(bm, f, base_ms, scale, sig, st, clusters) for f in singles.values()),
                     key=lambda e: e.heldout_score)
    chosen, sel, path = _select(bm, singles, scale, folds, clusters, base_ms, st) if sig.any() else ([], None, [])
    return BenchDiagnosis(_report(bm, pts, split, folds, r0, scale, (F, z, sig), base_ms, ranking, chosen, sel,
                                  path, bench, st, clusters))


def _heldout_table(bm, r_before, r_after, rows=None):
    out = {}
    for j, c in enumerate(bm.channels):
        m = np.ones(len(bm.pts), bool) if rows is None else rows
        out[c] = {"rmse_before": float(np.sqrt(np.nanmean(r_before[m, j] ** 2))),
                  "rmse_after": float(np.sqrt(np.nanmean(r_after[m, j] ** 2))),
                  "mean_abs_measured": float(np.mean(np.abs(bm.M[m, j])))}
    return out


def _bench_rivals(sel_entry, ranking, chosen, n_test):
    """Single candidates that explain the held-out gap as well as the selection, within the
    uncertainty of the held-out score (``score sqrt(2 / n)``, n the held-out operating conditions)."""
    if sel_entry is None or sel_entry.remaining:
        return []
    sw = sel_entry.heldout_score
    out = []
    for e in ranking:
        if set(e.effects) & set(chosen) or not e.plausible or e.remaining:
            continue
        se = math.hypot(sw, e.heldout_score) * math.sqrt(2.0 / max(n_test, 1))
        if e.heldout_score - sw <= 2 * se:
            out.append(e)
    return out


def _unmeasured_difference(bm, sel, rival_free, rival_x, bench):
    """Largest relative difference of the two fits' predictions in quantities the log lacks."""
    pts = bm.pts
    names = {"thrust": 0, "torque": 1, "current": 2, "duty": 3}
    missing = [c for c in names if c not in bm.channels]
    if not missing:
        return None
    pa = {k: v for k, v in zip(BENCH_PARAMETERS, bm.full(sel.free, sel.x))}
    pb = {k: v for k, v in zip(BENCH_PARAMETERS, bm.full(rival_free, rival_x))}
    ya = bench_prediction(bm.vehicle, bm.prop, pts.airspeed, pts.sigma, pts.voltage, pa, bench.current_kind)
    yb = bench_prediction(bm.vehicle, bm.prop, pts.airspeed, pts.sigma, pts.voltage, pb, bench.current_kind)
    best = None
    for c in missing:
        a, b = np.asarray(ya[names[c]], float), np.asarray(yb[names[c]], float)
        rel = float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-12))
        if best is None or rel > best[1]:
            best = (c, rel)
    return best


def _bench_verdict(bm, sig, sig_after, chosen, sel_entry, ranking, rivals=(), sep=None):
    chans = bm.channels
    if not sig.any():
        return "no_gap", (f"no significant gap: the model matches the bench log to within its noise in "
                          f"{', '.join(chans)}")
    left = [c for c, g in zip(chans, sig_after) if g]
    if chosen and not left and rivals:
        names = ", ".join("+".join(e.effects) for e in rivals[:3])
        tail = (f"; measuring {sep[0]} would separate them (their predictions differ by up to {100 * sep[1]:.0f}%)"
                if sep else "")
        return "ambiguous", (f"gap explained by {' + '.join(chosen)} or, as well within the uncertainty, by {names}: "
                             f"this log cannot tell them apart{tail}")
    if chosen and not left:
        return "explained", f"gap explained by {' + '.join(chosen)} (nothing significant left on held-out data)"
    if chosen:
        return "partly_explained", (f"gap partly explained by {' + '.join(chosen)}: {', '.join(left)} still "
                                    f"significant on held-out data")
    tail = closest_words(ranking[0].effects, ranking[0].assessment,
                         all(q["identifiable"] for q in ranking[0].parameters)) if ranking else ""
    gap = ", ".join(c for c, g in zip(chans, sig) if g)
    return "unexplained", f"no bench candidate explains the gap in {gap}{tail}"


def _report(bm, pts, split, folds, r0, scale, stats, base_ms, ranking, chosen, sel, path, bench, st, clusters):
    F, z, sig = stats
    r_after = sel.r_heldout if sel is not None else r0
    sig_after = _sig_heldout(r_after, scale, clusters, st) if sel is not None else sig
    sel_entry = _entry(bm, sel, base_ms, scale, sig, st, clusters) if sel is not None else None
    test_any = np.zeros(len(pts), bool)
    for _, _, te in folds:
        test_any |= te
    rivals = _bench_rivals(sel_entry, ranking, chosen, np.unique(clusters[test_any]).size)
    sep = None
    if rivals:
        nm = rivals[0].effects[0]
        xr = np.array([q["value"] for q in rivals[0].parameters])
        sep = _unmeasured_difference(bm, sel, BENCH_CANDIDATES[nm], xr, bench)
    kind, text = _bench_verdict(bm, sig, sig_after, chosen, sel_entry, ranking, rivals, sep)
    notes = []
    info = pts.info
    if info.get("n_transient"):
        notes.append(f"{info['n_transient']} of {info['n_windows']} windows are transients (rpm changing), "
                     f"reported and not fitted")
    if info.get("n_time_gaps"):
        notes.append(f"{info['n_time_gaps']} time gap(s) in the log (largest {info['largest_gap_s']:.3g} s)")
    if info.get("n_excluded_low_rpm"):
        notes.append(f"{info['n_excluded_low_rpm']} steady point(s) below {st.min_rpm:g} rpm excluded (idle)")
    if info.get("n_excluded_outside_table"):
        notes.append(f"{info['n_excluded_outside_table']} steady point(s) outside the propeller table's advance "
                     f"ratio range excluded")
    implausible = [e.effects[0] for e in ranking if not e.plausible]
    if implausible:
        notes.append(f"implausible fits (outside the plausible range, not explanations): {', '.join(implausible)}")
    ni = sorted({q["name"] for e in ranking for q in e.parameters if not q["identifiable"]})
    if ni:
        notes.append(f"not identifiable from this log: {', '.join(ni)}")
    if bm.vehicle.effects:
        carried = ", ".join(e.name for e in bm.vehicle.effects)
        notes.append(f"the vehicle file carries effects ({carried}) that the bench model (propeller table and motor "
                     f"constants) does not include")
    by_fold = {}
    for name, _, te in folds:
        by_fold[name] = _heldout_table(bm, r0, r_after, te)
    gap = {c: {"rms": float(np.sqrt(np.mean(r0[:, j] ** 2))), "noise": float(scale[j]),
               "ms_ratio": float(F[j]), "z": float(z[j]), "significant": bool(sig[j])}
           for j, c in enumerate(bm.channels)}
    where = {}
    for lv_i, lv in enumerate(pts.levels):
        m = pts.level == lv_i
        where[f"V {lv:.3g} m/s"] = {c: float(np.mean((r0[m, j] / scale[j]) ** 2)) for j, c in enumerate(bm.channels)}
    return {"verdict": text, "verdict_kind": kind, "significant": bool(sig.any()), "channels": bm.channels,
            "current_kind": bench.current_kind, "gap": gap, "where": where, "ranking": ranking,
            "explained_by": chosen, "selection": {"path": path, "entry": sel_entry},
            "alternatives": [{"effects": e.effects, "heldout_score": e.heldout_score,
                              "separating_measurement": sep[0] if sep else None} for e in rivals],
            "remaining": [c for c, g in zip(bm.channels, sig_after) if g] if sel is not None else
            [c for c, g in zip(bm.channels, sig) if g],
            "heldout": _heldout_table(bm, r0, r_after, test_any), "heldout_by_fold": by_fold,
            "split": split, "steady": info, "notes": notes,
            "heldout_ms_without": float(_score(base_ms)), "settings": st.__dict__}
