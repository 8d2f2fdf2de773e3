"""Linearisation: exact Jacobians against finite differences, python-control agreement, modes."""
import math

import control
import numpy as np
import pytest
from scipy.optimize import fsolve

import tailsitter_opt as tso
from tailsitter_opt.analysis.linear import attitude_error_maps
from tailsitter_opt.model import attitude as att


@pytest.fixture(scope="module")
def model():
    return tso.Model(tso.load_vehicle())


@pytest.fixture(scope="module")
def tp12(model):
    tp = tso.trim(model, 12.0)
    assert tp.feasible
    return tp


@pytest.fixture(scope="module")
def tp90(model):
    return tso.trim(model, 90.0)


def _x_of_dz(model, tp, dz):
    """State for an attitude-error deviation dz, with the exact exponential map."""
    x0 = tp.state
    dth = dz[6:9]
    a = np.linalg.norm(dth)
    qe = np.r_[math.cos(a / 2), (math.sin(a / 2) / a if a > 0 else 0.5) * dth]
    q = att.quat_multiply(x0[6:10], qe)
    return np.r_[x0[0:6] + dz[0:6], q, x0[10:] + dz[9:]]


def _f_err(model, tp, dz, u):
    x = _x_of_dz(model, tp, dz)
    xd = model.xdot(x, u)
    return np.r_[xd[0:6], x[10:13], xd[10:]]   # dtheta_dot = omega along single-coordinate perturbations


@pytest.mark.parametrize("which", ["tp12", "tp90"])
def test_exact_jacobians_match_central_differences(model, which, request):
    tp = request.getfixturevalue(which)
    sys_ = tso.linearize(model, tp)
    n = model.nx - 1
    A_fd = np.zeros((n, n))
    B_fd = np.zeros((n, model.nu))
    for j in range(n):
        # step 1e-5: at 1e-6 the roundoff of the rotor torques (terms ~1e4 rad/s^2 cancelling to 0)
        # is ~5e-8 per ulp of the trim state, above the 1e-5 relative tolerance of small entries
        h = 1e-5 * (100.0 if sys_.state_labels[j].startswith("sigma") else 1.0)
        e = np.zeros(n)
        e[j] = h
        A_fd[:, j] = (_f_err(model, tp, e, tp.input) - _f_err(model, tp, -e, tp.input)) / (2 * h)
    for j in range(model.nu):
        e = np.zeros(model.nu)
        e[j] = 1e-6
        z0 = np.zeros(n)
        B_fd[:, j] = (_f_err(model, tp, z0, tp.input + e) - _f_err(model, tp, z0, tp.input - e)) / 2e-6
    A, B = np.asarray(sys_.A), np.asarray(sys_.B)
    scaleA = np.maximum(np.abs(A).max(axis=0, keepdims=True), 1e-4 * np.abs(A).max())  # per column, floor
    assert np.max(np.abs(A - A_fd) / scaleA) < 1e-5
    assert np.max(np.abs(B - B_fd)) < 1e-5 * np.abs(B).max()


def test_python_control_linearize_agrees(model, tp12):
    io = tso.as_iosystem(model)
    assert isinstance(io, control.NonlinearIOSystem)
    lin = control.linearize(io, tp12.state, np.r_[tp12.input, 0.0, 0.0, 0.0])
    G, H = attitude_error_maps(model, tp12.state)
    assert np.allclose(H @ G, np.eye(model.nx - 1))
    sys_ = tso.linearize(model, tp12, wind_inputs=True)
    A_pc = H @ np.asarray(lin.A) @ G
    B_pc = H @ np.asarray(lin.B)
    A, B = np.asarray(sys_.A), np.asarray(sys_.B)
    # python-control differentiates by forward differences (eps 1e-6): agreement to ~1e-5 relative
    assert np.max(np.abs(A - A_pc)) < 1e-4 * np.abs(A).max()
    assert np.max(np.abs(B - B_pc)) < 1e-4 * np.abs(B).max()
    # the quaternion model has one more zero eigenvalue (the unit-norm direction) than ours
    nz_q = np.sum(np.abs(np.linalg.eigvals(np.asarray(lin.A))) < 1e-6)
    nz_e = np.sum(np.abs(np.linalg.eigvals(A)) < 1e-6)
    assert nz_e == 4       # three positions and the heading
    assert nz_q == nz_e + 1


