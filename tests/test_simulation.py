"""Closed-loop simulation: Fig. 11 behaviour, log format, divergence, truth-vs-nominal, command
sources, turbulence statistics, Python loop == rollout, batch == single runs, CLI."""
import json
import math
import os

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.sim import simulator as S
from tailsitter_opt.sim.engine import check_states
from tailsitter_opt.sim.setpoints import CommandSet, JoystickCommand, Ramp, Reference, Schedule, Sine, Step, Table
from tailsitter_opt.sim.turbulence import Dryden


@pytest.fixture(scope="module")
def fig11(veh):
    return tso.simulate(veh, "fig11", duration=12.0, jit=False)


def test_fig11_transition(fig11):
    m = fig11.metrics
    # pitch converges to the 10 deg set point ...
    assert m["pitch_final_deg"] == pytest.approx(10.0, abs=0.02)
    assert 2.0 < m["pitch_settled_at_s"] < 8.0
    # ... exponentially: the tracking error of the filtered reference shrinks by a constant
    # factor per second once the transition is under way
    t = fig11.t
    e = np.abs(np.degrees(fig11.euler[:, 0]) - 10.0)
    k = [np.searchsorted(t, s) for s in (4.0, 5.0, 6.0, 7.0)]
    ratios = e[k[1:]] / e[k[:-1]]
    assert np.all(ratios < 0.6) and np.ptp(ratios) < 0.25
    # altitude hold: a small drop (paper: about 0.1 m), back to the set point
    assert 0.01 < m["altitude_drop_m"] < 0.2
    assert abs(fig11["p_d"][-1] + 10.0) < 0.01
    # symmetric vehicle, symmetric manoeuvre: roll and yaw stay (numerically) zero
    assert m["roll_max_abs_deg"] < 0.05 and m["yaw_max_abs_deg"] < 0.2
    assert 0.2 < m["pwm_min"] and m["pwm_max"] < 0.8 and m["saturated_s"] == 0.0
    # it ends in forward flight at constant speed
    assert fig11.outputs["airspeed"][-1] > 8.0
    assert np.linalg.norm(fig11.x[-1, 3:6] - fig11.x[-50, 3:6]) < 0.05


def test_log_roundtrip(fig11, veh, tmp_path):
    from tailsitter_opt.io.flightlog import read_log
    path = tmp_path / "fl.csv"
    res = tso.simulate(veh, "hover", duration=1.0, jit=False, log_path=path, log_rate=50.0)
    log = read_log(path)
    assert len(log) == 50 and log.dt == pytest.approx(0.02)
    for c in ["p_n", "v_d", "q_w", "omega_z", "sigma_4", "pwm_1", "airspeed", "alpha", "beta", "pitch",
              "roll", "yaw", "pitch_cmd", "wind_e", "altitude_cmd", "current_3", "battery_voltage"]:
        assert c in log
    assert np.allclose(log["pitch"], math.pi / 2, atol=1e-6)
    assert log.meta["vehicle"]["name"] == veh.name and log.meta["settings"]["physics_rate"] == 1000.0
    assert log.meta["settings"]["scenario"]["name"] == "hover"
    # the logged states replay the simulator's (decimated) samples
    assert np.allclose(log.stack(["p_d", "q_w", "sigma_1"]), res.x[::5][:, [2, 6, 13]], atol=1e-8)
    with pytest.raises(FileExistsError, match="overwrite"):
        tso.simulate(veh, "hover", duration=1.0, jit=False, log_path=path)
    tso.simulate(veh, "hover", duration=1.0, jit=False, log_path=path, overwrite=True)
    with pytest.raises(ValueError, match="log_rate"):
        tso.simulate(veh, "hover", duration=1.0, jit=False, log_rate=100.0)


