"""Composition of effects that act on the motors: the applied duty."""
import pytest

import tailsitter_opt as tso


def test_battery_sag_composes_with_a_motor_lag_through_the_applied_duty(veh):
    """With a lag and a sag in one model the motor sees ``d V`` (``d`` the lagged duty, ``V`` the sagged
    battery computed from the applied duties), not ``d V_b + u (V - V_b)`` with ``V`` from the
    commanded ones: the rotor acceleration equals the motor equations written out by hand."""
    import numpy as np

    from tailsitter_opt.model.effects_library import BatterySag, MotorLag
    m = tso.Model(veh, [MotorLag(), BatterySag()])
    lay = m.layout
    x = m.make_state(euler_zxy_deg=(90.0, 0.0, 0.0), rotor_speed=700.0)
    d = np.array([0.35, 0.6, 0.45, 0.5])                   # applied (lagged) duties
    x[lay.slice("motor_lag")] = d
    u = np.array([0.9, 0.1, 0.8, 0.2])                     # commanded: far from the applied ones
    p = [0.04, 0.08, 0.0]
    Kv, Kt, Ra, b, Vb = veh.back_emf_constant, veh.torque_constant, veh.resistance, veh.damping, veh.battery_voltage
    sig = x[lay.slice("rotor_speed")]
    V = (Vb + 0.08 * Kv * np.dot(d, sig) / Ra) / (1 + 0.08 * np.sum(d ** 2) / Ra)
    out = m.eval_outputs(x, u, np.zeros(3), p)
    assert float(np.ravel(out["battery_voltage"])[0]) == pytest.approx(V, rel=1e-12)
    Q = np.ravel(out["torque"])
    want = (Kt * (d * V - Kv * sig) / Ra - b * sig - Q) / veh.rotor_inertia
    got = m.xdot(x, u, np.zeros(3), p)[lay.slice("rotor_speed")]
    assert np.allclose(got, want, rtol=1e-10, atol=1e-8)
    # the sag alone still uses the input (no applied duty to read)
    m1 = tso.Model(veh, [BatterySag()])
    x1 = m1.make_state(euler_zxy_deg=(90.0, 0.0, 0.0), rotor_speed=700.0)
    V1 = (Vb + 0.08 * Kv * np.dot(u, sig) / Ra) / (1 + 0.08 * np.sum(u ** 2) / Ra)
    assert float(np.ravel(m1.eval_outputs(x1, u, np.zeros(3), [0.08, 0.0])["battery_voltage"])[0]) == \
        pytest.approx(V1, rel=1e-12)


@pytest.mark.parametrize("order", ["delay_then_lag", "lag_then_delay"])
def test_a_transport_delay_and_an_esc_lag_chain_in_the_models_order(veh, order):
    """``u -> delay -> lag -> motor`` (or the lag first): each effect is driven by the duty at its
    input, the earlier one's output, and the motor sees the last one's output at the nominal battery
    voltage.  (Each read the commanded duty before, and the motor saw ``(d + 2 z - 2 u) V_b``.)"""
    import numpy as np

    from tailsitter_opt.model.effects_library import InputDelay, MotorLag
    effects = [InputDelay(), MotorLag()] if order == "delay_then_lag" else [MotorLag(), InputDelay()]
    m = tso.Model(veh, effects)
    lay = m.layout
    x = m.make_state(euler_zxy_deg=(90.0, 0.0, 0.0), rotor_speed=700.0)
    z = np.array([0.5, 0.3, 0.55, 0.4])                    # delay (Pade) states
    d = np.array([0.35, 0.6, 0.45, 0.5])                   # lag states
    x[lay.slice("input_delay")], x[lay.slice("motor_lag")] = z, d
    u = np.array([0.9, 0.1, 0.8, 0.2])
    tau_d, tau_l = 0.03, 0.05
    p = [tau_d, tau_l] if order == "delay_then_lag" else [tau_l, tau_d]
    if order == "delay_then_lag":
        y = 2 * z - u                                      # the delay's output drives the lag
        want_z, want_d, applied = 2 * (u - z) / tau_d, (y - d) / tau_l, d
    else:
        want_d, want_z, applied = (u - d) / tau_l, 2 * (d - z) / tau_d, 2 * z - d
    xd = m.xdot(x, u, np.zeros(3), p)
    assert np.allclose(xd[lay.slice("input_delay")], want_z, rtol=1e-12)
    assert np.allclose(xd[lay.slice("motor_lag")], want_d, rtol=1e-12)
    Kv, Kt, Ra, b, Vb = veh.back_emf_constant, veh.torque_constant, veh.resistance, veh.damping, veh.battery_voltage
    sig = x[lay.slice("rotor_speed")]
    Q = np.ravel(m.eval_outputs(x, u, np.zeros(3), p)["torque"])
    want = (Kt * (applied * Vb - Kv * sig) / Ra - b * sig - Q) / veh.rotor_inertia
    assert np.allclose(xd[lay.slice("rotor_speed")], want, rtol=1e-10, atol=1e-8)


def test_power_and_the_effects_motor_current_come_from_the_applied_duty(veh):
    """With a lag and a sag, the model's battery-side ``power`` output is ``sum d_i V i_i`` (applied
    duty, sagged voltage) and ``ctx.motor_current`` is ``(d_i V_b - K_v sigma_i) / R_a``.  (Both used the
    commanded duty ``u`` before: the power was ``V_b sum u_i i_i``.)"""
    import casadi as ca
    import numpy as np

    from tailsitter_opt.model.effects import Effect, EffectTerms
    from tailsitter_opt.model.effects_library import BatterySag, MotorLag

    class CurrentProbe(Effect):          # reports sum(ctx.motor_current) as a body-x force [A -> N]
        name = "current_probe"

        def terms(self, ctx, p):
            return EffectTerms(force_body=ca.vertcat(sum(ctx.motor_current), 0, 0))

    m = tso.Model(veh, [MotorLag(), BatterySag(), CurrentProbe()])
    lay = m.layout
    x = m.make_state(euler_zxy_deg=(90.0, 0.0, 0.0), rotor_speed=700.0)
    d = np.array([0.35, 0.6, 0.45, 0.5])
    x[lay.slice("motor_lag")] = d
    u = np.array([0.9, 0.1, 0.8, 0.2])
    Rb = 0.08
    p = [0.04, Rb, 0.0]
    Kv, Ra, Vb = veh.back_emf_constant, veh.resistance, veh.battery_voltage
    sig = x[lay.slice("rotor_speed")]
    V = (Vb + Rb * Kv * np.dot(d, sig) / Ra) / (1 + Rb * np.sum(d ** 2) / Ra)
    i = (d * V - Kv * sig) / Ra
    out = m.eval_outputs(x, u, np.zeros(3), p)
    assert np.allclose(np.ravel(out["current"]), i, rtol=1e-12)
    assert float(np.ravel(out["power"])[0]) == pytest.approx(float(np.sum(d * V * i)), rel=1e-12)
    bd = dict(zip(m.breakdown_names, m.breakdown(x, u, np.zeros(3), p)))
    assert float(bd["force_current_probe"][0]) == pytest.approx(float(np.sum((d * Vb - Kv * sig) / Ra)), rel=1e-12)
