"""A characterised term must be physically possible for the vehicle before it is reported
(issue 21: a nominal flight's ULog got ``M_y ~ -7.268e+09 * omega_x``, a roll rate that is zero
to rounding in a longitudinal flight, fitted to the pitch residual)."""
from __future__ import annotations

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.diagnosis import characterise as ch
from tailsitter_opt.diagnosis.channels import channels_for
from tailsitter_opt.diagnosis.equation_error import Evaluator, residual_channels
from tailsitter_opt.diagnosis.floors import compute_floors
from tailsitter_opt.diagnosis.pipeline import _prepare, _split
from tailsitter_opt.diagnosis.settings import DiagnosisSettings
from tailsitter_opt.io.flightlog import FlightLog


@pytest.fixture(scope="module")
def setup():
    veh = tso.load_vehicle()
    res = tso.simulate(veh, "fig11", duration=6.0, control_rate=100.0, log_rate=100.0, physics_rate=1000.0,
                       jit=False)
    t, cols = res.log_columns()
    cols = {k: v for k, v in cols.items() if "." not in k}
    # the roll rate of a longitudinal flight as an import leaves it: zero to rounding (1e-15 rad/s)
    cols["omega_x"] = 1e-15 * np.random.default_rng(0).standard_normal(t.size)
    st = DiagnosisSettings()
    pre = _prepare(FlightLog(t, cols, {}), veh, ["cg_offset"], st)
    data, base = pre.data, pre.base
    ev0 = Evaluator(base, data)
    r0 = residual_channels(data, base, ev0.G(base.p0)[0])
    fl = compute_floors(data, ev0, r0, st)
    _split(data, base, st)
    return veh, data, fl, st, r0, res


def test_a_term_of_a_rounding_sized_regressor_is_not_reported(setup):
    veh, data, fl, st, r0, _ = setup
    j = channels_for(data.n_rotors).index("M_y")
    terms = ch.terms_for("M_y")
    Phi = ch._design(veh, data, "M_y", terms)
    k = terms.index("omega_x")
    assert 0 < np.sqrt(np.mean(Phi[:, k] ** 2)) < 1e-12           # the regressor is rounding only
    # a residual the tiny regressor "explains" with a coefficient of -7.3e9 N m s/rad
    y = r0[:, j] + (-7.268e9) * Phi[:, k] * (20 * fl.s[j] / (7.268e9 * np.sqrt(np.mean(Phi[:, k] ** 2))))
    got = ch.characterise_channel("M_y", y, veh, data, fl, st)
    if got is not None and got[0] is not None:
        eff = got[0]
        assert "omega_x" not in eff.terms_
        for nm, q in zip(eff.terms_, eff.parameters):
            assert abs(q.value) <= ch.term_bound("M_y", nm, ch.vehicle_scales(veh))


def test_implausible_coefficient_is_named_not_reported(setup):
    veh, data, fl, st, r0, _ = setup
    sc = ch.vehicle_scales(veh)
    # the vehicle's scales: thrust at the no-load speed, its arm, and the authorities built on them
    assert sc["M"] == pytest.approx(sc["n"] * sc["T_max"] * sc["arm"] + sc["n"] * sc["Q_max"])
    assert 0.1 < sc["arm"] < 1.0 and sc["F"] > veh.mass * 9.80665
    b = ch.term_bound("M_y", "omega_x", sc)
    assert b == pytest.approx(sc["M"] / ch.RATE_SCALE)
    Phi = np.ones((10, 1))
    y = np.full(10, 1.0)
    msg = ch._implausible("M_y", ["omega_x"], [-7.268e9], Phi * 1e-9, y, sc)
    assert msg and "-7.268e+09" in msg and "not reported" in msg
    assert ch._implausible("M_y", ["omega_x"], [0.5 * b], Phi * 1e-3, y, sc) is None
    # a term that would explain far more than the residual it is fitted to is refused too
    assert "would explain" in ch._implausible("M_y", ["const"], [10.0], Phi, y, sc)


def test_ulog_import_names_the_whole_rpm_resolution_of_esc_telemetry(setup, tmp_path):
    """Why a nominal flight's ULog shows a gap: not the import (its states agree with the
    simulator's to float32, tests/test_ulog_import.py) but ESC telemetry in whole rpm; the import
    report says so."""
    import sys
    from pathlib import Path

    pytest.importorskip("pyulog")
    sys.path.insert(0, str(Path(__file__).parent))
    from ulog_writer import write_px4_flight

    from tailsitter_opt.io.ulog import import_ulog
    from tailsitter_opt.model.layout import StateLayout
    veh, *_, res = setup
    p = write_px4_flight(tmp_path / "f.ulg", res.t, res.x, res.u, veh.battery_voltage,
                         StateLayout.for_rotors(veh.n_rotors))
    rep = import_ulog(p).to_dict()["report"]
    note = next(s["note"] for s in rep["signals"] if s["signal"] == "rotor_speed")
    assert "whole rpm" in note and "0.105 rad/s" in note
