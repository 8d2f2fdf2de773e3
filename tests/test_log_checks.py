"""The log readers check units and conventions, not guess them: the sidecar's format and units,
the sample interval, the rotor speeds' range, and that attitude and rates, position and velocity
are one motion.  Each mistake is refused with one line naming it; a good noisy log passes."""
import json

import numpy as np
import pytest

from tailsitter_opt.io.flightlog import read_log, required_columns
from tailsitter_opt.model import attitude as att

RATE = 100.0


def motion(T=12.0, seed=0, noise=True):
    """A rigid-body motion, kinematically exact (quaternion integrated from the body rates at
    1 kHz with RK4, position the integral of an analytic velocity), sampled at 100 Hz, with the
    sensor noise of a good log (0.2 deg attitude, 0.005 rad/s gyro, 2 cm, 2 cm/s)."""
    rng = np.random.default_rng(seed)
    h = 1e-3
    tf = np.arange(0, T, h)
    w = np.column_stack([0.4 * np.sin(0.9 * tf), 0.3 * np.sin(0.5 * tf + 1), 0.25 * np.cos(0.7 * tf)])
    q = np.zeros((tf.size, 4))
    q[0] = att.zxy_to_quat(np.pi / 2, 0.1, 0.3)

    def qdot(qk, wk):
        return 0.5 * att.quat_multiply(qk, np.r_[0.0, wk])
    for k in range(tf.size - 1):
        wm = 0.5 * (w[k] + w[k + 1])
        k1 = qdot(q[k], w[k])
        k2 = qdot(q[k] + 0.5 * h * k1, wm)
        k3 = qdot(q[k] + 0.5 * h * k2, wm)
        k4 = qdot(q[k] + h * k3, w[k + 1])
        q[k + 1] = q[k] + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q[k + 1] /= np.linalg.norm(q[k + 1])
    s = slice(0, None, int(round(1 / (RATE * h))))
    t, q, w = tf[s], q[s], w[s]
    v = np.column_stack([2.0 * np.cos(0.3 * t), 1.5 * np.sin(0.4 * t), 0.8 * np.cos(0.5 * t)])
    p = np.column_stack([2.0 / 0.3 * np.sin(0.3 * t), -1.5 / 0.4 * np.cos(0.4 * t), 0.8 / 0.5 * np.sin(0.5 * t) - 10])
    cols = {c: np.zeros(t.size) for c in required_columns(4) if c != "t"}
    if noise:
        d = np.radians(0.2) * rng.standard_normal((t.size, 3))
        q = att.quat_multiply(q, np.column_stack([np.ones(t.size), d / 2]))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        w = w + 0.005 * rng.standard_normal(w.shape)
        p = p + 0.02 * rng.standard_normal(p.shape)
        v = v + 0.02 * rng.standard_normal(v.shape)
    for i, c in enumerate(("q_w", "q_x", "q_y", "q_z")):
        cols[c] = q[:, i]
    for i, a in enumerate("xyz"):
        cols[f"omega_{a}"] = w[:, i]
    for i, a in enumerate("ned"):
        cols[f"p_{a}"], cols[f"v_{a}"] = p[:, i], v[:, i]
    for i in range(1, 5):
        cols[f"sigma_{i}"] = 600 + 3 * rng.standard_normal(t.size)
        cols[f"pwm_{i}"] = np.full(t.size, 0.5)
    return t, cols


def write(tmp_path, t, cols, meta=None, name="a.csv"):
    """Write the CSV (and sidecar) directly, bypassing the writer's own checks."""
    p = tmp_path / name
    names = ["t", *cols]
    np.savetxt(p, np.column_stack([t] + [cols[n] for n in cols]), delimiter=",", header=",".join(names),
               comments="", fmt="%.10g")
    if meta is not None:
        p.with_suffix(".json").write_text(json.dumps(meta))
    return p


@pytest.fixture(scope="module")
def good():
    return motion()


def test_good_noisy_log_passes(tmp_path, good, veh):
    t, cols = good
    log = read_log(write(tmp_path, t, cols), vehicle=veh)
    assert len(log) == t.size


def _edit(cols, **changes):
    c = dict(cols)
    c.update(changes)
    return c


