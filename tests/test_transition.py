"""Optimal transitions (issue 5): constraints, transcription agreement, closed loop, failure report."""
import json
import math

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.transition import MultipleShooting, TransitionError, optimize_transition, step_command_transition
from tailsitter_opt.transition import check as tr_mod

# a transition the simulator's altitude-hold controller can follow: pitch rate and PWM headroom
GENTLE = dict(objective="min-time", pitch_rate_max_deg=90.0, pwm_bounds=(0.1, 0.8), altitude_band=0.5)
N_TEST = 20


@pytest.fixture(scope="module")
def gentle_col(veh, model):
    return optimize_transition(veh, "hover", 12.0, method="collocation", N=N_TEST, model=model, **GENTLE)


@pytest.fixture(scope="module")
def gentle_ms(veh, model):
    return optimize_transition(veh, "hover", 12.0, method=MultipleShooting(substeps=2), N=N_TEST, model=model, **GENTLE)


def test_constraints_hold_on_the_solution(gentle_col, model):
    tr = gentle_col
    assert tr.success, tr.status
    assert tr.u.min() >= 0.1 - 1e-7 and tr.u.max() <= 0.8 + 1e-7
    dh = tr.height - tr.height[0]
    assert dh.min() >= -0.5 - 1e-6 and dh.max() <= 0.5 + 1e-6
    assert np.abs(tr.x[:, 11]).max() <= math.radians(90.0) + 1e-6
    # end condition: the level-flight trim at 12 deg
    tp = tso.trim(model, 12.0)
    np.testing.assert_allclose(tr.x[-1, 3:6], tp.state[3:6], atol=1e-5)
    np.testing.assert_allclose(tr.x[-1, 13:17], tp.state[13:17], atol=1e-3)
    assert abs(tr.pitch_deg[-1] - 12.0) < 1e-3
    # start: hover, at rest
    np.testing.assert_allclose(tr.x[0, 3:6], 0.0, atol=1e-6)
    # dynamics: an independent fine RK4 of model.f from every node lands on the next one
    assert tr.stats["max_defect"] < 1e-2
    d = tr_mod.fine_defects(model, tr.duration_s, np.column_stack([tr.x, tr.stats["_quad"]]), tr.u,
                             lambda t, p: np.zeros(3), M=40)
    assert d[:, 0:6].max() < 1e-2 and d[:, 10:13].max() < 1e-2 and d[:, 13:17].max() < 1.0
    # a consistent energy: the quadrature equals the trapezoid rule per interval (control of that
    # interval at both ends) of the model's power output, within 2 %
    P = lambda x, u: model.eval_outputs(x, u)["power"]
    e_trap = sum(0.5 * (P(tr.x[k], tr.u[k]) + P(tr.x[k + 1], tr.u[k])) * (tr.t[k + 1] - tr.t[k]) for k in range(tr.N))
    assert abs(tr.energy_J - e_trap) / tr.energy_J < 0.02
    # near the vertical plane (max_roll_yaw_deg=5)
    assert np.degrees(np.abs(tr.euler_zxy[:, 1:])).max() < 6.0


def test_collocation_and_shooting_agree(gentle_col, gentle_ms):
    a, b = gentle_col, gentle_ms
    assert a.success and b.success
    assert abs(a.duration_s - b.duration_s) / a.duration_s < 0.05
    s = np.linspace(0, 1, 41)
    pa = np.interp(s, a.t / a.duration_s, a.pitch_deg)
    pb = np.interp(s, b.t / b.duration_s, b.pitch_deg)
    assert np.abs(pa - pb).max() < 3.0
    va = np.interp(s, a.t / a.duration_s, a.airspeed)
    vb = np.interp(s, b.t / b.duration_s, b.airspeed)
    assert np.abs(va - vb).max() < 1.0


@pytest.mark.slow
def test_jit_gives_the_same_solution(veh, model, gentle_col):
    """jit=True compiles the final grid's per-interval Jacobian/Hessian (cold gcc compile ~20 s
    here, cached on disk after): the same NLP, so the same solution to IPOPT's tolerance."""
    import shutil
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        pytest.skip("no C compiler")
    tj = optimize_transition(veh, "hover", 12.0, method="collocation", N=N_TEST, model=model, jit=True, **GENTLE)
    assert tj.success, tj.status
    assert abs(tj.duration_s - gentle_col.duration_s) / gentle_col.duration_s < 1e-5
    np.testing.assert_allclose(tj.x[:, 3:6], gentle_col.x[:, 3:6], atol=1e-4)
    np.testing.assert_allclose(tj.u, gentle_col.u, atol=1e-3)


