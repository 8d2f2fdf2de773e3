"""Kinematic consistency of a flight log: the logged states must be one motion.

Two checks, each over windows long enough that sensor noise does not dominate, and each only
when the log moves enough to tell:

* **attitude against body rates**: the rates implied by the quaternion's change over a
  window of about 0.24 s, ``omega_q = 2 vec(q_c^* (q_{k+m} - q_{k-m})) / (t_{k+m} - t_{k-m})``,
  against the logged body rates averaged over the same window.  If they disagree, the likely
  mistakes are tried and the one that makes them agree is named: rates in deg/s, a scalar-last
  quaternion ``(x, y, z, w)`` stored in ``q_w..q_z``, an earth-to-body (conjugate) quaternion;
* **position against velocity**: the change of each position axis over about 1 s against the
  integral (trapezoid) of its velocity over the same window.  The ratio of the two names the
  likely mistake: -1 a flipped axis (e.g. the down axis), 1000 millimetres, 100 centimetres,
  3.28 feet.

* **the down position against the altitude command** (the simulator logs ``altitude_cmd``, positive
  down like ``p_d``): a sign flip of ``p_d`` alone in level flight changes no kinematic identity
  (the position is constant, its change zero), but it puts p_d at minus the command; refused when
  the median of ``|p_d + altitude_cmd|`` is under a fifth of that of ``|p_d - altitude_cmd|`` and the latter
  exceeds 1 m (a vehicle tracking its command within a metre is never flagged).

The position check runs over windows of 1 s and, for a slow climb that moves less than 0.2 m in
1 s, of 10 s (applies from 0.5 m rms change per window).  A log of level flight with neither motion
nor an altitude command cannot show a flipped ``p_d`` and is accepted.

A disagreement a usual mistake explains is refused (``ValueError`` naming it); one that none
explains is kept with a warning.  Thresholds: a check applies when the motion's rms over the
windows exceeds 0.05 rad/s (rates) or 0.2 m (position change per window); it fails when the rms
disagreement exceeds half of that motion's rms (and 0.05 rad/s / 0.1 m).  Sensor noise of a good
log (0.2 deg attitude, 0.005 rad/s gyro, 2 cm position) gives disagreements well below those
(about 0.02 rad/s, 0.03 m).
"""
from __future__ import annotations

import warnings

import numpy as np

import tailsitter_opt.model.attitude as att

__all__ = ["check_kinematics"]

_QUAT = ("q_w", "q_x", "q_y", "q_z")
_RATES = ("omega_x", "omega_y", "omega_z")
_AXES = (("p_n", "v_n"), ("p_e", "v_e"), ("p_d", "v_d"))
_UNIT_RATIOS = ((1000.0, "millimetres"), (100.0, "centimetres"), (1 / 0.3048, "feet"), (0.001, "kilometres"))


def _pieces(t):
    dt = np.diff(t)
    brk = np.flatnonzero(dt > 1.5 * np.median(dt)) + 1
    return list(zip(np.r_[0, brk], np.r_[brk, t.size]))


def _window_mean(x, m):
    """Mean of x over [k-m, k+m] for the centres k = m .. N-m-1 (x (N, k))."""
    c = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    return (c[2 * m + 1:] - c[:-2 * m - 1]) / (2 * m + 1)


def _rates_from_quaternion(t, q, m):
    qd = (q[2 * m:] - q[:-2 * m]) / (t[2 * m:] - t[:-2 * m])[:, None]
    qc = q[m:-m]
    return 2.0 * att.quat_multiply(att.quat_conjugate(qc), qd)[:, 1:]


def _rate_pairs(t, Q, W, dt):
    """(rates from the quaternion, logged rates window-averaged) stacked over the pieces."""
    m = max(1, int(round(0.12 / dt)))
    wq, wl = [], []
    for a, b in _pieces(t):
        if b - a > 2 * m + 2:
            wq.append(_rates_from_quaternion(t[a:b], Q[a:b], m))
            wl.append(_window_mean(W[a:b], m))
    if not wq:
        return None, None
    return np.vstack(wq), np.vstack(wl)


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _agree(wq, wl) -> tuple:
    """(disagreement rms, motion rms) of two rate series."""
    return _rms(wq - wl), max(_rms(wq), _rms(wl))


def _bad(e, s, floor) -> bool:
    return e > max(floor, 0.5 * s)


def _check_rates(t, cols, dt, source):
    Q = np.column_stack([cols[c] for c in _QUAT])
    W = np.column_stack([cols[c] for c in _RATES])
    wq, wl = _rate_pairs(t, Q, W, dt)
    if wq is None:
        return
    e, s = _agree(wq, wl)
    if s < 0.05 or not _bad(e, s, 0.05):
        return
    tries = [("body rates look like deg/s; the format wants rad/s", wq, wl / np.degrees(1.0))]
    for what, qq in (("the quaternion looks scalar-last (x, y, z, w stored in q_w..q_z); the format wants "
                      "scalar first (w, x, y, z)", Q[:, [3, 0, 1, 2]]),
                     ("the quaternion looks earth-to-body (the conjugate); the format wants body-to-earth",
                      att.quat_conjugate(Q))):
        wq2, wl2 = _rate_pairs(t, qq, W, dt)
        tries.append((what, wq2, wl2))
    for what, a, b in tries:
        e2, s2 = _agree(a, b)
        if not _bad(e2, s2, 0.05) and e2 < 0.5 * e:
            raise ValueError(f"{source}: the attitude and the body rates are not one motion "
                             f"(rms {e:.3g} rad/s apart, rates rms {s:.3g} rad/s): {what}")
    warnings.warn(f"{source}: the attitude and the body rates disagree (the quaternion's change implies rates "
                  f"rms {e:.3g} rad/s away from the logged ones, of rms {s:.3g} rad/s) and no usual mistake explains "
                  f"it; check the quaternion convention (body-to-earth, scalar first) and the rate unit (rad/s)",
                  UserWarning, stacklevel=5)


