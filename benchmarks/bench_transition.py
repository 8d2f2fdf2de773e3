"""Benchmark of the transition optimiser (issue 5); prints one JSON object.

* build: time to build the N = 100 collocation and shooting NLPs with the structured derivatives
  (per-interval SX Jacobian/Hessian mapped over the grid, the default); baseline in the same run:
  the flat alternative (the whole NLP expanded to SX by ``nlpsol``'s ``expand``, exact Hessian
  from that graph), collocation only (the flat shooting Hessian takes minutes).
* hover -> 12 deg, minimum time, N = 100: collocation and multiple shooting (IPOPT time = IPOPT's own
  ``t_wall_total`` per stage, summed; iterations; duration, energy, altitude change); baseline in
  the same run: collocation with the limited-memory (L-BFGS) Hessian instead of the exact one.
  Also shooting with ``jit=True`` (gcc -O1 of the per-interval functions; its ``build_s`` includes
  the compile, ~100 s cold, cached on disk after), and the sweep below repeated with ``jit=True``.
* sweep: target pitch 8..40 deg, forward (hover -> pitch) and back (pitch -> hover), collocation
  N = 100; converged or not, iterations and IPOPT time per point (the NLP is built once per grid and
  reused: start and end points are NLP parameters).
* closed loop: the hover -> 12 deg solution (default, aggressive) and the gentle one of the tests
  (pitch rate <= 90 deg/s, PWM in [0.1, 0.8], +-0.5 m) flown with the SO(3) controller on the
  trajectory as a reference, altitude and position mode, rotor compensation steady / lead (40 ms) /
  none; baseline: the step command of Fig. 11 to 12 deg.
* ``loadavg`` (1, 5, 15 min) at the start and the end: the machine is shared.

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
from tailsitter_opt import transition as T  # noqa: E402
from tailsitter_opt.transition import TransitionError, optimize_transition, step_command_transition  # noqa: E402

GENTLE = dict(pitch_rate_max_deg=90.0, pwm_bounds=(0.1, 0.8), altitude_band=0.5)
CL_KEYS = ("max_altitude_error_m", "max_altitude_deviation_m", "band_margin_m", "inside_band", "attitude_rms_deg",
           "attitude_max_deg", "max_position_error_m", "final_speed_error_mps", "final_pitch_error_deg",
           "time_to_cruise_s", "pwm_saturated_fraction")


def run(veh, model, start, end, **kw):
    t0 = time.perf_counter()
    try:
        tr = optimize_transition(veh, start, end, "min-time", model=model, **kw)
        ok, st = True, tr
    except TransitionError as e:
        ok, st = False, e.trajectory
    wall = time.perf_counter() - t0
    s = st.to_dict()
    return {"converged": ok, "status": s["status"], "duration_s": s["duration_s"], "energy_J": s["energy_J"],
            "altitude_change_m": s["altitude_change_m"], "ipopt_s": st.stats["solve_s"],
            "ipopt_per_stage_s": [x["solve_s"] for x in st.stats["stages"]],
            "iterations_per_stage": [x["iterations"] for x in st.stats["stages"]],
            "N_per_stage": [x["N"] for x in st.stats["stages"]],
            "iterations": st.stats["iterations"], "build_s": st.stats["build_s"],
            "wall_s": wall, "max_defect": s["max_defect"]}, st


def build_time(model, veh, N, method, derivatives):
    from tailsitter_opt.transition.problem import TransitionNLP
    from tailsitter_opt.transition.spec import make_spec
    spec = make_spec(model, "hover", 12.0, "min-time", max_roll_yaw_deg=5.0)
    meth = T.Collocation(degree=2) if method == "collocation" else T.MultipleShooting(substeps=1)
    t0 = time.perf_counter()
    TransitionNLP(model, spec, N, meth, "exact", T.TransitionSettings(N=N), derivatives=derivatives)
    return time.perf_counter() - t0


def closed_loop(tr, veh):
    out = {}
    for mode in ("altitude", "position"):
        for comp in ("steady", "lead", "none"):
            cl = tr.closed_loop(veh, mode=mode, rotor_compensation=comp)
            out[f"{mode}_{comp}"] = {k: cl[k] for k in CL_KEYS}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="sweep only 8, 24, 40 deg")
    a = ap.parse_args()
    out = {"N": a.N, "machine_cores": os.cpu_count(), "loadavg_start": list(os.getloadavg())}
    veh = tso.load_vehicle()
    model = tso.Model(veh)
    out["build_s"] = {"collocation_structured": build_time(model, veh, a.N, "collocation", "structured"),
                      "shooting_structured": build_time(model, veh, a.N, "shooting", "structured"),
                      "baseline_collocation_expand": build_time(model, veh, a.N, "collocation", "expand")}
    col, tr_col = run(veh, model, "hover", 12.0, N=a.N, method="collocation")
    out["hover_to_12_collocation"] = col
    out["hover_to_12_shooting"], tr_ms = run(veh, model, "hover", 12.0, N=a.N, method="shooting")
    # opt-in jit of the final grid's per-interval Jacobian/Hessian; build_s includes the gcc compile
    # (cold: ~100 s, cached on disk after) and the code generation
    out["hover_to_12_shooting_jit"], tr_jit = run(veh, model, "hover", 12.0, N=a.N, method="shooting", jit=True)
    out["shooting_jit_vs_vm_duration_rel"] = abs(tr_jit.duration_s - tr_ms.duration_s) / tr_ms.duration_s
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
    out["sweep_ipopt_s_max"] = max(r["ipopt_s"] for r in sweep)
    out["sweep_ipopt_s_median"] = float(np.median([r["ipopt_s"] for r in sweep]))
    sweep_jit = []      # the same sweep with jit=True (compiled once, first point's build_s)
    for th in pitches:
        for direction, (s_, e_) in (("forward", ("hover", float(th))), ("back", (float(th), "hover"))):
            r, _ = run(veh, model, s_, e_, N=a.N, method="collocation", jit=True)
            sweep_jit.append({"pitch_deg": th, "direction": direction, "converged": r["converged"],
                              "ipopt_s": r["ipopt_s"], "duration_s": r["duration_s"], "build_s": r["build_s"]})
    out["sweep_jit"] = sweep_jit
    out["sweep_jit_all_converged"] = all(r["converged"] for r in sweep_jit)
    out["sweep_jit_ipopt_s_max"] = max(r["ipopt_s"] for r in sweep_jit)
    out["closed_loop_hover_to_12"] = {"duration_s": tr_col.duration_s, **closed_loop(tr_col, veh)}
    gentle, tr_g = run(veh, model, "hover", 12.0, N=a.N, method="collocation", **GENTLE)
    out["closed_loop_gentle_hover_to_12"] = {"duration_s": tr_g.duration_s, "ipopt_s": gentle["ipopt_s"],
                                             **closed_loop(tr_g, veh)}
    st = step_command_transition(veh, 12.0, model=model, duration=20.0)
    out["baseline_step_command_to_12"] = {k: v for k, v in st.items() if k != "sim"}
    out["loadavg_end"] = list(os.getloadavg())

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
