"""Real PX4 ULog files as they come (``../shared/data/real/px4_ulog``, skipped without it) and
malformed ones: each gives a flight log or a one-line error naming the cause, never a traceback."""
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.cli import main
from tailsitter_opt.io.ulog import import_ulog

sys.path.insert(0, str(Path(__file__).parent))
from ulog_writer import ULogWriter, add_px4_formats  # noqa: E402

pytest.importorskip("pyulog")

ROOT = Path(__file__).resolve().parents[1]
#: ../shared beside the repository (or beside the folder of worktrees holding it)
REAL = next((p for p in (ROOT.parent / "shared", ROOT.parents[1] / "shared") if p.is_dir()),
            ROOT.parent / "shared") / "data" / "real" / "px4_ulog"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real/px4_ulog not present")


@needs_real
def test_standard_vtol_log_is_refused_and_forced_imports_without_rotor_speeds(veh):
    p = REAL / "sample_log_small.ulg"
    with pytest.raises(ValueError, match=r"standard VTOL .*MAV_TYPE 22.*--airframe tailsitter") as e:
        import_ulog(p)
    assert "\n" not in str(e.value)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        imp = import_ulog(p, airframe="tailsitter", vehicle=veh)
    log, rep = imp.log, imp.report
    assert not log.rotor_speed_measured and log.unavailable == [f"sigma_{i}" for i in range(1, 5)]
    by = {s.signal: s for s in rep.signals}
    assert set(by) >= {"position", "velocity", "attitude", "body_rates", "rotor_speed", "motor_commands",
                       "battery_voltage", "airspeed", "wind"}
    for s in rep.signals:        # every signal says where it came from, or why it is not there
        assert (s.topic and s.rate_hz and s.n_samples) or s.status == "unavailable", s
    assert by["motor_commands"].topic == "actuator_outputs" and by["motor_commands"].status == "mapped"
    assert "PWM_MIN" in by["motor_commands"].note          # the log's own PWM range (950..2000 us)
    assert by["body_rates"].topic == "vehicle_angular_velocity"
    assert any("forced" in n for n in rep.notes)
    assert np.all((log.inputs() >= 0) & (log.inputs() <= 1))
    assert by["position"].n_gaps >= 1 and by["position"].largest_gap_s > 0.15      # its 0.16 s dropout, reported
    json.dumps(imp.to_dict(), allow_nan=False)


@needs_real
def test_multicopter_log_is_refused():
    with pytest.raises(ValueError, match=r"quadrotor \(multicopter\).*MAV_TYPE 2\b"):
        import_ulog(REAL / "sample_px4_events.ulg")


@needs_real
def test_forced_multicopter_log_is_diagnosed_without_numerical_error(veh):
    """Forced, the multicopter log goes through the whole diagnosis: an answer (a large gap: it
    is not this vehicle), not 'array must not contain infs or NaNs'."""
    imp = import_ulog(REAL / "sample_px4_events.ulg", airframe="tailsitter", vehicle=veh)
    assert imp.log.rotor_speed_measured
    d = tso.diagnose(imp.log, veh, ["cg_offset"], rollouts=False)
    assert d.significant and d.gap["log_import"]["signals"][0]["topic"] == "vehicle_local_position"


class _NotFinite(tso.Effect):
    """A user candidate whose model is not finite anywhere (a square root of a negative number)."""
    name = "not_finite"

    def __init__(self):
        self.parameters = (tso.Parameter("k", 0.5, 0.0, 1.0, "-"),)

    def terms(self, ctx, p):
        import casadi as ca
        return tso.EffectTerms(moment_body=ca.vertcat(ca.sqrt(p["k"] - 2.0), 0, 0))


@needs_real
def test_forced_multicopter_log_fits_every_library_candidate_and_names_a_genuinely_non_finite_one(veh):
    """The log is at 4 Hz: the effect states of motor_lag and input_delay (time constants down to
    5-10 ms) used to be stepped by RK4 far beyond its stability limit and overflowed, so those fits
    were left out.  Now every library candidate gives a finite fit; a user candidate that is not
    finite anywhere is still named in a warning and left out, and the others answer."""
    imp = import_ulog(REAL / "sample_px4_events.ulg", airframe="tailsitter", vehicle=veh)
    assert imp.log.dt > 0.2                       # a 4 Hz log
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = tso.diagnose(imp.log, veh, ["motor_lag", "input_delay", _NotFinite()], rollouts=False)
    failed = [str(w.message) for w in caught if "its fit failed" in str(w.message)]
    assert len(failed) == 1 and failed[0].startswith("candidate not_finite:"), failed
    ranked = {e.effects[0]: e for e in d.ranking}
    assert set(ranked) == {"motor_lag", "input_delay"}
    for e in ranked.values():
        assert all(np.isfinite(q["value"]) and np.all(np.isfinite(q["ci95"])) for q in e.parameters)
        assert np.isfinite(e.gap_region_ms_with)
    assert d.significant and d.verdict_kind != "explained"


