"""Bench diagnosis: a propulsion bench log against the propeller and motor model alone."""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tailsitter_opt._backend import to_jsonable
from tailsitter_opt.io.bench_log import BenchLog
from tailsitter_opt.model.dynamics import Model

__all__ = ["BENCH_CANDIDATES", "BenchDiagnosis", "diagnose_bench"]


@dataclass(frozen=True)
class BenchDiagnosis:
    """What :func:`diagnose_bench` found.  ``to_dict()`` is the JSON report (``verdict``,
    ``significant``, ``channels``, ``gap``, ``where``, ``ranking``, ...); ``result[key]`` reads
    the same fields (the 0.1 dict interface)."""
    report: dict

    def to_dict(self) -> dict:
        """The JSON report (strict JSON types)."""
        return to_jsonable(self.report)

    def __getitem__(self, key):
        return self.report[key]

    def __contains__(self, key):
        return key in self.report

    @property
    def verdict(self) -> str:
        return self.report["verdict"]

    @property
    def ranking(self) -> list:
        return self.report["ranking"]

    def summary(self) -> str:
        """The verdict and the ranking, one line per candidate."""
        lines = [self.verdict]
        for r in self.ranking:
            pars = ", ".join(f"{q['name']} = {q['value']:.4g} {q['unit']}" for q in r["parameters"])
            share = r["share"] if r["share"] is not None else float("nan")
            lines.append(f"  {'+'.join(r['effects']):<22} share {share:+.3f}  "
                         f"{'explains' if r['explains'] else ''}  {pars}")
        return "\n".join(lines)

    def plot(self, ax=None):
        """Held-out share of each bench candidate; returns the Axes."""
        from tailsitter_opt.plots.diagnosis import plot_bench
        return plot_bench(self, ax=ax)


#: bench candidates: name -> list of (parameter, neutral, lower, upper, unit)
BENCH_CANDIDATES = {
    "thrust_scale": [("k_T", 1.0, 0.5, 1.5, "-")],
    "torque_scale": [("k_Q", 1.0, 0.5, 1.5, "-")],
    "tunnel_speed_factor": [("k_V", 1.0, 0.5, 1.5, "-")],
    "motor_resistance": [("dR", 0.0, -0.1, 0.3, "ohm")],
    "back_emf": [("k_E", 1.0, 0.8, 1.2, "-")],
    "bearing_friction": [("Q_f", 0.0, -0.05, 0.05, "N m")],
}


def _bench_expr(vehicle, prop, name, pr, V, sig, volt, pwm, cur_meas):
    """Predicted (thrust, torque, current, duty) as CasADi SX with the candidate ``name``."""
    rho = vehicle.air_density
    Kv, Kt, Ra, b = vehicle.back_emf_constant, vehicle.torque_constant, vehicle.resistance, vehicle.damping
    kT = pr.get("k_T", 1.0)
    kQ = pr.get("k_Q", 1.0)
    kV = pr.get("k_V", 1.0)
    T, Q = prop.thrust_torque(sig, kV * V, rho)
    T, Q = kT * T, kQ * Q
    Qload = Q + b * sig + pr.get("Q_f", 0.0)
    i = Qload / Kt                                   # steady motor: K_t i = Q + b sigma (+ friction)
    Ra_ = Ra + pr.get("dR", 0.0)
    u = (pr.get("k_E", 1.0) * Kv * sig + Ra_ * i) / volt   # duty needed
    return T, Q, i, u