def test_signals_named_and_no_spurious_mode(model, tp12):
    sys_ = tso.linearize(model, tp12, position=False)
    assert isinstance(sys_, control.StateSpace)
    assert sys_.state_labels[:6] == ["v_n", "v_e", "v_d", "dtheta_x", "dtheta_y", "dtheta_z"]
    assert sys_.input_labels == ["pwm_1", "pwm_2", "pwm_3", "pwm_4"]
    assert sys_.output_labels[-3:] == ["airspeed", "alpha", "beta"]
    lam = np.linalg.eigvals(np.asarray(sys_.A))
    assert np.sum(np.abs(lam) < 1e-6) == 1   # heading only
    # output rows: the airspeed row is the velocity direction (alpha = pitch in level flight)
    C = np.asarray(sys_.C)
    iv = [sys_.state_labels.index(s) for s in ("v_n", "v_e", "v_d")]
    assert np.allclose(C[-3, iv], [1.0, 0.0, 0.0], atol=1e-6)


def test_longitudinal_lateral_split_is_exact(model, tp12):
    full = tso.linearize(model, tp12)
    lon = tso.linearize(model, tp12, subset="longitudinal")
    lat = tso.linearize(model, tp12, subset="lateral")
    assert lon.nstates + lat.nstates == full.nstates
    assert lon.input_labels == ["pwm_sym_14", "pwm_sym_23"] and lat.input_labels == ["pwm_anti_14", "pwm_anti_23"]
    ev = np.sort_complex(np.linalg.eigvals(np.asarray(full.A)))
    ev2 = np.sort_complex(np.r_[np.linalg.eigvals(np.asarray(lon.A)), np.linalg.eigvals(np.asarray(lat.A))])
    assert np.allclose(ev, ev2, atol=1e-7)
    # a non-symmetric trim refuses the split
    slip = tso.trim(model, 20.0, sideslip_deg=5.0)
    with pytest.raises(ValueError, match="symmetric"):
        tso.linearize(model, slip, subset="longitudinal")


def test_residualised_motor_states_match_quasi_static_rotors(model, tp12):
    red = tso.linearize(model, tp12, motor_states=False, position=False)
    assert not any(s.startswith("sigma") for s in red.state_labels)
    # independent check: step one duty, solve sigma_dot = 0 for the rotor speeds, compare accelerations
    h = 1e-5
    u = tp12.input.copy()
    u[1] += h
    x = tp12.state.copy()

    def rotor_eq(sig):
        xx = x.copy()
        xx[13:17] = sig
        return model.xdot(xx, u)[13:17]
    sig = fsolve(rotor_eq, x[13:17], xtol=1e-13)
    xx = x.copy()
    xx[13:17] = sig
    dx = (model.xdot(xx, u) - model.xdot(tp12.state, tp12.input)) / h
    B = np.asarray(red.B)[:, 1]
    iv = [red.state_labels.index(s) for s in ("v_n", "v_d", "omega_x", "omega_y", "omega_z")]
    ref = dx[[3, 5, 10, 11, 12]]
    assert np.allclose(B[iv], ref, rtol=1e-3, atol=1e-3 * np.abs(ref).max())


def test_modal_analysis(model, tp12):
    sys_ = tso.linearize(model, tp12, position=False)
    ma = tso.modal_analysis(sys_)
    lam = ma.eigenvalues
    assert len(lam) == sys_.nstates and len(ma.names) == sys_.nstates
    cpx = np.abs(lam.imag) > 1e-9
    assert np.allclose(ma.zeta[cpx], -lam.real[cpx] / np.abs(lam[cpx]))
    assert np.allclose(ma.wn, np.abs(lam), atol=1e-8)
    # the four fastest modes are the rotors (time constant ~50 ms)
    fast = np.argsort(lam.real)[:4]
    assert all(ma.names[k].startswith("sigma") for k in fast)
    assert np.all(-1 / lam.real[fast] < 0.1)
    assert ma.controllability_rank == sys_.nstates
    # an added uncontrolled state is found
    A = np.block([[np.asarray(sys_.A), np.zeros((sys_.nstates, 1))], [np.zeros((1, sys_.nstates)), -np.ones((1, 1))]])
    B = np.vstack([np.asarray(sys_.B), np.zeros((1, 4))])
    ma2 = tso.modal_analysis(control.ss(A, B, np.eye(A.shape[0]), 0))
    assert ma2.controllability_rank == sys_.nstates
    d = ma.to_dict()
    assert len(d["eigenvalues"]) == sys_.nstates and len(d["eigenvalues"][0]) == 2


def test_refuses_turns_in_wind_and_infeasible_points(model):
    # a turn is linearised in the turning frame (below), but only in still air: a steady earth
    # wind is not steady in a rotating frame
    turn = tso.trim(model, 20.0, turn_rate_dps=15.0, wind=[2.0, 0.0, 0.0])
    assert turn.feasible, turn.reason
    with pytest.raises(ValueError, match="turn"):
        tso.linearize(model, turn)
    bad = tso.trim(model, 0.0)
    with pytest.raises(ValueError, match="infeasible"):
        tso.linearize(model, bad)


