"""The campaign's batched rollout flies each run with its own truth model, the controller's Functions
and the gain schedule come from the disk cache unchanged, and the compiled libraries' folder stays
under its size cap without removing a library that is being loaded."""
import json
import multiprocessing as mp
import os
import time

import numpy as np
import pytest

from tailsitter_opt import _cache
from tailsitter_opt.campaign.montecarlo import montecarlo


def test_each_run_of_a_batch_flies_its_own_perturbations(veh):
    # runs of one batch share the mapped rollout; each must carry its own parameters for the whole
    # flight (a mapaccum takes one parameter column per period: given one column per run, the runs
    # of a batch used to cycle through each other's CG, mass, thrust and lag, period by period)
    r = montecarlo(veh, "hover", runs=3, batch=3, turbulence="light", wind_max=2.0, perturb="cg=0.05,mass=0.2",
                   controller="paper", seed=5, duration=1.0, jit=False, chunk_s=0.5)
    for i, row in enumerate(r.rows):
        res = r.replay(veh, i)          # simulate() with this run's draws alone
        pd = res.x[:, res.state_names.index("p_d")]
        err = float(np.max(np.abs(pd - res.command[:, 3])))
        assert row["success"] and row["sim_s"] == pytest.approx(res.t[-1] + 0.004)
        assert row["altitude_error_max_m"] == pytest.approx(err, rel=1e-9, abs=1e-12), i


def test_run_energy_is_the_truth_models_power_with_the_applied_duty_and_the_sagged_battery(veh):
    # energy_Wh integrates the truth model's battery-side power (a drawn lag's applied duty, a drawn
    # sag's terminal voltage); it was V_b sum u_i i_i with the commanded duty and the nominal V_b:
    # 9.7 and 15.5 % high for these two runs (0.12 and 0.18 ohm drawn)
    r = montecarlo(veh, "hover", runs=2, batch=2, turbulence="light", wind_max=2.0, perturb="lag=0.1,sag=0.3",
                   controller="robust", seed=3, duration=1.0, jit=False, chunk_s=0.5)
    for i, row in enumerate(r.rows):
        res = r.replay(veh, i)
        dt = res.t[1] - res.t[0]
        e = float(np.sum(res.outputs["power"])) * dt / 3600.0
        assert row["energy_Wh"] == pytest.approx(e, rel=1e-9), i
        old = float(np.sum(veh.battery_voltage * np.sum(res.u * res.outputs["current"], axis=1))) * dt / 3600.0
        assert old > 1.05 * e, (i, old, e)    # the sag is visible in the energy


def test_saturation_streaks_match_the_sample_by_sample_count():
    from tailsitter_opt.campaign.montecarlo import _streaks
    rng = np.random.default_rng(0)
    for start in (0.0, 3.0):
        s = rng.random(200) < 0.7
        streak, want = start, []
        for v in s:
            streak = streak + 1 if v else 0
            want.append(streak)
        assert np.array_equal(_streaks(s, start), np.array(want, float))
    assert _streaks(np.zeros(0, bool), 2.0).size == 0


def test_controller_functions_come_from_the_disk_cache(tmp_path, monkeypatch, model):
    from tailsitter_opt.sim.controller import Controller
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(tmp_path))
    a = Controller(model, 0.004, newton_iters=4)
    b = Controller(model, 0.004, newton_iters=4)       # loaded: nothing built
    assert len(list((tmp_path / "functions").glob("ctrl_Controller_*.casadi.json"))) == 1
    x = model.make_state(position=(0, 0, -5), euler_zxy_deg=(80.0, 2.0, 1.0), rotor_speed=550.0)
    c = a.initial_state(x)
    assert np.array_equal(c, b.initial_state(x))
    ua, ub = (np.asarray(k.function(x, c, [1.3, 0.05, 0.0, -5.0], np.zeros(3), k.gain_vector)[0]) for k in (a, b))
    assert np.array_equal(ua, ub)
    # other settings, another key
    Controller(model, 0.004, newton_iters=2)
    assert len(list((tmp_path / "functions").glob("ctrl_Controller_*.casadi.json"))) == 2


def _store(folder, name, nbytes):
    def build(tmp):
        tmp.write_bytes(os.urandom(nbytes))
    return _cache.get_or_build(folder, name, build)


