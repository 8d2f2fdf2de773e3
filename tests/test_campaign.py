"""Monte Carlo campaigns and sweeps: the per-run table does not depend on the number of Dask
workers, failures are classified, perturbations outside their documented range are refused, and
the robust controller holds a 2 cm CG offset in light turbulence where the paper's fails."""
import json
import math

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.campaign.montecarlo import FAILURE_REASONS, CampaignSpec, montecarlo, run_batch
from tailsitter_opt.campaign.perturbations import DEFAULT, MassScale, Perturbations, parse_perturb, run_rng

SMALL = dict(scenario="hover", runs=4, turbulence="light", wind_max=3.0, perturb="default", controller="paper",
             seed=7, batch=2, duration=1.0, jit=False, chunk_s=0.5)


@pytest.fixture(scope="module")
def one_worker(veh):
    return montecarlo(veh, workers=1, **SMALL)


def test_campaign_table_fields_and_summary(one_worker):
    r = one_worker
    assert [row["run"] for row in r.rows] == [0, 1, 2, 3]
    for k in ("seed", "cg_dx", "cg_dy", "cg_dz", "mass_scale", "thrust_scale_1", "thrust_scale_4", "motor_lag_s",
              "battery_resistance_ohm", "wind_speed_mps", "wind_dir_deg", "success", "failure_reason",
              "failure_time_s", "altitude_error_max_m", "attitude_rms_deg", "saturated_s", "energy_Wh"):
        assert k in r.columns
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["runs"] == 4 and d["workers"] == 1 and d["scheduler"] == "in-process"
    for k in ("success_rate", "altitude_error_m", "attitude_rms_deg", "failures", "wall_s", "sim_s_per_wall_s"):
        assert k in d
    assert set(d["altitude_error_m"]) == {"p50", "p95", "max"} and set(d["failures"]) == set(FAILURE_REASONS)
    assert d["success_rate"] == 1.0          # a 1 s hover in light turbulence
    # the draws are those of the documented distributions, from the run's own generator
    for row in r.rows:
        assert abs(row["cg_dx"]) <= 0.02 and 0.9 <= row["mass_scale"] <= 1.1 and 0.01 <= row["motor_lag_s"] <= 0.04
        assert 0 <= row["battery_resistance_ohm"] <= 0.08 and 0 <= row["wind_speed_mps"] <= 3.0
    v = DEFAULT.draw(run_rng(7, 2), 4)
    assert v["cg_dz"] == r.rows[2]["cg_dz"] and v["mass_scale"] == r.rows[2]["mass_scale"]
    # energy of a 1 s hover: ~150 W
    assert 0.02 < r.rows[0]["energy_Wh"] < 0.08
    assert "runs, success 100.0 %" in r.summary()


def test_two_dask_workers_give_the_same_table(veh, one_worker):
    pytest.importorskip("dask.distributed")
    two = montecarlo(veh, workers=2, **SMALL)
    assert two.scheduler == "LocalCluster" and two.workers == 2
    assert len(two.rows) == len(one_worker.rows)
    for ra, rb in zip(one_worker.rows, two.rows):   # bit for bit (NaN == NaN for the unset failure times)
        for k, x in ra.items():
            assert (isinstance(x, float) and math.isnan(x) and math.isnan(rb[k])) or x == rb[k], k


