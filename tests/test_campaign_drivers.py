"""Drivers of a campaign's altitude error: known answers on synthetic tables, bad input refused."""
from types import SimpleNamespace

import numpy as np
import pytest

from tailsitter_opt.campaign.drivers import perturbation_drivers


def _campaign(n, err_of, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        v = {"cg_dx": rng.uniform(-0.02, 0.02), "cg_dy": rng.uniform(-0.02, 0.02), "cg_dz": rng.uniform(-0.02, 0.02),
             "mass_scale": rng.uniform(0.9, 1.1), "motor_lag_s": rng.uniform(0.01, 0.04),
             "battery_resistance_ohm": rng.uniform(0.0, 0.08), "wind_speed_mps": rng.uniform(0, 5),
             **{f"thrust_scale_{k}": rng.uniform(0.95, 1.05) for k in range(1, 5)}}
        e = err_of(v)
        rows.append({"run": i, "seed": i, **v, "wind_dir_deg": 0.0, "success": e < 5.0,
                     "failure_reason": "" if e < 5.0 else "band exceeded", "altitude_error_max_m": e})
    cols = list(rows[0])
    return SimpleNamespace(rows=rows, settings={"scenario": "cruise", "controller": "robust"}, columns=cols,
                           column=lambda name: np.array([r[name] for r in rows]))


def test_an_aft_cg_that_drives_the_error_ranks_first_with_its_sign():
    # error grows as the CG moves aft (cg_dx < 0), fails beyond 1.5 cm aft; the rest is noise
    noise = np.random.default_rng(5).uniform(0, 0.3, 300)
    it = iter(noise)
    res = perturbation_drivers(_campaign(300, lambda v: 0.5 + max(0.0, -v["cg_dx"]) * 400 + next(it)))
    top = res.rows[0]
    assert top["quantity"] == "cg_dx" and top["rho_signed"] < -0.7
    assert top["mean_exceeding"] < 0 < top["mean_within"] + 0.02
    # failed runs (aft beyond 1.1 cm) have a larger |cg_dx| than every aft success, but not than the
    # forward ones, which are harmless here: P = 1 * (aft share) + ~0.78 * (forward share), about 0.84
    assert 0.75 < top["auc_failure"] < 0.95
    # quantities the error does not depend on stay within the noise band
    assert all(abs(r["rho_signed"]) < 3 * res.rank_noise for r in res.rows[1:])
    assert res.failed > 0 and res.exceeding >= res.failed
    assert "cg_dx" in res.summary()


def test_a_scale_counts_its_deviation_from_one():
    res = perturbation_drivers(_campaign(200, lambda v: 10 * abs(v["mass_scale"] - 1.0)))
    row = next(r for r in res.rows if r["quantity"] == "mass_scale")
    assert row["nominal"] == 1.0 and row["rho_abs"] > 0.99 and res.rows[0]["quantity"] == "mass_scale"
    assert row["auc_failure"] is None                   # no run failed


def test_bad_input_is_refused():
    c = _campaign(10, lambda v: 1.0)
    with pytest.raises(ValueError, match="threshold_m"):
        perturbation_drivers(c, threshold_m=0.0)
    with pytest.raises(ValueError, match="at least 3 runs"):
        perturbation_drivers(_campaign(2, lambda v: 1.0))
    # a constant error has no rank order: None, not a number
    assert all(r["rho_signed"] is None for r in perturbation_drivers(c).rows)
