"""Trim on the symbolic model: Fig. 12's shape, residuals, climb, infeasibility."""
import math

import numpy as np
import pytest

import tailsitter_opt as tso


@pytest.fixture(scope="module")
def curve(model):
    return tso.trim_curve(model, np.arange(0.0, 91.0, 1.0))


def test_hover_thrust_balances_weight(model, veh):
    tp = tso.trim(model, 90.0)
    assert tp.feasible, tp.reason
    assert tp.airspeed_mps == pytest.approx(0.0, abs=1e-6)
    # the rotor axes are tilted: the axial components of the thrusts carry the weight
    axial = sum(T * r.axis[0] for T, r in zip(tp.thrust_N, veh.rotors))
    assert axial == pytest.approx(veh.weight, rel=1e-8)
    assert tp.thrust_total_N == pytest.approx(veh.weight / math.cos(math.radians(5.0)), rel=1e-6)
    assert np.allclose(tp.pwm, tp.pwm[0], atol=1e-6)          # symmetric hover
    assert tp.power_W > 0 and np.all(tp.rpm > 0)


def test_residuals_vanish_in_the_model(model, curve):
    """Re-evaluate model.f at the reported state and input: steady flight."""
    ok = [tp for tp in curve if tp.feasible]
    assert len(ok) > 80
    for tp in ok:
        xd = model.xdot(tp.state, tp.input, tp.wind_ned)
        assert np.max(np.abs(xd[3:6])) * model.vehicle.mass < 1e-6   # residual force [N]
        assert np.max(np.abs(xd[10:13])) < 1e-4                      # angular acceleration [rad/s^2]
        assert np.max(np.abs(xd[13:17])) * model.vehicle.rotor_inertia < 1e-6   # rotor torque [N m]
        assert tp.residual_norm < 1e-6
        # level flight: horizontal velocity, angle of attack = pitch, no roll
        assert abs(tp.state[5]) < 1e-9
        if tp.airspeed_mps > 0.1:   # the model regularises alpha by eps = 1e-3 m/s in the axial speed
            assert abs(math.radians(tp.aoa_deg - tp.pitch_deg)) < 2e-3 / tp.airspeed_mps
        assert abs(tp.roll_deg) < 1e-6


def test_fig12_shape(curve):
    ok = curve.feasible
    th, V, T = curve.pitch_deg[ok], curve.airspeed_mps[ok], curve.thrust_total_N[ok]
    # speed falls monotonically with pitch, to zero in hover
    assert np.all(np.diff(V) < 0)
    assert V[-1] == pytest.approx(0.0, abs=1e-6) and th[-1] == 90.0
    # thrust falls, then rises: one interior minimum, monotone on both sides
    i = int(np.argmin(T))
    assert 0 < i < len(T) - 1
    assert np.all(np.diff(T[:i + 1]) < 0) and np.all(np.diff(T[i:]) > 0)
    # hover thrust, about the weight, is the largest of the corridor's upper part
    assert T[-1] == pytest.approx(np.max(T[th >= 20]))


def _refined_minimum(model):
    c = tso.trim_curve(model, np.arange(5.0, 16.01, 0.1))
    return c.minimum_thrust()


def test_fig12_minimum_location(model):
    """The paper: minimum near 12 deg; the issue: between 10 and 14 deg (0.1-deg grid)."""
    th_min, T_min = _refined_minimum(model)
    assert 10.0 <= th_min <= 14.0
    assert T_min < 0.35 * model.vehicle.weight


def test_low_pitch_cannot_trim_with_a_reason(curve):
    # NACA 0015 is symmetric: no lift at zero angle of attack, so level flight at pitch 0 is impossible
    tp0 = curve[0]
    assert tp0.pitch_deg == 0.0 and not tp0.feasible and tp0.reason
    assert math.isnan(tp0.airspeed_mps) and math.isnan(tp0.thrust_total_N) and np.isnan(tp0.pwm).all()


def test_climb_needs_more_thrust_than_level_flight_at_same_speed(model):
    climb = tso.trim(model, 12.0, flight_path_deg=5.0)
    assert climb.feasible, climb.reason
    # the level-flight pitch that gives the same airspeed: bisection on the trim curve
    lo, hi = 2.0, 12.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        V = tso.trim(model, mid).airspeed_mps
        lo, hi = (mid, hi) if V > climb.airspeed_mps else (lo, mid)
    level = tso.trim(model, 0.5 * (lo + hi))
    assert level.airspeed_mps == pytest.approx(climb.airspeed_mps, rel=1e-6)
    assert climb.thrust_total_N > level.thrust_total_N + 0.5
    assert climb.power_W > level.power_W
    # climbing: the velocity points up (NED: negative down component)
    assert climb.state[5] == pytest.approx(-climb.airspeed_mps * math.sin(math.radians(5.0)), rel=1e-9)