def test_failure_reasons_are_classified(veh):
    # a 2 cm band in severe turbulence: every run leaves it (measured: 3.8 and 5.0 cm)
    spec = CampaignSpec(vehicle=veh, scenario="hover", turbulence="severe", wind_max=8.0, perturb=parse_perturb("none"),
                        controller="paper", seed=1, band_m=0.02, duration=2.0, jit=False, chunk_s=0.5)
    rows = run_batch(spec, [0, 1])
    assert all(not r["success"] and r["failure_reason"] == "band exceeded" for r in rows)
    assert all(0 < r["failure_time_s"] < 2.0 for r in rows)
    # each reason on synthetic samples through the same classifier: ground, divergence, saturation
    from tailsitter_opt.campaign.montecarlo import _Tracker
    from tailsitter_opt.sim.engine import LIMITS
    names = tso.Model(veh).state_names
    spec = CampaignSpec(vehicle=veh, scenario="hover", band_m=5.0, saturation_s=0.1)
    m, dt = 50, 0.004
    t = np.arange(m) * dt
    X = np.zeros((m, len(names)))
    X[:, names.index("q_w")] = 1.0
    X[:, names.index("p_d")] = -10.0
    cases = {"ground contact": ("p_d", 0.5), "divergence": ("v_e", np.nan), "band exceeded": ("p_d", -3.0)}
    for why, (col, val) in cases.items():
        Xc = X.copy()
        Xc[30:, names.index(col)] = val
        tr = _Tracker(1, spec, dt)
        tr.update(0, t, Xc, Xc[-1], np.full(m, -10.0), np.zeros(m), np.zeros(m), np.zeros(m), names, LIMITS)
        assert tr.reason[0] == why and tr.t_fail[0] == pytest.approx(t[30])
    tr = _Tracker(1, spec, dt)
    sat = np.r_[np.zeros(10), np.ones(40)]        # 0.16 s in a row > 0.1 s
    tr.update(0, t, X, X[-1], np.full(m, -10.0), np.zeros(m), sat, np.zeros(m), names, LIMITS)
    assert tr.reason[0] == "saturation" and tr.t_fail[0] == pytest.approx(t[10 + 25])
    tr = _Tracker(1, spec, dt)                   # 0.08 s twice, not in a row: no failure
    sat = np.r_[np.ones(20), np.zeros(5), np.ones(20), np.zeros(5)]
    tr.update(0, t, X, X[-1], np.full(m, -10.0), np.zeros(m), sat, np.zeros(m), names, LIMITS)
    assert tr.reason[0] is None and tr.sat_total[0] == pytest.approx(40 * dt)


def test_out_of_range_perturbations_are_refused():
    with pytest.raises(ValueError, match="cg = 0.06 outside its documented range"):
        parse_perturb("cg=0.06")
    with pytest.raises(ValueError, match="mass"):
        Perturbations(mass=0.5)
    with pytest.raises(ValueError, match="lag = 0.005 s below"):
        parse_perturb("lag=0.005")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_perturb("wind=3")
    with pytest.raises(ValueError, match="wind_max"):
        montecarlo(None, "hover", runs=1, wind_max=25.0)
    with pytest.raises(ValueError, match="scenario"):
        montecarlo(None, "loop", runs=1)
    assert parse_perturb("cg=0.01,lag=0").lag == 0.0 and parse_perturb("cg=0.01").mass == DEFAULT.mass


def test_mass_scale_effect_is_exact_in_hover(veh):
    """A 10 % heavier vehicle at the nominal hover thrust sinks at g (1 - 1/1.1)."""
    m = tso.Model(veh, [MassScale()])
    c = tso.simulate(veh, "hover", duration=0.1, jit=False)
    xd = m.xdot(c.x[0], c.u[0], p=[1.1])
    assert xd[m.layout.index("v_d")] == pytest.approx(veh.gravity * (1 - 1 / 1.1), rel=2e-3)


def test_robust_holds_a_2cm_cg_offset_where_the_paper_fails(veh):
    from tailsitter_opt.model.effects_library import CGOffset
    kw = dict(effects=[CGOffset()], p=[0.0, 0.0, 0.02], turbulence="light", seed=0, jit=False)
    paper = tso.simulate(veh, "fig11", **kw)
    robust = tso.simulate(veh, "fig11", controller="robust", **kw)
    # measured: paper 7.2 m above the set point, 15.9 s saturated; robust 0.4 m, never saturated
    assert paper.metrics["altitude_error_max_m"] > 5.0 and paper.metrics["saturated_s"] > 5.0
    assert robust.metrics["altitude_error_max_m"] < 1.0 and robust.metrics["saturated_s"] == 0.0
    assert robust.settings["controller"]["kind"] == "robust"
    sched = robust.settings["controller"]["schedule"]
    assert len(sched["margins"]) == len(sched["pitch_deg"]) and "attitude" in sched["margins"][0]


