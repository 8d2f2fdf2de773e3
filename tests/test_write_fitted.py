"""Writing a diagnosis back (``--write-fitted``): a flight with a hidden library effect ->
diagnose -> the fitted vehicle file -> trim, linearisation and a second diagnosis on it."""
from types import SimpleNamespace

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.diagnosis import diagnose
from tailsitter_opt.diagnosis import validation as selftest
from tailsitter_opt.diagnosis.write_fitted import write_fitted_flight
from tailsitter_opt.io.flightlog import FlightLog
from tailsitter_opt.model.effects_library import MotorLag

CANDS = ["motor_lag", "input_delay", "cg_offset", "battery_sag"]


def _log(veh, effects=(), p=None, seed=3):
    t, cols = selftest.fly(veh, effects, p, seed=seed)
    cols = selftest.add_sensor_noise(t, cols, np.random.default_rng(seed))
    for k in [k for k in cols if "." in k]:
        del cols[k]
    return FlightLog(t, cols, {})


@pytest.fixture(scope="module")
def veh():
    return tso.load_vehicle()


@pytest.fixture(scope="module")
def lag_case(veh, tmp_path_factory):
    """A flight with a hidden 0.06 s motor lag, its diagnosis and the written vehicle."""
    e, p = selftest._truth_effect("motor_lag", veh)
    assert p[0] == 0.06
    log = _log(veh, (e,), p, seed=3)
    res = diagnose(log, veh, CANDS, rollouts=False)
    f = write_fitted_flight(res, None, tmp_path_factory.mktemp("fit") / "fitted.toml", log_name="lag.csv")
    return log, res, f


def test_hidden_lag_is_written_back_as_an_effect_with_its_source(lag_case, veh):
    log, res, f = lag_case
    assert res.verdict_kind in ("explained", "ambiguous") and res.winner == ["motor_lag"], res.summary()
    q = next(q for q in res.selected_entries()[0]["parameters"] if q["name"] == "motor_lag.time_constant")
    v2 = tso.load_vehicle(f)
    assert [e.name for e in v2.effects] == ["motor_lag"]
    tau = v2.effects[0].values["time_constant"]
    assert tau == q["value"] and q["ci95"][0] <= 0.06 <= q["ci95"][1]
    src = v2.sources["effect[0].time_constant"]
    assert src.startswith("fitted by diagnose on lag.csv: ") and f"{tau:.6g}" in src
    assert v2.mass == veh.mass and np.array_equal(v2.rotors[0].position, veh.rotors[0].position)
    assert "written: motor_lag" in f.read_text()
    with pytest.raises(FileExistsError):
        write_fitted_flight(res, None, f, log_name="lag.csv")


def test_trim_and_linearisation_of_the_fitted_vehicle_show_the_lag(lag_case, veh):
    """A lag leaves every steady state as it was (same duties; the applied duties equal them) and
    adds one pole per rotor at -1/tau."""
    _, _, f = lag_case
    v2 = tso.load_vehicle(f)
    tau = v2.effects[0].values["time_constant"]
    for V in (0.0, 12.0):
        t0, t2 = tso.trim(veh, airspeed_mps=V) if V else tso.trim(veh, 90.0), \
            tso.trim(v2, airspeed_mps=V) if V else tso.trim(v2, 90.0)
        assert t2.feasible and np.allclose(t2.pwm, t0.pwm, atol=1e-8)
        assert np.allclose(t2.state[-4:], t2.pwm, atol=1e-8) and t2.state.size == t0.state.size + 4
        ev = np.linalg.eigvals(tso.linearize(v2, t2, statespace=False).A).real
        assert np.sum(np.abs(ev + 1 / tau) < 1e-6 / tau) == 4
        ev0 = np.linalg.eigvals(tso.linearize(veh, t0, statespace=False).A).real
        assert np.sum(np.abs(ev0 + 1 / tau) < 1e-6 / tau) == 0


