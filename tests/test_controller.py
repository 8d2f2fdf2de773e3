"""Controller checks against the model itself: the mixer must realise the moments and thrust it
claims (evaluated by the model's own force/moment breakdown), the command reference must be
consistent (R_d' = R_d hat(omega_d)), and the control law must have the right signs."""
import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.model import attitude as att
from tailsitter_opt.sim.controller import DIAG_NAMES, Controller, ControllerGains


@pytest.fixture(scope="module")
def model():
    return tso.Model(tso.load_vehicle())


@pytest.fixture(scope="module")
def ctrl(model):
    return Controller(model, 0.004)


def hover_state(model, ctrl, **kw):
    x = model.make_state(position=(0, 0, -10), rotor_speed=600.0, **kw)
    x[13:17] = ctrl.hover_rotor_speed(x)
    return x


def cmd_of(c, pd=-10.0):
    return np.array([c[0], c[1], c[2], pd])


def test_hover_equilibrium(model, ctrl):
    x = hover_state(model, ctrl)
    c = ctrl.initial_state(x)
    u, cn, d = ctrl(x, c, cmd_of(c))
    # the model at (x, u) is in equilibrium: no acceleration, no rotor spin-up
    xd = model.xdot(x, u)
    assert np.max(np.abs(xd[3:6])) < 1e-6
    assert np.max(np.abs(xd[10:13])) < 1e-6
    assert np.max(np.abs(xd[13:17])) < 1e-3 * 633
    assert np.allclose(u, 0.482, atol=2e-3)             # the vehicle file's documented hover duty
    assert d["saturated"] == 0 and d["T_x"] == pytest.approx(model.vehicle.weight, rel=1e-9)


def realised(model, x, d):
    """Moment and body-x force that the rotors give at the commanded rotor speeds (model breakdown)."""
    xs = x.copy()
    xs[13:17] = [d[f"sigma_cmd_{i}"] for i in range(1, 5)]
    b = model.eval_breakdown(xs, np.zeros(4))
    M = b["moment_thrust"] + b["moment_rotor_torque"]
    return M, b["force_thrust"][0], model.eval_outputs(xs, np.zeros(4))["thrust"]


@pytest.mark.parametrize("pitch, speed", [(80.0, 0.0), (50.0, 8.0)])
def test_mixer_realises_moments_and_thrust(model, ctrl, pitch, speed):
    # attitude error in all three axes, and (for speed > 0) forward flight with ~5 m/s of inflow
    # along the rotor axes: the thrust inversion must compensate the loss of thrust with J
    x = hover_state(model, ctrl, euler_zxy_deg=(pitch, 3.0, -4.0))
    x[3:6] = [speed, 0.0, 0.0]
    c = ctrl.initial_state(x)
    c[0:3] = np.radians([pitch + 5.0, 0.0, 0.0])
    # the torque/thrust ratios come from the measured rotor speeds: at the fixed point
    # sigma = sigma_cmd (where the rotors settle) the allocation must be exact
    for _ in range(6):
        u, _, d = ctrl(x, c, cmd_of(c))
        x[13:17] = [d[f"sigma_cmd_{i}"] for i in range(1, 5)]
    assert d["saturated"] == 0
    M_cmd = np.array([d["M_cmd_x"], d["M_cmd_y"], d["M_cmd_z"]])
    M, Fx, T = realised(model, x, d)
    assert np.linalg.norm(M_cmd) > 0.05
    assert np.allclose(M, M_cmd, atol=1e-6 + 1e-4 * np.abs(M_cmd).max())
    assert Fx == pytest.approx(d["T_x"], rel=1e-5)
    assert np.allclose(T, [d[f"thrust_cmd_{i}"] for i in range(1, 5)], rtol=1e-5)
    if speed > 0:   # more rotor speed than the static propeller would need for that thrust
        x0 = x.copy()
        x0[3:6] = 0.0
        _, _, d0 = ctrl(x0, c, cmd_of(c))
        s_static = np.mean([d0[f"sigma_cmd_{i}"] for i in range(1, 5)])
        s_fwd = np.mean([d[f"sigma_cmd_{i}"] for i in range(1, 5)])
        T_fwd = np.mean([d[f"thrust_cmd_{i}"] for i in range(1, 5)])
        T_0 = np.mean([d0[f"thrust_cmd_{i}"] for i in range(1, 5)])
        assert s_fwd / np.sqrt(T_fwd) > 1.05 * s_static / np.sqrt(T_0)


