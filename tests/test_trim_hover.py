"""Hover trim on any vehicle (issue 21): the same answer from any start point, a regular problem.

At the pitch of zero airspeed (90 deg for a symmetric vehicle) the speed of a pitch condition is a
degenerate root (the horizontal force grows with the square of the speed); the trim is then the
zero-airspeed trim, solved with the pitch as the unknown, where the system is regular.
"""
import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.analysis.trim import get_solver
from tailsitter_opt.analysis.trim_system import build_system

VEHICLES = Path(__file__).resolve().parents[1] / "data" / "vehicles"
FLYABLE = ["zhang2017", "zhang2017_reflexed"]          # the third shipped file is a bench-only twin rotor


def _hexa():
    from test_layout import _hexa as build
    return build(tso.load_vehicle())


def _vehicle(name):
    return _hexa() if name == "hexa" else tso.load_vehicle(VEHICLES / f"{name}.toml")


def _rel(a, b):
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)))


@pytest.mark.parametrize("name", FLYABLE + ["hexa"])
def test_hover_trim_is_the_same_from_any_start_point(name):
    """At 90, 89.9 and 89 deg: feasible, and the same state and duties (1e-6 relative) whether
    solved cold from hover or started from trims at 80, 45 and 20 deg (as found, and scaled by 1.03)."""
    m = tso.Model(_vehicle(name))
    starts = [tso.trim(m, th) for th in (80.0, 45.0, 20.0)]
    assert all(s.feasible for s in starts)
    inits = starts + [dataclasses.replace(s, last_iterate=1.03 * s.last_iterate) for s in starts]
    for th in (90.0, 89.9, 89.0):
        ref = tso.trim(m, th)
        assert ref.feasible, (name, th, ref.reason)
        assert ref.status == "Solve_Succeeded" and ref.residual_norm < 1e-9
        if th == 90.0:
            assert ref.airspeed_mps == 0.0      # symmetric vehicles: hover at exactly zero speed
        for ini in inits:
            tp = tso.trim(m, th, initial=ini)
            assert tp.feasible, (name, th, tp.reason)
            assert _rel(tp.state, ref.state) < 1e-6, (name, th, ini.pitch_deg)
            assert np.max(np.abs(tp.pwm - ref.pwm)) < 1e-6, (name, th, ini.pitch_deg)


def _regularity(model, mode, z, P):
    """(smallest singular value of the constraint Jacobian, smallest eigenvalue of the Lagrangian's
    Hessian on its null space) at the solution ``z`` of the trim NLP of ``mode`` (objective: the
    battery power [W], which the solver scales by a constant)."""
    sysm = build_system(model, mode)
    lam = ca.SX.sym("lam", sysm.g.numel())
    f = sysm.power
    F = ca.Function("F", [sysm.z, sysm.P, lam], [ca.jacobian(sysm.g, sysm.z), ca.gradient(f, sysm.z),
                                                 ca.hessian(f + ca.dot(lam, sysm.g), sysm.z)[0]])
    J, grad, _ = (np.array(a) for a in F(z, P, np.zeros(sysm.g.numel())))
    mult = np.linalg.lstsq(J.T, -grad.ravel(), rcond=None)[0]
    assert np.max(np.abs(J.T @ mult + grad.ravel())) < 1e-8          # a KKT point
    H = np.array(F(z, P, mult)[2])
    _, sv, Vt = np.linalg.svd(J)
    Z = Vt[sv.size:].T
    return float(sv.min()), float(np.linalg.eigvalsh(Z.T @ H @ Z).min())


def test_six_rotor_hover_problems_are_regular():
    """The six-rotor variant (more rotors than conditions): the problem IPOPT solved at 90 deg (the
    zero-airspeed one) and at 89.9 deg (the pitch one) satisfies LICQ and the second-order
    condition (the power objective picks a unique allocation), in few iterations."""
    m = tso.Model(_hexa())
    s = get_solver(m)
    hover = tso.trim(m, 90.0)
    assert hover.solver == "ipopt" and hover.status == "Solve_Succeeded" and hover.iterations <= 20
    Pa = s.params(0.0, airspeed_mps=0.0)
    za = np.r_[np.pi / 2, hover.last_iterate[1:]]
    sv, eig = _regularity(m, "airspeed", za, Pa)
    assert sv > 1e-2 and eig > 1.0
    # the pitch kind at exactly 90 deg is the degenerate one (the force row vanishes at zero speed)
    assert _regularity(m, "pitch", hover.last_iterate, s.params(90.0))[0] < 1e-12
    near = tso.trim(m, 89.9)
    assert near.iterations <= 20
    sv, eig = _regularity(m, "pitch", near.last_iterate, s.params(89.9))
    assert sv > 1e-2 and eig > 1.0


def test_a_two_rotor_vehicle_is_refused_with_its_reason():
    """The bench-only twin rotor has 7 unknowns for 9 conditions: infeasible with the count, and
    IPOPT is not run."""
    tp = tso.trim(tso.load_vehicle(VEHICLES / "tudelft_wt_8in.toml"), 90.0)
    assert not tp.feasible and tp.iterations == 0
    assert "2 rotors cannot trim" in tp.reason and "9 conditions" in tp.reason
