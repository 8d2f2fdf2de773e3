"""Benchmark of the transition optimiser (issue 5); prints one JSON object.

* hover -> 12 deg, minimum time, N = 100: collocation and multiple shooting (IPOPT time, iterations,
  build time, duration, energy, altitude change); baseline in the same run: collocation with the
  limited-memory (L-BFGS) Hessian instead of the exact one.
* sweep: target pitch 8..40 deg, forward (hover -> pitch) and back (pitch -> hover), collocation
  N = 100; converged or not, iterations and IPOPT time per point (the NLP is built once per grid and
  reused: start and end points are NLP parameters).
* the closed-loop check of the hover -> 12 deg solution and the step command of Fig. 11 to 12 deg.

Run:  python benchmarks/bench_transition.py [--N 100] [--quick]
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import tailsitter_opt as tso  # noqa: E402
from tailsitter_opt.transition import TransitionError, optimize_transition, step_command_transition  # noqa: E402


def run(veh, model, start, end, **kw):
    t0 = time.perf_counter()
    try:
        tr = optimize_transition(veh, start, end, "min-time", model=model, **kw)
        ok, st = True, tr
    except TransitionError as e:
        ok, st = False, e.trajectory
    wall = time.perf_counter() - t0
    s = st.summary()
    return {"converged": ok, "status": s["status"], "duration_s": s["duration_s"], "energy_J": s["energy_J"],
            "altitude_change_m": s["altitude_change_m"], "ipopt_s": st.stats["solve_s"],
            "ipopt_final_stage_s": st.stats["solve_final_s"], "iterations": st.stats["iterations"],
            "iterations_final_stage": st.stats["iterations_final"], "build_s": st.stats["build_s"],
            "wall_s": wall, "max_defect": s["max_defect"]}, st


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="sweep only 8, 24, 40 deg")
    a = ap.parse_args()
    veh = tso.load_vehicle()
    model = tso.Model(veh)
    out = {"N": a.N, "machine_cores": os.cpu_count()}
    col, tr_col = run(veh, model, "hover", 12.0, N=a.N, method="collocation")
    out["hover_to_12_collocation"] = col
    out["hover_to_12_shooting"], tr_ms = run(veh, model, "hover", 12.0, N=a.N, method="shooting")
    out["baseline_collocation_limited_memory"], _ = run(veh, model, "hover", 12.0, N=a.N, method="collocation",
                                                        hessian="limited-memory")
    out["collocation_vs_shooting_duration_rel"] = abs(tr_col.duration_s - tr_ms.duration_s) / tr_col.duration_s
    pitches = [8, 24, 40] if a.quick else [8, 12, 16, 20, 24, 28, 32, 36, 40]
    sweep = []
    for th in pitches:
        for direction, (s_, e_) in (("forward", ("hover", float(th))), ("back", (float(th), "hover"))):
            r, _ = run(veh, model, s_, e_, N=a.N, method="collocation")
            sweep.append({"pitch_deg": th, "direction": direction, **r})
    out["sweep"] = sweep
    out["sweep_all_converged"] = all(r["converged"] for r in sweep)
    cl = tr_col.closed_loop(veh)
    out["closed_loop_hover_to_12"] = {k: v for k, v in cl.items() if k != "sim"}
    st = step_command_transition(veh, 12.0, model=model, duration=20.0)
    out["step_command_to_12"] = {k: v for k, v in st.items() if k != "sim"}

    def clean(o):
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list):
            return [clean(v) for v in o]
        if isinstance(o, (float, np.floating)):
            return float(o) if np.isfinite(o) else None
        if isinstance(o, np.bool_):
            return bool(o)
        return o
    print(json.dumps(clean(out), indent=1))


if __name__ == "__main__":
    main()
