"""The vehicle file: the default loads; each kind of wrong file names its field."""
import re

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.model.vehicle import default_vehicle_path


def test_default_vehicle_loads():
    v = tso.load_vehicle()
    assert 1.3 < v.mass < 1.7                    # Fig. 12: hover thrust about 15 N
    assert abs(v.weight - 14.7) < 0.1
    assert v.n_rotors == 4 and sum(r.spin for r in v.rotors) == 0
    # eq. 38: with equal thrusts the inclinations cancel
    s = sum(r.axis for r in v.rotors)
    assert abs(s[1]) < 1e-12 and abs(s[2]) < 1e-12 and s[0] > 3.9
    for r in v.rotors:
        assert np.allclose(r.R_m.T @ r.R_m, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(r.R_m), 1)
    # every parameter carries a source
    assert all(src for src in v.sources.values())


def edited(tmp_path, pattern, repl, count=1):
    text = default_vehicle_path().read_text()
    new, n = re.subn(pattern, repl, text, count=count, flags=re.M)
    assert n, f"pattern {pattern!r} not in the default file"
    p = tmp_path / "veh.toml"
    p.write_text(new)
    return p


@pytest.mark.parametrize("pattern, repl, field, reason", [
    (r"^mass = .*$", "", "body.mass", "missing"),
    (r"^\[body\]$", "[body]\nwingspan = { value = 1.0, unit = \"m\", source = \"x\" }", "body.wingspan", "unknown"),
    (r"value = 1\.50", "value = \"heavy\"", "body.mass", "must be a number"),
    (r"value = 1\.50", "value = -1.5", "body.mass", "positive"),
    (r"value = 1\.50", "value = nan", "body.mass", "finite"),
    (r"\[\[0\.063, 0\.0, 0\.0\]", "[[-0.063, 0.0, 0.0]", "body.inertia", "positive definite"),
    (r"\[\[0\.063, 0\.0, 0\.0\]", "[[0.5, 0.0, 0.0]", "body.inertia", "triangle"),
    (r"\[\[0\.063, 0\.0, 0\.0\]", "[[0.063, 0.01, 0.0]", "body.inertia", "symmetric"),
    (r"unit = \"kg\", source", "unit = \"g\", source", "body.mass", "unit must be 'kg'"),
    (r"tilt_deg = \{ value = -5\.0, unit = \"deg\"", "tilt_deg = { value = -5.0, unit = \"rad\"",
     "rotor[0].tilt_deg", "unit"),
    (r"spin = \{ value = 1,", "spin = { value = 2,", "rotor[0].spin", "+1 or -1"),
    (r"value = \[0\.12, 0\.20, -0\.20\]", "value = [0.12, 0.20]", "rotor[0].position", "shape"),
    (r"^\[battery\]\n.*$", "", "battery", "missing section"),
])
def test_wrong_vehicle_file_names_field(tmp_path, pattern, repl, field, reason):
    p = edited(tmp_path, pattern, repl)
    with pytest.raises(ValueError) as ei:
        tso.load_vehicle(p)
    msg = str(ei.value)
    assert field in msg and reason in msg, msg


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(FileNotFoundError):
        tso.load_vehicle(tmp_path / "nope.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[body\nmass=")
    with pytest.raises(ValueError, match="not valid TOML"):
        tso.load_vehicle(p)


def test_replace_validates():
    v = tso.load_vehicle()
    assert v.replace(mass=2.0).mass == 2.0
    with pytest.raises(ValueError, match="mass"):
        v.replace(mass=-1.0)


def test_as_vehicle_is_the_one_resolution_of_a_vehicle_argument():
    from tailsitter_opt.diagnosis.data import as_vehicle as diagnosis_as_vehicle
    from tailsitter_opt.model.vehicle import as_vehicle, default_vehicle_path
    veh = as_vehicle(None)
    assert as_vehicle(veh) is veh and as_vehicle(str(default_vehicle_path())).name == veh.name
    assert diagnosis_as_vehicle is as_vehicle
    with pytest.raises(TypeError, match="vehicle must be a Vehicle, a path or None, got int"):
        as_vehicle(3)
