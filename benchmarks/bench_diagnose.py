"""Benchmark: a 60 s flight log at 100 Hz diagnosed against the whole effects library.

Prints one JSON object.  Target (issue 6): under 30 s on the project machine.  The baseline,
measured in the same run, is the cost of one pass of the model over the log (the nominal
model's derivatives at every sample, the unit of work the fits repeat), and the time the
simulator takes to fly the log.
"""
import json
import time

import numpy as np

import tailsitter_opt as tso
from tailsitter_opt.diagnosis import diagnose
from tailsitter_opt.diagnosis import validation as selftest
from tailsitter_opt.io.flightlog import FlightLog
from tailsitter_opt.model.effects_library import library


def main():
    veh = tso.load_vehicle()
    e, p = selftest._truth_effect("cg_offset", veh)
    t0 = time.perf_counter()
    t, cols = selftest.fly(veh, (e,), p, seed=4)
    # repeat the manoeuvres (fresh noise) until the log is 60 s long
    ts, cs = [t], [cols]
    while sum(x.size for x in ts) < 6000:
        t2, c2 = selftest.fly(veh, (e,), p, seed=5 + len(ts))
        ts.append(t2 + ts[-1][-1] + 1.0)
        cs.append(c2)
    t = np.concatenate(ts)
    cols = {k: np.concatenate([c[k] for c in cs]) for k in cs[0]}
    keep = np.arange(t.size) < 6000          # 60 s of samples at 100 Hz
    t = t[keep]
    cols = {k: v[keep] for k, v in cols.items() if "." not in k}
    cols = selftest.add_sensor_noise(t, cols, np.random.default_rng(0))
    log = FlightLog(t, cols, {})
    sim_s = time.perf_counter() - t0
    # baseline: one pass of the nominal model over the log
    m = tso.Model(veh)
    X = log.states(m).T
    f = m.f.map(len(log))
    t1 = time.perf_counter()
    f(X, log.inputs().T, log.wind().T, np.zeros((0, len(log))))
    pass_s = time.perf_counter() - t1
    t2 = time.perf_counter()
    res = diagnose(log, veh, library(vehicle=veh))
    diag_s = time.perf_counter() - t2
    print(json.dumps({"benchmark": "diagnose", "samples": len(log), "rate_hz": 1 / log.dt,
                      "duration_s": float(sum(np.diff(t)[np.diff(t) < 0.5])),
                      "candidates": len(library()), "diagnose_s": diag_s, "target_s": 30.0,
                      "meets_target": diag_s < 30.0, "baseline_model_pass_s": pass_s,
                      "diagnose_over_model_pass": diag_s / pass_s, "simulate_log_s": sim_s,
                      "winner": res.winner, "timing": res.timing}))


if __name__ == "__main__":
    main()