def test_divergence_raises_with_time_and_state(veh):
    with pytest.raises(tso.SimulationError) as ei:
        tso.simulate(veh, "fig11", duration=4.0, jit=False, limits={"rate": 0.5})
    e = ei.value
    assert e.state == "omega_y" and 1.0 < e.t < 2.0 and "omega_y" in str(e) and "t = " in str(e)
    assert e.result is not None and e.result.t[-1] <= e.t
    X = np.zeros((5, 17))
    X[:, 6] = 1.0
    X[3, 4] = np.nan
    i, msg, name, *_ = check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names)
    assert i == 3 and name == "v_e" and "not finite" in msg
    X[3, 4] = 0.0
    X[2, 6] = 1.01
    assert check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names)[2] == "q_w..q_z"
    X[2, 6] = 1.0
    X[4, 2] = 0.05  # p_d > 0: under the ground
    i, msg, name, *_ = check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names)
    assert i == 4 and name == "p_d" and "ground" in msg
    assert check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names, dict(S.LIMITS, ground=None)) is None


def test_flight_into_the_ground_is_an_error(veh):
    sc = S.Scenario.from_segments("dive", [{"t": 0.0, "pitch_deg": 90.0, "altitude": -1.0}],
                                  duration=3.0, initial_velocity=(0.0, 0.0, 15.0))  # stopping needs > 3 m
    with pytest.raises(tso.SimulationError) as ei:
        tso.simulate(veh, sc, jit=False)
    assert ei.value.state == "p_d" and ei.value.t < 1.0


def test_truth_model_with_effects(veh):
    """The plant can carry effects the controller does not know; the result differs, and p acts."""
    base = tso.simulate(veh, "fig11", duration=4.0, jit=False)
    hf = tso.simulate(veh, "fig11", duration=4.0, jit=False, effects=[tso.HForce()], p=[0.3])
    hf0 = tso.simulate(veh, "fig11", duration=4.0, jit=False, effects=[tso.HForce()], p=[0.0])
    assert np.allclose(hf0.x[:, :17], base.x, atol=1e-9)
    assert np.max(np.abs(hf.x[:, 3] - base.x[:, 3])) > 0.05
    assert hf.settings["param_names"] == ["h_force.blade_drag_coefficient"]
    with pytest.raises(ValueError, match="p must have 1"):
        tso.simulate(veh, "fig11", duration=1.0, jit=False, effects=[tso.HForce()], p=[0.1, 0.2])


def test_python_loop_equals_rollout(veh):
    """The live path (one period Function call per step) and the mapaccum path agree."""
    sc = S.Scenario.from_segments("seg", [{"t": 0.0}, {"t": 0.2, "pitch_deg": 60.0, "roll_deg": 5.0}], duration=1.0)
    a = tso.simulate(veh, sc, jit=False, chunk_s=0.3)
    import matplotlib
    matplotlib.use("Agg")
    b = tso.simulate(veh, sc, jit=False, live_plot=True)
    assert np.allclose(a.x, b.x, atol=1e-10) and np.allclose(a.u, b.u, atol=1e-12)
    assert np.max(np.abs(np.degrees(a.euler[-1, 1]))) > 0.5     # the roll command acted