def test_min_time_no_longer_than_step_command(veh, model, gentle_col):
    step = step_command_transition(veh, 12.0, model=model, duration=20.0)
    assert math.isfinite(step["time_to_cruise_s"])
    assert gentle_col.duration_s <= step["time_to_cruise_s"]


@pytest.mark.parametrize("mode", ["altitude", "position"])
def test_closed_loop_stays_in_altitude_band(veh, gentle_col, mode):
    # the optimum rides the band's edge (min-time trades height for speed), so the margin left
    # is the tracking error: feed-forward of R_d, omega_d, omegadot_d and thrust (at the steady
    # rotor speeds of the trajectory's PWM) from the exact initial state
    cl = gentle_col.closed_loop(veh, mode=mode)
    assert cl["inside_band"], (cl["altitude_change_min_m"], cl["altitude_change_max_m"])
    assert cl["band_margin_m"] > 0.04, cl["band_margin_m"]
    assert cl["max_altitude_error_m"] < 0.12
    assert cl["attitude_rms_deg"] < 1.5 and cl["attitude_max_deg"] < 3.0
    assert abs(cl["final_speed_error_mps"]) < 0.8
    assert cl["max_position_error_m"] < 0.2
    assert cl["pwm_saturated_fraction"] == 0.0
    assert math.isfinite(cl["time_to_cruise_s"])


def test_rotor_compensation_beats_plain_feedforward(veh, gentle_col):
    # without accounting for the ~50 ms rotor lag the same reference is tracked worse
    good = gentle_col.closed_loop(veh, rotor_compensation="steady")
    plain = gentle_col.closed_loop(veh, rotor_compensation="none")
    assert good["attitude_rms_deg"] < 0.5 * plain["attitude_rms_deg"]
    assert good["max_altitude_error_m"] < plain["max_altitude_error_m"]
    with pytest.raises(ValueError, match="rotor_compensation"):
        gentle_col.closed_loop(veh, rotor_compensation="magic")
    with pytest.raises(ValueError, match="mode"):
        gentle_col.closed_loop(veh, mode="attitude")


def test_back_transition_ends_in_hover(veh, model):
    tr = optimize_transition(veh, 12.0, "hover", "min-time", N=N_TEST, model=model, altitude_band=1.0)
    assert tr.success, tr.status
    np.testing.assert_allclose(tr.x[-1, 3:6], 0.0, atol=1e-5)
    assert abs(tr.pitch_deg[-1] - 90.0) < 1e-3
    assert np.abs(tr.height - tr.height[0]).max() <= 1.0 + 1e-6


def test_impossible_request_is_reported(veh, model):
    with pytest.raises(TransitionError) as ei:
        optimize_transition(veh, "hover", 12.0, "min-time", N=10, model=model, duration=0.1,
                            altitude_band=0.0, refine=False, max_iter=60)
    e = ei.value
    assert e.status and e.status != "Solve_Succeeded"
    assert e.constraint_violation > 1e-6
    assert "status" in str(e) and "violation" in str(e)
    assert e.trajectory is not None and not e.trajectory.success


def test_bad_input_names_the_field(veh, model):
    with pytest.raises(ValueError, match="objective"):
        optimize_transition(veh, objective="fastest", model=model)
    with pytest.raises(ValueError, match="method"):
        optimize_transition(veh, method="euler", model=model)
    with pytest.raises(ValueError, match="altitude_band"):
        optimize_transition(veh, altitude_band=-1, model=model)
    with pytest.raises(ValueError, match="end"):
        optimize_transition(veh, end=120.0, model=model)
    with pytest.raises(ValueError, match="pwm_bounds"):
        optimize_transition(veh, pwm_bounds=(0.5, 0.2), model=model)


def test_trajectory_saves_to_flight_log(gentle_col, tmp_path):
    p = gentle_col.to_log(tmp_path / "tr.csv")
    log = tso.read_log(p)
    np.testing.assert_allclose(log["p_d"], gentle_col.x[:, 2], atol=1e-6)
    assert log.meta["settings"]["duration_s"] == pytest.approx(gentle_col.duration_s)
    with pytest.raises(FileExistsError):
        gentle_col.to_log(tmp_path / "tr.csv")
    ff = gentle_col.feedforward(np.linspace(0, gentle_col.duration_s + 0.5, 7))
    assert ff["R_d"].shape == (7, 3, 3) and ff["thrust"].shape == (7,)