def test_jit_folder_evicts_least_recently_used_within_its_cap(tmp_path, monkeypatch):
    jit = tmp_path / "jit"
    jit.mkdir()
    monkeypatch.setenv("TAILSITTER_OPT_JIT_MAX_MB", "0.35")     # 350 kB: three 100 kB libraries
    for k in range(3):
        _store(jit, f"lib{k}.so", 100_000)
        os.utime(jit / f"lib{k}.so", (time.time() - 100 + k, time.time() - 100 + k))
    assert _cache.Artefact(jit, "lib0.so").verified()           # used now: the most recent
    with _cache.Artefact(jit, "lib1.so").shared():              # being loaded by someone: kept
        _store(jit, "lib3.so", 100_000)
    names = sorted(q.name for q in jit.glob("*.so"))
    assert names == ["lib0.so", "lib1.so", "lib3.so"]           # lib2: least recently used and free
    assert not (jit / "lib2.so.meta.json").exists()
    _store(jit, "lib4.so", 100_000)                             # now lib1 is the oldest and free
    assert sorted(q.name for q in jit.glob("*.so")) == ["lib0.so", "lib3.so", "lib4.so"]
    # outside jit/ nothing is evicted
    other = tmp_path / "functions"
    other.mkdir()
    for k in range(5):
        _store(other, f"f{k}.so", 100_000)
    assert len(list(other.glob("*.so"))) == 5


def test_jit_cap_variable_is_checked(monkeypatch):
    monkeypatch.setenv("TAILSITTER_OPT_JIT_MAX_MB", "lots")
    with pytest.raises(ValueError, match="TAILSITTER_OPT_JIT_MAX_MB"):
        _cache.jit_max_bytes()
    monkeypatch.setenv("TAILSITTER_OPT_JIT_MAX_MB", "-1")
    with pytest.raises(ValueError, match="TAILSITTER_OPT_JIT_MAX_MB"):
        _cache.jit_max_bytes()
    monkeypatch.delenv("TAILSITTER_OPT_JIT_MAX_MB")
    assert _cache.jit_max_bytes() == int(_cache.JIT_MAX_MB * 1e6)


def _writer(folder, tag, n, cap_mb, q):
    os.environ["TAILSITTER_OPT_JIT_MAX_MB"] = str(cap_mb)
    try:
        for k in range(n):
            p = _store(folder, f"{tag}{k}.so", 50_000)
            with _cache.Artefact(folder, p.name).shared():      # what a loader does
                data = p.read_bytes() if p.exists() else b""
            assert len(data) in (0, 50_000)
        q.put("ok")
    except Exception as e:   # reported to the test
        q.put(repr(e))


def test_concurrent_writers_keep_the_cap_and_every_record_consistent(tmp_path):
    jit = tmp_path / "jit"
    jit.mkdir()
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    ps = [ctx.Process(target=_writer, args=(jit, tag, 8, 0.2, q)) for tag in "ab"]
    for p in ps:
        p.start()
    for p in ps:
        p.join(60)
    assert [q.get(timeout=5) for _ in ps] == ["ok", "ok"]
    sos = list(jit.glob("*.so"))
    assert sum(p.stat().st_size for p in sos) <= 200_000
    for so in sos:                                              # every survivor intact and recorded
        assert _cache.Artefact(jit, so.name).verified()
    for meta in jit.glob("*.meta.json"):                        # no record without its library
        assert (jit / meta.name[: -len(".meta.json")]).exists(), json.loads(meta.read_text())
    assert not [q for q in jit.iterdir() if ".part" in q.name]


def test_gain_schedule_from_the_disk_cache_equals_a_fresh_design(tmp_path, monkeypatch, veh):
    import tailsitter_opt.sim.engine as E
    from tailsitter_opt.sim.robust import design_schedule
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(tmp_path))
    fresh = design_schedule(veh, dt=0.004)
    E._SCHEDULES.clear()
    first = E.robust_schedule(veh, 0.004)                       # designed, stored
    E._SCHEDULES.clear()
    again = E.robust_schedule(veh, 0.004)                       # loaded
    assert len(list((tmp_path / "objects").glob("gain_schedule_*.data.json"))) == 1   # data, not a pickle
    for s in (first, again):
        assert s.key == fresh.key and np.array_equal(s.K, fresh.K)
        assert json.dumps(s.to_dict()) == json.dumps(fresh.to_dict())


def test_turbulence_series_are_those_of_the_compiled_filter():
    # the values the compiled recursion of 0.1 (bit for bit scipy.signal.lfilter) gave, which the
    # library call must keep (12 digits; the coefficients' last bits come from LAPACK)
    from tailsitter_opt.sim.turbulence import Dryden
    w = Dryden("light", altitude=12.0).sample(4, 0.001, seed=7, mean_wind=(3.0, 4.0, 0.0))
    assert w[[0, 3]] == pytest.approx(np.array([[2.15443071892472, 0.1685079000891242, 0.16537116208228625],
                                                [2.083450854665611, 0.13069688949712943, 0.07828776376174784]]),
                                      rel=1e-9)
    w = Dryden("severe", altitude=50.0).sample(40000, 0.004, seed=11)
    assert w[[0, 39999]] == pytest.approx(np.array([[-7.13120237465351, 9.11447078587855, -0.9870623806033565],
                                                    [0.07422006344385462, 0.6895863210265117, -0.01426298565641287]]),
                                          rel=1e-9)


