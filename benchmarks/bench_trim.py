"""Benchmark: the 91-point level-flight trim curve and its linearisation, against python-control.

Prints one JSON object.  Ours: ``tailsitter_opt.trim_curve`` (Newton continuation on the square
trim system, compiled; IPOPT for the points where Newton fails or a bound is active), and
``tailsitter_opt.linearize`` of the whole curve (one mapped call of the exact Jacobians).  Also
ours with IPOPT only (the 0.1 method), for reference.  Baseline, on the same model, as a user
of python-control would do it: ``control.find_operating_point`` and ``control.linearize`` on
the ``NonlinearIOSystem`` of ``tailsitter_opt.as_iosystem`` (whose update function calls the
same CasADi function), warm-started from the previous point.  The baseline is timed on every
10th point and scaled to 91, as the JSON says.  All timings are medians over ``--repeat`` runs
[s], measured in the same process, warm (solvers built or loaded before timing).

Usage: python benchmarks/bench_trim.py [--repeat N]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import control  # noqa: E402

import tailsitter_opt as tso  # noqa: E402
from tailsitter_opt.analysis.compiled import set_compile_policy  # noqa: E402
from tailsitter_opt.analysis.trim import get_solver  # noqa: E402


def _ours(model, pitch, repeat):
    t0 = time.perf_counter()
    curve = tso.trim_curve(model, pitch)          # builds or loads the solvers
    t_first = time.perf_counter() - t0
    t_curve = []
    for _ in range(repeat):
        curve = tso.trim_curve(model, pitch)
        t_curve.append(curve.solve_s)
    t_ipopt = [tso.trim_curve(model, pitch, newton=False).solve_s for _ in range(max(1, repeat // 2))]
    tso.linearize(model, curve)                   # builds the Jacobian function once
    t_lin = []
    for _ in range(repeat):
        t1 = time.perf_counter()
        lins = tso.linearize(model, curve)
        t_lin.append(time.perf_counter() - t1)
    assert sum(s is not None for s in lins) == int(curve.feasible.sum())
    return curve, t_first, t_curve, t_ipopt, t_lin


def _baseline(model, pitch, curve):
    """python-control on the same model, every 10th point from hover down; (fop s, lin s, stats)."""
    io = tso.as_iosystem(model)
    lay = model.layout
    sub = list(range(0, 91, 10))[::-1]                 # 90, 80, ..., 0 (from hover down)
    ix_free = [lay.index("v_n")] + list(range(*lay.rotor_speed.indices(lay.nx)))
    ix_fixed = [i for i in range(model.nx) if i not in ix_free]
    nu = model.nu
    iu_fixed = [nu + k for k in range(3)]              # the wind inputs stay zero
    idx = [i for b in ("velocity", "omega", "rotor_speed") for i in range(*lay.slice(b).indices(lay.nx))]
    s = get_solver(model)
    hover = s.solve_from_hover(s.params(90.0))[0]
    x_prev, u_prev = hover.state.copy(), np.r_[hover.input, 0, 0, 0]
    t_fop, t_pclin, agree, ok_n = 0.0, 0.0, [], 0
    for i in sub:
        th = pitch[i]
        sig_prev = lay.unpack(x_prev)["rotor_speed"]
        v_prev = lay.unpack(x_prev)["velocity"][0]
        # V = 0 is a stationary point of the least-squares residual (drag ~ V^2): start at >= 1 m/s
        x0 = model.make_state(velocity=(max(v_prev, 1.0), 0, 0), euler_zxy_deg=(th, 0, 0), rotor_speed=sig_prev)
        t1 = time.perf_counter()
        # outputs = states; python-control constrains the listed outputs, so list only fixed states
        xe, ue, res = control.find_operating_point(io, x0, u_prev, y0=x0, ix=ix_fixed, iu=iu_fixed, iy=ix_fixed,
                                                   idx=idx, root_method="lm", return_result=True)
        t_fop += time.perf_counter() - t1
        resid = np.max(np.abs(model.xdot(xe, ue[:nu])[idx]))
        ok = bool(res.success) and resid < 1e-6 and np.all((ue[:nu] >= 0) & (ue[:nu] <= 1))
        t1 = time.perf_counter()
        control.linearize(io, xe, ue)
        t_pclin += time.perf_counter() - t1
        if ok:
            ok_n += 1
            x_prev, u_prev = xe, ue
            if curve[i].feasible:
                agree.append(abs(lay.unpack(xe)["velocity"][0] - curve[i].airspeed_mps))
    return t_fop, t_pclin, sub, ok_n, agree


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    pitch = np.arange(0.0, 91.0, 1.0)
    set_compile_policy("always")      # as the command line: compiled solvers (built once, cached)

    t0 = time.perf_counter()
    model = tso.Model(tso.load_vehicle())
    t_model = time.perf_counter() - t0
    curve, t_first, t_curve, t_ipopt, t_lin = _ours(model, pitch, args.repeat)
    t_fop, t_pclin, sub, bl_ok, agree = _baseline(model, pitch, curve)
    scale = 91 / len(sub)
    ours_trim, ours_lin = float(np.median(t_curve)), float(np.median(t_lin))
    n_ok = int(curve.feasible.sum())
    out = {
        "machine": "2 cores shared", "load_average_1min": os.getloadavg()[0],
        "compiled": get_solver(model).problem("pitch").compiled,
        "points": 91, "feasible_points": n_ok,
        "solved_by": {k: sum(p.solver == k for p in curve) for k in ("newton", "ipopt")},
        "model_build_s": t_model, "first_trim_curve_s_incl_solver_build_or_load": t_first,
        "trim_curve_s": ours_trim, "trim_curve_s_all_repeats": t_curve,
        "trim_per_point_ms": 1e3 * ours_trim / 91,
        "trim_curve_ipopt_only_s": float(np.median(t_ipopt)),
        "ipopt_points_s": float(sum(p.solve_s for p in curve if p.solver == "ipopt")),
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
        "targets": {"trim_curve_s": 0.025, "ratio_trim": 10, "ratio_linearize": 20},
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