def test_signals_and_segments(tmp_path):
    t = np.array([0.0, 1.0, 2.0, 3.0])
    assert list(Step(1, 2, 1.5)(t)) == [1, 1, 2, 2]
    assert np.allclose(Ramp(0, 10, 1, 3)(t), [0, 0, 5, 10])
    assert np.allclose(Sine(1, 2, 4, 1)(t), [1, 1, 3, 1])
    assert np.allclose(Table((0, 2), (0, 4))(t), [0, 2, 4, 4])
    assert np.allclose(Schedule((1, 2), (5, 7))(t), [5, 5, 7, 7])
    cs = CommandSet.from_degrees(pitch=Step(90, 10, 1.0), yaw=Sine(0, 10, 4))
    s = cs.sample(t)
    assert s.shape == (4, 4) and np.allclose(np.degrees(s[:, 0]), [90, 10, 10, 10])
    assert np.allclose(s[:, 3], -10.0)
    p = tmp_path / "cmd.csv"
    p.write_text("# set points\nt,pitch_deg,altitude\n0,90,-10\n2,30,-12\n")
    c = CommandSet.from_csv(p).sample([1.0, 5.0])
    assert np.allclose(np.degrees(c[:, 0]), [60, 30]) and np.allclose(c[:, 3], [-11, -12])
    p.write_text("t,pitch\n0,90\n")
    with pytest.raises(ValueError, match="'pitch' exceeds 2 pi"):
        CommandSet.from_csv(p)
    p.write_text("t,pitch_deg,speed\n0,90,3\n")
    with pytest.raises(ValueError, match="unknown column"):
        CommandSet.from_csv(p)
    p.write_text("t,pitch_deg\n0,90\n1,x\n")
    with pytest.raises(ValueError, match="column 'pitch_deg': bad value"):
        CommandSet.from_csv(p)
    sc = S.Scenario.from_segments("s", [{"t": 0, "pitch_deg": 90}, {"t": 2, "pitch_deg": 20}])
    assert sc.duration == 12.0 and np.degrees(sc.commands.sample([3.0])[0, 0]) == pytest.approx(20)
    with pytest.raises(ValueError, match="unknown key"):
        S.Scenario.from_segments("s", [{"t": 0, "pitch": 1.0}])
    with pytest.raises(ValueError, match="unknown scenario"):
        S.get_scenario("nope")


def test_dryden_statistics():
    d = Dryden("moderate", altitude=10.0, airspeed=10.0)
    P = d.parameters()
    assert P["sigma_w"] == pytest.approx(0.1 * 30 * 0.514444, rel=1e-6)   # 0.1 W20
    assert P["L_w"] == pytest.approx(10.0)                                 # L_w = h
    g = d.sample(400_000, 0.005, seed=3)                                   # 2000 s
    # vertical: L_w/V = 1 s, so 2000 s holds ~1000 correlation times: std within a few %
    assert np.std(g[:, 2]) == pytest.approx(P["sigma_w"], rel=0.06)
    # lag-T autocorrelation of the first-order u filter is exp(-1)
    gu = d.sample(400_000, 0.005, seed=4)[:, 0]
    T = P["L_u"] / 10.0
    lag = int(round(T / 0.005))
    r = np.corrcoef(gu[:-lag], gu[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1), abs=0.12)
    assert np.array_equal(d.sample(100, 0.001, seed=1), d.sample(1000, 0.001, seed=1)[:100])
    assert not np.allclose(d.sample(100, 0.001, seed=1), d.sample(100, 0.001, seed=2))
    with pytest.raises(ValueError, match="intensity"):
        Dryden("hurricane")


def test_batch_matches_single_runs(veh):
    b = S.simulate_batch(veh, "hover", n_runs=3, seeds=[5, 6, 5], duration=1.0, turbulence="light", jit=False)
    single = tso.simulate(veh, "hover", duration=1.0, turbulence="light", seed=6, jit=False)
    assert np.allclose(b["x_final"][1], single.x_final, atol=1e-9)
    assert np.allclose(b["x_final"][0], b["x_final"][2]) and not np.allclose(b["x_final"][0], b["x_final"][1])
    assert not b["diverged"].any() and b["throughput"] > 0


class _FakeStick:
    def __init__(self, axes):
        self.axes = axes

    def get_axis(self, i):
        return self.axes.get(i, 0.0)


def test_joystick_mapping_and_live_run(veh):
    js = JoystickCommand(joystick=_FakeStick({1: -0.5, 0: 0.2, 3: 0.0, 2: 0.0}))
    r = js.poll(0.0)
    assert np.degrees(r[0]) == pytest.approx(90 - 40) and np.degrees(r[1]) == pytest.approx(6.0)
    sc = S.Scenario("stick", js, duration=0.5)
    res = tso.simulate(veh, sc, jit=False)
    assert np.allclose(np.degrees(res.command[:, 0]), 50.0) and res.euler[-1, 0] < math.radians(89)