def test_air_data_probe_is_bit_for_bit_scipy_lfilter():
    import math

    from scipy import signal

    from tailsitter_opt.sim.robust import air_data
    W = np.random.default_rng(4).standard_normal((3, 3000)) * 2.0
    a = math.exp(-0.004 / 0.05)
    want = signal.lfilter([1.0 - a], [1.0, -a], W, axis=1, zi=a * W[:, :1])[0]
    assert np.array_equal(air_data(W, 0.004, 0.05), want)


def test_cruise_runs_start_trimmed_in_the_moving_air(veh):
    # a cruise run starts at its trim airspeed in the air it flies in: the trim velocity plus the
    # horizontal air velocity at t = 0 (mean wind and the turbulence's first sample); the vertical
    # velocity stays the trim's.  The campaign's batched rollout and a replay start alike.
    from tailsitter_opt.campaign.scenarios import campaign_scenario
    from tailsitter_opt.sim.turbulence import Dryden
    r = montecarlo(veh, "cruise", runs=2, batch=2, turbulence="moderate", wind_max=5.0, perturb="none",
                   controller="robust", seed=3, duration=0.5, jit=False, chunk_s=0.5)
    trim_x = np.asarray(campaign_scenario(veh, "cruise").initial_state)
    for i, row in enumerate(r.rows):
        res = r.replay(veh, i)
        v0 = res.x[0, [res.state_names.index(n) for n in ("v_n", "v_e", "v_d")]]
        wind = np.array([row["wind_speed_mps"] * np.cos(np.radians(row["wind_dir_deg"])),
                         row["wind_speed_mps"] * np.sin(np.radians(row["wind_dir_deg"])), 0.0])
        gust0 = Dryden("moderate", altitude=10.0).sample(1, 0.001, seed=row["seed"], mean_wind=wind)[0]
        want = trim_x[3:6] + np.r_[(wind + gust0)[:2], 0.0]
        assert np.allclose(v0, want, atol=1e-9), (v0, want)
        assert np.linalg.norm((wind + gust0)[:2]) > 0.1     # the test has air to start in
        pd = res.x[:, res.state_names.index("p_d")]
        assert row["altitude_error_max_m"] == pytest.approx(float(np.max(np.abs(pd - res.command[:, 3]))),
                                                            rel=1e-9, abs=1e-12)


def test_the_rollout_key_covers_the_controllers_own_settings(monkeypatch, veh):
    # the compiled rollout is found by the engine's key: a robust controller built with another
    # compile-time gain (the command filter's natural frequency) must not find the default's library
    from dataclasses import replace

    import tailsitter_opt.sim.engine as eng_mod
    import tailsitter_opt.sim.robust as rb
    base = eng_mod.engine(veh, (), electrical="quasi-static", dt_ctrl=0.004, n_sub=4, filter_wn=2.0,
                          newton_iters=4, controller="robust")
    orig = rb.RobustController.__init__

    def init(self, model, dt, schedule=None, gains=None, newton_iters=2):
        orig(self, model, dt, schedule, replace(gains or rb.RobustGains(), filter_wn=1.0), newton_iters)
    monkeypatch.setattr(rb.RobustController, "__init__", init)
    monkeypatch.setattr(eng_mod, "_ENGINES", type(eng_mod._ENGINES)(16))
    other = eng_mod.engine(veh, (), electrical="quasi-static", dt_ctrl=0.004, n_sub=4, filter_wn=2.0,
                          newton_iters=4, controller="robust")
    assert other.ctrl.robust_gains.filter_wn == 1.0 and base.ctrl.robust_gains.filter_wn == 2.0
    assert base.key is not None and other.key != base.key


def test_period_outputs_are_stacked_and_split_by_one_layout(veh):
    # the period Function's y rows and Engine.split_outputs come from Engine.y_layout: row k of y is the
    # layout's entry k, whatever the order of the blocks
    import tailsitter_opt.sim.engine as eng_mod
    with pytest.raises(TypeError):
        eng_mod.engine(veh, (), "quasi-static", 0.004, 4, 2.0)     # the rates are keyword-only
    eng = eng_mod.engine(veh, (), electrical="quasi-static", dt_ctrl=0.004, n_sub=4, filter_wn=2.0)
    lay = eng.y_layout
    assert eng.period.size1_out(2) == lay.nx == eng.ny
    assert lay.labels[lay.slice("diag")] == eng.ctrl.diag_names
    assert [lab for n in eng.output_layout.names for lab in lay.labels[lay.slice(n)]] == eng.out_names
    Y = np.tile(np.arange(lay.nx, dtype=float), (3, 1))           # each row holds its own index
    u, diag, out = eng.split_outputs(Y)
    assert np.array_equal(u[0], [lay.index(f"u_{i}") for i in range(1, eng.n_rotors + 1)])
    assert diag["T_x"][0] == lay.index("T_x") and out["power"][0] == lay.index("power")
    assert np.array_equal(out["thrust"][0], [lay.index(f"thrust_{i}") for i in range(1, eng.n_rotors + 1)])
    assert out["airspeed"].shape == (3,) and out["current"].shape == (3, eng.n_rotors)
