"""Airborne data only: landed, disarmed and ground-contact rows are left out of the diagnosis
(:mod:`tailsitter_opt.io.airborne`), said in the result, and a log that never flies is refused."""
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.diagnosis import validation as selftest
from tailsitter_opt.io.airborne import MARGIN_S, airborne_rows
from tailsitter_opt.io.flightlog import FlightLog
from tailsitter_opt.model.layout import StateLayout

sys.path.insert(0, str(Path(__file__).parent))
from ulog_writer import write_px4_flight  # noqa: E402

LAY = StateLayout.for_rotors(4)
GROUND_S = 3.0


def _on_ground(x0, n):
    """``n`` rows of the vehicle standing still at state ``x0`` (no velocity, rates, rotor speed)."""
    blk = LAY.unpack(np.tile(x0, (n, 1)))
    x = np.tile(x0, (n, 1))
    x[:, LAY.velocity] = 0.0
    x[:, LAY.omega] = 0.0
    x[:, LAY.rotor_speed] = 0.0
    assert blk["position"].shape == (n, 3)
    return x


@pytest.fixture(scope="module")
def grounded_flight():
    """The nominal fig11 flight (6 s, 250 Hz, sensor noise), with 3 s landed and disarmed (duties 0,
    as PX4's 900 us disarmed PWM maps) before it and after it."""
    veh = tso.load_vehicle()
    res = tso.simulate(veh, "fig11", duration=6.0, jit=False)
    h = 1 / 250
    n0 = int(round(GROUND_S / h))
    x = np.vstack([_on_ground(res.x[0], n0), res.x[:, :LAY.nx], _on_ground(res.x[-1], n0)])
    u = np.vstack([np.zeros((n0, 4)), res.u, np.zeros((n0, 4))])
    t = np.arange(x.shape[0]) * h
    cols = {n: x[:, i] for i, n in enumerate(LAY.labels)}
    cn = selftest.add_sensor_noise(t, cols, np.random.default_rng(3))
    xn = np.column_stack([cn[n] for n in LAY.labels])
    xn[:, LAY.rotor_speed] = np.abs(xn[:, LAY.rotor_speed])
    t_air = (t[n0], t[n0 + res.t.size - 1])
    return veh, t, xn, u, t_air


def _flags_ulog(path, veh, t, x, u, t_air, ground_everywhere=False):
    """Write the flight with PX4's land detector (10 Hz) and arming state (2 Hz)."""
    ts = np.arange(t[0], t[-1], 0.1)
    landed = ((ts < t_air[0]) | (ts > t_air[1]) | ground_everywhere).astype(int)
    ta = np.arange(t[0], t[-1], 0.5)
    armed = ((ta >= t_air[0] - 0.5) & (ta <= t_air[1]) & (not ground_everywhere)).astype(int)
    extra = {"vehicle_land_detected": {"timestamp": ts, "landed": landed, "maybe_landed": landed,
                                       "ground_contact": landed},
             "actuator_armed": {"timestamp": ta, "armed": armed}}
    return write_px4_flight(path, t, x, u, veh.battery_voltage, LAY, extra=extra,
                            rates={"vehicle_local_position": 250, "esc_status": 250})


def test_ulog_landed_and_disarmed_before_and_after_is_left_out(grounded_flight, tmp_path):
    """Only the airborne part is diagnosed, and the result says what was dropped.  Kept, the 6 s on
    the ground read as a force equal to the weight: F_x at about 1e4 times its floor, F_z and every
    rotor torque at about 2e3 (measured with the ground rows kept); left out, every channel of the
    nominal flight is within twice its floor."""
    pytest.importorskip("pyulog")
    veh, t, x, u, t_air = grounded_flight
    p = _flags_ulog(tmp_path / "grounded.ulg", veh, t, x, u, t_air)
    log = tso.read_ulog(p, rate=125)
    assert {"landed", "ground_contact", "armed"} <= set(log.columns)
    d = tso.diagnose(log, veh, ["cg_offset", "rotor_scale"], rollouts=False)
    air = d.airborne
    assert air["rule"] == "flags"
    # 3 s landed on each side, each with its 0.5 s margin (the land detector lags take-off)
    assert air["left_out_s"] == pytest.approx(2 * (GROUND_S + MARGIN_S), abs=0.12), air
    assert [s["t0"] for s in air["left_out"]][0] == pytest.approx(0.0, abs=0.02)
    assert len(air["left_out"]) == 2 and len(air["used"]) == 1
    assert all("landed" in s["reason"] and "disarmed" in s["reason"] for s in air["left_out"]), air
    assert air["used_s"] == pytest.approx(t_air[1] - t_air[0] - 2 * MARGIN_S, abs=0.12)
    ratio = {c: v["ms_ratio"] for c, v in d.gap["channels"].items()}
    assert max(ratio.values()) < 2.0, ratio
    assert not {"F_x", "F_z", "Q_1", "Q_2", "Q_3", "Q_4"} & set(d.gap["significant_channels"]), d.summary()
    assert d.to_dict()["airborne"]["left_out_s"] == air["left_out_s"]
    assert any("left out as not airborne" in n for n in d.notes)
    md = d.report(tmp_path / "rep").read_text()
    assert "## Airborne data" in md and f"left out {air['left_out_s']:.3g} s" in md