def _position_pairs(t, p, v, dt, half=0.5):
    m = max(1, int(round(half / dt)))
    dp, iv = [], []
    for a, b in _pieces(t):
        if b - a > 2 * m + 1:
            tt, pp, vv = t[a:b], p[a:b], v[a:b]
            c = np.r_[0.0, np.cumsum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt))]
            dp.append(pp[2 * m:] - pp[:-2 * m])
            iv.append(c[2 * m:] - c[:-2 * m])
    if not dp:
        return None, None
    return np.concatenate(dp), np.concatenate(iv)


def _position_hint(pc, vc, k):
    if abs(k + 1) < 0.3:
        axis = "down axis" if pc == "p_d" else f"{pc[-1]} axis"
        return (f"the {axis} looks flipped: {pc} and {vc} have opposite signs (NED: {pc} positive "
                f"{'down' if pc == 'p_d' else 'north' if pc == 'p_n' else 'east'}, like {vc})")
    for ratio, unit in _UNIT_RATIOS:
        if abs(k / ratio - 1) < 0.2:
            return f"positions look like {unit} (change {k:.4g} x the velocity's integral); the format wants metres"
    return None


def _check_positions(t, cols, dt, source):
    for pc, vc in _AXES:
        p, v = np.asarray(cols[pc], float), np.asarray(cols[vc], float)
        # 1 s windows, then 10 s windows: a slow climb or descent moves less than 0.2 m in 1 s
        for half, motion in ((0.5, 0.2), (5.0, 0.5)):
            dp, iv = _position_pairs(t, p, v, dt, half)
            if dp is None:
                break
            s = max(_rms(dp), _rms(iv))
            e = _rms(dp - iv)
            if s < motion or not _bad(e, s, 0.1):
                continue
            k = float(np.dot(dp, iv) / np.dot(iv, iv)) if np.dot(iv, iv) > 0 else float("inf")
            fits = np.isfinite(k) and _rms(dp - k * iv) < 0.3 * _rms(dp)
            hint = _position_hint(pc, vc, k) if fits else None
            msg = (f"{source}: position and velocity are not one motion on '{pc}' (its change over "
                   f"{2 * half:g} s differs from the integral of '{vc}' by rms {e:.3g} m, of rms {s:.3g} m)")
            if hint:
                raise ValueError(f"{msg}: {hint}")
            warnings.warn(f"{msg} and no usual mistake explains it (an estimator's position and velocity need not "
                          f"agree exactly); check their units (m, m/s) and signs (NED)", UserWarning, stacklevel=5)
            break


def _check_altitude_command(cols, source):
    """``p_d`` against the logged altitude command (positive down, as p_d): a flipped sign puts
    p_d at minus the command, which no kinematic identity shows in level flight."""
    if "altitude_cmd" not in cols:
        return
    p, c = np.asarray(cols["p_d"], float), np.asarray(cols["altitude_cmd"], float)
    ok = np.isfinite(c)
    if ok.sum() < 10:
        return
    same, flipped = float(np.median(np.abs(p[ok] - c[ok]))), float(np.median(np.abs(p[ok] + c[ok])))
    if same > 1.0 and flipped < 0.2 * same:
        raise ValueError(f"{source}: column 'p_d' looks flipped: it lies at minus 'altitude_cmd' (median "
                         f"|p_d + altitude_cmd| {flipped:.3g} m, |p_d - altitude_cmd| {same:.3g} m); both are "
                         f"positive down (NED), so a vehicle above its origin has p_d < 0")


def check_kinematics(t, columns, source: str = "flight log") -> None:
    """Check that attitude and body rates, position and velocity describe one motion.

    Parameters
    ----------
    t : ndarray (N,)
        Sample times [s], increasing.
    columns : dict of str to ndarray (N,)
        The flight log's columns (``q_w..q_z``, ``omega_x..z``, ``p_n..p_d``, ``v_n..v_d``).
    source : str
        Named in the errors.

    Raises
    ------
    ValueError
        One line naming the columns and the likely mistake (see the module docstring).

    Warns
    -----
    UserWarning
        A disagreement that none of the usual mistakes explains (kept: an estimator's outputs need
        not be exactly consistent, e.g. PX4's ``z`` and ``vz``).
    """
    t = np.asarray(t, float)
    dt = float(np.median(np.diff(t)))
    _check_rates(t, columns, dt, source)
    _check_positions(t, columns, dt, source)
    _check_altitude_command(columns, source)
