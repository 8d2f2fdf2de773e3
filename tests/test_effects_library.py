"""The candidate effects of the sim-to-real diagnosis: structure, neutrality, physics, recovery."""
import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.model import effects_library as el
from tailsitter_opt.model.effects import Effect, HForce


@pytest.fixture(scope="module")
def base(veh):
    return tso.Model(veh)


def _states(model, rng, n=5):
    xs = []
    for _ in range(n):
        eul = (rng.uniform(10, 95), rng.uniform(-15, 15), rng.uniform(-30, 30))
        x = model.make_state(position=(0, 0, -rng.uniform(0.3, 5)), velocity=rng.uniform(-6, 6, 3),
                             euler_zxy_deg=eul, omega=rng.uniform(-1, 1, 3), rotor_speed=rng.uniform(450, 800, 4))
        xs.append((x, rng.uniform(0.3, 0.7, 4), rng.uniform(-3, 3, 3)))
    return xs


def test_library_has_at_least_eight_distinct_effects(veh):
    lib = el.library(vehicle=veh)
    names = [e.name for e in lib]
    assert len(set(names)) == len(names) >= 8
    for req in ("h_force", "slipstream", "rotor_drag", "motor_lag", "battery_sag", "cg_offset", "rotor_scale",
                "aero_scale", "ground_effect"):
        assert req in names
    assert isinstance(lib[names.index("h_force")], HForce)     # reused, not copied
    for e in lib:
        assert isinstance(e, Effect) and e.parameters
        for q in e.parameters:
            assert q.lower < q.upper and q.unit and q.description


def test_unknown_library_name_is_rejected():
    with pytest.raises(ValueError, match="no_such_effect"):
        el.library(["no_such_effect"])


@pytest.mark.parametrize("name", list(el.LIBRARY))
def test_neutral_values_add_nothing_and_truth_values_do(name, veh, base):
    """At its neutral parameters an effect leaves the dynamics unchanged; away from them it
    changes them (so each effect is visible to the diagnosis)."""
    from tailsitter_opt.diagnosis.validation import TRUTH
    e = el.library([name], vehicle=veh)[0]
    m = tso.Model(veh, effects=[e])
    rng = np.random.default_rng(0)
    neutral = el.neutral_values(e)
    truth = np.array([TRUTH[name][q.name] for q in e.parameters])
    changed = 0.0
    for x, u, w in _states(base, rng):
        xe = np.r_[x, m.make_state()[base.nx:]]
        if e.states:
            xe[base.nx:] = e.steady_states(u, None)
        x0 = base.xdot(x, u, w)
        if name == "motor_lag":
            # tau -> 0 is outside the bounds; at steady duty the lag adds nothing either way
            pn = np.array([e.parameters[0].value])
        else:
            pn = np.array([neutral[q.name] for q in e.parameters])
        np.testing.assert_allclose(m.xdot(xe, u, w, pn)[:base.nx], x0, rtol=1e-9, atol=1e-9)
        if e.states:
            xe[base.nx:] = np.asarray(u) * 0.9      # lagging duty
        changed = max(changed, np.max(np.abs(m.xdot(xe, u, w, truth)[:base.nx] - x0)))
    assert changed > 1e-3


def test_effects_are_finite_and_differentiable_at_hover_in_still_air(veh):
    import casadi as ca
    m = tso.Model(veh, effects=el.library(vehicle=veh))
    x = m.make_state(position=(0, 0, 0), rotor_speed=633.0, effect_states=[0.482] * 4)
    J = ca.Function("J", [m.sym.x, m.sym.u, m.sym.w, m.sym.p],
                    [ca.jacobian(m.f(m.sym.x, m.sym.u, m.sym.w, m.sym.p), ca.vertcat(m.sym.x, m.sym.p))])
    Jv = np.asarray(J(x, np.full(4, 0.482), np.zeros(3), m.p0))
    assert np.isfinite(Jv).all()


def test_ground_effect_grows_near_the_ground_and_vanishes_with_vertical_disks(veh):
    e = el.GroundEffect(strength=1.0)
    m = tso.Model(veh, effects=[e])
    bd = lambda x: m.eval_breakdown(x, np.full(4, 0.48))["force_ground_effect"][0]
    low = bd(m.make_state(position=(0, 0, -0.3), rotor_speed=633.0))
    high = bd(m.make_state(position=(0, 0, -3.0), rotor_speed=633.0))
    assert low > 5 * high > 0
    # Cheeseman-Bennett order of magnitude: T (R/4z)^2 with the hub 0.42 m up, 4 rotors
    T = m.eval_outputs(m.make_state(position=(0, 0, -0.3), rotor_speed=633.0), np.full(4, 0.48))["thrust"]
    R = veh.prop_diameter / 2
    expect = np.sum(T) * (R / (4 * np.hypot(0.42, R))) ** 2
    assert low == pytest.approx(expect, rel=0.05)
    level = bd(m.make_state(position=(0, 0, -0.3), euler_zxy_deg=(0, 0, 0), rotor_speed=633.0))
    assert abs(level) < 2e-2 * low           # only the 5 deg rotor tilt remains


def test_cg_offset_moment_is_lever_arm_of_thrust(veh):
    m = tso.Model(veh, effects=[el.CGOffset(dz=0.01)])
    x = m.make_state(rotor_speed=633.0)
    b = m.eval_breakdown(x, np.full(4, 0.482))
    T = b["force_thrust"]
    # c = (0, 0, 0.01): dM = -c x F = (0.01 F_y, -0.01 F_x, 0)
    np.testing.assert_allclose(b["moment_cg_offset"], [0.01 * (T[1] + b["force_aero"][1]),
                                                       -0.01 * (T[0] + b["force_aero"][0]), 0], atol=1e-12)


def test_battery_sag_solves_the_voltage_loop_exactly(veh):
    e = el.BatterySag(internal_resistance=0.1, voltage_offset=-0.5)
    m = tso.Model(veh, effects=[e])
    x = m.make_state(rotor_speed=600.0)
    u = np.array([0.4, 0.5, 0.6, 0.45])
    cur = m.eval_outputs(x, u)["current"]
    V = veh.battery_voltage - 0.5 - 0.1 * np.dot(u, cur)      # the battery equation holds
    np.testing.assert_allclose(cur, (u * V - veh.back_emf_constant * 600.0) / veh.resistance, rtol=1e-10)
