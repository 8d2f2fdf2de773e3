"""Benchmark: the open-world diagnosis of a 60 s, 100 Hz flight log, and the bench diagnosis of
the TU Delft wind-tunnel run.

Prints one JSON object.  Targets (issue 10): the flight log through the whole pipeline
(candidates, forward selection, characterisation, ambiguity) under 20 s on the project machine;
the bench run (read the 254 500-sample .mat, steady-state windows, fits, selection) under 10 s.
Wall and CPU (process) time are both given, with the load average: on the shared 2-core machine
the wall time depends on the others' load.  Baselines measured in the same run: one pass of the
nominal model over the log (the unit of work the fits repeat), the 0.1 pipeline (single
candidates only: no selection, characterisation or ambiguity), the same pipeline with the
stratified ``blocks`` split instead of leave-one-regime-out (the cost of the folds), and the
time to fly the log.
"""
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

import tailsitter_opt as tso
from tailsitter_opt.diagnosis import diagnose
from tailsitter_opt.diagnosis import validation as selftest
from tailsitter_opt.io.flightlog import FlightLog

ROOT = Path(__file__).resolve().parents[1]
TUD = next((p for p in (ROOT.parent / "shared" / "data" / "real" / "tudelft_wind_tunnel",
                        Path("/work/shared/data/real/tudelft_wind_tunnel")) if p.is_dir()), None)


def flight_log(veh):
    """60 s at 100 Hz: the self-test manoeuvres with a CG offset, repeated with fresh noise."""
    e, p = selftest._truth_effect("cg_offset", veh)
    t, cols = selftest.fly(veh, (e,), p, seed=4)
    ts, cs = [t], [cols]
    while sum(x.size for x in ts) < 6000:
        t2, c2 = selftest.fly(veh, (e,), p, seed=5 + len(ts))
        ts.append(t2 + ts[-1][-1] + 1.0)
        cs.append(c2)
    t = np.concatenate(ts)
    cols = {k: np.concatenate([c[k] for c in cs]) for k in cs[0]}
    keep = np.arange(t.size) < 6000
    t = t[keep]
    cols = {k: v[keep] for k, v in cols.items() if "." not in k}
    cols = selftest.add_sensor_noise(t, cols, np.random.default_rng(0))
    return FlightLog(t, cols, {})


def bench_run():
    if TUD is None:
        return {"skipped": "shared TU Delft data not present"}
    from tailsitter_opt.diagnosis.bench import diagnose_bench
    from tailsitter_opt.io.bench_log import read_bench_log
    veh = tso.load_vehicle(ROOT / "data" / "vehicles" / "tudelft_wt_8in.toml")
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_bench_log(TUD / "wt.mat")
        out = diagnose_bench(log, veh)
    s, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"bench_s": s, "bench_cpu_s": cpu, "target_s": 10.0, "meets_target": s < 10.0, "samples": len(log),
            "points": out["steady"]["n_points"], "verdict_kind": out["verdict_kind"],
            "heldout_current": out["heldout"]["current"]}


def main():
    veh = tso.load_vehicle()
    t0 = time.perf_counter()
    log = flight_log(veh)
    sim_s = time.perf_counter() - t0
    m = tso.Model(veh)
    X = log.states(m).T
    f = m.f.map(len(log))
    t1 = time.perf_counter()
    f(X, log.inputs().T, log.wind().T, np.zeros((0, len(log))))
    pass_s = time.perf_counter() - t1
    t2, c2 = time.perf_counter(), time.process_time()
    res = diagnose(log, veh)
    diag_s, diag_cpu = time.perf_counter() - t2, time.process_time() - c2
    t3, c3 = time.perf_counter(), time.process_time()
    old = diagnose(log, veh, pairs=False, characterise=False, ambiguity=False, max_effects=1)
    old_s, old_cpu = time.perf_counter() - t3, time.process_time() - c3
    t4, c4 = time.perf_counter(), time.process_time()
    blk = diagnose(log, veh, heldout_by="blocks")
    blk_s, blk_cpu = time.perf_counter() - t4, time.process_time() - c4
    print(json.dumps({"benchmark": "diagnose", "samples": len(log), "rate_hz": 1 / log.dt,
                      "load_average": os.getloadavg()[0], "cpu_count": os.cpu_count(),
                      "candidates": len(res.ranking), "diagnose_s": diag_s, "diagnose_cpu_s": diag_cpu,
                      "target_s": 20.0,
                      "meets_target": diag_s < 20.0, "verdict_kind": res.verdict_kind, "winner": res.winner,
                      "baseline_singles_only_s": old_s, "baseline_singles_only_cpu_s": old_cpu,
                      "baseline_verdict_kind": old.verdict_kind,
                      "split": res.split.get("by"), "split_folds": res.split.get("folds"),
                      "baseline_blocks_split_s": blk_s, "baseline_blocks_split_cpu_s": blk_cpu,
                      "baseline_blocks_split_verdict_kind": blk.verdict_kind,
                      "baseline_model_pass_s": pass_s, "diagnose_over_model_pass": diag_s / pass_s,
                      "simulate_log_s": sim_s, "timing": res.timing, "bench": bench_run()}))


if __name__ == "__main__":
    main()