def test_duty_holds_commanded_rotor_speed(model, ctrl):
    """u from the steady motor equation keeps the model's rotors at sigma_cmd (sigma_dot = 0)."""
    x = hover_state(model, ctrl, euler_zxy_deg=(60.0, 0.0, 0.0))
    x[3:6] = [4.0, 0.0, -1.0]
    c = ctrl.initial_state(x)
    u, _, d = ctrl(x, c, cmd_of(c))
    xs = x.copy()
    xs[13:17] = [d[f"sigma_cmd_{i}"] for i in range(1, 5)]
    sd = model.xdot(xs, u)[13:17]
    assert np.max(np.abs(sd)) < 1e-6 * 600 / 0.05


def test_command_reference_consistent(ctrl):
    """Rdot_d = R_d hat(omega_d) and omegadot_d = d/dt omega_d along a smooth angle trajectory."""
    def a_of(t):
        return np.array([1.2 + 0.3 * np.sin(t), 0.2 * np.cos(1.3 * t), -0.4 * np.sin(0.7 * t)])
    def ad_of(t):
        return np.array([0.3 * np.cos(t), -0.26 * np.sin(1.3 * t), -0.28 * np.cos(0.7 * t)])
    def add_of(t):
        return np.array([-0.3 * np.sin(t), -0.338 * np.cos(1.3 * t), 0.196 * np.sin(0.7 * t)])
    t, h = 0.7, 1e-5
    Rd, om, omd = (np.asarray(v) for v in ctrl.reference(a_of(t), ad_of(t), add_of(t)))
    Rp = np.asarray(ctrl.reference(a_of(t + h), ad_of(t + h), add_of(t + h))[0])
    Rm = np.asarray(ctrl.reference(a_of(t - h), ad_of(t - h), add_of(t - h))[0])
    Rdot = (Rp - Rm) / (2 * h)
    assert np.allclose(Rdot, Rd @ att.hat(om.ravel()), atol=1e-8)
    omp = np.asarray(ctrl.reference(a_of(t + h), ad_of(t + h), add_of(t + h))[1]).ravel()
    omm = np.asarray(ctrl.reference(a_of(t - h), ad_of(t - h), add_of(t - h))[1]).ravel()
    assert np.allclose((omp - omm) / (2 * h), omd.ravel(), atol=1e-7)
    assert np.allclose(Rd, att.zxy_to_dcm(*a_of(t)), atol=1e-14)


def test_restoring_signs(model, ctrl):
    """A rotation error about a body axis gives a moment that rotates back (e_R sign of eq. 33)."""
    x = hover_state(model, ctrl)
    c = ctrl.initial_state(x)
    R = att.quat_to_dcm(x[6:10])
    for k in range(3):
        dth = 0.05
        e = np.zeros(3)
        e[k] = dth
        Rk = R @ att.rot_x(dth) if k == 0 else R @ (att.rot_y(dth) if k == 1 else att.rot_z(dth))
        xk = x.copy()
        xk[6:10] = att.dcm_to_quat(Rk)
        _, _, d = ctrl(xk, c, cmd_of(c))
        M = np.array([d["M_cmd_x"], d["M_cmd_y"], d["M_cmd_z"]])
        assert M[k] < 0 and abs(M[k]) > 5 * np.max(np.abs(np.delete(M, k)))
        assert d[("e_R_x", "e_R_y", "e_R_z")[k]] == pytest.approx(np.sin(dth), rel=1e-6)


def test_altitude_hold_signs(model, ctrl):
    x = hover_state(model, ctrl)
    c = ctrl.initial_state(x)
    W = model.vehicle.weight
    _, _, below = ctrl(x, c, cmd_of(c, pd=-11.0))    # set point 1 m above: climb
    _, _, above = ctrl(x, c, cmd_of(c, pd=-9.0))
    assert below["T_x"] > W * 1.1 and above["T_x"] < W * 0.9
    xs = x.copy()
    xs[5] = 1.0                                      # sinking at 1 m/s: more thrust (damping)
    _, _, sink = ctrl(xs, c, cmd_of(c))
    assert sink["T_x"] > W


