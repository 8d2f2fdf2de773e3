"""Moment authority at trim of a campaign's perturbed vehicles: known answers on the nominal and
mirrored vehicles, the bins and the AUC on a known table, and the result protocol."""
import json
from types import SimpleNamespace

import numpy as np
import pytest

from tailsitter_opt.campaign.authority import AuthorityResult, _reach, authority_margins
from tailsitter_opt.campaign.perturbations import DEFAULT


def _values(**kw):
    d = {"cg_dx": 0.0, "cg_dy": 0.0, "cg_dz": 0.0, "mass_scale": 1.0, "motor_lag_s": 0.0,
         "battery_resistance_ohm": 0.0, **{f"thrust_scale_{i}": 1.0 for i in range(1, 5)}}
    return {**d, **kw}


def _campaign(scenario, rows):
    settings = {"scenario": scenario, "controller": "robust", "turbulence": "moderate", "wind_max_mps": 5.0,
                "seed": 0, "band_m": 5.0, "perturb": DEFAULT.describe(), "air_data": "probe"}
    return SimpleNamespace(settings=settings, rows=[{"run": i, "success": ok, "failure_reason": "" if ok else "band",
                                                     **_values(**v)} for i, (ok, v) in enumerate(rows)])


def test_reach_stops_at_the_first_duty_bound():
    u, du = np.array([0.5, 0.9, 0.2]), np.array([1.0, 0.5, -0.1])
    t = _reach(u, du)
    assert t == pytest.approx(0.2)                    # duty 2 reaches 1 first
    assert np.all(u + t * du <= 1 + 1e-12) and np.all(u + t * du >= -1e-12)
    assert _reach(np.array([1.0]), np.array([1.0])) == 0.0


def test_nominal_hover_trim_is_centred_and_a_cg_offset_uses_authority(veh):
    res = authority_margins(_campaign("cruise", [(True, {}), (True, {"cg_dy": 0.02}), (False, {"cg_dy": -0.02})]),
                            veh, conditions=(90.0, 10.0))
    nom = res.rows[0]
    # nominal hover: equal duties, the rotors can push as much one way as the other about every axis
    for a in ("roll", "pitch", "yaw"):
        assert nom[f"used_{a}_90"] < 1e-6
        assert nom[f"headroom_{a}_90"] == pytest.approx(res.nominal["90"][a], rel=1e-9)
    # cruise, a lateral CG offset: the lift's roll moment about the thrust axis eats the roll headroom,
    # the same for +-2 cm on the mirror-symmetric vehicle
    plus, minus = res.rows[1], res.rows[2]
    assert plus["headroom_roll_10"] < 0.8 * nom["headroom_roll_10"] and plus["used_roll_10"] > 0.2
    assert plus["headroom_roll_10"] == pytest.approx(minus["headroom_roll_10"], rel=1e-3)
    assert plus["margin_axis"] == "roll" and plus["margin_pitch_deg"] == 10.0
    assert plus["margin"] == min(plus[f"headroom_{a}_{c}"] for a in ("roll", "pitch", "yaw") for c in ("90", "10"))


def test_bins_and_auc_of_a_known_table():
    rows = [{"run": i, "success": i >= 3, "failure_reason": "", "cg_dx": 0.0, "cg_dy": 0.0, "cg_dz": 0.0,
             "margin": float(i)} for i in range(10)]
    r = AuthorityResult(rows=rows, settings={}, nominal={})
    b = r.bins(5)
    assert [x["runs"] for x in b] == [2] * 5 and [x["failed"] for x in b] == [2, 1, 0, 0, 0]
    assert b[0]["margin_lo"] == 0.0 and b[0]["margin_hi"] == 1.0
    for row in rows:
        row["cg_dx"] = 0.01 if row["success"] else -0.02      # failures at the largest |cg_dx|
    assert [x["failed"] for x in r.bins(5, column="cg_dx", absolute=True)] == [0, 0, 0, 1, 2]
    assert r.auc() == 1.0                             # every failure has the smaller margin
    rows[0]["margin"] = 100.0                         # one failure now above every success
    assert AuthorityResult(rows=rows, settings={}, nominal={}).auc() == pytest.approx(2 / 3)


def test_authority_result_protocol(veh):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    res = authority_margins(_campaign("cruise", [(True, {}), (False, {"cg_dx": 0.02, "cg_dy": 0.02})]), veh)
    json.dumps(res.to_dict(), allow_nan=False)
    assert "AUC of the margin as failure predictor 1.00" in res.summary()
    assert res.plot() is not None
    with pytest.raises(ValueError, match="no perturbations"):
        c = _campaign("cruise", [(True, {})])
        c.settings["perturb"] = {"cg": 0.0, "mass": 0.0, "thrust": 0.0, "lag": 0.0, "sag": 0.0}
        authority_margins(c, veh)
