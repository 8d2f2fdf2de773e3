"""ZXY Euler angles and quaternions against scipy's independent implementation."""
import casadi as ca
import numpy as np
from scipy.spatial.transform import Rotation

from tailsitter_opt.model import attitude as att

RNG = np.random.default_rng(7)


def random_quats(n):
    q = Rotation.random(n, random_state=11).as_quat()  # scalar last
    return np.column_stack([q[:, 3], q[:, :3]])


def test_dcm_matches_scipy():
    q = random_quats(200)
    R = att.quat_to_dcm(q)
    R_ref = Rotation.from_quat(np.column_stack([q[:, 1:], q[:, 0]])).as_matrix()
    assert np.abs(R - R_ref).max() < 1e-12


def test_zxy_matches_scipy():
    q = random_quats(500)
    R = att.quat_to_dcm(q)
    theta, phi, psi = att.dcm_to_zxy(R)
    ref = Rotation.from_matrix(R).as_euler("ZXY")  # [psi, phi, theta]
    assert np.abs(np.column_stack([psi, phi, theta]) - ref).max() < 1e-9


def test_zxy_to_dcm_matches_scipy_and_roundtrips():
    n = 300
    theta = RNG.uniform(-np.pi, np.pi, n)
    phi = RNG.uniform(-np.radians(85), np.radians(85), n)  # away from the phi = +-90 deg singularity
    psi = RNG.uniform(-np.pi, np.pi, n)
    R = att.zxy_to_dcm(theta, phi, psi)
    R_ref = Rotation.from_euler("ZXY", np.column_stack([psi, phi, theta])).as_matrix()
    assert np.abs(R - R_ref).max() < 1e-12
    th2, ph2, ps2 = att.dcm_to_zxy(R)
    assert np.abs(np.column_stack([th2 - theta, ph2 - phi, ps2 - psi])).max() < 1e-9
    q = att.zxy_to_quat(theta, phi, psi)
    assert np.abs(att.quat_to_dcm(q) - R).max() < 1e-12


def test_hover_is_pitch_90_and_nose_up():
    R = att.zxy_to_dcm(np.radians(90), 0.0, 0.0)
    assert np.allclose(R @ [1, 0, 0], [0, 0, -1])  # body x points up (-z NED)
    theta, phi, psi = att.dcm_to_zxy(R)
    assert np.isclose(np.degrees(theta), 90) and abs(phi) < 1e-12 and abs(psi) < 1e-12


def test_dcm_to_quat_roundtrip_numpy_and_casadi():
    q = random_quats(200)
    q = np.where(q[:, :1] < 0, -q, q)
    q2 = att.dcm_to_quat(att.quat_to_dcm(q))
    assert np.abs(q2 - q).max() < 1e-10
    Rs = ca.SX.sym("R", 3, 3)
    f = ca.Function("f", [Rs], [att.dcm_to_quat(Rs)])
    for qi in q[:20]:
        assert np.abs(np.asarray(f(att.quat_to_dcm(qi))).ravel() - qi).max() < 1e-10


def test_symbolic_and_numeric_agree():
    qs, ws = ca.SX.sym("q", 4), ca.SX.sym("w", 3)
    f = ca.Function("f", [qs, ws], [att.quat_derivative(qs, ws), ca.vec(att.quat_to_dcm(qs))])
    q = random_quats(1)[0]
    w = RNG.normal(size=3)
    qd, Rv = f(q, w)
    assert np.allclose(np.asarray(qd).ravel(), att.quat_derivative(q, w))
    assert np.allclose(np.asarray(Rv).reshape(3, 3, order="F"), att.quat_to_dcm(q))


def test_quaternion_kinematics_is_R_hat_omega():
    # d/dt R(q) = R hat(omega) (eq. 6), checked by finite differences of eq. 9
    q = random_quats(1)[0]
    w = RNG.normal(size=3)
    h = 1e-6
    qd = att.quat_derivative(q, w)
    dR = (att.quat_to_dcm(q + h * qd) - att.quat_to_dcm(q - h * qd)) / (2 * h)
    assert np.abs(dR - att.quat_to_dcm(q) @ att.hat(w)).max() < 1e-8


def test_hat_vee():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    assert np.allclose(att.hat(a) @ b, np.cross(a, b))
    assert np.allclose(att.vee(att.hat(a)), a)