def test_second_diagnosis_on_the_fitted_vehicle_finds_no_gap(lag_case, veh, tmp_path):
    log, res, f = lag_case
    v2 = tso.load_vehicle(f)
    res2 = diagnose(log, v2, CANDS, rollouts=False)
    assert res2.verdict_kind == "no_gap", res2.summary()
    assert res2.gap["rmse_normalised"] < 1.2 < res.gap["rmse_normalised"]
    # the carried effect is not a candidate again, and the result says so
    assert all(e["effects"] != ["motor_lag"] for e in res2.ranking)
    assert any("vehicle file carries it" in n and "motor_lag" in n for n in res2.notes)
    # writing back again keeps the carried effect and adds nothing
    f2 = write_fitted_flight(res2, f, tmp_path / "again.toml", log_name="lag.csv")
    v3 = tso.load_vehicle(f2)
    assert v3.effects == v2.effects and "file unchanged" in f2.read_text()
    # and the check can fail: a vehicle carrying the wrong lag still shows the gap
    wrong = veh.with_effects([MotorLag(0.15)])
    res3 = diagnose(log, wrong, ["cg_offset"], rollouts=False)
    assert res3.significant and res3.verdict_kind != "no_gap"
    with pytest.raises(ValueError, match="every candidate .*already carries"):
        diagnose(log, v2, ["motor_lag"], rollouts=False)


def test_battery_sag_is_written_as_field_and_effect(veh, tmp_path):
    """battery_sag: the open-circuit offset goes into battery.voltage, the internal resistance into
    a battery_sag effect with zero offset; the trim of the fitted vehicle needs more duty."""
    e, p = selftest._truth_effect("battery_sag", veh)
    log = _log(veh, (e,), p, seed=5)
    res = diagnose(log, veh, ["battery_sag", "cg_offset"], rollouts=False)
    assert "battery_sag" in res.winner, res.summary()
    f = write_fitted_flight(res, None, tmp_path / "fitted.toml", log_name="sag.csv")
    v2 = tso.load_vehicle(f)
    rows = {q["name"]: q for q in res.selected_entries()[0]["parameters"]}
    assert v2.battery_voltage == pytest.approx(veh.battery_voltage + rows["battery_sag.voltage_offset"]["value"])
    sag = next(x for x in v2.effects if x.name == "battery_sag")
    assert sag.values["voltage_offset"] == 0.0
    assert sag.values["internal_resistance"] == rows["battery_sag.internal_resistance"]["value"]
    t0, t2 = tso.trim(veh, 90.0), tso.trim(v2, 90.0)
    assert np.all(t2.pwm > t0.pwm + 0.005)
    assert diagnose(log, v2, ["cg_offset"], rollouts=False).verdict_kind == "no_gap"


# ----------------------------------------------------------------------------- what is not written
class _Result(SimpleNamespace):
    def selected_entries(self):
        return [self.entry]


def _row(name, value, ident=True, plausible=True, unit="s"):
    return {"name": name, "value": value, "ci95": [value * 0.9, value * 1.1], "unit": unit, "identifiable": ident,
            "plausible": plausible, "plausible_range": [0.01, 0.3]}


@pytest.mark.parametrize("row, why", [
    (_row("motor_lag.time_constant", 0.05, ident=False), "motor_lag.time_constant not identifiable"),
    (_row("motor_lag.time_constant", 0.05, plausible=False), "implausible"),
])
def test_unidentifiable_or_implausible_fit_is_listed_not_written(row, why, tmp_path):
    sel = SimpleNamespace(fit=SimpleNamespace(effects=[MotorLag()]))
    res = _Result(entry={"parameters": [row]}, open_world={"selection": sel}, characterised_effects=[],
                  alternatives=[], verdict_kind="explained")
    f = write_fitted_flight(res, None, tmp_path / "v.toml", log_name="x.csv")
    text = f.read_text()
    assert tso.load_vehicle(f).effects == () and "[[effect]]" not in text
    assert f"# not written: motor_lag: {why}" in text or (why in text and "not written" in text)