def test_sweep_trim_curve_table(veh):
    s = tso.sweep(veh, {"body.mass": [1.4, 1.6]}, job="trim_curve")
    assert [r["body.mass"] for r in s.rows] == [1.4, 1.6]
    # heavier: more hover duty
    assert s.rows[1]["hover_pwm"] > s.rows[0]["hover_pwm"] > 0.3
    assert s.grid("hover_pwm").shape == (2,)
    json.dumps(s.to_dict(), allow_nan=False)
    assert "sweep trim_curve" in s.summary()
    with pytest.raises(ValueError, match="no field"):
        tso.sweep(veh, {"body.weight": [1.0]})


def test_cli_montecarlo_and_sweep(tmp_path, capsys):
    from tailsitter_opt import cli
    out = tmp_path / "runs.csv"
    rc = cli.main(["montecarlo", "--scenario", "hover", "--runs", "2", "--duration", "1", "--turbulence", "light",
                   "--jit", "no", "--controller", "paper", "--out", str(out), "--json"])
    assert rc == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("runs", "success_rate", "altitude_error_m", "attitude_rms_deg", "failures", "wall_s", "sim_s_per_wall_s",
              "scheduler", "workers"):
        assert k in js
    assert js["runs"] == 2 and out.read_text().startswith("run,seed,cg_dx")
    assert js["settings"]["air_data"] == "mean wind only"                             # the paper's controller
    assert cli.main(["montecarlo", "--scenario", "hover", "--runs", "2", "--duration", "1", "--turbulence", "light",
                     "--jit", "no", "--air-data", "noisy-probe", "--json"]) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert js["settings"]["air_data"].startswith("probe: lag 50 ms, noise 0.5 m/s, bias 0.3 m/s")
    assert cli.main(["montecarlo", "--scenario", "hover", "--runs", "3", "--duration", "1", "--turbulence", "light",
                     "--jit", "no", "--controller", "paper", "--drivers", "--json"]) == 0
    dr = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["drivers"]
    assert dr["runs"] == 3 and {r["quantity"] for r in dr["rows"]} >= {"cg_dx", "mass_scale", "wind_speed_mps"}
    assert cli.main(["montecarlo", "--runs", "2", "--drivers"]) == 2                 # too few runs to rank
    assert "--drivers needs --runs >= 3" in capsys.readouterr().err
    assert cli.main(["montecarlo", "--runs", "2", "--out", str(out)]) == 2            # exists, no --force
    assert cli.main(["montecarlo", "--perturb", "mass=0.9"]) == 2
    assert "outside its documented range" in capsys.readouterr().err
    assert cli.main(["montecarlo", "--wind-max", "30"]) == 2
    assert cli.main(["sweep", "--param", "body.mass=abc"]) == 2
    assert cli.main(["sweep", "--param", "body.nope=1"]) == 2
    assert cli.main(["sweep", "--param", "body.mass=1.4,1.6", "--json"]) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert js["job"] == "trim_curve" and len(js["rows"]) == 2


def test_noisy_air_data_is_recorded_and_the_table_is_the_same_on_two_workers(veh):
    pytest.importorskip("dask.distributed")
    kw = dict(SMALL, controller="robust", air_data="noisy probe")
    one = montecarlo(veh, workers=1, **kw)
    assert one.settings["air_data"].startswith("probe: lag 50 ms, noise 0.5 m/s, bias 0.3 m/s")
    assert montecarlo(veh, workers=1, **dict(kw, air_data="mean wind")).settings["air_data"] == "mean wind only"
    assert montecarlo(veh, workers=1, **dict(kw, controller="paper")).settings["air_data"] == "mean wind only"
    clean = montecarlo(veh, workers=1, **dict(kw, air_data=None))
    # the noise changes the flights (its own stream: the draws are the same)
    assert [r["cg_dx"] for r in clean.rows] == [r["cg_dx"] for r in one.rows]
    assert [r["attitude_rms_deg"] for r in clean.rows] != [r["attitude_rms_deg"] for r in one.rows]
    two = montecarlo(veh, workers=2, **kw)
    for ra, rb in zip(one.rows, two.rows):
        for k, x in ra.items():
            assert (isinstance(x, float) and math.isnan(x) and math.isnan(rb[k])) or x == rb[k], k
