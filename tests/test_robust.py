"""The robust controller's pieces: the air-data probe, the outer loop designed with the attitude loop
in its model, the thrust floor at high inflow, the deceleration-limited pitch-up."""
import math
from dataclasses import replace

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.sim.robust import AIR_DATA_LAG_S, OUTER_STATES, RobustController, air_data, design_schedule


@pytest.fixture(scope="module")
def rc(model):
    return RobustController(model, 0.004)


def test_air_data_is_a_first_order_lag():
    dt, n = 0.004, 200
    W = np.zeros((3, n))
    W[0, 1:] = 2.0                               # a 2 m/s step after the first sample
    out = air_data(W, dt)
    a = math.exp(-dt / AIR_DATA_LAG_S)
    k = np.arange(n)
    assert np.allclose(out[0, 1:], 2.0 * (1 - a ** k[1:]), atol=1e-12) and out[0, 0] == 0.0
    assert np.all(out[1:] == 0.0)
    # a steady wind passes unchanged, and no lag is the identity
    assert np.allclose(air_data(np.full((3, 10), 3.0), dt), 3.0)
    assert np.array_equal(air_data(W, dt, tau=0.0), W)
    with pytest.raises(ValueError, match=r"shape \(3, N\)"):
        air_data(np.zeros((2, 5)), dt)


def test_schedule_covers_the_outer_states_and_reports_margins(veh):
    s = design_schedule(veh)
    assert s.K.shape == (len(s.pitch_deg), 2, len(OUTER_STATES)) and s.outer_states == OUTER_STATES
    assert s.pitch_deg[0] == 3.0 and s.pitch_deg[-1] == 90.0
    assert np.all(np.diff(s.airspeed) < 0)       # the trim curve read backwards by the pitch-up limit
    for m in s.margins:
        assert m["closed_loop_max_real"] < 0      # the design model with the attitude loop is stable
        assert min(a["phase_margin_deg"] for a in m["attitude_with_motor_lag_40ms"].values()) > 30.0
    # in hover the altitude goes through the collective, in cruise through the pitch as well
    hover, cruise = s.K[-1], s.K[list(s.pitch_deg).index(9.0)]
    assert hover[1, 1] < -10.0 and abs(hover[0, 1]) < 1e-6 and cruise[0, 1] < -0.5


def test_thrust_floor_is_negative_at_cruise_inflow(rc, veh):
    """At the 10 deg trim (13.7 m/s) a rotor may be commanded below zero thrust (windmilling): the
    level-flight trim of a vehicle with a 2 cm CG offset needs it; in hover the floor is positive."""
    import casadi as ca
    for pitch, sign in ((10.0, -1), (90.0, 1)):
        tp = tso.trim(veh, pitch)
        x = tp.state.copy()
        c = rc.initial_state(x)
        g = rc.gain_vector
        xs = ca.SX.sym("x", rc.model.nx)
        cs = ca.SX.sym("c", rc.nc)
        M_a, f_a, v_ax, TQf, s_nl, T_cur, s_full, A, T_max = rc._rotor_terms(xs, cs, ca.DM.zeros(3))
        from tailsitter_opt.sim.robust import ROBUST_GAIN_LAYOUT
        G = ROBUST_GAIN_LAYOUT.unpack(ca.DM(g))
        floor = ca.Function("f", [xs, cs], [rc._thrust_floor(TQf, s_nl, v_ax, T_max, G)])
        T_min = np.asarray(floor(x, c)).ravel()
        assert np.all(np.sign(T_min) == sign), (pitch, T_min)


def test_robust_cruises_with_a_lateral_cg_offset_by_windmilling_a_pair(veh):
    from tailsitter_opt.campaign.scenarios import campaign_scenario
    from tailsitter_opt.model.effects_library import CGOffset
    sc = campaign_scenario(veh, "cruise", duration=8.0)
    res = tso.simulate(veh, sc, effects=[CGOffset()], p=[0.0, 0.02, 0.0], turbulence="none", controller="robust",
                       jit=False)
    # measured: 0.05 m, one pair commanded down to -0.4 N
    assert res.metrics["altitude_error_max_m"] < 0.5 and res.metrics["saturated_s"] == 0.0
    T = np.column_stack([res.diag[f"thrust_cmd_{i}"] for i in range(1, 5)])
    assert T[-250:].min() < 0.0


