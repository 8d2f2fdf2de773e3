"""Property-based bad-input suite of the log readers (hypothesis): every generated input - a valid
flight log or ULog mutated at random (cut, bytes overwritten, lines dropped or added), random
text or bytes, random JSON sidecars - ends in a flight log or a one-line ValueError / FileNotFoundError
naming the file; never another exception, never a hang."""
import json
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tailsitter_opt.io.flightlog import FlightLog, read_log, required_columns, write_log  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from ulog_writer import ULogWriter, add_px4_formats  # noqa: E402

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid_csv() -> bytes:
    n = 60
    t = np.arange(n) * 0.01
    cols = {c: np.zeros(n) for c in required_columns(4) if c != "t"}
    cols["q_w"] = np.ones(n)
    for i in range(1, 5):
        cols[f"sigma_{i}"] = np.full(n, 600.0)
        cols[f"pwm_{i}"] = np.full(n, 0.5)
    with tempfile.TemporaryDirectory() as d:
        p = write_log(Path(d) / "v.csv", t, cols)
        return p.read_bytes()


def _valid_ulog() -> bytes:
    w = add_px4_formats(ULogWriter(start_us=0))
    w.add_param("VT_TYPE", 0)
    w.add_param("CA_ROTOR_COUNT", 4)
    ts = 1_000_000 + 10_000 * np.arange(80)
    w.add_data("vehicle_local_position", {"timestamp": ts, "z": -5.0})
    w.add_data("vehicle_attitude", {"timestamp": ts, "q[0]": 1.0})
    w.add_data("vehicle_angular_velocity", {"timestamp": ts})
    w.add_data("actuator_motors", {"timestamp": ts, **{f"control[{i}]": 0.5 for i in range(4)}})
    return w.to_bytes()


CSV = _valid_csv()
ULG = _valid_ulog()


def mutations(base: bytes):
    """A valid file cut, overwritten in places, with lines dropped or spliced, or replaced."""
    n = len(base)
    cut = st.integers(0, n).map(lambda k: base[:k])
    over = st.tuples(st.integers(0, n - 1), st.binary(min_size=1, max_size=40)).map(
        lambda a: base[:a[0]] + a[1] + base[a[0] + len(a[1]):])
    splice = st.tuples(st.integers(0, n), st.binary(max_size=200)).map(lambda a: base[:a[0]] + a[1] + base[a[0]:])
    lines = base.split(b"\n")
    drop = st.integers(0, len(lines) - 1).map(lambda k: b"\n".join(lines[:k] + lines[k + 1:]))
    text = st.text(max_size=300).map(lambda s: s.encode("utf-8", "surrogatepass"))
    return st.one_of(cut, over, splice, drop, text, st.binary(max_size=300))


def _outcome(fn, data: bytes, suffix: str, sidecar=None):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"log{suffix}"
        p.write_bytes(data)
        if sidecar is not None:
            p.with_suffix(".json").write_text(sidecar)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                return fn(p)
        except (ValueError, FileNotFoundError) as e:
            msg = str(e)
            assert "\n" not in msg and (str(p) in msg or str(p.with_suffix(".json")) in msg), msg
            return e


@SETTINGS
@given(mutations(CSV))
def test_mutated_flight_log_is_read_or_refused_in_one_line(data):
    out = _outcome(read_log, data, ".csv")
    assert isinstance(out, (FlightLog, ValueError, FileNotFoundError))
    if isinstance(out, FlightLog):      # a correct result: validated columns
        assert np.all(np.diff(out.t) > 0) and np.all(np.isfinite(out.inputs()))


json_values = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.text(max_size=10),
                           lambda ch: st.lists(ch, max_size=4) | st.dictionaries(st.text(max_size=8), ch, max_size=4),
                           max_leaves=10)
sidecars = st.one_of(
    json_values.map(json.dumps),
    st.dictionaries(st.sampled_from(["format", "units", "unavailable", "vehicle", "settings"]), json_values,
                    max_size=4).map(json.dumps),
    st.text(max_size=50))


@SETTINGS
@given(sidecars)
def test_any_sidecar_is_read_or_refused_in_one_line(side):
    out = _outcome(read_log, CSV, ".csv", sidecar=side)
    assert isinstance(out, (FlightLog, ValueError))


@SETTINGS
@given(mutations(ULG))
def test_mutated_ulog_is_imported_or_refused_in_one_line(data):
    pytest.importorskip("pyulog")
    from tailsitter_opt.io.ulog import ULogImport, import_ulog
    out = _outcome(import_ulog, data, ".ulg")
    assert isinstance(out, (ULogImport, ValueError, FileNotFoundError))
    if isinstance(out, ULogImport):
        assert np.all(np.isfinite(out.log.inputs())) and len(out.log) >= 2