def test_cli_json(capsys, tmp_path):
    from tailsitter_opt import cli
    rc = cli.main(["transition", "--to-pitch", "12", "--objective", "min-time", "--N", "12", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out
    for k in ("status", "duration_s", "altitude_change_m", "energy_J", "solve_s", "iterations"):
        assert k in out
    assert "max_altitude_error_m" in out["closed_loop"] and "attitude_rms_deg" in out["closed_loop"]


# ---------------------------------------------------------------------------------------------
# issue 9: the problem statement apart from its transcription, the result protocol, any rotor count
# ---------------------------------------------------------------------------------------------
def test_method_objects_are_the_strings(veh, model, gentle_ms):
    from tailsitter_opt.transition import Collocation, MultipleShooting, TransitionSettings
    tr = optimize_transition(veh, "hover", 12.0, method=MultipleShooting(substeps=2), model=model,
                             settings=TransitionSettings(N=N_TEST), **GENTLE)
    assert tr.method == "shooting" and tr.problem["substeps"] == 2
    assert tr.duration_s == pytest.approx(gentle_ms.duration_s, rel=1e-9)
    with pytest.raises(ValueError, match="degree"):
        Collocation(degree=0)
    with pytest.raises(ValueError, match="substeps"):
        MultipleShooting(substeps=0)
    with pytest.raises(ValueError, match="N "):
        TransitionSettings(N=2)


def test_trajectory_result_protocol(gentle_col):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = gentle_col.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["duration_s"] == pytest.approx(gentle_col.duration_s) and d["N"] == N_TEST
    # the fields of `transition --json` (measured on the 0.1 command before the split)
    assert set(d) == {"status", "success", "method", "N", "duration_s", "altitude_change_m",
                      "max_altitude_deviation_m", "energy_J", "solve_s", "iterations", "constraint_violation",
                      "max_defect", "start_pitch_deg", "end_pitch_deg", "end_airspeed_mps"}
    s = gentle_col.summary()
    assert isinstance(s, str) and "duration" in s and f"{gentle_col.duration_s:.3f}" in s
    fig, ax = plt.subplots()
    assert gentle_col.plot(ax=ax) is ax
    assert len(ax.lines) >= 1
    plt.close("all")
    fig = gentle_col.plot()
    assert len(fig.axes) == 4
    plt.close("all")


def test_cli_objectives_are_the_transition_objectives():
    from tailsitter_opt.cli import transition as cli_tr
    from tailsitter_opt.transition import OBJECTIVES
    assert tuple(cli_tr.OBJECTIVES) == tuple(OBJECTIVES)


def test_a_six_rotor_vehicle_transitions(veh):
    """Nothing in the transition assumes four rotors: six PWM channels, six rotor speeds, the end at
    the six-rotor vehicle's own trim."""
    from test_layout import _hexa
    hexa = _hexa(veh)
    m = tso.Model(hexa)
    tr = optimize_transition(hexa, "hover", 12.0, N=12, model=m)
    assert tr.success, tr.status
    assert tr.u.shape == (12, 6) and tr.x.shape == (13, m.nx)
    tp = tso.trim(m, 12.0)
    np.testing.assert_allclose(tr.x[-1, m.layout.rotor_speed], tp.state[m.layout.rotor_speed], atol=1e-3)
    assert abs(tr.pitch_deg[-1] - 12.0) < 1e-3


# ---------------------------------------------------------------------------------------------
# issue 13: shooting without the exact integrator Hessian, the same solution
# ---------------------------------------------------------------------------------------------
def test_transcriptions_agree_on_the_duration_at_N100(veh, model):
    """Collocation (degree 2) and multiple shooting (RK4, default first-order Hessian) at N = 100,
    both solved to 1e-8 (so the solver's tolerance is not what is compared): the durations of the
    two discretisations agree to 1e-6 (measured: 6e-8)."""
    tc = optimize_transition(veh, "hover", 12.0, method="collocation", N=100, model=model, tol=1e-8)
    ts = optimize_transition(veh, "hover", 12.0, method="shooting", N=100, model=model, tol=1e-8)
    assert tc.success and ts.success
    assert ts.problem["hessian"] == "first-order" and tc.problem["hessian"] == "exact"
    assert abs(tc.duration_s - ts.duration_s) / tc.duration_s < 1e-6, (tc.duration_s, ts.duration_s)


def test_first_order_hessian_and_sensitivity_jacobian_solve_the_same_nlp(veh, model):
    """The shooting NLP's derivatives change, not the NLP: the 0.1 derivatives (exact Hessian of the
    unrolled RK4 steps, Jacobian by AD of them) reach the same optimum as the default ones."""
    from tailsitter_opt.transition import MultipleShooting
    old = optimize_transition(veh, "hover", 12.0, method=MultipleShooting(jacobian="ad"), N=40, model=model,
                              hessian="exact", tol=1e-9)
    new = optimize_transition(veh, "hover", 12.0, method=MultipleShooting(), N=40, model=model, tol=1e-9)
    assert new.problem["hessian"] == "first-order" and old.problem["hessian"] == "exact"
    assert abs(old.duration_s - new.duration_s) / old.duration_s < 1e-8
    np.testing.assert_allclose(new.u, old.u, atol=1e-5)
    # below N = 40, and with a bound on the pitch rate or alpha, the default is the exact Hessian
    assert MultipleShooting().hessian_for(20) == "exact"
    assert MultipleShooting().hessian_for(100, state_bounds=True) == "exact"


def test_sensitivity_jacobian_is_the_jacobian_of_the_rk4_interval(model):
    import casadi as ca

    from tailsitter_opt.transition import MultipleShooting
    from tailsitter_opt.transition.problem import _augmented_dynamics, state_scales
    from tailsitter_opt.transition.spec import wind_spec
    f_aug, _ = _augmented_dynamics(model, wind_spec(None).fn)
    na, nu = model.nx + 2, model.nu
    Sx = ca.DM(state_scales(model.layout))
    for M in (1, 3):
        ms = MultipleShooting(substeps=M)
        F, FJ = ms.interval(f_aug, na, nu, 50, Sx), ms.interval_jacobian(f_aug, na, nu, 50, Sx)
        zk, uk, T, s, p = ca.SX.sym("z", na), ca.SX.sym("u", nu), ca.SX.sym("T"), ca.SX.sym("s"), ca.SX.sym("p")
        xe = F(zk, ca.SX(0, 1), uk, T, s, p)[1]
        Jad = ca.Function("J", [zk, uk, T, s, p], [ca.jacobian(xe, ca.vertcat(zk, uk, T))])
        rng = np.random.default_rng(M)
        x = model.make_state(position=(0, 0, -10), velocity=(3.0, 0.0, -0.5), euler_zxy_deg=(60.0, 2.0, -1.0),
                             rotor_speed=600.0)
        z = np.concatenate([x + 0.01 * rng.normal(size=model.nx), [5.0, 0.1]]) / np.asarray(Sx).ravel()
        args = (z, rng.uniform(0.3, 0.7, nu), 0.7, 0.3, -10.0)
        Jf = np.asarray(FJ(*args)[1])
        np.testing.assert_allclose(Jf, np.asarray(Jad(*args)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(FJ(*args)[0]), np.asarray(F(args[0], [], *args[1:])[1]), atol=1e-14)


# ---------------------------------------------------------------------------------------------
# issue 11: bad input is a one-line error naming the argument; bounded work; no lost data
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("duration", [math.inf, -math.inf, math.nan, -1.0, 0.0, (math.inf, math.inf), (math.nan, 2.0),
                                      (2.0, 1.0)])
def test_non_finite_or_negative_duration_names_duration(veh, model, duration):
    # 0.1: duration=inf reached IPOPT and came back as CasADi's "Ill-posed problem" RuntimeError
    with pytest.raises(ValueError, match="duration"):
        optimize_transition(veh, "hover", 12.0, model=model, N=N_TEST, duration=duration)


def test_nlp_size_is_bounded_up_front(veh, model):
    import time

    from tailsitter_opt.transition import MAX_NLP_VARIABLES, Collocation, estimate_work
    from tailsitter_opt.transition.optimize import _check_work
    from tailsitter_opt.transition.spec import TransitionSettings
    # 0.1: N = 100000 ran for minutes and took 5 GB before it was killed
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="N: 100000 intervals.*allow_large"):
        optimize_transition(veh, "hover", 12.0, model=model, N=100_000)
    assert time.perf_counter() - t0 < 1.0
    w = estimate_work(model, 100, Collocation())
    assert w.n_variables == 1 + 19 * 101 + 38 * 100 + 4 * 100 and not w.too_large
    assert estimate_work(model, 100_000, Collocation()).n_variables > MAX_NLP_VARIABLES
    big = TransitionSettings(N=100_000, allow_large=True)
    assert _check_work(model, big, Collocation()).too_large       # allowed: no error


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path, capsys, monkeypatch):
    from tailsitter_opt import cli
    monkeypatch.chdir(tmp_path)
    for argv, what in ((["--duration", "inf"], "--duration"), (["--duration", "nan"], "--duration"),
                       (["--duration", "-1"], "--duration"), (["--N", "100000"], "--N"),
                       (["--log", "t.json"], "--log"), (["--log", "x.png", "--plot", "x.png"], "same file"),
                       (["--plot", "fig.csv"], "--plot")):
        rc = cli.main(["transition", "--N", "12", *argv])
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert what in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert list(tmp_path.iterdir()) == []          # nothing written


def test_cli_never_overwrites_a_log_without_force(tmp_path, capsys):
    from tailsitter_opt import cli
    log = tmp_path / "t.csv"
    log.write_text("keep me")
    rc = cli.main(["transition", "--N", "12", "--log", str(log), "--no-closed-loop"])
    assert rc == 2 and "exists" in capsys.readouterr().err
    assert log.read_text() == "keep me"
    side = tmp_path / "u.json"      # the sidecar of u.csv
    side.write_text("keep me too")
    rc = cli.main(["transition", "--N", "12", "--log", str(tmp_path / "u.csv"), "--no-closed-loop"])
    assert rc == 2 and side.read_text() == "keep me too"


def test_to_log_refuses_a_json_name(gentle_col, tmp_path):
    # 0.1: --log t.json wrote the CSV to t.json and then the sidecar over it (the log was lost)
    with pytest.raises(ValueError, match="sidecar"):
        gentle_col.to_log(tmp_path / "t.json")
    assert not (tmp_path / "t.json").exists()


@pytest.mark.parametrize("degree", range(1, 10))
def test_collocation_interval_is_exact_on_its_own_polynomials(degree):
    """A state that is a polynomial of the collocation degree in time has zero defects and its
    exact end value; a wrong derivative or continuity weight breaks this."""
    import casadi as ca

    from tailsitter_opt.transition.transcription import Collocation

    method = Collocation(degree)
    q = np.polynomial.Polynomial(np.linspace(0.7, -1.3, degree + 1))  # q(s), degree `degree`
    dq = q.deriv()
    f_aug = lambda x, u, T, s, p: dq(s) * ca.SX.ones(1)
    N, k = 4, 1  # interval k of 4: s in [1/4, 1/2]
    F = method.interval(f_aug, 1, 1, N, 1.0)
    s_in = (k + method.tau) / N
    defects, z_end = F(q(k / N), q(s_in), 0.0, 1.0, k / N, 0.0)
    assert np.abs(np.array(defects)).max() < 1e-8  # conditioning of degree 9: ~1e-10
    assert abs(float(z_end) - q((k + 1) / N)) < 1e-8


@pytest.mark.parametrize("method", ["collocation", MultipleShooting(substeps=2)])
def test_fatrop_and_ipopt_agree_on_the_duration(veh, model, method):
    # the same NLP posed stage by stage (duration and previous PWM as states) and solved by fatrop;
    # the tight tolerance makes both converge to well within 1e-6 s (measured: 1.3e-8 s apart)
    kw = dict(N=N_TEST, model=model, method=method, tol=1e-9)
    ip = optimize_transition(veh, "hover", 12.0, solver="ipopt", **kw)
    fa = optimize_transition(veh, "hover", 12.0, solver="fatrop", **kw)
    assert ip.success and fa.success, (ip.status, fa.status)
    assert fa.stats["stages"][-1]["solver"] == "fatrop" and ip.stats["stages"][-1]["solver"] == "ipopt"
    assert abs(fa.duration_s - ip.duration_s) < 1e-6
    np.testing.assert_allclose(fa.u, ip.u, atol=1e-3)
    assert fa.stats["max_defect"] < 1e-2


def test_a_fatrop_failure_raises_with_its_status(veh, model):
    with pytest.raises(TransitionError) as ei:
        optimize_transition(veh, "hover", 12.0, "min-time", N=10, model=model, refine=False, max_iter=3,
                            solver="fatrop")
    e = ei.value
    assert e.status and e.status != "Solve_Succeeded" and "fatrop" in e.status
    assert "fatrop status" in str(e) and e.iterations <= 4     # fatrop counts its start point
    assert e.trajectory is not None and not e.trajectory.success


def test_solver_must_be_known(veh, model):
    with pytest.raises(ValueError, match="solver"):
        optimize_transition(veh, "hover", 12.0, N=10, model=model, solver="snopt")


def test_closed_loop_flights_take_the_simulators_jit(veh, gentle_col):
    cl = gentle_col.closed_loop(veh, jit=False)
    assert cl["sim"].settings["jit"] is False
    st = step_command_transition(veh, 12.0, model=gentle_col.model, duration=2.0, jit=False)
    assert st["sim"].settings["jit"] is False


def test_cli_jit_choice_is_checked(capsys):
    from tailsitter_opt import cli
    with pytest.raises(SystemExit) as ei:
        cli.main(["transition", "--jit", "sometimes"])
    assert ei.value.code == 2
    assert "--jit" in capsys.readouterr().err
