"""Airframes from geometry: the loader, the rebuilt default table, the section model, the reflexed vehicle, CLI."""
import dataclasses
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt._paths import data_dir
from tailsitter_opt.model import aero
from tailsitter_opt.model import airframe_build as ab
from tailsitter_opt.model.geometry import load_geometry

ROOT = Path(__file__).resolve().parents[1]
SHARED = next((p for p in (ROOT.parent / "shared" / "data", Path("/work/shared/data")) if p.is_dir()),
              ROOT.parent / "shared" / "data")
SHELDAHL = data_dir() / "airfoils" / "sheldahl_naca0015.csv"   # packaged copy of ../shared/data/airfoil/NACA_0015.dat
GEOM = data_dir() / "geometry" / "zhang2017.toml"
REFLEXED = data_dir() / "geometry" / "zhang2017_reflexed.toml"


@pytest.fixture(scope="module")
def default_table():
    return aero.AeroTable.from_csv(data_dir() / "aero" / aero.DEFAULT_TABLE_NAME)


@pytest.mark.skipif(not (SHARED / "airfoil" / "NACA_0015.dat").is_file(), reason="../shared/data not present")
def test_packaged_sheldahl_table_equals_the_shared_file():
    a = aero.read_section_data(SHARED / "airfoil" / "NACA_0015.dat")
    b = ab.read_section_csv(SHELDAHL)
    assert a[0] == b[0]
    for x, y in zip(a[1:], b[1:]):
        assert np.array_equal(x, y)


def test_geometry_file_loads_with_derived_planform():
    g = load_geometry(GEOM)
    w = g.wing
    assert w.area == pytest.approx(0.234) and w.aspect_ratio == pytest.approx(0.9 / 0.26)
    assert w.mac == pytest.approx(0.26) and w.static_margin == pytest.approx(0.05, abs=1e-4)
    assert len(g.fins) == 2 and len(g.bodies) == 5 and len(g.rotor_positions) == 4
    tapered = dataclasses.replace(w, tip_chord=0.13)
    assert tapered.mac == pytest.approx(2 / 3 * 0.26 * (1 + 0.5 + 0.25) / 1.5)
    assert tapered.y_mac == pytest.approx(0.9 / 6 * 2 / 1.5)


@pytest.mark.parametrize("old,new,field", [
    ('span = { value = 0.90, unit = "m"', 'span = { value = 0.90, unit = "mm"', "wing.span"),
    ('sweep_deg = { value = 15.0,', 'sweep_deg = { value = 75.0,', "wing.sweep_deg"),
    ('dihedral_deg = { value = 0.0, unit = "deg"', 'dihedral = { value = 0.0, unit = "deg"', "wing.dihedral"),
    ('height = { value = 0.15, unit = "m", source = "as fin[0]" }', 'height = { value = "tall", unit = "m" }',
     "fin[1].height"),
    ('diameter = { value = 0.03, unit = "m", source = "as pod[0]" }', 'diameter = { value = -0.03, unit = "m" }',
     "pod[1].diameter"),
    ('attached = { value = "strip"', 'attached = { value = "vlm"', "method.attached"),
    ('[[extra_drag]]', '[[spoiler]]', "spoiler"),
])
def test_bad_geometry_names_the_field(tmp_path, old, new, field):
    text = GEOM.read_text()
    assert old in text
    p = tmp_path / "g.toml"
    p.write_text(text.replace(old, new, 1))
    with pytest.raises(ValueError, match=re.escape(f"'{field}'")):
        load_geometry(p)


def test_inline_airfoil_coordinates(tmp_path):
    """Coordinates in the file give the same section as the same coordinates by file."""
    pytest.importorskip("aerosandbox")
    lines = (data_dir() / "airfoils" / "mh45.dat").read_text().splitlines()[1:]
    xy = [[float(a) for a in ln.split()] for ln in lines if ln.strip()]
    text = REFLEXED.read_text().replace(
        'airfoil = { value = "../airfoils/mh45.dat", unit = "-", source = "MH 45 reflexed flying-wing section '
        '(Hepperle); UIUC Airfoil Coordinates Database" }', f'airfoil_coordinates = {{ value = {xy}, unit = "-" }}')
    p = tmp_path / "g.toml"
    p.write_text(text)
    g = load_geometry(p)
    assert g.wing.airfoil_coordinates.shape == (len(xy), 2)
    st = ab.AirframeSettings(section_re=(1e5,))
    a = ab.section_data(g, st)
    b = ab.section_data(load_geometry(REFLEXED), st)
    assert np.allclose(a.CL, b.CL, atol=1e-6) and a.cm0 == pytest.approx(b.cm0, abs=1e-6)
    p.write_text(text.replace("airfoil_coordinates = { value = [", "airfoil_coordinates = { value = [[2.0, 0.0], "))
    with pytest.raises(ValueError, match="wing.airfoil_coordinates"):
        load_geometry(p)


