"""Monte Carlo campaigns: robustness of the robust and the paper controller, and throughput.

Prints one JSON object:

* ``campaigns``: for each scenario (``transition``, ``back_transition``, ``cruise``) and each
  controller (``robust``, ``paper``; the same seeds, hence the same draws), ``--runs`` runs with
  ``--turbulence`` Dryden turbulence, mean wind up to ``--wind-max`` m/s of random direction and
  the default perturbations (CG +-2 cm per axis, mass +-10 %, thrust +-5 % per motor, motor lag
  10-40 ms, battery 0-0.08 ohm): the campaign's JSON summary (success rate, altitude error
  p50/p95/max, attitude RMS p50/p95, failures by reason, wall time, throughput).  Targets of the
  robust controller: success >= 99 %, altitude error p95 < 1 m.
* ``throughput``: one campaign (``--tp-scenario``, ``--tp-runs`` runs, compiled rollout warm in the
  disk cache) run in process (1 worker, the mapped rollout on 2 threads) and on a 2-worker Dask
  ``LocalCluster``, in simulated seconds per wall-clock second (set-up included); the baseline a
  user would otherwise write, ``simulate()`` called run after run (compiled), measured in the same
  run.  Targets: >= 300 with 2 workers, 1 worker within 10 % of it.

Usage: ``python benchmarks/bench_campaign.py [--runs 200] [--turbulence moderate] [--tp-runs 64]``
"""
from __future__ import annotations

import argparse
import json
import os
import time

import tailsitter_opt as tso
from tailsitter_opt.campaign.montecarlo import montecarlo


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--turbulence", default="moderate")
    ap.add_argument("--wind-max", type=float, default=5.0)
    ap.add_argument("--scenarios", default="transition,back_transition,cruise")
    ap.add_argument("--controllers", default="robust,paper")
    ap.add_argument("--tp-scenario", default="cruise")
    ap.add_argument("--tp-runs", type=int, default=64)
    ap.add_argument("--skip-campaigns", action="store_true")
    a = ap.parse_args()
    veh = tso.load_vehicle()
    out = {"machine_cpus": os.cpu_count(), "runs": a.runs, "turbulence": a.turbulence, "wind_max_mps": a.wind_max,
           "perturb": "default", "campaigns": {}}
    if not a.skip_campaigns:
        for sc in a.scenarios.split(","):
            for ctrl in a.controllers.split(","):
                r = montecarlo(veh, sc, runs=a.runs, turbulence=a.turbulence, wind_max=a.wind_max, perturb="default",
                               controller=ctrl, seed=0, workers=1, jit=True)
                d = r.to_dict()
                d.pop("settings")
                d["success_by_wind"] = r.success_grid()
                out["campaigns"][f"{sc}/{ctrl}"] = d
                print(json.dumps({f"{sc}/{ctrl}": {k: d[k] for k in ("success_rate", "altitude_error_m", "failures")}}),
                      flush=True, file=__import__("sys").stderr)
    # ---- throughput: warm the compiled rollout first
    kw = dict(turbulence=a.turbulence, wind_max=a.wind_max, perturb="default", controller="robust", seed=1, jit=True)
    montecarlo(veh, a.tp_scenario, runs=2, **kw)
    tp = {"scenario": a.tp_scenario, "runs": a.tp_runs}
    r1 = montecarlo(veh, a.tp_scenario, runs=a.tp_runs, workers=1, **kw)
    tp["in_process_1_worker"] = {"wall_s": r1.wall_s, "sim_s_per_wall_s": r1.to_dict()["sim_s_per_wall_s"]}
    r2 = montecarlo(veh, a.tp_scenario, runs=a.tp_runs, workers=2, **kw)
    tp["local_cluster_2_workers"] = {"wall_s": r2.wall_s, "sim_s_per_wall_s": r2.to_dict()["sim_s_per_wall_s"]}
    same = lambda x, y: x == y or (x != x and y != y)      # NaN == NaN
    tp["tables_identical"] = all(all(same(x, y) for x, y in zip(ra.values(), rb.values()))
                                 for ra, rb in zip(r1.rows, r2.rows))
    # baseline: simulate() run after run (compiled, warm), the first 8 runs of the same campaign
    n_b = 8
    t0 = time.perf_counter()
    sim_s = 0.0
    for i in range(n_b):
        res = r1.replay(veh, i)
        sim_s += res.metrics["duration_s"]
    wall_b = time.perf_counter() - t0
    tp["baseline_simulate_loop"] = {"runs": n_b, "wall_s": wall_b, "sim_s_per_wall_s": sim_s / wall_b}
    out["throughput"] = tp
    print(json.dumps(out))


if __name__ == "__main__":
    main()