def test_ulog_that_never_leaves_the_ground_is_refused_in_one_line(grounded_flight, tmp_path, capsys):
    pytest.importorskip("pyulog")
    veh, t, x, u, t_air = grounded_flight
    n = 1500
    xg = _on_ground(x[0], n) + 0.0 * x[:n]
    p = _flags_ulog(tmp_path / "ground.ulg", veh, t[:n], xg, np.zeros((n, 4)), t_air, ground_everywhere=True)
    with pytest.raises(ValueError, match="no airborne data") as e:
        tso.diagnose(str(p), veh, ["cg_offset"], rollouts=False)
    assert "\n" not in str(e.value) and "landed" in str(e.value)
    from tailsitter_opt.cli import main
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["diagnose", str(p), "--candidates", "cg_offset", "--no-rollouts"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no airborne data" in err[0]


def test_thrust_rule_on_a_csv_log_without_flags(grounded_flight):
    """No flag columns: the thrust rule (idle duties at rest) finds the same ground stretches."""
    veh, t, x, u, t_air = grounded_flight
    cols = {n: x[:, i] for i, n in enumerate(LAY.labels)}
    cols.update({f"pwm_{i + 1}": u[:, i] for i in range(4)})
    sp = airborne_rows(FlightLog(t, cols, {}), veh.weight)
    assert sp.rule == "thrust" and len(sp.left_out) == 2
    assert sp.left_out_s == pytest.approx(2 * (GROUND_S + MARGIN_S), abs=0.02)
    assert all("idle" in s["reason"] for s in sp.left_out)
    # the flight alone: nothing left out (hover duties, and the vehicle moves)
    k = (t >= t_air[0]) & (t <= t_air[1])
    fl = FlightLog(t[k], {c: v[k] for c, v in cols.items()}, {})
    assert airborne_rows(fl, veh.weight).left_out == ()


ROOT = Path(__file__).resolve().parents[1]
REAL = next((p for p in (ROOT.parent / "shared", ROOT.parents[1] / "shared") if p.is_dir()),
            ROOT.parent / "shared") / "data" / "real" / "px4_ulog"


@pytest.mark.skipif(not (REAL / "sample_px4_events.ulg").is_file(), reason="../shared/data/real/px4_ulog not present")
def test_real_px4_log_keeps_only_its_flight(veh):
    """A real PX4 log (pyulog's sample with events, 31 s): disarmed and landed for its first 17 s and
    landed again from about 27 s; only the flight between is kept (measured: 21.6 s left out)."""
    pytest.importorskip("pyulog")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = tso.import_ulog(REAL / "sample_px4_events.ulg", airframe="tailsitter", vehicle=veh).log
    sp = airborne_rows(log, veh.weight)
    assert sp.rule == "flags" and len(sp.used) == 1, sp.summary()
    assert sp.left_out_s == pytest.approx(21.6, abs=0.3) and sp.used_s == pytest.approx(9.4, abs=0.3)
    assert sp.left_out[0]["t0"] == log.t[0] and "disarmed" in sp.left_out[0]["reason"]
    assert "landed" in sp.left_out[-1]["reason"]
    # in the rows kept the vehicle is armed and the land detector says airborne
    assert np.all(log["armed"][sp.keep] == 1) and np.all(log["landed"][sp.keep] == 0)