def test_missing_aerosandbox_names_the_extra(monkeypatch, tmp_path, capsys):
    from tailsitter_opt.cli import main
    monkeypatch.setitem(sys.modules, "aerosandbox", None)
    with pytest.raises(ImportError, match=r"tailsitter_opt\[geometry\]"):
        ab.require_aerosandbox()
    rc = main(["airframe", "build", str(REFLEXED), "--out", str(tmp_path / "a.csv"), "--no-progress"])
    assert rc == 2 and "tailsitter_opt[geometry]" in capsys.readouterr().err
    assert not (tmp_path / "a.csv").exists()


def test_default_geometry_rebuilds_the_default_table(default_table):
    """Same section data and the default table's e and C_D0: the same table (to CSV rounding)."""
    g = load_geometry(GEOM)
    same = dataclasses.replace(g, method={"attached": "strip", "oswald_e": aero.DEFAULT_OSWALD_E,
                                          "cd0_parasitic": aero.DEFAULT_CD0_PARASITIC})
    err = ab.compare_tables(ab.build_airframe_table(same).table, default_table)
    assert max(err.values()) < 1e-4, err


def test_default_geometry_as_written_differs_by_its_drag_and_e(default_table):
    """As the file stands: Raymer's e (0.946 instead of 0.85) and the component drag build-up
    (C_D0 0.0205 instead of 0.08).  At alpha = 0 the drag falls by exactly the C_D0 difference; the
    lift in deep stall (60 <= |alpha| <= 130 deg: Sheldahl data, same corrections) is unchanged (below,
    the Viterna-Corrigan branch starts from the finite-wing stall point, which moves with e; above,
    reversed attached flow feels the induced angle); the attached lift slope rises."""
    b = ab.build_airframe_table(load_geometry(GEOM))
    t, r = b.table, default_table
    assert b.planform["oswald_e"] == pytest.approx(0.946, abs=1e-3)
    assert 0.015 < b.drag.cd0 < 0.03
    ia0 = int(np.argmin(np.abs(t.alpha_deg)))
    dcd = t.data["CD"][:, ia0, 0] - r.data["CD"][:, ia0, 0]
    assert np.allclose(dcd, b.drag.cd0 - aero.DEFAULT_CD0_PARASITIC, atol=2e-6)
    deep = (np.abs(t.alpha_deg) >= 60) & (np.abs(t.alpha_deg) <= 130)
    assert np.max(np.abs(t.data["CL"][:, deep, :] - r.data["CL"][:, deep, :])) < 1e-3
    ia5 = int(np.argmin(np.abs(t.alpha_deg - 5)))
    assert np.all(t.data["CL"][:, ia5, 0] > r.data["CL"][:, ia5, 0])


def test_neuralfoil_360_polar_against_sheldahl_post_stall():
    """NeuralFoil (attached) + Viterna-Corrigan / AirfoilPrep extension of the NACA 0015 against the
    Sheldahl & Klimas measurements, Re 3.6e5, 30..150 deg.  Measured when written: c_l rms 0.101,
    c_d rms 0.169 (of a c_d up to 1.8; Viterna's c_d is 0.2 low at 30 deg); lift slope at 4 deg
    0.1105 / deg against Sheldahl's 0.110."""
    pytest.importorskip("aerosandbox")
    title, Re, a, CL, CD = ab.read_section_csv(SHELDAHL)
    i = int(np.searchsorted(Re, 3.6e5))
    g = load_geometry(GEOM)
    w = dataclasses.replace(g.wing, airfoil="naca0015")
    sec = ab.section_data(dataclasses.replace(g, wing=w), ab.AirframeSettings(section_re=(3.6e5,)))
    m = (np.abs(a) >= 30) & (np.abs(a) <= 150)
    cl = np.interp(a[m], sec.alpha_deg, sec.CL[0])
    cd = np.interp(a[m], sec.alpha_deg, sec.CD[0])
    rms_cl = math.sqrt(np.mean((cl - CL[i][m]) ** 2))
    rms_cd = math.sqrt(np.mean((cd - CD[i][m]) ** 2))
    assert rms_cl < 0.12 and rms_cd < 0.19, (rms_cl, rms_cd)
    slope = np.interp(4.0, sec.alpha_deg, sec.CL[0]) / 4.0
    slope_s = np.interp(4.0, a, CL[i]) / 4.0
    assert slope == pytest.approx(slope_s, rel=0.02)