def test_joystick_pygame_dummy():
    pytest.importorskip("pygame", reason="pygame (optional extra 'joystick') not installed")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    import pygame
    pygame.init()
    pygame.joystick.init()
    if pygame.joystick.get_count() > 0:
        js = JoystickCommand()
        assert js.poll(0.0).shape == (4,)
    else:
        with pytest.raises(ValueError, match="no joystick"):
            JoystickCommand()


def test_cli_json(tmp_path, capsys):
    from tailsitter_opt import cli
    out = tmp_path / "f.csv"
    png = tmp_path / "f.png"
    rc = cli.main(["simulate", "--scenario", "fig11", "--duration", "2", "--jit", "no", "--json",
                   "--out", str(out), "--plot", str(png)])
    assert rc == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ["altitude_drop_m", "pitch_final_deg", "roll_max_abs_deg", "yaw_max_abs_deg", "pwm_min", "pwm_max",
              "saturated_s", "wall_s", "realtime_factor"]:
        assert k in js
    assert out.exists() and png.stat().st_size > 10_000
    assert cli.main(["simulate", "--duration", "1", "--jit", "no", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert cli.main(["simulate", "--scenario", "nope"]) == 2
    assert cli.main(["simulate", "--wind", "1,2"]) == 2


@pytest.mark.slow
def test_compiled_matches_interpreted(veh):
    pytest.importorskip("shutil").which("gcc") or pytest.skip("gcc not found")
    a = tso.simulate(veh, "fig11", duration=3.0, jit=False)
    b = tso.simulate(veh, "fig11", duration=3.0, jit=True)
    assert np.allclose(a.x, b.x, atol=1e-9)


# ============================================================================ reference tracking


def _fed_back_reference(res, mode="altitude"):
    """The flown states of ``res`` as a reference: attitude, rates, position, velocity, thrust =
    sum of the logged rotor thrusts; omegadot by finite differences of the logged rates."""
    om = res.x[:, 10:13]
    return Reference(t=res.t, quaternion=res.x[:, 6:10], omega_d=om, omegadot_d=np.gradient(om, res.t, axis=0),
                     thrust=res.outputs["thrust"].sum(axis=1), position=res.x[:, 0:3], velocity=res.x[:, 3:6],
                     mode=mode)


def test_reference_tracks_fed_back_flight(fig11, veh, tmp_path):
    """The nominal Fig. 11 flight, fed back as a reference, is tracked closely; the same reference
    flown as Euler/altitude set points through the command filter is not."""
    ref = _fed_back_reference(fig11)
    res = tso.simulate(veh, "fig11", duration=12.0, jit=False, reference=ref)
    m = res.metrics
    # measured: attitude max 1.27 deg (at t = 1.2 s, the onset: rotor lag ~50 ms is not fed forward),
    # RMS 0.24 deg, altitude 5.8 cm, horizontal 15 cm, velocity 0.37 m/s
    assert m["tracking_attitude_max_deg"] < 1.5 and m["tracking_attitude_rms_deg"] < 0.3
    assert m["tracking_altitude_max_m"] < 0.07 and m["tracking_horizontal_max_m"] < 0.2
    assert m["tracking_velocity_max_mps"] < 0.45
    assert m["pitch_final_deg"] == pytest.approx(10.0, abs=0.05)
    # the command path: the reference's pitch and p_d as Table set points
    cmds = CommandSet(pitch=Table(tuple(fig11.t), tuple(np.unwrap(fig11.euler[:, 0]))), roll=0.0, yaw=0.0,
                      altitude=Table(tuple(fig11.t), tuple(fig11.x[:, 2])))
    cp = tso.simulate(veh, S.Scenario("cmd", cmds, duration=12.0), jit=False)
    mc = S.tracking_metrics(cp.x, res.reference)       # measured: 38 deg, 13.2 deg RMS, 6.2 cm, 13.7 m
    assert mc["tracking_attitude_rms_deg"] > 10 * m["tracking_attitude_rms_deg"]
    assert mc["tracking_attitude_max_deg"] > 10 * m["tracking_attitude_max_deg"]
    assert mc["tracking_horizontal_max_m"] > 10 * m["tracking_horizontal_max_m"]
    assert mc["tracking_altitude_max_m"] > m["tracking_altitude_max_m"]
    # the command columns hold the reference's ZXY angles and p_d; the log has the reference
    assert np.allclose(res.command[:, 0], np.unwrap(fig11.euler[:, 0]), atol=1e-9)
    assert np.allclose(res.command[:, 3], fig11.x[:, 2]) and np.allclose(res.command[:, 1], 0.0, atol=1e-9)
    assert res.settings["mode"] == "tracking" and res.settings["scenario"]["reference"]["n_samples"] == len(fig11.t)
    _, cols = res.log_columns(5)
    assert np.allclose(cols["thrust_ref"], ref.thrust[::5]) and np.allclose(cols["p_n_ref"], fig11.x[::5, 0])
    # position mode on the same reference: still tracks (measured 1.47 deg, 11 cm)
    mp = tso.simulate(veh, "fig11", duration=12.0, jit=False, reference=_fed_back_reference(fig11, "position")).metrics
    assert mp["tracking_attitude_max_deg"] < 1.7 and mp["tracking_horizontal_max_m"] < 0.15


def test_position_mode_corrects_a_horizontal_offset(veh):
    W = veh.weight
    q_h = tso.attitude.zxy_to_quat(math.pi / 2, 0.0, 0.0)
    out = {}
    for mode in ("altitude", "position"):
        ref = Reference.hold(q_h, W / math.cos(math.radians(5.0)), (0.0, 0.0, -10.0), mode=mode)
        sc = S.Scenario.from_reference(ref, duration=8.0, initial_position=(1.0, -0.5, -10.5))
        out[mode] = tso.simulate(veh, sc, jit=False)
    e_alt = np.linalg.norm(out["altitude"].x[-1, 0:2])
    e_pos = np.linalg.norm(out["position"].x[-1, 0:2])
    assert e_alt == pytest.approx(math.hypot(1.0, 0.5), abs=1e-6)        # no horizontal loop
    assert out["altitude"].metrics["tracking_attitude_max_deg"] < 1e-6
    assert e_pos < 0.02                                                   # measured 6 mm after 8 s
    tilt = out["position"].metrics["tracking_attitude_max_deg"]           # bounded correction (0.2 rad)
    assert 1.0 < tilt < math.degrees(0.2) + 1.0
    for r in out.values():                                                # altitude PID: 0.5 m -> 2.3 cm
        assert abs(r.x[-1, 2] + 10.0) < 0.04
    # batch runs take a reference too
    sc = S.Scenario.from_reference(ref, duration=0.5, initial_position=(1.0, -0.5, -10.5))
    b = S.simulate_batch(veh, sc, n_runs=2, seeds=[1, 1], turbulence="none", jit=False)
    single = tso.simulate(veh, sc, jit=False)
    assert np.allclose(b["x_final"][0], single.x_final, atol=1e-9)


def test_initial_state_starts_at_cruise(fig11, veh):
    """A steady forward-flight state (end of Fig. 11) as initial_state, held as the reference:
    the flight stays on it (rates and rotor speeds start exactly there)."""
    xf = fig11.x[-1]
    ref = Reference.hold(xf[6:10], fig11.outputs["thrust"][-1].sum(), xf[0:3], xf[3:6], mode="position")
    res = tso.simulate(veh, S.Scenario.from_reference(ref, duration=3.0, initial_state=xf), jit=False)
    assert np.array_equal(res.x[0], xf)
    m = res.metrics                               # measured 5e-5 deg, 3e-5 m
    assert m["tracking_attitude_max_deg"] < 1e-3 and m["tracking_position_max_m"] < 1e-3
    # the default start (rotors at the mixer's speed, zero rates) is ~100 x further off
    m0 = tso.simulate(veh, S.Scenario.from_reference(ref, duration=3.0), jit=False).metrics
    assert m0["tracking_attitude_max_deg"] > 10 * m["tracking_attitude_max_deg"]
    # a 17-state initial_state also works with a truth model that has more states
    hover = S.get_scenario("hover")
    x_h = tso.simulate(veh, hover, duration=0.1, jit=False).x[0]
    r = tso.simulate(veh, replace_(hover, initial_state=x_h, duration=0.2), jit=False,
                     electrical="dynamic")
    assert r.x.shape[1] == 21 and np.allclose(r.x[0, :17], x_h)


def replace_(sc, **kw):
    from dataclasses import replace
    return replace(sc, **kw)


def test_reference_and_initial_state_validation(veh):
    n = 3
    good = dict(t=[0.0, 1.0, 2.0], quaternion=np.tile([0.7071, 0.0, 0.7071, 0.0], (n, 1)),
                omega_d=np.zeros((n, 3)), omegadot_d=np.zeros((n, 3)), thrust=np.full(n, 14.8),
                position=np.tile([0.0, 0.0, -10.0], (n, 1)), velocity=np.zeros((n, 3)))
    r = Reference(**good)
    assert np.allclose(np.linalg.norm(r.quaternion, axis=1), 1.0)
    for field, bad, match in [("quaternion", np.zeros((n, 3)), r"Reference\.quaternion must have shape \(3, 4\)"),
                              ("omega_d", np.zeros((n - 1, 3)), r"Reference\.omega_d"),
                              ("omegadot_d", np.zeros(n), r"Reference\.omegadot_d"),
                              ("thrust", np.zeros((n, 1)), r"Reference\.thrust"),
                              ("position", np.full((n, 3), np.nan), r"Reference\.position must be finite"),
                              ("velocity", np.zeros((n, 2)), r"Reference\.velocity"),
                              ("t", [0.0, 2.0, 1.0], r"Reference\.t must be strictly increasing"),
                              ("quaternion", np.zeros((n, 4)), r"Reference\.quaternion: zero"),
                              ("thrust", np.full(n, -1.0), r"Reference\.thrust must be >= 0"),
                              ("mode", "full", r"Reference\.mode")]:
        with pytest.raises(ValueError, match=match):
            Reference(**{**good, field: bad})
    with pytest.raises(ValueError, match="Scenario.reference must be"):
        S.Scenario("x", CommandSet(), reference="traj.csv")
    with pytest.raises(ValueError, match="live commands"):
        S.Scenario("x", JoystickCommand(joystick=_FakeStick({})), reference=r)
    x18 = np.r_[np.zeros(6), 1.0, np.zeros(11)]
    with pytest.raises(ValueError, match="initial_state has 18 entries; the truth model has 17"):
        tso.simulate(veh, S.Scenario("x", CommandSet(), duration=0.1, initial_state=x18), jit=False)
    with pytest.raises(ValueError, match=r"Scenario.initial_state must be .* got shape \(16,\)"):
        S.Scenario("x", CommandSet(), initial_state=x18[:16])
    with pytest.raises(ValueError, match="initial_state: quaternion"):
        S.Scenario("x", CommandSet(), initial_state=np.zeros(17))
    # sampling: nlerp between samples, held after the end with zero rates, position moving on
    r2 = Reference(**{**good, "omega_d": np.ones((n, 3)), "velocity": np.tile([1.0, 0.0, 0.0], (n, 1))})
    s = r2.sample([1.5, 3.0])
    assert np.allclose(s[0, 4:7], 1.0) and np.allclose(s[1, 4:10], 0.0)
    assert s[1, 11] == pytest.approx(1.0) and s[1, 17] == 0.0


def test_reference_from_trajectory_duck_typed():
    class FakeTraj:
        t = np.array([0.0, 0.1, 0.25])

        def feedforward(self, t):
            t = np.asarray(t)
            th = np.pi / 2 - t
            R = tso.attitude.zxy_to_dcm(th, 0 * t, 0 * t)
            z = np.zeros((t.size, 3))
            return {"R_d": R, "omega_d": z + [0, -1.0, 0], "omegadot_d": z, "thrust": 15.0 + t,
                    "position": z, "velocity": z, "pwm": np.zeros((t.size, 4))}
    r = Reference.from_trajectory(FakeTraj(), dt=0.01, mode="position")
    assert r.t[0] == 0.0 and r.t[-1] == 0.25 and np.all(np.diff(r.t) > 0) and r.mode == "position"
    th, _, _ = tso.attitude.quat_to_zxy(r.quaternion)
    assert np.allclose(th, np.pi / 2 - r.t, atol=1e-12)


def test_tracking_python_loop_equals_rollout(fig11, veh):
    ref = _fed_back_reference(fig11, "position")
    import matplotlib
    matplotlib.use("Agg")
    a = tso.simulate(veh, "fig11", duration=1.6, jit=False, chunk_s=0.3, reference=ref)
    b = tso.simulate(veh, "fig11", duration=1.6, jit=False, live_plot=True, reference=ref)
    assert np.allclose(a.x, b.x, atol=1e-10) and np.allclose(a.u, b.u, atol=1e-12)


def test_mean_wind_with_and_without_air_data(veh):
    """With air data (default) a 3 m/s tailwind barely changes Fig. 11; assuming still air, the
    controller mistakes ground speed for airspeed, over-predicts lift and the vehicle climbs."""
    known = tso.simulate(veh, "fig11", duration=15.0, wind=(3.0, 0.0, 0.0), jit=False)
    blind = tso.simulate(veh, "fig11", duration=15.0, wind=(3.0, 0.0, 0.0), jit=False, wind_known=False)
    assert known.metrics["altitude_error_max_m"] < 0.15
    assert blind.metrics["altitude_rise_m"] > 2.0


def test_cli_effect_spec():
    from tailsitter_opt.cli import UsageError
    from tailsitter_opt.cli.simulate import _effects_from_cli
    effects, p = _effects_from_cli(["cg_offset:dx=0.01,dz=0.012", "h_force"])
    assert [e.name for e in effects] == ["cg_offset", "h_force"]
    assert np.allclose(p, [0.01, 0.0, 0.012, 0.05])
    for bad, word in (("nope", "unknown effect"), ("cg_offset:dq=1", "PARAM=VALUE"),
                      ("cg_offset:dx=abc", "number"), ("cg_offset:dx=1.0", "outside its bounds")):
        with pytest.raises(UsageError, match=word):
            _effects_from_cli([bad])
    assert _effects_from_cli([]) == ((), None)


def test_six_rotor_vehicle_flies_in_closed_loop(veh):
    """Nothing in the simulator assumes four rotors: a hexacopter tail-sitter (the default vehicle
    with six untilted rotors on a circle) hovers and steps its pitch with the minimum-norm mixer."""
    from tailsitter_opt.model.vehicle import Rotor, _motor_frame
    rotors = []
    for k in range(6):
        a = 2 * np.pi * (k + 0.5) / 6
        pos = np.array([0.12, 0.22 * np.cos(a), 0.22 * np.sin(a)])
        rotors.append(Rotor(pos, 1 if k % 2 == 0 else -1, 0.0, _motor_frame(pos, 0.0)))
    hexa = veh.replace(rotors=tuple(rotors))
    sc = S.Scenario.from_segments("hexa", [{"t": 0.0}, {"t": 0.5, "pitch_deg": 80.0}], duration=3.0)
    r = tso.simulate(hexa, sc, jit=False)
    assert r.u.shape[1] == 6 and r.outputs["thrust"].shape[1] == 6 and r.x.shape[1] == 13 + 6
    assert abs(np.degrees(r.euler[-1, 0]) - 80.0) < 1.0 and r.metrics["altitude_error_max_m"] < 0.1
    _, cols = r.log_columns()
    assert "pwm_6" in cols and "sigma_6" in cols and "thrust_6" in cols
