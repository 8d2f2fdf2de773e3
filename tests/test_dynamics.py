"""Physics checks of the symbolic model with known answers."""
import casadi as ca
import numpy as np
import pytest
from scipy.optimize import least_squares

import tailsitter_opt as tso
from tailsitter_opt.model import attitude as att


def test_signals(model):
    assert model.nx == 17 and model.nu == 4 and model.nw == 3 and model.np == 0
    assert model.state_names[:3] == ["p_n", "p_e", "p_d"] and model.state_names[6:10] == ["q_w", "q_x", "q_y", "q_z"]
    assert model.state_units["sigma_1"] == "rad/s"
    dyn = tso.Model(model.vehicle, electrical="dynamic")
    assert dyn.nx == 21 and dyn.state_names[-1] == "i_4"


def solve_hover(model):
    """Rotor speeds and duties that make xdot = 0 at pitch 90 deg in still air."""
    def res(z):
        sig, u = z[:4], z[4:]
        x = model.make_state(rotor_speed=sig)
        xd = model.xdot(x, u)
        return xd[3:]
    z0 = np.r_[np.full(4, 600.0), np.full(4, 0.5)]
    sol = least_squares(res, z0, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    return sol


def test_hover_equilibrium_thrust_equals_weight(model, veh):
    sol = solve_hover(model)
    assert np.abs(sol.fun).max() < 1e-9
    x = model.make_state(rotor_speed=sol.x[:4])
    out = model.eval_outputs(x, sol.x[4:])
    # the thrust axes are tilted by +-5 deg, so the sum of the axial components carries the weight
    axial = sum(T * r.axis[0] for T, r in zip(out["thrust"], veh.rotors))
    assert axial == pytest.approx(veh.weight, rel=1e-9)
    assert out["thrust"].sum() == pytest.approx(veh.weight / np.cos(np.radians(5.0)), rel=1e-9)
    assert np.all((sol.x[4:] > 0.2) & (sol.x[4:] < 0.8))  # duties inside the range, with margin
    assert out["airspeed"] < 2e-3 and out["power"] > 0


def test_free_fall_with_rotors_stopped(model):
    x = model.make_state(euler_zxy_deg=(37.0, 12.0, -50.0), rotor_speed=0.0)
    xd = model.xdot(x, np.zeros(4))
    assert np.allclose(xd[3:6], [0, 0, model.vehicle.gravity], atol=1e-12)
    assert np.allclose(xd[10:], 0, atol=1e-12)


def test_torque_free_body_conserves_energy_and_momentum(veh):
    # vacuum, no rotor friction; rotors spinning at constant speed because the duty balances the
    # back-EMF (zero current): then the total angular momentum I w + sum h_i is conserved in the
    # earth frame, which holds only if the gyroscopic term of eq. 2 has its sign right.
    vac = veh.replace(air_density=0.0, damping=0.0)
    m = tso.Model(vac)
    sig = np.array([400.0, 380.0, 300.0, 310.0])
    u = vac.back_emf_constant * sig / vac.battery_voltage
    x = m.make_state(euler_zxy_deg=(20.0, 10.0, 30.0), omega=(1.5, -2.0, 0.8), rotor_speed=sig)
    step = m.step_function(1e-3, normalize_quaternion=False)
    roll = step.mapaccum(10000)
    X = np.asarray(roll(x, np.tile(u, (10000, 1)).T, np.zeros((3, 10000)), np.zeros((0, 10000))))
    X = np.column_stack([x, X])
    I = vac.inertia
    h = sum(r.spin * vac.rotor_inertia * s * r.axis for r, s in zip(vac.rotors, sig))

    def invariants(xk):
        R = att.quat_to_dcm(xk[6:10])
        w = xk[10:13]
        return 0.5 * w @ I @ w, R @ (I @ w + h)
    E0, L0 = invariants(X[:, 0])
    drift_E = max(abs(invariants(X[:, k])[0] - E0) for k in range(0, 10001, 100))
    drift_L = max(np.linalg.norm(invariants(X[:, k])[1] - L0) for k in range(0, 10001, 100))
    qnorm = np.abs(np.linalg.norm(X[6:10], axis=0) - 1).max()
    assert np.allclose(X[13:17, -1], sig, rtol=1e-12)
    assert drift_E / E0 < 1e-9, drift_E / E0              # measured 1e-14 (RK4, 1 ms)
    assert drift_L / np.linalg.norm(L0) < 1e-9             # measured 2e-13
    assert qnorm < 1e-10                                    # measured 2e-14, no renormalisation
    # the same run with the gyroscopic sign flipped would not conserve L: check the term's sign
    bd = m.eval_breakdown(x, u)
    assert np.allclose(bd["moment_gyroscopic"], -np.cross(x[10:13], h), atol=1e-12)


def test_gyroscopic_sign_matches_eq2(veh):
    # a pitch rate with a net rotor angular momentum along +x gives a moment -omega x h
    m = tso.Model(veh)
    sig = np.array([600.0, 600.0, 0.0, 0.0])  # only the spin +1 rotors turn: h along +x (roughly)
    x = m.make_state(omega=(0.0, 1.0, 0.0), rotor_speed=sig)
    bd = m.eval_breakdown(x, np.zeros(4))
    h = sum(r.spin * veh.rotor_inertia * s * r.axis for r, s in zip(veh.rotors, sig))
    assert h[0] > 0
    expected = -np.cross([0.0, 1.0, 0.0], h)
    assert expected[2] > 0  # -(e_y x e_x) = +e_z
    assert np.allclose(bd["moment_gyroscopic"], expected, atol=1e-12)


def test_breakdown_sums_to_dynamics(model):
    rng = np.random.default_rng(3)
    x = model.make_state(velocity=(8.0, 1.0, -0.5), euler_zxy_deg=(15.0, 5.0, 10.0),
                         omega=rng.normal(size=3) * 0.3, rotor_speed=rng.uniform(300, 700, 4))
    u = rng.uniform(0.2, 0.6, 4)
    w = np.array([1.0, -2.0, 0.3])
    bd = model.eval_breakdown(x, u, w)
    xd = model.xdot(x, u, w)
    R = att.quat_to_dcm(x[6:10])
    m = model.vehicle.mass
    assert np.allclose(R @ bd["force_total"] / m, xd[3:6], atol=1e-10)
    I = model.vehicle.inertia
    wv = x[10:13]
    assert np.allclose(I @ xd[10:13] + np.cross(wv, I @ wv), bd["moment_total"], atol=1e-10)
    parts = sum(bd[k] for k in bd if k.startswith("moment_") and k != "moment_total")
    assert np.allclose(parts, bd["moment_total"], atol=1e-12)


def test_thrust_falls_with_forward_speed(model):
    # same rotor speed, vehicle climbing along its thrust axis: less thrust and torque (eq. 18)
    x0 = model.make_state(rotor_speed=600.0)
    x1 = model.make_state(velocity=(0, 0, -8.0), rotor_speed=600.0)
    o0, o1 = model.eval_outputs(x0, np.full(4, 0.4)), model.eval_outputs(x1, np.full(4, 0.4))
    assert np.all(o1["advance_ratio"] > 0.3)
    assert np.all(o1["thrust"] < 0.75 * o0["thrust"]) and np.all(o1["torque"] < o0["torque"])


def test_effects_extension_point_h_force(veh):
    base = tso.Model(veh)
    m = tso.Model(veh, effects=[tso.HForce()])
    assert m.param_names == ["h_force.blade_drag_coefficient"] and m.np == 1
    x = m.make_state(velocity=(0.0, 5.0, 0.0), rotor_speed=600.0)  # hover attitude, moving east
    bd = m.eval_breakdown(x, np.full(4, 0.45))
    F = bd["force_h_force"]
    R = att.quat_to_dcm(x[6:10])
    assert (R @ F)[1] < 0  # opposes the lateral motion
    assert np.allclose(m.xdot(x, np.full(4, 0.45), p=[0.0]), base.xdot(x, np.full(4, 0.45)), atol=1e-12)
    # eq. 19 magnitude for one rotor in pure lateral flow (hub speeds differ only by omega x r = 0)
    k = 0.05 / 8 * veh.air_density * veh.blade_area * veh.prop_diameter * 600.0 * 5.0
    ub = R.T @ [0.0, 5.0, 0.0]                       # body airspeed; omega = 0, so every hub sees it
    in_plane = sum(ub - (ub @ r.axis) * r.axis for r in veh.rotors)
    assert np.allclose(F, -k / 5.0 * in_plane, rtol=1e-9, atol=1e-15)


def test_symbolic_functions_accept_symbols(model):
    x, u = ca.MX.sym("x", model.nx), ca.MX.sym("u", 4)
    xd = model.f(x, u, ca.DM.zeros(3), ca.DM.zeros(0))
    J = ca.jacobian(xd, ca.vertcat(x, u))
    assert J.shape == (model.nx, model.nx + 4)
    H = ca.Function("H", [x, u], [ca.hessian(ca.sumsqr(xd), ca.vertcat(x, u))[0]])
    val = np.asarray(H(model.make_state(rotor_speed=600.0), np.full(4, 0.45)))
    assert np.all(np.isfinite(val))  # finite second derivatives at hover (zero airspeed)


def test_bad_numeric_input_is_named(model):
    with pytest.raises(ValueError, match="x must have 17"):
        model.xdot(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="PWM"):
        model.xdot(model.make_state(), np.zeros(3))