def test_back_transition_pitches_up_as_it_slows(veh):
    """Without gusts the back-transition balloons less than 1 m, and its pitch set point stays within
    the trim pitch of the airspeed plus the margin."""
    res = tso.simulate(veh, "back_transition", controller="robust", jit=False)
    # measured: 0.19 m (before the limit: 1.23 m); hover pitch reached about 12 s after the command
    assert res.metrics["altitude_error_max_m"] < 0.5
    rc = RobustController(tso.Model(veh), 0.004)
    s = rc.schedule
    t = res.t
    k = (t > 15.0) & (t < 28.0)
    V = res.x[k][:, res.state_names.index("v_n")]
    th_trim = np.interp(V, s.airspeed[::-1], s.pitch_deg[::-1])
    pitch_ref = np.degrees(res.diag["pitch_ref"][k] - res.diag["dtheta_cmd"][k])
    margin = math.degrees(rc.robust_gains.pitch_margin_high)
    assert np.all(pitch_ref <= th_trim + margin + 1.0)
    assert pitch_ref[-1] > 85.0                 # it does get there


def test_air_data_options_noise_statistics_and_mean_wind():
    from tailsitter_opt.sim.robust import NOISY_PROBE, AirData, parse_air_data
    dt, n = 0.004, 200_000
    W = np.zeros((3, n)) + np.array([[3.0], [-1.0], [0.0]])
    wm = np.array([3.0, -1.0, 0.0])
    assert parse_air_data(None) == AirData() and parse_air_data("noisy probe") is NOISY_PROBE
    assert parse_air_data("mean wind").describe() == "mean wind only"
    assert parse_air_data("probe").describe().startswith("probe: lag 50 ms, noise 0 m/s")
    with pytest.raises(ValueError, match="air_data"):
        parse_air_data("pitot")
    with pytest.raises(ValueError, match="noise_mps"):
        AirData(noise_mps=-0.1)
    # mean wind only: the turbulence does not reach the estimate
    Wt = W + np.random.default_rng(0).standard_normal(W.shape)
    assert np.array_equal(AirData(source="mean wind").estimate(Wt, wm, dt), np.tile(wm[:, None], (1, n)))
    # noise-free probe: exactly the lag
    assert np.array_equal(AirData().estimate(Wt, wm, dt), air_data(Wt, dt))
    # white noise through the lag: std sigma sqrt((1 - a) / (1 + a)), a = exp(-dt / tau); bias constant per run
    ad = AirData(noise_mps=0.5, bias_mps=0.0)
    e = ad.estimate(W, wm, dt, np.random.default_rng(1)) - W
    a = math.exp(-dt / AIR_DATA_LAG_S)
    want = 0.5 * math.sqrt((1 - a) / (1 + a))
    assert np.allclose(e[:, 1000:].std(axis=1), want, rtol=0.03)
    assert np.all(np.abs(e[:, 1000:].mean(axis=1)) < 0.01)
    b = AirData(bias_mps=0.3).estimate(W, wm, dt, np.random.default_rng(2)) - W
    assert np.allclose(b[:, -1], b[:, n // 2]) and np.abs(b[:, -1]).max() > 1e-3
    # the same generator state gives the same estimate; a noisy probe without one is refused
    assert np.array_equal(NOISY_PROBE.estimate(W, wm, dt, np.random.default_rng(3)),
                          NOISY_PROBE.estimate(W, wm, dt, np.random.default_rng(3)))
    with pytest.raises(ValueError, match="rng"):
        NOISY_PROBE.estimate(W, wm, dt)


def test_gust_feedforward_cancels_the_vertical_acceleration_of_an_updraft(rc, model, veh):
    """In cruise, the pitch offset the gust feed-forward commands for a 0.5 m/s updraft (the probe's
    reading minus its slow part) undoes the updraft's vertical acceleration in the nominal model, as
    an independent root-find of the model's own dynamics does (same rotor speeds and duties)."""
    from scipy.optimize import brentq

    import tailsitter_opt.model.attitude as att
    tp = tso.trim(veh, 10.0)
    x = tp.state.copy()
    lay = model.layout
    sl = rc.state_layout
    c = rc.initial_state(x)
    c[sl.slice("started")] = 1.0                       # slow part: still air
    up = np.array([0.0, 0.0, -0.5])
    r = np.array([math.radians(10.0), 0.0, 0.0, x[lay.index("p_d")]])
    full = replace(rc.robust_gains, gust_ff=1.0)          # the full inverse (the default weighs it 0.75)
    _, _, d = rc(x, c, r, w_est=up, gains=full)
    _, _, d0 = rc(x, c, r, w_est=np.zeros(3), gains=full)
    assert d0["dtheta_gust"] == 0.0
    eps_ff = d["dtheta_gust"]
    assert rc(x, c, r, w_est=up)[2]["dtheta_gust"] == pytest.approx(rc.robust_gains.gust_ff * eps_ff, rel=1e-9)
    u = np.asarray(tp.input, float)
    qs = lay.slice("quaternion")

    def a_down(eps, w):
        xe = x.copy()
        xe[qs] = att.quat_multiply(x[qs], [math.cos(eps / 2), 0.0, math.sin(eps / 2), 0.0])
        return model.xdot(xe, u, w)[lay.index("v_d")]
    a0 = a_down(0.0, np.zeros(3))
    assert a_down(0.0, up) - a0 < -1.0                  # the updraft lifts: measured -1.48 m/s^2
    eps_true = brentq(lambda e: a_down(e, up) - a0, -0.2, 0.0)
    # measured: -0.0322 rad commanded, -0.0366 rad exact (the slope is the trim's linear model, the
    # Tikhonov floor of 6 m/s^2/rad takes 1.4 %); the commanded offset leaves 0.19 of the 1.48 m/s^2
    assert eps_ff < 0.0 and abs(eps_ff - eps_true) < 0.15 * abs(eps_true)
    assert abs(a_down(eps_ff, up) - a0) < 0.2 * abs(a_down(0.0, up) - a0)
    # switched off, nothing is fed forward
    g_off = rc.robust_gains.__class__(gust_ff=0.0)
    assert rc(x, c, r, w_est=up, gains=g_off)[2]["dtheta_gust"] == 0.0


def test_disturbance_observer_holds_the_moment_of_a_cg_offset(veh):
    """Hover with the CG 2 cm off along body z: the thrust along body x then has a pitch lever arm,
    ``M_y = -dz T``.  The observer's estimate settles on it (the integral is left with almost nothing),
    and the vehicle holds its attitude."""
    from tailsitter_opt.model.effects_library import CGOffset
    res = tso.simulate(veh, "hover", effects=[CGOffset()], p=[0.0, 0.0, 0.02], duration=6.0, turbulence="none",
                       controller="robust", jit=False)
    T = sum(res.diag[f"thrust_cmd_{i}"][-1] for i in range(1, 5))
    want = -0.02 * T                                        # measured: -0.2943 N m against -0.2954
    assert res.diag["moment_dist_y"][-1] == pytest.approx(want, rel=0.05)
    assert abs(res.diag["att_int_y"][-1]) < 1e-3             # measured: 8e-5 rad s
    assert res.metrics["altitude_error_max_m"] < 0.1         # measured: 9e-5 m


def test_no_limit_cycle_with_a_slow_esc_and_a_weak_battery(veh):
    """Cruise with a 40 ms motor lag and a 0.08 ohm battery, still air: the duties settle.  (It limit-
    cycled with a faster observer while the truth model composed the sag on the commanded duty.)"""
    from tailsitter_opt.campaign.scenarios import campaign_scenario
    from tailsitter_opt.model.effects_library import BatterySag, MotorLag
    sc = campaign_scenario(veh, "cruise", duration=10.0)
    res = tso.simulate(veh, sc, effects=[MotorLag(), BatterySag()], p=[0.04, 0.08, 0.0], turbulence="none",
                       controller="robust", jit=False)
    du = np.diff(res.u[-500:], axis=0)                      # the last 2 s
    # measured: largest duty step 9e-6, altitude error 0.004 m
    assert np.abs(du).max() < 1e-3 and res.metrics["altitude_error_max_m"] < 0.05


def test_a_zero_gust_slope_floor_is_refused(veh):
    """The scheduled climb slope vanishes at the hover end of the schedule (measured 8.5e-11 m/s^2/rad):
    with a zero Tikhonov floor the gust feed-forward there is ``-a / s``, saturated by any gust (0/0 at
    an exact zero), so the gain vector refuses it by name."""
    from tailsitter_opt.sim.robust import RobustGains
    assert abs(design_schedule(veh).climb_accel_per_pitch[-1]) < 1e-6
    with pytest.raises(ValueError, match="gust_slope_floor"):
        RobustGains(gust_slope_floor=0.0).vector(veh.inertia)
    assert np.all(np.isfinite(RobustGains().vector(veh.inertia)))


def test_the_moment_about_the_thrust_axis_yields_before_the_collective_is_raised(rc, model):
    """55 deg of pitch at 9 m/s in a 3 m/s crosswind (sideslip -18 deg), the vehicle 0.5 m above its set
    point: cancelling the aerodynamic moment about body x (the thrust axis, which only the rotors'
    reaction torques reach) needs the collective raised 3.3 times above the outer loop's demand.  With
    the yield, that moment gives way instead (the body-y and body-z moments are kept) and the
    collective stays at the demand; in cruise (10 deg) and without sideslip nothing changes."""
    def command(pitch, speed, wind, y):
        x = model.make_state(euler_zxy_deg=(pitch, 0.0, 0.0), velocity=(speed, 0.0, 0.0), position=(0, 0, -10),
                             rotor_speed=450.0)
        sl = rc.state_layout
        c = rc.initial_state(x)
        c[sl.slice("started")], c[sl.slice("wind_slow")] = 1.0, wind
        r = np.array([math.radians(pitch), 0.0, 0.0, -9.5])
        d = rc(x, c, r, w_est=np.asarray(wind, float), gains=replace(rc.robust_gains, axis_yield=y))[2]
        return d, sum(d[f"thrust_cmd_{i}"] for i in range(1, 5))
    d0, T0 = command(55.0, 9.0, (0.0, 3.0, 0.0), 0.0)
    d1, T1 = command(55.0, 9.0, (0.0, 3.0, 0.0), rc.robust_gains.axis_yield)
    # measured: 8.58 N (collective raised, thrust_scale 3.26) against 2.63 N for a demand of 2.62 N
    assert d0["collective_floor"] == 1.0 and d0["moment_x_scale"] == 1.0 and T0 > 2.5 * d0["T_x"]
    assert d1["collective_floor"] == 0.0 and T1 == pytest.approx(d1["T_x"], rel=0.02)
    assert 1 - rc.robust_gains.axis_yield <= d1["moment_x_scale"] < 0.5          # measured 0.276
    assert d1["M_cmd_x"] == pytest.approx(d1["moment_x_scale"] * d0["M_cmd_x"], rel=1e-9)
    for a in "yz":
        assert d1[f"M_cmd_{a}"] == pytest.approx(d0[f"M_cmd_{a}"], rel=1e-9)
    # cruise keeps the full moment about its roll axis; without sideslip there is nothing to yield
    c0, Tc0 = command(10.0, 14.0, (0.0, 3.0, 0.0), 0.0)
    c1, Tc1 = command(10.0, 14.0, (0.0, 3.0, 0.0), rc.robust_gains.axis_yield)
    assert c1["moment_x_scale"] == 1.0 and Tc1 == Tc0 and c1["collective_floor"] == 1.0
    assert command(55.0, 9.0, (0.0, 0.0, 0.0), rc.robust_gains.axis_yield)[0]["moment_x_scale"] == 1.0


def test_axis_yield_out_of_range_is_refused(veh):
    from tailsitter_opt.sim.robust import RobustGains
    with pytest.raises(ValueError, match="axis_yield must be in"):
        RobustGains(axis_yield=1.5).vector(veh.inertia)
    with pytest.raises(ValueError, match="axis_yield_pitch_full"):
        RobustGains(axis_yield_pitch_start=0.5, axis_yield_pitch_full=0.4).vector(veh.inertia)


def test_schedule_gains_are_those_of_the_riccati_solution(veh):
    # the LQR gains that scipy's solve_continuous_are with K = R^-1 B^T P gave before control.lqr
    # was used (10 digits; the hover gains decouple: the pitch row does not see the altitude)
    s = design_schedule(veh)
    cruise = s.K[list(s.pitch_deg).index(9.0)]
    want = np.array([[-0.04739886922750812, -1.9201195194418572, 0.1305832442122273, -0.5840356401900734,
                      4.594461856338993, 0.2845890746045727, -0.9598375295722986],
                     [-0.23875325985110332, -9.667006455153745, 1.1465207444494254, -2.973045253592082,
                      15.384078842139315, 0.5927315894344487, -1.984470262613996]])
    assert cruise == pytest.approx(want, rel=1e-8)
    hover = np.zeros((2, 7))
    hover[0, [2, 4, 5, 6]] = -0.099864970559681132, 0.27226432819122842, 0.092457836139051161, -0.62131379067517645
    hover[1, [0, 1, 3]] = -0.75, -30.344029362483401, -13.430248517136087
    assert s.K[-1] == pytest.approx(hover, rel=1e-8, abs=1e-8)