@pytest.mark.parametrize("mistake, match", [
    ("scalar_last", "quaternion looks scalar-last"),
    ("conjugate", "quaternion looks earth-to-body"),
    ("deg_s", "body rates look like deg/s"),
    ("mm", "positions look like millimetres"),
    ("flip_down", "down axis looks flipped"),
    ("flip_north", "n axis looks flipped"),
    ("ms", "time looks like milliseconds"),
    ("us", "time looks like microseconds"),
    ("rpm", "rotor speeds look like rpm"),
])
def test_convention_mistakes_are_named(tmp_path, good, veh, mistake, match):
    t, c = good
    q = np.column_stack([c[k] for k in ("q_w", "q_x", "q_y", "q_z")])
    if mistake == "scalar_last":
        c = _edit(c, q_w=q[:, 1], q_x=q[:, 2], q_y=q[:, 3], q_z=q[:, 0])
    elif mistake == "conjugate":
        c = _edit(c, q_x=-q[:, 1], q_y=-q[:, 2], q_z=-q[:, 3])
    elif mistake == "deg_s":      # rates under 100 "rad/s": the range check alone would accept them
        c = _edit(c, **{f"omega_{a}": np.degrees(c[f"omega_{a}"]) for a in "xyz"})
    elif mistake == "mm":
        c = _edit(c, **{f"p_{a}": 1000 * c[f"p_{a}"] for a in "ned"})
    elif mistake == "flip_down":
        c = _edit(c, p_d=-c["p_d"])
    elif mistake == "flip_north":
        c = _edit(c, p_n=-c["p_n"])
    elif mistake == "rpm":
        c = _edit(c, **{f"sigma_{i}": c[f"sigma_{i}"] * 60 / (2 * np.pi) for i in range(1, 5)})
    if mistake in ("ms", "us"):
        t = t * (1e3 if mistake == "ms" else 1e6)
    assert mistake != "deg_s" or np.max(np.abs(c["omega_x"])) < 100
    with pytest.raises(ValueError, match=match) as e:
        read_log(write(tmp_path, t, c), vehicle=veh)
    assert "\n" not in str(e.value)


def test_rpm_is_named_without_a_vehicle_too(tmp_path, good):
    t, c = good
    c = _edit(c, **{f"sigma_{i}": c[f"sigma_{i}"] * 60 for i in range(1, 5)})      # 36 000 "rad/s"
    with pytest.raises(ValueError, match="sigma_1.*look like rpm"):
        read_log(write(tmp_path, t, c))


@pytest.mark.parametrize("meta, match", [
    ({"format": "tailsitter_opt.flightlog/1", "units": {"omega_y": "deg/s"}}, "'omega_y' is in 'deg/s'.*rad/s"),
    ({"units": {"t": "ms"}}, "'t' is in 'ms'"),
    ({"units": {"sigma_2": "rpm"}}, "'sigma_2' is in 'rpm'.*2 pi / 60"),
    ({"units": {"p_n": "mm"}}, "'p_n' is in 'mm'"),
    ({"format": "px4.ulog"}, "format is 'px4.ulog'"),
    ({"units": ["rad/s"]}, "'units' must be an object"),
    ([1, 2, 3], "JSON object, it holds a list"),
    ({"unavailable": "sigma_1"}, "'unavailable' must be a list"),
])
def test_sidecar_format_and_units_are_checked(tmp_path, good, meta, match):
    t, c = good
    with pytest.raises(ValueError, match=match):
        read_log(write(tmp_path, t, c, meta=meta))


def test_sidecar_units_in_other_spellings_are_accepted(tmp_path, good):
    t, c = good
    meta = {"format": "tailsitter_opt.flightlog/1", "units": {"omega_x": "rad s^-1", "q_w": "", "t": "s",
                                                              "my_column": "furlongs"}}
    assert len(read_log(write(tmp_path, t, c, meta=meta))) == t.size


def test_unexplained_disagreement_is_warned_not_refused(tmp_path, good):
    """An estimator's position and velocity need not agree exactly: a drift no usual mistake
    explains is kept, with a warning naming the columns."""
    t, c = good
    c = _edit(c, p_d=c["p_d"] + 0.5 * np.sin(2.0 * t))
    with pytest.warns(UserWarning, match="'p_d'.*no usual mistake"):
        read_log(write(tmp_path, t, c))


def test_writer_keeps_what_the_reader_refuses(tmp_path, good):
    """The reader's checks are the reader's: a flight logged at 1 Hz is written (a valid file), and
    reading it says why it is not a usable flight log."""
    from tailsitter_opt.io.flightlog import write_log
    t, c = good
    s = slice(0, None, 100)
    p = write_log(tmp_path / "slow.csv", t[s], {k: v[s] for k, v in c.items()})
    with pytest.raises(ValueError, match="median step of 1 s"):
        read_log(p)
