"""The flight-log format: round trip and the errors that name a column."""
import numpy as np
import pytest

from tailsitter_opt.io.flightlog import REQUIRED, read_log, write_log


def columns(n=50):
    t = np.arange(n) * 0.01
    cols = {c: np.zeros(n) for c in REQUIRED if c != "t"}
    cols["q_w"] = np.ones(n)
    cols["pwm_1"] = np.full(n, 0.5)
    cols["alpha"] = np.linspace(-0.2, 0.3, n)
    return t, cols


def test_roundtrip_and_no_overwrite(tmp_path):
    t, cols = columns()
    p = write_log(tmp_path / "a.csv", t, cols, meta={"vehicle": {"name": "x"}})
    log = read_log(p)
    assert np.allclose(log.t, t) and np.allclose(log["alpha"], cols["alpha"])
    assert log.meta["units"]["alpha"] == "rad" and log.meta["vehicle"]["name"] == "x"
    with pytest.raises(FileExistsError):
        write_log(p, t, cols)


def test_comment_lines_before_header(tmp_path):
    t, cols = columns()
    p = write_log(tmp_path / "a.csv", t, cols)
    p.write_text("# converted from a PX4 log\n# units: SI\n" + p.read_text())
    log = read_log(p)
    assert len(log) == t.size and np.allclose(log["pwm_1"], 0.5)


@pytest.mark.parametrize("edit, column", [
    (lambda t, c: c.pop("omega_y"), "omega_y"),
    (lambda t, c: c["v_e"].__setitem__(7, np.nan), "v_e"),
    (lambda t, c: t.__setitem__(5, t[3]), "'t'"),
    (lambda t, c: c.__setitem__("alpha", np.degrees(c["alpha"])), "alpha"),
    (lambda t, c: c.__setitem__("pwm_1", c["pwm_1"] * 1000 + 1000), "pwm_1"),
])
def test_bad_log_names_the_column(tmp_path, edit, column):
    t, cols = columns()
    p = write_log(tmp_path / "a.csv", t, cols)
    t2, c2 = columns()
    edit(t2, c2)
    import csv
    names = ["t"] + list(c2)
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(t2.size):
            w.writerow([t2[i]] + [c2[n][i] for n in names[1:]])
    with pytest.raises(ValueError, match=column):
        read_log(p)


def test_time_gap_is_kept_with_a_warning(tmp_path):
    t, cols = columns()
    t[25:] += 1.0
    with pytest.warns(UserWarning, match="gap"):
        p = write_log(tmp_path / "a.csv", t, cols)
    with pytest.warns(UserWarning, match="gap"):
        log = read_log(p)
    assert log.gaps and log.gaps[0][1] - log.gaps[0][0] > 1.0


def test_not_a_flight_log(tmp_path):
    p = tmp_path / "trim.csv"
    p.write_text("pitch_deg,airspeed_mps\n10,13.8\n")
    with pytest.raises(ValueError, match=r"missing required column\(s\) \['t', 'p_n'"):
        read_log(p)
    t, cols = columns(5)
    q = write_log(tmp_path / "a.csv", t, cols)
    lines = q.read_text().splitlines()
    lines[3] = lines[3] + ',"x,y"'
    q.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="rows do not match"):
        read_log(q)


# ---------------------------------------------------------------------------- any rotor count, result protocol
class _FakeModel:
    """Only what FlightLog.states reads: the model's state layout."""
    def __init__(self, n):
        from tailsitter_opt.model.layout import StateLayout
        self.layout = StateLayout.for_rotors(n)


def rotor_columns(n, N=40):
    from tailsitter_opt.io.flightlog import required_columns
    t = np.arange(N) * 0.01
    cols = {c: np.zeros(N) for c in required_columns(n) if c != "t"}
    cols["q_w"] = np.ones(N)
    for i in range(1, n + 1):
        cols[f"sigma_{i}"] = np.full(N, 500.0 + i)
        cols[f"pwm_{i}"] = np.full(N, 0.1 * i)
    cols["p_d"] = -np.linspace(0, 1, N)
    return t, cols


@pytest.mark.parametrize("n", [3, 6])
def test_rotor_count_is_the_logs_own(tmp_path, n):
    t, cols = rotor_columns(n)
    log = read_log(write_log(tmp_path / "a.csv", t, cols))
    assert log.n_rotors == n and log.inputs().shape == (t.size, n)
    X = log.states(_FakeModel(n))
    lay = _FakeModel(n).layout
    assert np.allclose(X[:, lay.rotor_speed], [500.0 + i for i in range(1, n + 1)])
    assert np.allclose(X[:, lay.index("p_d")], cols["p_d"]) and np.allclose(X[:, lay.index("q_w")], 1.0)
    with pytest.raises(ValueError, match=f"flight log has {n} rotor"):
        log.states(_FakeModel(4))


def test_missing_rotor_column_is_named(tmp_path):
    t, cols = rotor_columns(3)
    del cols["sigma_3"]
    with pytest.raises(ValueError, match="sigma_3"):
        write_log(tmp_path / "a.csv", t, cols)


def test_unmeasured_rotor_speeds_are_declared_not_faked(tmp_path):
    """A log whose sidecar lists the rotor speeds as unavailable reads without them; the model
    state needs an estimate passed explicitly; without the sidecar entry the log is refused."""
    t, cols = rotor_columns(4)
    for i in range(1, 5):
        del cols[f"sigma_{i}"]
    with pytest.raises(ValueError, match="sigma_1"):
        write_log(tmp_path / "b.csv", t, cols)
    un = [f"sigma_{i}" for i in range(1, 5)]
    log = read_log(write_log(tmp_path / "a.csv", t, cols, meta={"unavailable": un}))
    assert not log.rotor_speed_measured and log.unavailable == un and "sigma_1" not in log
    with pytest.raises(ValueError, match="does not measure the rotor speeds"):
        log.states(_FakeModel(4))
    X = log.states(_FakeModel(4), rotor_speed=np.full((t.size, 4), 321.0))
    assert np.allclose(X[:, _FakeModel(4).layout.rotor_speed], 321.0)
    assert "not measured: sigma_1" in log.summary()


def test_flightlog_result_protocol(tmp_path):
    import json

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, cols = rotor_columns(4)
    log = read_log(write_log(tmp_path / "a.csv", t, cols, meta={"source": "test"}))
    d = log.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["n_samples"] == t.size and d["n_rotors"] == 4 and d["columns"]["sigma_2"] == "rad/s"
    assert d["dt_s"] == pytest.approx(0.01) and "samples" not in d
    assert log.to_dict(samples=True)["samples"]["pwm_3"][0] == pytest.approx(0.3)
    s = log.summary()
    assert isinstance(s, str) and "40 samples" in s and "4 rotor" in s
    fig = log.plot()
    assert len(fig.axes) == 5
    ax = plt.figure().gca()
    assert log.plot(ax=ax, columns=["p_d"]) is ax and len(ax.lines) == 1
    plt.close("all")


def test_sidecar_holding_a_list_is_a_clean_error(tmp_path):
    t, cols = rotor_columns(4)
    p = write_log(tmp_path / "a.csv", t, cols)
    p.with_suffix(".json").write_text("[1, 2, 3]")
    with pytest.raises(ValueError, match="JSON object.*list"):
        read_log(p)
    p.with_suffix(".json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_log(p)
