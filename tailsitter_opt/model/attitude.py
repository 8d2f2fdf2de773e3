"""Attitude kinematics: unit quaternions, direction cosine matrices and ZXY Euler angles.

Every function here works on CasADi symbols (SX/MX/DM) and on numpy arrays alike.  With
numpy input, leading axes are batch axes: a ``(N, 4)`` array of quaternions gives a
``(N, 3, 3)`` array of matrices.

Conventions (reference paper, eqs. 7-13)
-----------------------------------------
* ``R`` rotates body vectors into the earth (NED) frame.
* Quaternions are scalar first, ``q = [eta, eps_x, eps_y, eps_z]``, body-to-earth.
  ``R = I + 2 eta hat(eps) + 2 hat(eps)^2`` (eq. 10) and
  ``qdot = 1/2 [-eps^T ; eta I + hat(eps)] omega`` with ``omega`` the body rate (eq. 9).
* ZXY Euler angles ``(theta, phi, psi)`` = (pitch, roll, yaw):
  ``R = Rz(psi) Rx(phi) Ry(theta)`` (eq. 12).  Extraction (eq. 13):
  ``theta = atan2(-r31, r33)``, ``phi = asin(r32)``, ``psi = atan2(-r12, r22)``.
  The singularity lies at ``phi = +-90 deg`` instead of the ZYX singularity at pitch 90 deg,
  which is where a tail-sitter hovers.  This equals scipy's
  ``Rotation.from_matrix(R).as_euler('ZXY')`` read as ``[psi, phi, theta]``.

Angles are in radians unless a name ends in ``_deg``.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from tailsitter_opt._backend import is_casadi

__all__ = [
    "hat", "vee", "quat_to_dcm", "dcm_to_quat", "quat_derivative", "quat_multiply",
    "quat_conjugate", "zxy_to_dcm", "dcm_to_zxy", "zxy_to_quat", "quat_to_zxy",
    "rot_x", "rot_y", "rot_z", "is_symbolic",
]


def is_symbolic(*args) -> bool:
    """True if any argument is a CasADi matrix (SX, MX or DM).

    Parameters
    ----------
    *args
        Values to inspect.
    """
    return is_casadi(*args)


def _comp(v, i):
    """Component ``i`` of a vector (CasADi column or numpy array with the component last)."""
    if is_symbolic(v):
        return v[i]
    return np.asarray(v, dtype=float)[..., i]


def _mat(rows, symbolic):
    """Build a 3x3 matrix from nested rows of scalars (or numpy batch arrays)."""
    if symbolic:
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    rows = [np.broadcast_arrays(*[np.asarray(e, dtype=float) for e in r]) for r in rows]
    shape = np.broadcast_shapes(*[r[0].shape for r in rows])
    out = np.empty(shape + (len(rows), len(rows[0])))
    for i, r in enumerate(rows):
        for j, e in enumerate(r):
            out[..., i, j] = e
    return out


def _vec(items, symbolic):
    if symbolic:
        return ca.vertcat(*items)
    items = np.broadcast_arrays(*[np.asarray(e, dtype=float) for e in items])
    return np.stack(items, axis=-1)


def _fns(symbolic):
    if symbolic:
        return ca.sin, ca.cos, ca.atan2, ca.asin, ca.sqrt
    return np.sin, np.cos, np.arctan2, lambda x: np.arcsin(np.clip(x, -1.0, 1.0)), np.sqrt


def _entry(R, i, j):
    if is_symbolic(R):
        return R[i, j]
    return np.asarray(R, dtype=float)[..., i, j]


def hat(w):
    """Skew-symmetric matrix with ``hat(a) @ b == cross(a, b)``.

    Parameters
    ----------
    w : array_like (3,) or SX
        The vector a.

    Examples
    --------
    >>> import numpy as np
    >>> bool(np.allclose(hat([1.0, 2.0, 3.0]) @ [4.0, 5.0, 6.0], np.cross([1, 2, 3], [4, 5, 6])))
    True
    """
    s = is_symbolic(w)
    x, y, z = (_comp(w, i) for i in range(3))
    zero = 0 * x
    return _mat([[zero, -z, y], [z, zero, -x], [-y, x, zero]], s)


def vee(S):
    """Inverse of :func:`hat` (uses the antisymmetric part of ``S``).

    Parameters
    ----------
    S : array_like (3, 3) or SX
        A (skew-symmetric) matrix.

    Examples
    --------
    >>> [float(v) for v in vee(hat([1.0, 2.0, 3.0]))]
    [1.0, 2.0, 3.0]
    """
    s = is_symbolic(S)
    return _vec([0.5 * (_entry(S, 2, 1) - _entry(S, 1, 2)),
                 0.5 * (_entry(S, 0, 2) - _entry(S, 2, 0)),
                 0.5 * (_entry(S, 1, 0) - _entry(S, 0, 1))], s)


def quat_to_dcm(q):
    """Body-to-earth rotation matrix of a scalar-first unit quaternion (paper eq. 10).

    Parameters
    ----------
    q : array_like (4,) or SX
        Unit quaternion, body to earth, scalar first (numpy: last axis; batches allowed).

    Examples
    --------
    >>> import numpy as np
    >>> bool(np.allclose(quat_to_dcm([1.0, 0.0, 0.0, 0.0]), np.eye(3)))
    True
    """
    s = is_symbolic(q)
    w, x, y, z = (_comp(q, i) for i in range(4))
    return _mat([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ], s)


def dcm_to_quat(R):
    """Scalar-first unit quaternion of a rotation matrix, with ``eta >= 0``.

    Shepperd's method: the largest of the four candidate divisors is used, so the result is
    accurate for every rotation.  For CasADi input the branch is an ``if_else`` (the result is
    piecewise smooth; do not differentiate it across branch switches).

    Parameters
    ----------
    R : array_like (3, 3) or SX
        Rotation matrix, body to earth (numpy: last two axes).
    """
    s = is_symbolic(R)
    r = [[_entry(R, i, j) for j in range(3)] for i in range(3)]
    tr = r[0][0] + r[1][1] + r[2][2]
    cands = [
        # (divisor^2 * 4, components)
        (1 + tr, lambda d: (d / 4, (r[2][1] - r[1][2]) / d, (r[0][2] - r[2][0]) / d, (r[1][0] - r[0][1]) / d)),
        (1 + 2 * r[0][0] - tr,
            lambda d: ((r[2][1] - r[1][2]) / d, d / 4, (r[0][1] + r[1][0]) / d, (r[0][2] + r[2][0]) / d)),
        (1 + 2 * r[1][1] - tr,
            lambda d: ((r[0][2] - r[2][0]) / d, (r[0][1] + r[1][0]) / d, d / 4, (r[1][2] + r[2][1]) / d)),
        (1 + 2 * r[2][2] - tr,
            lambda d: ((r[1][0] - r[0][1]) / d, (r[0][2] + r[2][0]) / d, (r[1][2] + r[2][1]) / d, d / 4)),
    ]
    if s:
        outs = []
        for c, fn in cands:
            d = 2 * ca.sqrt(ca.fmax(c, 1e-12))
            outs.append(ca.vertcat(*fn(d)))
        k = [c for c, _ in cands]
        q = ca.if_else(ca.logic_and(ca.logic_and(k[0] >= k[1], k[0] >= k[2]), k[0] >= k[3]), outs[0],
            ca.if_else(ca.logic_and(k[1] >= k[2], k[1] >= k[3]), outs[1],
            ca.if_else(k[2] >= k[3], outs[2], outs[3])))
        q = ca.if_else(q[0] < 0, -q, q)
        return q / ca.norm_2(q)
    k = np.stack([np.asarray(c, dtype=float) for c, _ in cands], axis=-1)
    best = np.argmax(k, axis=-1)
    q = np.zeros(best.shape + (4,))
    for idx, (c, fn) in enumerate(cands):
        d = 2 * np.sqrt(np.maximum(np.asarray(c, dtype=float), 1e-12))
        qi = np.stack(np.broadcast_arrays(*fn(d)), axis=-1)
        q = np.where((best == idx)[..., None], qi, q)
    q = np.where(q[..., :1] < 0, -q, q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_derivative(q, omega):
    """Quaternion rate for the body angular rate ``omega`` (paper eq. 9).

    Parameters
    ----------
    q : array_like (4,) or SX
        Unit quaternion, body to earth, scalar first (numpy: last axis; batches allowed).
    omega : array_like (3,) or SX
        Body rates [rad/s].
    """
    s = is_symbolic(q, omega)
    w, x, y, z = (_comp(q, i) for i in range(4))
    p, qq, r = (_comp(omega, i) for i in range(3))
    return _vec([
        0.5 * (-x * p - y * qq - z * r),
        0.5 * (w * p - z * qq + y * r),
        0.5 * (z * p + w * qq - x * r),
        0.5 * (-y * p + x * qq + w * r),
    ], s)


def quat_multiply(a, b):
    """Hamilton product ``a * b`` (scalar first): ``dcm(a*b) = dcm(a) @ dcm(b)``.

    Parameters
    ----------
    a, b : array_like (4,) or SX
        Quaternions, scalar first.
    """
    s = is_symbolic(a, b)
    a0, a1, a2, a3 = (_comp(a, i) for i in range(4))
    b0, b1, b2, b3 = (_comp(b, i) for i in range(4))
    return _vec([
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    ], s)


def quat_conjugate(q):
    """Conjugate (the inverse of a unit quaternion).

    Parameters
    ----------
    q : array_like (4,) or SX
        Unit quaternion, body to earth, scalar first (numpy: last axis; batches allowed).
    """
    s = is_symbolic(q)
    return _vec([_comp(q, 0), -_comp(q, 1), -_comp(q, 2), -_comp(q, 3)], s)


def rot_x(a):
    """Elementary rotation about x by ``a`` (active, body-to-earth sense).

    Parameters
    ----------
    a : float, ndarray or SX
        Angle [rad].
    """
    s = is_symbolic(a)
    sin, cos = _fns(s)[:2]
    c, sn = cos(a), sin(a)
    return _mat([[1 + 0 * c, 0 * c, 0 * c], [0 * c, c, -sn], [0 * c, sn, c]], s)


def rot_y(a):
    """Elementary rotation about y by ``a``.

    Parameters
    ----------
    a : float, ndarray or SX
        Angle [rad].
    """
    s = is_symbolic(a)
    sin, cos = _fns(s)[:2]
    c, sn = cos(a), sin(a)
    return _mat([[c, 0 * c, sn], [0 * c, 1 + 0 * c, 0 * c], [-sn, 0 * c, c]], s)


def rot_z(a):
    """Elementary rotation about z by ``a``.

    Parameters
    ----------
    a : float, ndarray or SX
        Angle [rad].
    """
    s = is_symbolic(a)
    sin, cos = _fns(s)[:2]
    c, sn = cos(a), sin(a)
    return _mat([[c, -sn, 0 * c], [sn, c, 0 * c], [0 * c, 0 * c, 1 + 0 * c]], s)


def zxy_to_dcm(theta, phi, psi):
    """``R = Rz(psi) Rx(phi) Ry(theta)`` from pitch, roll, yaw (paper eq. 12).

    Parameters
    ----------
    theta, phi, psi : float, ndarray or SX
        Pitch, roll and yaw [rad].
    """
    s = is_symbolic(theta, phi, psi)
    sin, cos = _fns(s)[:2]
    ct, st, cp, sp, cy, sy = cos(theta), sin(theta), cos(phi), sin(phi), cos(psi), sin(psi)
    # product written out: Rz(psi) @ Rx(phi) @ Ry(theta)
    return _mat([
        [cy * ct - sy * sp * st, -sy * cp, cy * st + sy * sp * ct],
        [sy * ct + cy * sp * st, cy * cp, sy * st - cy * sp * ct],
        [-cp * st, sp, cp * ct],
    ], s)


def dcm_to_zxy(R):
    """Pitch, roll, yaw ``(theta, phi, psi)`` [rad] of a rotation matrix (eq. 13).

    ``theta, psi`` in (-pi, pi], ``phi`` in [-pi/2, pi/2]; singular at ``phi = +-pi/2``.
    Returns a tuple of three scalars (or numpy arrays over the batch axes).

    Parameters
    ----------
    R : array_like (3, 3) or SX
        Rotation matrix, body to earth (numpy: last two axes).
    """
    s = is_symbolic(R)
    _, _, atan2, asin, _ = _fns(s)
    theta = atan2(-_entry(R, 2, 0), _entry(R, 2, 2))
    phi = asin(_entry(R, 2, 1))
    psi = atan2(-_entry(R, 0, 1), _entry(R, 1, 1))
    return theta, phi, psi


def zxy_to_quat(theta, phi, psi):
    """Unit quaternion of ZXY angles: ``q = qz(psi) * qx(phi) * qy(theta)`` (smooth in the angles).

    Parameters
    ----------
    theta, phi, psi : float, ndarray or SX
        Pitch, roll and yaw [rad].

    Examples
    --------
    >>> import numpy as np
    >>> th, ph, ps = quat_to_zxy(zxy_to_quat(np.radians(80.0), 0.1, -0.2))
    >>> round(float(np.degrees(th)), 9), round(float(ph), 9), round(float(ps), 9)
    (80.0, 0.1, -0.2)
    """
    s = is_symbolic(theta, phi, psi)
    sin, cos = _fns(s)[:2]
    z = 0 * theta if not s else 0
    qz = _vec([cos(psi / 2), z, z, sin(psi / 2)], s) if not s else ca.vertcat(cos(psi / 2), 0, 0, sin(psi / 2))
    qx = _vec([cos(phi / 2), sin(phi / 2), z, z], s) if not s else ca.vertcat(cos(phi / 2), sin(phi / 2), 0, 0)
    qy = _vec([cos(theta / 2), z, sin(theta / 2), z], s) if not s else ca.vertcat(cos(theta / 2), 0, sin(theta / 2), 0)
    return quat_multiply(quat_multiply(qz, qx), qy)


def quat_to_zxy(q):
    """Pitch, roll, yaw [rad] of a scalar-first quaternion.

    Parameters
    ----------
    q : array_like (4,) or SX
        Unit quaternion, body to earth, scalar first (numpy: last axis; batches allowed).
    """
    return dcm_to_zxy(quat_to_dcm(q))
