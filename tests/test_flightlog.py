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