def test_turn_sideslip_and_wind(model):
    turn = tso.trim(model, 20.0, turn_rate_dps=20.0)
    assert turn.feasible, turn.reason
    assert turn.roll_deg > 5.0                     # banks into a right turn
    assert abs(turn.sideslip_deg) < 1e-6           # coordinated
    xd = model.xdot(turn.state, turn.input)
    om = math.radians(20.0)
    v = turn.state[3:6]
    assert np.allclose(xd[3:6], np.cross([0.0, 0.0, om], v), atol=1e-7)   # centripetal
    slip = tso.trim(model, 20.0, sideslip_deg=5.0)
    assert slip.feasible and slip.sideslip_deg == pytest.approx(5.0, abs=1e-6)
    assert not np.allclose(slip.pwm, slip.pwm[[3, 2, 1, 0]])   # asymmetric duties hold the sideslip
    # a steady uniform wind moves the ground velocity only (Galilean invariance of the model)
    calm = tso.trim(model, 30.0)
    windy = tso.trim(model, 30.0, wind=[3.0, -2.0, 0.5])
    assert windy.feasible
    assert windy.airspeed_mps == pytest.approx(calm.airspeed_mps, rel=1e-8)
    assert np.allclose(windy.state[3:6] - [3.0, -2.0, 0.5], calm.state[3:6], atol=1e-8)


def test_heavy_vehicle_cannot_hover(veh):
    tp = tso.trim(veh.replace(mass=6.0), 90.0)
    assert not tp.feasible
    assert "PWM" in tp.reason or "saturated" in tp.reason
    assert tp.status != "Solve_Succeeded"
    assert np.isnan(tp.pwm).all() and np.isnan(tp.thrust_total_N)


def test_saturation_flag_on_a_converged_point(model):
    # a tight saturation margin: a trim that needs one duty above 1 - margin is not feasible
    tp = tso.trim(model, 90.0, saturation_tol=0.52)   # hover duty 0.482 > 1 - 0.52
    assert not tp.feasible and "saturated" in tp.reason and "motor" in tp.reason


def test_curve_order_and_bad_input(model):
    c = tso.trim_curve(model, [60.0, 30.0, 90.0])
    assert list(c.pitch_deg) == [60.0, 30.0, 90.0] and c.feasible.all()
    assert c[0].airspeed_mps < c[1].airspeed_mps
    with pytest.raises(ValueError, match="pitch_deg"):
        tso.trim(model, 200.0)
    with pytest.raises(ValueError, match="wind"):
        tso.trim(model, 30.0, wind=[1.0, 2.0])


def test_csv_refuses_overwrite(tmp_path, model):
    c = tso.trim_curve(model, [80.0, 90.0])
    f = c.to_csv(tmp_path / "t.csv")
    with pytest.raises(FileExistsError):
        c.to_csv(f)
    text = f.read_text().splitlines()
    assert text[0].startswith("pitch_deg,") and len(text) == 3


def test_newton_equals_ipopt_on_every_feasible_point(model, curve):
    """The curve by Newton continuation (IPOPT only where Newton fails or a bound is active)
    gives the points of IPOPT alone: same feasibility, statuses and reasons, same solution."""
    ref = tso.trim_curve(model, np.arange(0.0, 91.0, 1.0), newton=False)
    assert sum(tp.solver == "newton" for tp in curve) >= 85          # Newton really did the work
    assert all(tp.solver == "ipopt" for tp in ref)
    for a, b in zip(curve, ref):
        assert a.feasible == b.feasible and a.pitch_deg == b.pitch_deg
        if not b.feasible:
            assert (a.status, a.reason) == (b.status, b.reason)
            continue
        assert a.status == b.status == "Solve_Succeeded"
        # the unknowns: speed [m/s], roll and yaw [rad], duties [-], rotor speeds / 1000 [rad/s]
        assert np.max(np.abs(a.last_iterate - b.last_iterate)) < 1e-9, a.pitch_deg
        assert np.max(np.abs(a.state - b.state) / np.maximum(np.abs(b.state), 1.0)) < 1e-9
        assert a.residual_norm < 1e-9 and b.residual_norm < 1e-6


def test_trim_at_a_given_airspeed_agrees_with_trim_at_the_pitch_it_finds(model):
    for V, climb in ((15.0, 0.0), (6.0, 0.0), (22.0, 0.0), (15.0, 5.0)):
        tp = tso.trim(model, airspeed_mps=V, flight_path_deg=climb)
        assert tp.feasible, tp.reason
        assert tp.airspeed_mps == pytest.approx(V, abs=1e-12) and tp.airspeed_cmd_mps == V
        back = tso.trim(model, tp.pitch_deg, flight_path_deg=climb)
        assert back.feasible
        assert back.airspeed_mps == pytest.approx(V, abs=1e-8)
        assert np.max(np.abs(back.state - tp.state) / np.maximum(np.abs(tp.state), 1.0)) < 1e-8
        assert np.max(np.abs(back.pwm - tp.pwm)) < 1e-8
    # a sweep of airspeed, solved by continuation, gives the same points
    c = tso.trim_curve(model, airspeed_mps=[10.0, 15.0, 20.0])
    assert c.feasible.all() and np.allclose(c.airspeed_mps, [10.0, 15.0, 20.0], atol=1e-12)
    assert np.all(np.diff(c.pitch_deg) < 0)            # faster: flatter
    one = tso.trim(model, airspeed_mps=15.0)
    assert c[1].pitch_deg == pytest.approx(one.pitch_deg, abs=1e-8)
    with pytest.raises(ValueError, match="exactly one"):
        tso.trim(model, 12.0, airspeed_mps=15.0)
    with pytest.raises(ValueError, match="airspeed_mps"):
        tso.trim(model, airspeed_mps=-3.0)