def test_reflexed_table_is_reproduced_from_its_geometry():
    pytest.importorskip("aerosandbox")
    shipped = aero.AeroTable.from_csv(data_dir() / "aero" / "flying_wing_mh45.csv")
    b = ab.build_airframe_table(load_geometry(REFLEXED))
    for c in aero.COEFFS:
        assert np.allclose(b.table.data[c], shipped.data[c], atol=2e-6), c
    assert b.section.alpha_zero_lift_deg < 0          # cambered: lifts at zero incidence
    assert b.planform["cd0_parasitic"] == pytest.approx(b.drag.cd0)


def test_aerobuildup_forces_in_the_tables_axes():
    """The attached-flow values are the paper's D and L (along / normal to the airspeed's projection
    on the body x-z plane), not AeroSandbox's wind-axis drag: a pure drag D_w along the airspeed
    appears as D_w cos(beta).  Checked against AeroSandbox's own wind-axis output."""
    asb = pytest.importorskip("aerosandbox")
    g = load_geometry(REFLEXED)
    st = ab.AirframeSettings(airspeeds=(12.5,))
    drag = ab.drag_buildup(g)
    att = ab.aerobuildup_attached(g, drag, np.array([0.0, 5.0]), np.array([0.0, 30.0]), st)
    plane = ab._asb_airplane(g, ab._asb_airfoil(g.wing.airfoil, g)[0])
    r = asb.AeroBuildup(airplane=plane, op_point=asb.OperatingPoint(velocity=12.5, alpha=np.array([0.0, 5.0]),
                                                                       beta=np.array([30.0, 30.0]))).run()
    body = drag.cd0 * math.cos(math.radians(30))
    cd_w, cy_w = np.asarray(r["CD"]), np.asarray(r["CY"])
    s30, c30 = math.sin(math.radians(30)), math.cos(math.radians(30))
    assert np.allclose(att["CD"][0, :, 1] - body, cd_w * c30 + cy_w * s30, atol=1e-9)
    assert np.allclose(att["CL"][0, :, 1], r["CL"], atol=1e-9)      # lift: the same direction


def test_reflexed_vehicle_trims_at_every_pitch():
    """zhang2017_reflexed: all 91 points of 0:90:1 trim (the symmetric default cannot at 0-1 deg), and
    with the build-up drag the minimum thrust is below the default vehicle's."""
    v = tso.load_vehicle(data_dir() / "vehicles" / "zhang2017_reflexed.toml")
    c = tso.trim_curve(v, np.arange(0.0, 91.0))
    assert c.feasible.all(), c.pitch_deg[~c.feasible]
    T = c.thrust_total_N
    i = int(np.argmin(T))
    default = tso.trim_curve(tso.load_vehicle(), np.arange(5.0, 31.0))
    assert T[i] < np.min(default.thrust_total_N[default.feasible])
    assert 0 < c.pitch_deg[i] < 90 and c.airspeed_mps[0] > c.airspeed_mps[i]


def test_cli_airframe_build_json(tmp_path, capsys):
    from tailsitter_opt.cli import main
    out = tmp_path / "a.csv"
    rc = main(["airframe", "build", str(GEOM), "--out", str(out), "--json",
               "--compare", str(data_dir() / "aero" / aero.DEFAULT_TABLE_NAME)])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["points"] == 11 * 73 * 7 and d["wall_s"] > 0
    assert set(d["mean_relative_error"]) == set(aero.COEFFS)
    assert aero.AeroTable.from_csv(out).shape == (11, 73, 7)
    assert main(["airframe", "build", str(GEOM), "--out", str(out)]) == 2      # exists, no --force


def test_cli_propeller_build_json_and_result_protocol(tmp_path, capsys):
    from tailsitter_opt.analysis.builds import build_propeller
    from tailsitter_opt.cli import main
    blade = data_dir() / "geometry" / "tudelft_8in_blade.csv"
    out = tmp_path / "p.csv"
    rc = main(["propeller", "build", str(blade), "--rpm", "3000,8000", "--out", str(out), "--json",
               "--compare", str(data_dir() / "propellers" / "tudelft_8in_bem.csv")])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["ct_rel_rms"] < 1e-4 and d["cp_rel_rms"] < 1e-4      # the shipped table is this BEM
    assert d["points"] > 40 and d["diameter_m"] == pytest.approx(0.2032)
    assert main(["propeller", "build", str(blade), "--rpm", "0:10:1", "--out", str(tmp_path / "q.csv")]) == 2
    res = build_propeller(blade, rpm=[4000.0, 6000.0, 8000.0, 10000.0])
    json.dumps(res.to_dict(), allow_nan=False)
    assert "propeller" in res.summary()
    import matplotlib
    matplotlib.use("Agg")
    ax = res.plot()
    assert ax.get_xlabel() == "advance ratio J"
