"""PX4 ULog flight logs, read into the flight-log format.

PX4 ULog (optional extra ``ulog``: ``pip install tailsitter_opt[ulog]``, i.e. pyulog)
    :func:`read_ulog` reads ``vehicle_local_position`` (position, velocity NED),
    ``vehicle_attitude`` (quaternion), ``vehicle_angular_velocity`` (or ``sensor_combined``
    gyro), ``esc_status`` (rotor RPM), ``actuator_motors`` (normalised motor commands; else
    ``actuator_outputs`` PWM in microseconds, mapped with ``pwm_range``), and where present
    ``battery_status`` (voltage, current) and ``wind`` / ``wind_estimate``; everything is
    interpolated linearly onto a uniform grid (``rate``, default 100 Hz) over the span all the
    required topics cover (motor commands: their zero-order-hold mean over each row's interval),
    and returned as a :class:`~tailsitter_opt.flightlog.FlightLog`.

    Tail-sitter frames.  PX4 reports a tail-sitter's attitude and rates in its *multicopter*
    frame: ``x`` out of the belly (the direction of forward flight in hover), ``y`` right wing,
    ``z`` along the thrust axis pointing down in hover.  This package's body frame has ``x`` along
    the thrust axis (nose, up in hover), ``y`` right wing, ``z`` belly.  So
    ``x_pkg = -z_mc``, ``y_pkg = y_mc``, ``z_pkg = x_mc``: ``R_pkg = R_mc A`` and
    ``omega_pkg = A^T omega_mc`` with ``A = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]``.  Pass
    ``frame="fixed_wing"`` if the log's body frame is already nose-forward (x along the thrust
    axis, z belly), i.e. this package's frame.

    Rotor order.  ``motor_map[i]`` is the PX4 motor index of this package's rotor ``i + 1``
    (default identity); check it against the vehicle file's rotor positions.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt.io.flightlog import FlightLog, validate

__all__ = ["read_ulog", "MC_TO_PKG"]

#: rows = this package's body axes in the PX4 multicopter frame of a tail-sitter (v_mc = A v_pkg)
MC_TO_PKG = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


# ============================================================================ PX4 ULog
def _topic(ulog, name, multi=0):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == multi:
            return d
    return None


def _field(d, *names):
    for n in names:
        if n in d.data:
            return np.asarray(d.data[n], float)
    return None


def _times(d):
    """Sample times [s] of a topic: ``timestamp_sample`` (when the sensor sample was taken) where
    the topic has it and it is set, else ``timestamp`` (publication time)."""
    ts = d.data.get("timestamp_sample")
    if ts is not None and np.all(ts > 0):
        return np.asarray(ts, float) * 1e-6
    return np.asarray(d.data["timestamp"], float) * 1e-6


def _continuous_quaternions(q):
    """Flip the signs of the rows of ``q`` (N, 4) so that consecutive quaternions lie in the same
    hemisphere (q and -q are the same attitude; linear interpolation needs them on one side)."""
    q = np.array(q, float)
    s = np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]))
    s[s == 0] = 1.0
    q[1:] *= np.cumprod(s)[:, None]
    return q


def _held_mean(ts, v, t, dt):
    """Mean over ``[t_k, t_k + dt]`` of the command ``v`` held from each sample time ``ts`` to the
    next (zero-order hold; before the first sample the first value).  ``ts`` sorted [s]."""
    c = np.concatenate([[0.0], np.cumsum(v[:-1] * np.diff(ts))])     # integral from ts[0] to ts[j]

    def integral(tq):
        j = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, ts.size - 1)
        return c[j] + v[j] * (tq - ts[j])

    return (integral(t + dt) - integral(t)) / dt


def _esc_index(es, motor):
    """ESC slot of PX4 motor index ``motor`` (0-based): the slot whose ``actuator_function`` is
    Motor<motor+1> (PX4 code 101 + motor) where the log reports the functions, else ``motor``."""
    for k in range(8):
        f = es.data.get(f"esc[{k}].actuator_function")
        if f is None:
            return motor
        if f.size and int(np.median(f)) == 101 + motor:
            return k
    return motor


def read_ulog(path, rate: float | None = None, frame: str = "multicopter", motor_map=(0, 1, 2, 3),
              pwm_range=(1000.0, 2000.0), t_start=None, t_end=None) -> FlightLog:
    """Convert a PX4 ULog file into a flight log (see the module docstring).

    Sample times are each topic's ``timestamp_sample`` where it has one (attitude, rates,
    position), else ``timestamp``.  States are interpolated linearly; the motor commands, which
    PX4 holds from one output to the next, are averaged over each row's interval
    ``[t_k, t_k + 1/rate)`` (the flight-log format holds row k's input until row k+1; a linear
    interpolation at ``t_k`` would bias the rotor dynamics when PX4 commands faster than ``rate``).
    Quaternion signs are made continuous before interpolation.
    ESC slots are matched to motors by ``esc[k].actuator_function`` where the log has it.
    ``actuator_motors.control`` NaN (PX4: motor stopped / disarmed) is read as 0.

    Parameters
    ----------
    path : path to a ``.ulg`` file
    rate : float [Hz], optional   output sample rate; default: the slowest state topic's rate
                  (position, attitude, rates, ESC), so that every row is measured, not interpolated
    frame : {"multicopter", "fixed_wing"}   the log's body frame (tail-sitter convention)
    motor_map : 4 ints   PX4 motor index of rotors 1..4
    pwm_range : (min, max) [us]   PWM mapped to duty 0..1 (``actuator_outputs`` only)
    t_start, t_end : float [s], optional   time window (log time: ULog timestamps in seconds)

    Returns
    -------
    FlightLog   ``t`` [s] from 0; ``meta["log_time_offset_s"]`` is the log time of row 0 [s],
                ``meta["topic_rates_hz"]`` the median sample rate [Hz] of each topic used.

    Warns
    -----
    UserWarning   ``rate`` is faster than a state topic (position, attitude, rates, ESC): those
                  rows are interpolated, their noise correlated from row to row.

    Raises
    ------
    ImportError   pyulog is not installed
    ValueError    a required topic or field is missing (named)
    """
    try:
        from pyulog import ULog
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("reading PX4 ULog files needs pyulog: pip install 'tailsitter_opt[ulog]'") from e
    if frame not in ("multicopter", "fixed_wing"):
        raise ValueError(f"frame must be 'multicopter' or 'fixed_wing', got {frame!r}")
    if rate is not None and not rate > 0:
        raise ValueError(f"rate must be positive [Hz], got {rate!r}")
    if len(motor_map) != 4:
        raise ValueError(f"motor_map needs 4 PX4 motor indices (rotors 1..4), got {list(motor_map)}")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ULog file not found: {path}")
    ulog = ULog(str(path))

    def need(*names):
        for name in names:
            d = _topic(ulog, name)
            if d is not None:
                return d
        alt = " or ".join(f"'{n}'" for n in names)
        raise ValueError(f"{path}: ULog has no topic {alt} (needed for the flight log)")

    def col(d, name, what):
        if name not in d.data:
            raise ValueError(f"{path}: {d.name} has no field '{name}' ({what})")
        return np.asarray(d.data[name], float)

    series = {}
    lp = need("vehicle_local_position")
    tl = _times(lp)
    for src, dst in (("x", "p_n"), ("y", "p_e"), ("z", "p_d"), ("vx", "v_n"), ("vy", "v_e"), ("vz", "v_d")):
        series[dst] = (tl, col(lp, src, "NED position / velocity"))
    va = need("vehicle_attitude")
    ta = _times(va)
    q = np.column_stack([col(va, f"q[{i}]", "attitude quaternion, scalar first") for i in range(4)])
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    av = _topic(ulog, "vehicle_angular_velocity")
    if av is not None:
        tw = _times(av)
        w = np.column_stack([col(av, f"xyz[{i}]", "body rates") for i in range(3)])
        rate_topic = av.name
    else:
        sc = need("vehicle_angular_velocity", "sensor_combined")
        tw = _times(sc)
        w = np.column_stack([col(sc, f"gyro_rad[{i}]", "gyro rates") for i in range(3)])
        rate_topic = sc.name
    if frame == "multicopter":
        R = att.quat_to_dcm(q) @ MC_TO_PKG
        q = att.dcm_to_quat(R)
        w = w @ MC_TO_PKG          # omega_pkg = A^T omega_mc, row-wise
    q = _continuous_quaternions(q)
    for i, n in enumerate(("q_w", "q_x", "q_y", "q_z")):
        series[n] = (ta, q[:, i])
    for i, n in enumerate(("omega_x", "omega_y", "omega_z")):
        series[n] = (tw, w[:, i])
    es = need("esc_status")
    te = _times(es)
    for i, m in enumerate(motor_map):
        k = _esc_index(es, m)
        rpm = col(es, f"esc[{k}].esc_rpm", f"rotor speed of rotor {i + 1}, PX4 motor {m}")
        series[f"sigma_{i + 1}"] = (te, np.abs(rpm) * 2 * math.pi / 60)
    am = _topic(ulog, "actuator_motors")
    if am is not None:
        cmd_topic = am.name
        tm = _times(am)
        for i, m in enumerate(motor_map):
            c = col(am, f"control[{m}]", f"normalised command of rotor {i + 1}")
            series[f"pwm_{i + 1}"] = (tm, np.clip(np.nan_to_num(c, nan=0.0), 0, 1))
    else:
        ao = need("actuator_motors", "actuator_outputs")
        cmd_topic = ao.name
        tm = _times(ao)
        lo, hi = pwm_range
        for i, m in enumerate(motor_map):
            c = col(ao, f"output[{m}]", f"PWM [us] of rotor {i + 1}")
            series[f"pwm_{i + 1}"] = (tm, np.clip((np.nan_to_num(c, nan=lo) - lo) / (hi - lo), 0, 1))
    bs = _topic(ulog, "battery_status")
    if bs is not None:
        tb = _times(bs)
        series["battery_voltage"] = (tb, col(bs, "voltage_v", "battery voltage"))
        if "current_a" in bs.data:
            series["battery_current"] = (tb, np.asarray(bs.data["current_a"], float))
    wd = _topic(ulog, "wind") or _topic(ulog, "wind_estimate")
    if wd is not None:
        tv = _times(wd)
        series["wind_n"] = (tv, col(wd, "windspeed_north", "wind estimate"))
        series["wind_e"] = (tv, col(wd, "windspeed_east", "wind estimate"))
        series["wind_d"] = (tv, np.zeros(tv.size))
    required = ["p_n", "v_n", "q_w", "omega_x", "sigma_1", "pwm_1"]
    t0 = max(series[n][0].min() for n in required)
    t1 = min(series[n][0].max() for n in required)
    if t_start is not None:
        t0 = max(t0, t_start)
    if t_end is not None:
        t1 = min(t1, t_end)
    topic_rates = {}
    for n, src in (("p_n", lp.name), ("q_w", va.name), ("omega_x", rate_topic), ("sigma_1", es.name),
                   ("pwm_1", cmd_topic)):
        ts = series[n][0]
        dts = np.diff(np.sort(ts))
        topic_rates[src] = float(1.0 / np.median(dts)) if dts.size and np.median(dts) > 0 else 0.0
    if rate is None:
        state_rates = [v for k, v in topic_rates.items() if k != cmd_topic and v > 0]
        if not state_rates:
            raise ValueError(f"{path}: cannot tell the state topics' sample rates; pass rate=")
        rate = min(state_rates)
    if not t1 > t0 + 1.0 / rate:
        raise ValueError(f"{path}: the required topics overlap for no time ({t0:.2f}..{t1:.2f} s)")
    t = np.arange(t0, t1, 1.0 / rate)
    slow = {k: v for k, v in topic_rates.items() if k != cmd_topic and v < rate / 1.05}
    if slow:
        warnings.warn(f"{path}: rate {rate:g} Hz is faster than topic(s) " +
                      ", ".join(f"{k} ({v:.3g} Hz)" for k, v in slow.items()) +
                      ": their rows in between are interpolated, not measured, so their noise is correlated "
                      "from row to row (the diagnosis' noise floor assumes independent rows); "
                      "prefer rate <= the slowest state topic's", stacklevel=2)
    cols = {}
    for n, (ts, v) in series.items():
        o = np.argsort(ts, kind="stable")
        if n.startswith("pwm_"):     # held commands: row k gets their mean over [t_k, t_k+1/rate)
            cols[n] = np.clip(_held_mean(ts[o], v[o], t, 1.0 / rate), 0, 1)
        else:
            cols[n] = np.interp(t, ts[o], v[o])
    qn = np.sqrt(sum(cols[c] ** 2 for c in ("q_w", "q_x", "q_y", "q_z")))
    for c in ("q_w", "q_x", "q_y", "q_z"):
        cols[c] = cols[c] / qn
    gaps = validate(t, cols, source=str(path))
    return FlightLog(t - t[0], cols, {"source": f"PX4 ULog {path.name}", "frame": frame,
                                      "motor_map": list(motor_map), "log_time_offset_s": float(t[0]),
                                      "rate_hz": float(rate), "topic_rates_hz": topic_rates}, gaps, str(path))