def test_effect_parameters_are_checked_by_name(veh):
    m = tso.Model(veh, [tso.HForce()])
    name = m.param_names[0]
    for bad in (float("nan"), m.p_upper[0] + 1.0 if np.isfinite(m.p_upper[0]) else -1e30):
        with pytest.raises(ValueError, match=name.split(".")[-1]):
            tso.trim(m, 30.0, p=[bad])
    assert tso.trim(m, 30.0, p=m.p0).feasible


def test_compiled_and_interpreted_solvers_agree_and_the_library_is_keyed_on_the_model(model, veh):
    from tailsitter_opt.analysis.trim import TrimSolver
    from tailsitter_opt.analysis.trim_system import _library_key
    fast, slow = TrimSolver(model), TrimSolver(model, compiled=False)
    P = fast.params(25.0)
    a = fast.solve_from_hover(P)[0]
    b = slow.solve_from_hover(P)[0]
    assert a.solver == b.solver == "newton"
    assert np.max(np.abs(a.last_iterate - b.last_iterate)) < 1e-12
    other = tso.Model(veh.replace(mass=veh.mass * 1.1))
    assert _library_key(model, "pitch") != _library_key(other, "pitch")
    assert _library_key(model, "pitch") != _library_key(model, "airspeed")
    assert _library_key(model, "pitch") == _library_key(tso.Model(veh), "pitch")


def test_result_protocol(model, curve, tmp_path):
    import json

    import matplotlib
    matplotlib.use("Agg")
    for obj in (curve, curve[0], curve[40]):
        d = obj.to_dict()
        json.dumps(d, allow_nan=False)
        text = obj.summary()
        assert isinstance(text, str) and text
        ax = obj.plot()
        assert hasattr(ax, "figure")
    assert "infeasible" in curve[0].summary() and "89 of 91" in curve.summary()
    ma = tso.modal_analysis(tso.linearize(model, curve[40]))
    json.dumps(ma.to_dict(), allow_nan=False)
    assert "stable" in ma.summary() and hasattr(ma.plot(), "figure")


def test_a_hexarotor_trims_and_linearises(veh):
    """Nothing assumes four rotors: a symmetric six-rotor variant (its trim system is not square,
    so IPOPT's power objective chooses among the solutions) trims, and splits into mirror pairs."""
    import dataclasses
    S = np.diag([1.0, -1.0, 1.0])
    r0 = veh.rotors[0]
    r5 = dataclasses.replace(r0, position=np.array([0.0, 0.3, -0.2]), tilt_deg=0.0, R_m=np.eye(3))  # untilted
    r6 = dataclasses.replace(r5, position=S @ r5.position, spin=-r5.spin, R_m=S @ r5.R_m @ S)
    hexa = tso.Model(veh.replace(rotors=tuple(veh.rotors) + (r5, r6)))
    assert hexa.layout.n_rotors == 6
    c = tso.trim_curve(hexa, [90.0, 30.0])
    assert c.feasible.all() and all(tp.solver == "ipopt" for tp in c)
    lay = hexa.layout
    for tp in c:
        assert len(tp.pwm) == 6 and abs(tp.roll_deg) < 1e-9
        assert np.allclose(tp.pwm[[3, 2, 5]], tp.pwm[[0, 1, 4]], atol=1e-7)     # mirror pairs
        xd = hexa.xdot(tp.state, tp.input)                                      # steady in the model
        assert np.max(np.abs(xd[lay.velocity])) * hexa.vehicle.mass < 1e-6
        assert np.max(np.abs(xd[lay.omega])) < 1e-4 and np.max(np.abs(xd[lay.rotor_speed])) < 1e-3
    # pitch 90 does not pin the speed of a six-rotor vehicle: the least-power point moves slowly
    assert 0.0 < c[0].airspeed_mps < c[1].airspeed_mps
    full = tso.linearize(hexa, c[1])
    lon = tso.linearize(hexa, c[1], subset="longitudinal")
    lat = tso.linearize(hexa, c[1], subset="lateral")
    assert full.ninputs == 6 and lon.ninputs == lat.ninputs == 3
    assert lon.nstates + lat.nstates == full.nstates
