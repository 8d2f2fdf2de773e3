"""The state layout: one description of the state vector, for any number of rotors."""
from __future__ import annotations

import doctest
import importlib

import numpy as np
import pytest
from scipy.optimize import brentq

import tailsitter_opt as tso
from tailsitter_opt.model.layout import StateLayout
from tailsitter_opt.model.vehicle import Rotor, _motor_frame


def test_layout_matches_the_models_state_names(model):
    assert model.layout.labels == model.state_names
    assert model.layout.nx == model.nx
    assert model.layout.units == model.state_units


def test_pack_unpack_round_trip_and_named_errors():
    lay = StateLayout.for_rotors(4, dynamic_current=True, effect_states=[("motor_lag", ("a", "b", "c", "d"))])
    rng = np.random.default_rng(0)
    x = rng.normal(size=lay.nx)
    assert np.array_equal(lay.pack(lay.unpack(x)), x)
    batch = rng.normal(size=(5, lay.nx))
    assert lay.unpack(batch)["current"].shape == (5, 4)
    with pytest.raises(KeyError, match="unknown state block"):
        lay.pack(rotorspeed=1.0)
    with pytest.raises(ValueError, match="'quaternion' needs 4"):
        lay.pack(quaternion=[1, 0, 0])
    with pytest.raises(ValueError, match="layout has"):
        lay.unpack(np.zeros(3))


def test_unpack_of_a_casadi_column_gives_symbolic_blocks(model):
    import casadi as ca
    blocks = model.layout.unpack(model.sym.x)
    assert isinstance(blocks["quaternion"], ca.SX) and blocks["quaternion"].shape == (4, 1)


def _hexa(veh):
    """The default vehicle with six rotors on a circle (alternating spin), same mass."""
    rotors = []
    for k in range(6):
        a = 2 * np.pi * (k + 0.5) / 6
        pos = np.array([0.12, 0.22 * np.cos(a), 0.22 * np.sin(a)])
        rotors.append(Rotor(pos, 1 if k % 2 == 0 else -1, 0.0, _motor_frame(pos, 0.0)))
    return veh.replace(rotors=tuple(rotors))


def test_a_six_rotor_vehicle_hovers_where_six_thrusts_carry_the_weight(veh):
    """Nothing in the model assumes four rotors: with six untilted rotors, hover needs each to
    carry a sixth of the weight, and the state has six rotor speeds."""
    hexa = _hexa(veh)
    m = tso.Model(hexa)
    assert m.layout.n_rotors == 6 and m.nu == 6 and m.nx == 13 + 6
    def thrust_excess(sig):
        x = m.make_state(euler_zxy_deg=(90, 0, 0), rotor_speed=sig)
        return m.eval_outputs(x, np.zeros(6))["thrust"].sum() - hexa.weight
    sig = brentq(thrust_excess, 100.0, 2000.0)
    x = m.make_state(euler_zxy_deg=(90, 0, 0), rotor_speed=sig)
    # the duty that holds that rotor speed: the rotor-speed derivative vanishes
    def spin_up(u):
        return m.xdot(x, np.full(6, u))[m.layout.rotor_speed][0]
    u = brentq(spin_up, 0.05, 1.0)
    xd = m.xdot(x, np.full(6, u))
    blocks = m.layout.unpack(xd)
    assert np.abs(blocks["velocity"]).max() < 1e-9      # forces balance
    assert np.abs(blocks["omega"]).max() < 1e-9         # moments balance (alternating spins)
    assert np.abs(blocks["rotor_speed"]).max() < 1e-6   # every rotor in steady state
    assert np.allclose(m.eval_outputs(x, np.full(6, u))["thrust"], hexa.weight / 6, rtol=1e-9)


@pytest.mark.parametrize("module", ["tailsitter_opt.model.layout", "tailsitter_opt.model.attitude",
                                    "tailsitter_opt._backend", "tailsitter_opt.model.file_fields", "tailsitter_opt"])
def test_doctests(module):
    res = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert res.attempted > 0 and res.failed == 0


def test_stack_assembles_every_block_by_name_numeric_and_casadi():
    import casadi as ca
    lay = StateLayout((("a", ("a1", "a2"), ("-",) * 2), ("b", ("b",), ("-",)), ("c", ("c1", "c2", "c3"), ("-",) * 3)))
    x = lay.stack(c=[7.0, 8.0, 9.0], a=np.array([1.0, 2.0]), b=3.0)      # any keyword order
    assert x.dtype == float and np.array_equal(x, [1.0, 2.0, 3.0, 7.0, 8.0, 9.0])
    s = ca.SX.sym("s", 2)
    y = lay.stack({"a": s, "b": 3.0}, c=[s[1], 0.5, s[0] * 2])
    assert isinstance(y, ca.SX) and y.shape == (6, 1)
    f = ca.Function("f", [s], [y])
    assert np.array_equal(np.asarray(f([1.0, 2.0])).ravel(), [1.0, 2.0, 3.0, 2.0, 0.5, 2.0])
    assert np.array_equal(np.asarray(lay.unpack(f([1.0, 2.0]).full().ravel())["c"]), [2.0, 0.5, 2.0])
    with pytest.raises(KeyError, match=r"missing \['b'\]"):
        lay.stack(a=s, c=[1, 2, 3])
    with pytest.raises(KeyError, match=r"unknown \['d'\]"):
        lay.stack(a=s, b=1.0, c=[1, 2, 3], d=0.0)
    with pytest.raises(ValueError, match="block 'c' needs 3 entries, got 2"):
        lay.stack(a=s, b=1.0, c=s)


def test_controller_hand_offs_are_their_layouts(model):
    from tailsitter_opt.sim.controller import Controller
    from tailsitter_opt.sim.robust import OUTER_LAYOUT, OUTER_STATES, RobustController
    assert OUTER_LAYOUT.labels == list(OUTER_STATES)
    for ctrl in (Controller(model, 0.004), RobustController(model, 0.004)):
        assert ctrl.function.size1_out(1) == ctrl.state_layout.nx == ctrl.nc
        assert ctrl.function.size1_out(2) == ctrl.diag_layout.nx == len(ctrl.diag_names)
        assert ctrl.diag_names == ctrl.diag_layout.labels
