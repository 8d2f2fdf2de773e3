"""Benchmark of the transition optimiser (issues 5 and 13); prints one JSON object.

* build: time to build the N = 100 collocation and shooting NLPs with the structured derivatives;
  baseline in the same run: the flat alternative (the whole NLP expanded to SX by ``nlpsol``),
  collocation only (the flat shooting Hessian takes minutes).
* hover -> 12 deg, minimum time, N = 100, default options: collocation and multiple shooting.
  IPOPT time = IPOPT's own ``t_wall_total`` per stage, summed (``ipopt_s``), and its CPU time
  ``t_proc_total`` (``ipopt_cpu_s``: on a shared machine the wall time also counts the other
  processes).  Baseline in the same run: shooting with the 0.1 derivatives (exact Hessian of the
  unrolled RK4 steps, Jacobian by AD of them: ``MultipleShooting(jacobian="ad")``,
  ``hessian="exact"``), and collocation with the limited-memory Hessian.
* agreement: the collocation and shooting durations at default options, and both solved to 1e-8.
* sweep: target pitch 8..40 deg, forward (hover -> pitch) and back (pitch -> hover), N = 100, both
  transcriptions at default options: converged or not, iterations and IPOPT time per point.
* closed loop: the hover -> 12 deg solution and the gentle one of the tests (pitch rate <= 90
  deg/s, PWM in [0.1, 0.8], +-0.5 m) flown with the SO(3) controller, altitude and position
  mode, rotor compensation steady / lead (40 ms) / none; baseline: the step command of Fig. 11.
* cli: end-to-end wall time of ``tailsitter-opt transition --to-pitch 12 --json`` (either method,
  with its closed-loop check), warm (each run once before timing).
* jit (``--jit``): shooting with gcc-compiled per-interval derivatives (cold compile ~100 s).
* solvers: IPOPT and fatrop side by side on hover -> 12 deg, N = 100, both transcriptions, at the
  default tolerance and at 1e-9 (the duration agreement), and the 8..40 deg sweep in both
  directions with each solver (``--solvers``; the machine's load printed beside each).
* ``loadavg`` (1, 5, 15 min) at the start and the end: the machine is shared.

Run:  python benchmarks/bench_transition.py [--N 100] [--quick] [--jit] [--no-cli] [--solvers-only | --no-solvers]
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import tailsitter_opt as tso  # noqa: E402
from tailsitter_opt import transition as T  # noqa: E402
from tailsitter_opt._backend import to_jsonable  # noqa: E402
from tailsitter_opt.transition import TransitionError, optimize_transition, step_command_transition  # noqa: E402

GENTLE = dict(pitch_rate_max_deg=90.0, pwm_bounds=(0.1, 0.8), altitude_band=0.5)
CL_KEYS = ("max_altitude_error_m", "max_altitude_deviation_m", "band_margin_m", "inside_band", "attitude_rms_deg",
           "attitude_max_deg", "max_position_error_m", "final_speed_error_mps", "final_pitch_error_deg",
           "time_to_cruise_s", "pwm_saturated_fraction")
OLD_SHOOTING = dict(method=T.MultipleShooting(jacobian="ad"), hessian="exact")


def run(veh, model, start, end, **kw):
    t0 = time.perf_counter()
    try:
        tr = optimize_transition(veh, start, end, kw.pop("objective", "min-time"), model=model, **kw)
        ok, st = True, tr
    except TransitionError as e:
        ok, st = False, e.trajectory
    wall = time.perf_counter() - t0
    s = st.to_dict()
    stages = st.stats["stages"]
    return {"converged": ok, "status": s["status"], "hessian": st.problem["hessian"], "duration_s": st.duration_s,
            "energy_J": s["energy_J"], "altitude_change_m": s["altitude_change_m"], "ipopt_s": st.stats["solve_s"],
            "ipopt_cpu_s": float(sum(x["cpu_s"] for x in stages)),
            "ipopt_per_stage_s": [x["solve_s"] for x in stages],
            "ipopt_cpu_per_stage_s": [x["cpu_s"] for x in stages],
            "iterations_per_stage": [x["iterations"] for x in stages], "N_per_stage": [x["N"] for x in stages],
            "iterations": st.stats["iterations"], "build_s": st.stats["build_s"], "wall_s": wall,
            "solver": stages[-1].get("solver", "ipopt"), "loadavg_1min": os.getloadavg()[0],
            "max_defect": s["max_defect"]}, st


def build_time(model, N, method, derivatives):
    from tailsitter_opt.transition.problem import TransitionNLP
    from tailsitter_opt.transition.spec import make_spec
    spec = make_spec(model, "hover", 12.0, "min-time")
    meth = T.Collocation(degree=2) if method == "collocation" else T.MultipleShooting(substeps=1)
    t0 = time.perf_counter()
    TransitionNLP(model, spec, N, meth, meth.hessian_for(N), T.TransitionSettings(N=N), derivatives=derivatives)
    return time.perf_counter() - t0


def closed_loop(tr, veh):
    out = {}
    for mode in ("altitude", "position"):
        for comp in ("steady", "lead", "none"):
            cl = tr.closed_loop(veh, mode=mode, rotor_compensation=comp)
            out[f"{mode}_{comp}"] = {k: cl[k] for k in CL_KEYS}
    return out


def sweep(veh, model, N, pitches, method, solver="ipopt"):
    rows = []
    for th in pitches:
        for direction, (s_, e_) in (("forward", ("hover", float(th))), ("back", (float(th), "hover"))):
            r, _ = run(veh, model, s_, e_, N=N, method=method, solver=solver)
            rows.append({"pitch_deg": th, "direction": direction, **r})
    return {"points": rows, "all_converged": all(r["converged"] for r in rows),
            "ipopt_s_max": max(r["ipopt_s"] for r in rows),
            "ipopt_s_median": float(np.median([r["ipopt_s"] for r in rows])),
            "ipopt_cpu_s_max": max(r["ipopt_cpu_s"] for r in rows),
            "ipopt_cpu_s_median": float(np.median([r["ipopt_cpu_s"] for r in rows]))}


def solvers(veh, model, N, pitches):
    """IPOPT and fatrop side by side: hover -> 12 deg (default tolerance and 1e-9) and the sweep."""
    out = {}
    for method in ("collocation", "shooting"):
        res = {}
        for solver in ("ipopt", "fatrop"):
            res[solver], _ = run(veh, model, "hover", 12.0, N=N, method=method, solver=solver)
            res[f"{solver}_tol_1e-9"], _ = run(veh, model, "hover", 12.0, N=N, method=method, solver=solver, tol=1e-9)
        res["duration_difference_s"] = abs(res["fatrop"]["duration_s"] - res["ipopt"]["duration_s"])
        res["duration_difference_s_tol_1e-9"] = abs(res["fatrop_tol_1e-9"]["duration_s"]
                                                    - res["ipopt_tol_1e-9"]["duration_s"])
        out[f"hover_to_12_{method}"] = res
        for solver in ("ipopt", "fatrop"):
            sw = sweep(veh, model, N, pitches, method, solver)
            out[f"sweep_{method}_{solver}"] = sw
            print(f"# sweep {method:11s} {solver:6s}: " + " ".join(
                f"{r['pitch_deg']}{r['direction'][0]}:{'ok' if r['converged'] else 'FAIL'}/{r['ipopt_s']:.2f}s"
                f"/{r['ipopt_cpu_s']:.2f}cpu" for r in sw["points"]) + f"  load {os.getloadavg()[0]:.1f}",
                file=sys.stderr, flush=True)
    return out


def cli_time(method, repeats=2):
    env = dict(os.environ, PYTHONPATH=os.path.join(os.path.dirname(__file__), ".."))
    cmd = [sys.executable, "-m", "tailsitter_opt", "transition", "--to-pitch", "12", "--method", method, "--json"]
    walls = []
    for _ in range(repeats + 1):     # the first run warms the caches
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        walls.append(time.perf_counter() - t0)
    out = json.loads(p.stdout) if p.returncode == 0 else {}
    return {"exit_code": p.returncode, "wall_s_warm": min(walls[1:]), "wall_s_first": walls[0],
            "ipopt_s": out.get("solve_s"), "duration_s": out.get("duration_s")}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="sweep only 8, 24, 40 deg")
    ap.add_argument("--jit", action="store_true", help="also shooting with jit=True (cold compile ~100 s)")
    ap.add_argument("--no-cli", action="store_true", help="skip the end-to-end CLI timing")
    ap.add_argument("--solvers-only", action="store_true", help="only the IPOPT / fatrop comparison")
    ap.add_argument("--no-solvers", action="store_true", help="skip the IPOPT / fatrop comparison")
    a = ap.parse_args()
    out = {"N": a.N, "machine_cores": os.cpu_count(), "loadavg_start": list(os.getloadavg())}
    veh = tso.load_vehicle()
    model = tso.Model(veh)
    pitches = [8, 24, 40] if a.quick else [8, 12, 16, 20, 24, 28, 32, 36, 40]
    if not a.no_solvers:
        out["solvers"] = solvers(veh, model, a.N, pitches)
    if a.solvers_only:
        out["loadavg_end"] = list(os.getloadavg())
        print(json.dumps(to_jsonable(out), indent=1))
        return
    out["build_s"] = {"collocation_structured": build_time(model, a.N, "collocation", "structured"),
                      "shooting_structured": build_time(model, a.N, "shooting", "structured"),
                      "baseline_collocation_expand": build_time(model, a.N, "collocation", "expand")}
    col, tr_col = run(veh, model, "hover", 12.0, N=a.N, method="collocation")
    out["hover_to_12_collocation"] = col
    out["hover_to_12_shooting"], tr_ms = run(veh, model, "hover", 12.0, N=a.N, method="shooting")
    out["baseline_hover_to_12_shooting_0.1_derivatives"], tr_old = run(veh, model, "hover", 12.0, N=a.N,
                                                                          **OLD_SHOOTING)
    out["shooting_speedup_ipopt_cpu"] = (out["baseline_hover_to_12_shooting_0.1_derivatives"]["ipopt_cpu_s"]
                                         / out["hover_to_12_shooting"]["ipopt_cpu_s"])
    out["shooting_vs_baseline_duration_rel"] = abs(tr_ms.duration_s - tr_old.duration_s) / tr_old.duration_s
    out["baseline_collocation_limited_memory"], _ = run(veh, model, "hover", 12.0, N=a.N, method="collocation",
                                                        hessian="limited-memory")
    out["collocation_vs_shooting_duration_rel"] = abs(tr_col.duration_s - tr_ms.duration_s) / tr_col.duration_s
    tc8, _ = run(veh, model, "hover", 12.0, N=a.N, method="collocation", tol=1e-8)
    ts8, _ = run(veh, model, "hover", 12.0, N=a.N, method="shooting", tol=1e-8)
    out["collocation_vs_shooting_duration_rel_tol_1e-8"] = (abs(tc8["duration_s"] - ts8["duration_s"])
                                                             / tc8["duration_s"])
    out["sweep_collocation"] = sweep(veh, model, a.N, pitches, "collocation")
    out["sweep_shooting"] = sweep(veh, model, a.N, pitches, "shooting")
    if a.jit:
        out["hover_to_12_shooting_jit"], _ = run(veh, model, "hover", 12.0, N=a.N, method="shooting", jit=True)
    out["closed_loop_hover_to_12"] = {"duration_s": tr_col.duration_s, **closed_loop(tr_col, veh)}
    gentle, tr_g = run(veh, model, "hover", 12.0, N=a.N, method="collocation", **GENTLE)
    out["closed_loop_gentle_hover_to_12"] = {"duration_s": tr_g.duration_s, "ipopt_s": gentle["ipopt_s"],
                                             **closed_loop(tr_g, veh)}
    st = step_command_transition(veh, 12.0, model=model, duration=20.0)
    out["baseline_step_command_to_12"] = {k: v for k, v in st.items() if k != "sim"}
    if not a.no_cli:
        out["cli_transition_collocation"] = cli_time("collocation")
        out["cli_transition_shooting"] = cli_time("shooting")
    out["loadavg_end"] = list(os.getloadavg())
    print(json.dumps(to_jsonable(out), indent=1))


if __name__ == "__main__":
    main()