# ---------------------------------------------------------------------------- malformed files
def _valid(tmp_path, n=300):
    """A small valid test ULog (tail-sitter, ESC and motor topics at 100 Hz)."""
    w = add_px4_formats(ULogWriter(start_us=0))
    w.add_param("VT_TYPE", 0)
    w.add_param("CA_ROTOR_COUNT", 4)
    ts = 1_000_000 + 10_000 * np.arange(n)
    w.add_data("vehicle_local_position", {"timestamp": ts, "z": -5.0})
    w.add_data("vehicle_attitude", {"timestamp": ts, "q[0]": 1.0})
    w.add_data("vehicle_angular_velocity", {"timestamp": ts})
    w.add_data("actuator_motors", {"timestamp": ts, **{f"control[{i}]": 0.5 for i in range(4)}})
    return w.write(tmp_path / "ok.ulg")


def _write(tmp_path, name, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_valid_small_log_imports(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    imp = import_ulog(_valid(tmp_path))
    assert len(imp.log) > 250 and not imp.log.rotor_speed_measured
    assert not [n for n in imp.report.notes if "truncated" in n or "corrupt" in n]
    # the result protocol of the import and its report
    json.dumps(imp.to_dict(), allow_nan=False)
    assert isinstance(imp.summary(), str) and "rate [Hz]" in imp.summary()
    ax = imp.report.plot()
    assert len(ax.patches) == len(imp.report.signals)
    assert imp.plot() is not None
    plt.close("all")


@pytest.mark.parametrize("make, cause", [
    (lambda ok: b"", "empty file"),
    (lambda ok: b"t,p_n,p_e\n0,1,2\n", "not a PX4 ULog.*CSV"),
    (lambda ok: ok[:10], "cut short inside its 16-byte header"),
    (lambda ok: ok[:16], "without logged data"),
    (lambda ok: ok[:16] + np.random.default_rng(0).bytes(4000), "damaged ULog|without logged data"),
    (lambda ok: b"\x00\x01\x02garbage" * 50, "not a PX4 ULog"),
    (lambda ok: ok[:900], "without logged data \\(cut short"),
])
def test_malformed_ulog_gives_a_one_line_error(tmp_path, make, cause):
    ok = _valid(tmp_path).read_bytes()
    p = _write(tmp_path, "bad.ulg", make(ok))
    with pytest.raises(ValueError, match=cause) as e:
        import_ulog(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_ulog_cut_short_is_reported_as_truncated(tmp_path):
    ok = _valid(tmp_path).read_bytes()
    p = _write(tmp_path, "cut.ulg", ok[:-7])                 # the last message loses its tail
    with pytest.warns(UserWarning, match="truncated"):
        imp = import_ulog(p)
    assert any("truncated" in n for n in imp.report.notes)
    assert len(imp.log) > 250


def test_cli_import_ulog(tmp_path, capsys):
    src = _valid(tmp_path)
    out = tmp_path / "flight.csv"
    assert main(["import-ulog", str(src), "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["out"] == str(out) and d["report"]["signals"][4]["status"] == "unavailable"
    log = tso.read_log(out)
    assert log.unavailable == [f"sigma_{i}" for i in range(1, 5)] and np.allclose(log["pwm_2"], 0.5)
    assert main(["import-ulog", str(src), "--out", str(out)]) == 2           # exists: refused without --force
    assert "exists" in capsys.readouterr().err
    assert main(["import-ulog", str(src)]) == 0
    txt = capsys.readouterr().out
    assert "actuator_motors" in txt and "unavailable" in txt and "rate [Hz]" in txt
    bad = _write(tmp_path, "renamed.ulg", b"t,p_n\n0,1\n")
    assert main(["import-ulog", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a PX4 ULog" in err and "Traceback" not in err
    assert not os.path.exists(tmp_path / "renamed.csv")