def diagnose_bench(bench: BenchLog, vehicle=None, candidates=None, heldout_every: int = 3, n_blocks: int = 12):
    """Diagnose a bench log against the vehicle's propeller and motor model alone.

    Residual channels (where measured): thrust [N], torque [N m], current [A] and duty [-]
    (steady motor equations; the rotor is assumed in steady state at each row).  Each candidate
    of :data:`BENCH_CANDIDATES` is fitted (bounded least squares, exact CasADi Jacobian) on the
    training rows and scored on held-out rows (every ``heldout_every``-th of ``n_blocks``
    blocks).  Channels are normalised by their robust spread in the nominal residual.

    Returns a :class:`BenchDiagnosis`; its ``to_dict()`` has ``gap`` (per channel RMS before),
    ``where`` (RMS by advance-ratio bin) and ``ranking`` (share, parameters with 95 % intervals,
    identifiability).
    """
    from scipy.optimize import least_squares

    from tailsitter_opt.model.vehicle import load_vehicle
    vehicle = vehicle or load_vehicle()
    prop = Model(vehicle).propeller
    names = list(BENCH_CANDIDATES) if candidates is None else list(candidates)
    N = len(bench)
    chans = [c for c, v in (("thrust", bench.thrust), ("torque", bench.torque), ("current", bench.current),
                            ("duty", bench.pwm)) if v is not None]
    meas = {"thrust": bench.thrust, "torque": bench.torque, "current": bench.current, "duty": bench.pwm}
    Vs, Ss, Es = ca.SX.sym("V"), ca.SX.sym("s"), ca.SX.sym("E")
    blk = (np.arange(N) * n_blocks) // N
    test = (blk % heldout_every) == heldout_every - 1
    train = ~test

    def build(name):
        spec = BENCH_CANDIDATES.get(name, [])
        P = ca.SX.sym("p", len(spec))
        pr = {s[0]: P[j] for j, s in enumerate(spec)}
        T, Q, i, u = _bench_expr(vehicle, prop, name, pr, Vs, Ss, Es, None, None)
        out = ca.vertcat(*[{"thrust": T, "torque": Q, "current": i, "duty": u}[c] for c in chans])
        f = ca.Function("f", [Vs, Ss, Es, P], [out, ca.jacobian(out, P)]).map(N)
        return spec, f

    def resid(f, p):
        Y, J = f(bench.airspeed[None, :], bench.sigma[None, :], bench.voltage[None, :],
                 np.repeat(np.asarray(p, float)[:, None], N, axis=1))
        Y = np.asarray(Y).T
        M = np.column_stack([meas[c] for c in chans])
        J = np.asarray(J).reshape(len(chans), N, -1).transpose(1, 0, 2) if len(p) else np.zeros((N, len(chans), 0))
        return M - Y, -J

    spec0, f0 = build("nominal")
    r0, _ = resid(f0, [])
    scale = 1.4826 * np.median(np.abs(np.diff(r0, axis=0)), axis=0) / math.sqrt(2) + 1e-12  # white-noise spread
    ms0 = float(np.mean((r0[test] / scale) ** 2))
    gap = {c: {"rms": float(np.sqrt(np.mean(r0[:, j] ** 2))), "noise": float(scale[j]),
               "ms_ratio": float(np.mean((r0[:, j] / scale[j]) ** 2))} for j, c in enumerate(chans)}
    J_adv = prop.advance_ratio(bench.sigma, bench.airspeed)
    where = {}
    for a, b2 in zip([-1, 0.1, 0.3, 0.5, 0.7], [0.1, 0.3, 0.5, 0.7, 5]):
        m = (J_adv >= a) & (J_adv < b2)
        if m.sum() >= 3:
            where[f"J {a:g}..{b2:g}"] = {c: float(np.mean((r0[m, j] / scale[j]) ** 2)) for j, c in enumerate(chans)}
    ranking = []
    for nm in names:
        if nm not in BENCH_CANDIDATES:
            raise ValueError(f"unknown bench candidate {nm!r}; known: {list(BENCH_CANDIDATES)}")
        spec, f = build(nm)
        lo = np.array([s[2] for s in spec])
        hi = np.array([s[3] for s in spec])
        x0 = np.array([s[1] for s in spec])
        fun = lambda p, f=f: (resid(f, p)[0][train] / scale).ravel()  # noqa: E731
        jac = lambda p, f=f: (resid(f, p)[1][train] / scale[None, :, None]).reshape(-1, len(p))  # noqa: E731
        sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale=hi - lo)
        r, J = resid(f, sol.x)
        Jt = (J[train] / scale[None, :, None]).reshape(-1, len(spec))
        rt = (r[train] / scale).ravel()
        dof = max(rt.size - len(spec), 1)
        cov = np.linalg.pinv(Jt.T @ Jt) * float(rt @ rt) / dof
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
        ms = float(np.mean((r[test] / scale) ** 2))
        share = 1 - math.sqrt(ms / ms0)
        excess = 1 - (ms - 1) / (ms0 - 1) if ms0 > 1 else 0.0
        ranking.append({"effects": [nm], "share": share, "excess_explained": excess,
                        "explains": bool(excess >= 0.5 and ms0 > 1.15),
                        "parameters": [{"name": f"{nm}.{s[0]}", "value": float(v), "sd": float(e),
                                        "ci95": [float(v - 1.96 * e), float(v + 1.96 * e)], "unit": s[4],
                                        "bounds": [s[2], s[3]], "identifiable": bool(1.96 * e < 0.5 * (s[3] - s[2]))}
                                       for s, v, e in zip(spec, sol.x, sd)],
                        "status": f"{sol.status}: {sol.message}"})
    ranking.sort(key=lambda e: -e["share"])
    significant = ms0 > 1.15
    verdict = ("no significant gap" if not significant else
               (f"gap explained by {ranking[0]['effects'][0]}" if ranking and ranking[0]["explains"]
                else "no bench candidate explains the gap"))
    return BenchDiagnosis({"verdict": verdict, "significant": significant, "channels": chans, "gap": gap,
                           "where": where, "ranking": ranking, "heldout_ms_without": ms0})
