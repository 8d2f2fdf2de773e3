"""Closed-loop simulation: Fig. 11 behaviour, log format, divergence, truth-vs-nominal, command
sources, turbulence statistics, Python loop == rollout, batch == single runs, CLI."""
import json
import math
import os

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt import simulation as S
from tailsitter_opt.commands import CommandSet, JoystickCommand, Ramp, Schedule, Sine, Step, Table
from tailsitter_opt.turbulence import Dryden


@pytest.fixture(scope="module")
def veh():
    return tso.load_vehicle()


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
    from tailsitter_opt.flightlog import read_log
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
    i, msg, name, *_ = S._check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names)
    assert i == 3 and name == "v_e" and "not finite" in msg
    X[3, 4] = 0.0
    X[2, 6] = 1.01
    assert S._check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names)[2] == "q_w..q_z"
    X[2, 6] = 1.0
    X[4, 2] = 0.05  # p_d > 0: under the ground
    i, msg, name, *_ = S._check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names)
    assert i == 4 and name == "p_d" and "ground" in msg
    assert S._check_states(X, np.arange(5) * 0.1, tso.Model(veh).state_names, dict(S.LIMITS, ground=None)) is None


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
