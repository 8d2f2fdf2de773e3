"""Benchmark: the 91-point level-flight trim curve and its linearisation, against python-control.

Prints one JSON object.  Ours: the IPOPT trim NLP built once and warm-started along the curve
(tailsitter_opt.trim_curve), and tailsitter_opt.linearize (CasADi's exact Jacobians) at each
point.  Baseline, on the same model: python-control's find_operating_point and linearize on the
NonlinearIOSystem of tailsitter_opt.as_iosystem (whose update function calls the same CasADi
function), also warm-started from the previous point.  The baseline is timed on a subset of
points (every 10th) and scaled to 91, as the JSON says.

Usage: python benchmarks/bench_trim.py [--repeat N]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import control  # noqa: E402

import tailsitter_opt as tso  # noqa: E402
from tailsitter_opt import trimming  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    pitch = np.arange(0.0, 91.0, 1.0)

    t0 = time.perf_counter()
    veh = tso.load_vehicle()
    model = tso.Model(veh)
    t_model = time.perf_counter() - t0
    t0 = time.perf_counter()
    trimming.get_solver(model)
    t_build = time.perf_counter() - t0

    curve = tso.trim_curve(model, pitch)      # first run (warms caches)
    t_curve = []
    for _ in range(args.repeat):
        curve = tso.trim_curve(model, pitch)
        t_curve.append(curve.solve_s)
    tso.linearize(model, curve[45])           # builds the Jacobian function once
    t_lin = []
    for _ in range(args.repeat):
        t1 = time.perf_counter()
        lins = tso.linearize(model, curve)
        t_lin.append(time.perf_counter() - t1)
    n_ok = int(curve.feasible.sum())
    assert sum(s is not None for s in lins) == n_ok

    # ---- baseline: python-control on the NonlinearIOSystem of the same model
    io = tso.as_iosystem(model)
    sub = [i for i in range(0, 91, 10)][::-1]          # 90, 80, ..., 0 (from hover down)
    ix_free = [3] + list(range(13, 17))                # v_n and the rotor speeds
    ix_fixed = [i for i in range(model.nx) if i not in ix_free]
    iu_fixed = [4, 5, 6]                               # the wind inputs stay zero
    idx = [3, 4, 5, 10, 11, 12, 13, 14, 15, 16]        # steady: v, omega, sigma
    hover = trimming.get_solver(model).solve_from_hover(trimming.get_solver(model).params(90.0))[0]
    x_prev, u_prev = hover.state.copy(), np.r_[hover.input, 0, 0, 0]
    t_fop, t_pclin, agree, bl_ok = 0.0, 0.0, [], 0
    for i in sub:
        th = pitch[i]
        # V = 0 is a stationary point of the least-squares residual (drag ~ V^2): start at >= 1 m/s
        x0 = model.make_state(velocity=(max(x_prev[3], 1.0), 0, 0), euler_zxy_deg=(th, 0, 0), rotor_speed=x_prev[13:17])
        t1 = time.perf_counter()
        # outputs = states; python-control constrains the listed outputs, so list only fixed states
        # (an empty list is not accepted by control 0.10.2)
        xe, ue, res = control.find_operating_point(io, x0, u_prev, y0=x0, ix=ix_fixed, iu=iu_fixed, iy=ix_fixed,
                                                   idx=idx, root_method="lm", return_result=True)
        t_fop += time.perf_counter() - t1
        resid = np.max(np.abs(model.xdot(xe, ue[:4])[idx]))
        ok = bool(res.success) and resid < 1e-6 and np.all((ue[:4] >= 0) & (ue[:4] <= 1))
        t1 = time.perf_counter()
        control.linearize(io, xe, ue)
        t_pclin += time.perf_counter() - t1
        if ok:
            bl_ok += 1
            x_prev, u_prev = xe, ue
            if curve[i].feasible:
                agree.append(abs(xe[3] - curve[i].airspeed_mps))
    scale = 91 / len(sub)
    ours_trim = float(np.median(t_curve))
    ours_lin = float(np.median(t_lin))
    out = {
        "machine": "2 cores shared",
        "points": 91, "feasible_points": n_ok,
        "model_build_s": t_model, "trim_nlp_build_s": t_build,
        "trim_curve_s": ours_trim, "trim_curve_s_all_repeats": t_curve,
        "trim_per_point_ms": 1e3 * ours_trim / 91,
        "linearize_91_s": ours_lin, "linearize_per_point_ms": 1e3 * ours_lin / max(n_ok, 1),
        "baseline": {
            "what": "python-control find_operating_point (scipy root, method lm, warm-started from the "
                    "previous point) + control.linearize (finite differences) on tso.as_iosystem",
            "timed_points": [float(pitch[i]) for i in sub], "scaled_to_91_by": scale,
            "find_operating_point_91_s": t_fop * scale, "linearize_91_s": t_pclin * scale,
            "converged_points": bl_ok,
            "max_airspeed_difference_mps": float(max(agree)) if agree else None,
        },
        "ratio_trim_baseline_over_ours": t_fop * scale / ours_trim,
        "ratio_linearize_baseline_over_ours": t_pclin * scale / ours_lin,
        "targets": {"trim_curve_s": 0.3, "linearize_91_s": 0.1},
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