def test_linearize_curve(model):
    curve = tso.trim_curve(model, [0.0, 45.0, 90.0])
    out = tso.linearize(model, curve)
    assert out[0] is None and all(isinstance(s, control.StateSpace) for s in out[1:])


@pytest.mark.parametrize("poles, word", [((-1.0, -2.0), "asymptotically stable"),
                                         ((-1.0, 0.0), "marginally stable (1 zero modes"),
                                         ((-1.0, 0.0, 0.5), "unstable (1 modes")])
def test_stability_classification(poles, word):
    import control
    n = len(poles)
    sys = control.ss(np.diag(poles), np.ones((n, 1)), np.eye(n), np.zeros((n, 1)),
                     states=[f"s{i}" for i in range(n)])
    ma = tso.modal_analysis(sys)
    assert ma.stability.startswith(word), ma.stability
    assert ma.stable == (word == "asymptotically stable")


@pytest.mark.parametrize("pitch, rate, climb", [(20.0, 20.0, 0.0), (30.0, -15.0, 3.0)])
def test_turn_linearisation_matches_python_control_in_the_turning_frame(model, pitch, rate, climb):
    """A steady coordinated turn is an equilibrium of the model in the frame turning with it;
    our exact Jacobians agree with python-control's finite differences of that system."""
    from tailsitter_opt.analysis.linear import _turn_state
    tp = tso.trim(model, pitch, turn_rate_dps=rate, flight_path_deg=climb)
    assert tp.feasible, tp.reason
    io = tso.as_iosystem(model, turn_rate_dps=rate)
    x0 = _turn_state(model, tp)
    u0 = np.r_[tp.input, 0.0, 0.0, 0.0]
    xd = io.updfcn(0.0, x0, u0, {})
    lay = model.layout
    # steady in the turning frame: everything but the height of a climbing turn
    steady = [i for i in range(model.nx) if i != lay.index("p_d")]
    assert np.max(np.abs(xd[steady])) < 1e-9
    assert xd[lay.index("p_d")] == pytest.approx(-tp.airspeed_mps * math.sin(math.radians(climb)), abs=1e-9)
    lin = control.linearize(io, x0, u0)
    G, H = attitude_error_maps(model, x0)
    sys_ = tso.linearize(model, tp, wind_inputs=True)
    A, B = np.asarray(sys_.A), np.asarray(sys_.B)
    assert np.max(np.abs(A - H @ np.asarray(lin.A) @ G)) < 1e-4 * np.abs(A).max()
    assert np.max(np.abs(B - H @ np.asarray(lin.B))) < 1e-4 * np.abs(B).max()
    # the horizontal position rotates in the turning frame: a pair +-j Omega, and no unstable
    # mode is created by the frame (the heading and the height stay integrators)
    lam = np.linalg.eigvals(A)
    om = math.radians(abs(rate))
    assert np.min(np.abs(lam - 1j * om)) < 1e-9 and np.min(np.abs(lam + 1j * om)) < 1e-9
    # the straight-flight linearisation is the zero-rate case of the same function
    straight = tso.trim(model, pitch, flight_path_deg=climb)
    io0 = tso.as_iosystem(model)
    lin0 = control.linearize(io0, straight.state, np.r_[straight.input, 0.0, 0.0, 0.0])
    G0, H0 = attitude_error_maps(model, straight.state)
    A0 = np.asarray(tso.linearize(model, straight).A)
    assert np.max(np.abs(A0 - H0 @ np.asarray(lin0.A) @ G0)) < 1e-4 * np.abs(A0).max()


@pytest.mark.parametrize("wind_inputs", [False, True])
def test_residualisation_is_python_controls_matchdc_reduction(model, tp12, wind_inputs):
    # the hand-written residualisation equals control.model_reduction(..., method="matchdc") with the
    # rotor speeds eliminated from the states and the outputs (same order of the remaining states)
    full = tso.linearize(model, tp12, statespace=False, wind_inputs=wind_inputs)
    red = tso.linearize(model, tp12, motor_states=False, statespace=False, wind_inputs=wind_inputs)
    sigma = [k for k, s in enumerate(full.states) if s.startswith("sigma_")]
    assert len(sigma) == 4
    ref = control.model_reduction(full.to_statespace(), elim_states=sigma, elim_outputs=sigma,
                                  method="matchdc", warn_unstable=False)
    assert red.states == [s for k, s in enumerate(full.states) if k not in sigma]
    assert red.outputs == [s for k, s in enumerate(full.outputs) if k not in sigma]
    assert red.inputs == full.inputs
    for name in "ABCD":
        got, want = getattr(red, name), np.asarray(getattr(ref, name))
        assert got.shape == want.shape
        assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max()), name