def test_saturation_keeps_attitude_first(model, ctrl):
    """Too much collective demand: thrust is cut, the commanded moments are still delivered."""
    x = hover_state(model, ctrl, euler_zxy_deg=(85.0, 2.0, 0.0))
    c = ctrl.initial_state(x)
    c[0:3] = np.radians([90.0, 0.0, 0.0])
    c[6] = 0.0
    allow = ControllerGains(Tx_max_frac=1.0)
    for _ in range(6):   # rotors at the commanded speeds (see the mixer test)
        _, _, d = ctrl(x, c, cmd_of(c, pd=-40.0), gains=allow)   # 30 m below the set point
        x[13:17] = [d[f"sigma_cmd_{i}"] for i in range(1, 5)]
    assert d["saturated"] == 1 and d["moment_scale"] == 1.0 and d["thrust_scale"] < 1.0
    M_cmd = np.array([d["M_cmd_x"], d["M_cmd_y"], d["M_cmd_z"]])
    M, Fx, _ = realised(model, x, d)
    assert np.allclose(M, M_cmd, atol=1e-6 + 1e-4 * np.abs(M_cmd).max())
    assert Fx < d["T_x"]
    # an impossible moment demand: the moments are scaled, the duties stay in [0, 1]
    big = ControllerGains(k_R=200.0, k_omega=1.0)
    c2 = c.copy()
    c2[0:3] = np.radians([30.0, 0.0, 0.0])
    u, _, d2 = ctrl(x, c2, cmd_of(c2), gains=big)
    assert d2["saturated"] == 1 and d2["moment_scale"] < 1.0
    assert np.all((u >= 0) & (u <= 1))


def test_gain_validation(model):
    with pytest.raises(ValueError, match="k_R"):
        ControllerGains(k_R=-1.0).vector(model.vehicle.inertia)
    with pytest.raises(ValueError, match="kp"):
        ControllerGains(kp=float("nan")).vector(model.vehicle.inertia)
    with pytest.raises(ValueError, match="dt"):
        Controller(model, 0.0)
    assert len(DIAG_NAMES) == Controller(model, 0.004).function.size1_out(2)


def test_reference_variant_hover_and_signs(model, ctrl):
    """The tracking law with a hover reference reproduces the hover equilibrium of the command
    path; the horizontal PD of position mode tilts the thrust back towards the reference."""
    from tailsitter_opt.sim.setpoints import Reference
    x = hover_state(model, ctrl)
    c = ctrl.initial_state(x)
    u0, _, d0 = ctrl(x, c, cmd_of(c))
    W = model.vehicle.weight
    ax = model.vehicle.rotors[0].axis[0]
    ref = Reference.hold(x[6:10], W / ax, x[0:3], mode="position")
    g = ctrl.gain_vector
    u, _, d = (np.asarray(v).ravel() for v in ctrl.function_ref(x, c, ref.sample([0.0])[0], np.zeros(3), g))
    d = dict(zip(DIAG_NAMES, d))
    assert np.allclose(u, u0, atol=1e-9) and d["T_x"] == pytest.approx(W, rel=1e-9)
    # 1 m north of the reference: R_d's thrust axis leans south, below tilt_max
    xs = x.copy()
    xs[0] += 1.0
    *_, d = ctrl.function_ref(xs, c, ref.sample([0.0])[0], np.zeros(3), g)
    d = dict(zip(DIAG_NAMES, np.asarray(d).ravel()))
    Rd = att.zxy_to_dcm(d["pitch_ref"], d["roll_ref"], d["yaw_ref"])
    tilt = np.arccos(-Rd[2, 0])
    assert Rd[0, 0] < -0.05 and tilt <= ControllerGains().tilt_max + 1e-9
    # 1 m above the reference altitude (altitude channel): less collective
    xs = x.copy()
    xs[2] -= 1.0
    *_, d = ctrl.function_ref(xs, c, ref.sample([0.0])[0], np.zeros(3), g)
    assert dict(zip(DIAG_NAMES, np.asarray(d).ravel()))["T_x"] < 0.9 * W


# ============================================================================ robust controller
def test_robust_controller_hover_equilibrium_and_margins(model):
    """The robust controller at the hover trim commands the hover duties of the paper's (no outer-loop
    correction at zero error), and its schedule keeps the attitude loop stable with a 40 ms motor lag."""
    from tailsitter_opt.sim.robust import RobustController
    rc = RobustController(model, 0.004)
    paper = Controller(model, 0.004)
    x = hover_state(model, paper)
    c = rc.initial_state(x)
    u, _, d = rc(x, c, cmd_of(c))
    u0, _, _ = paper(x, paper.initial_state(x), cmd_of(c))
    assert np.allclose(u, u0, atol=2e-3)
    assert d["saturated"] == 0 and abs(d["dtheta_cmd"]) < 1e-9 and d["T_x"] == pytest.approx(model.vehicle.weight,
                                                                                             rel=1e-3)
    assert len(rc.diag_names) == rc.function.size1_out(2)
    for m in rc.schedule.margins:
        assert m["closed_loop_max_real"] < 0
        for axis in m["attitude_with_motor_lag_40ms"].values():
            assert axis["phase_margin_deg"] > 30.0
