"""Diagnosis inputs that would give a wrong answer are refused or named (issue 21): a sidecar of
another vehicle, a flipped p_d, bench thrust in gram-force, a negative tunnel speed."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.io.bench_log import read_bench_log
from tailsitter_opt.io.flightlog import read_log, required_columns


def _level_flight(T=30.0, rate=100.0, vn=8.0, vd=0.0, noise=True, seed=0):
    """Level (or slowly climbing) flight north at ``vn`` m/s, attitude constant, 10 m up."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T, 1 / rate)
    cols = {c: np.zeros(t.size) for c in required_columns(4) if c != "t"}
    cols["q_w"][:] = 1.0
    cols["v_n"][:], cols["v_d"][:] = vn, vd
    cols["p_n"] = vn * t
    cols["p_d"] = -10.0 + vd * t
    for i in range(1, 5):
        cols[f"sigma_{i}"] = np.full(t.size, 600.0)
        cols[f"pwm_{i}"] = np.full(t.size, 0.5)
    if noise:
        for c in ("p_n", "p_e", "p_d"):
            cols[c] = cols[c] + 0.02 * rng.standard_normal(t.size)
        for c in ("v_n", "v_e", "v_d"):
            cols[c] = cols[c] + 0.02 * rng.standard_normal(t.size)
    return t, cols


def _write(tmp_path, t, cols, meta=None, name="a.csv"):
    # written as a user's file would be (no validation on the way out)
    p = tmp_path / name
    names = ["t"] + list(cols)
    np.savetxt(p, np.column_stack([t] + [cols[n] for n in cols]), delimiter=",", header=",".join(names),
               comments="", fmt="%.9g")
    if meta is not None:
        import json
        p.with_suffix(".json").write_text(json.dumps(meta))
    return p


def test_sidecar_of_another_vehicle_is_named_in_one_warning(tmp_path, veh):
    t, cols = _level_flight()
    p = _write(tmp_path, t, cols, {"format": "tailsitter_opt.flightlog/1", "vehicle": {"name": "other_quad"}})
    with pytest.warns(UserWarning, match=rf"names the vehicle 'other_quad'.*for the vehicle '{veh.name}'") as rec:
        read_log(p, vehicle=veh)
    msg = [str(w.message) for w in rec if "names the vehicle" in str(w.message)]
    assert len(msg) == 1 and "\n" not in msg[0]
    # the same vehicle, or no vehicle given: no such warning
    q = _write(tmp_path, t, cols, {"format": "tailsitter_opt.flightlog/1", "vehicle": {"name": veh.name}}, "b.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_log(q, vehicle=veh)
        read_log(p)


def test_flipped_p_d_in_level_flight_is_caught_by_the_altitude_command(tmp_path):
    t, cols = _level_flight()
    cols["altitude_cmd"] = np.full(t.size, -10.0)
    read_log(_write(tmp_path, t, cols, name="ok.csv"))                  # the good log passes
    cols["p_d"] = -cols["p_d"]
    with pytest.raises(ValueError, match=r"column 'p_d' looks flipped: it lies at minus 'altitude_cmd'"):
        read_log(_write(tmp_path, t, cols, name="flip.csv"))


def test_flipped_p_d_in_a_slow_climb_is_caught_over_10_s_windows(tmp_path):
    t, cols = _level_flight(vd=-0.15)           # 0.15 m/s: under the 0.2 m of a 1 s window
    read_log(_write(tmp_path, t, cols, name="ok.csv"))
    cols["p_d"] = -cols["p_d"]
    with pytest.raises(ValueError, match=r"'p_d' \(its change over 10 s.*the down axis looks flipped"):
        read_log(_write(tmp_path, t, cols, name="flip.csv"))


def test_altitude_command_check_does_not_alarm_near_the_origin_or_while_tracking(tmp_path):
    t, cols = _level_flight()
    cols["p_d"] = 0.3 * np.sin(0.5 * t)          # hovering at the origin: p_d ~ -p_d
    cols["v_d"] = 0.15 * np.cos(0.5 * t)
    cols["altitude_cmd"] = np.zeros(t.size)
    read_log(_write(tmp_path, t, cols, name="origin.csv"))
    t, cols = _level_flight()
    cols["altitude_cmd"] = np.where(t < 15, -10.0, -14.0)   # a step the vehicle has not yet followed
    read_log(_write(tmp_path, t, cols, name="step.csv"))


def _bench(veh, thrust_factor=1.0, airspeed=None):
    prop = tso.Model(veh).propeller
    rng = np.random.default_rng(1)
    rpm = np.tile(np.linspace(3000, 9000, 25), 4)
    V = np.repeat([0.0, 4.0, 8.0, 12.0], 25) if airspeed is None else airspeed
    sig = rpm * 2 * math.pi / 60
    T, Q = prop.thrust_torque(sig, V, veh.air_density)
    cur = (Q + veh.damping * sig) / veh.torque_constant
    return {"airspeed": V, "rpm": rpm, "voltage": np.full(V.size, 14.8),
            "current": cur + 0.05 * rng.standard_normal(V.size),
            "thrust": thrust_factor * (T + 0.02 * rng.standard_normal(V.size)),
            "torque": Q + 2e-4 * rng.standard_normal(V.size)}


def test_bench_thrust_in_gram_force_is_named(veh):
    from tailsitter_opt.diagnosis.bench import diagnose_bench
    log = read_bench_log(_bench(veh, thrust_factor=1 / 9.80665e-3), current_kind="motor")
    with pytest.raises(ValueError, match=r"column 'thrust' is 10[12]\.\d+ x .*looks like gram-force"):
        diagnose_bench(log, veh)
    # an implausible factor with no unit behind it is refused too, without a unit guess
    log = read_bench_log(_bench(veh, thrust_factor=20.0), current_kind="motor")
    with pytest.raises(ValueError, match=r"column 'thrust' is (19|20)\.\d+ x .*check its unit \(N\)"):
        diagnose_bench(log, veh)


def test_bench_negative_tunnel_speed_is_refused_with_its_row(veh):
    V = np.repeat([0.0, 4.0, 8.0, 12.0], 25)
    V[37] = -4.0
    with pytest.raises(ValueError, match=r"column 'airspeed' is negative \(-4 m/s\) at row 37"):
        read_bench_log(_bench(veh, airspeed=V), current_kind="motor")


def test_bench_unit_and_sign_errors_are_one_line_usage_errors_in_the_cli(veh, tmp_path, capsys):
    from tailsitter_opt.cli import main
    for name, cols, needle in (
            ("grams.csv", _bench(veh, thrust_factor=1 / 9.80665e-3), "looks like gram-force"),
            ("negative.csv", _bench(veh, airspeed=np.repeat([0.0, -4.0, 8.0, 12.0], 25)),
             "column 'airspeed' is negative (-4 m/s) at row 25")):
        p = tmp_path / name
        names = list(cols)
        np.savetxt(p, np.column_stack([cols[n] for n in names]), delimiter=",", header=",".join(names), comments="")
        rc = main(["diagnose", str(p), "--bench", "--current-kind", "motor", "--json"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and needle in err[0], err
