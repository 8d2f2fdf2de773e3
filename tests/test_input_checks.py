"""Bad inputs of the propeller importers and builders are refused with a message naming the
file, line, column or value (issue 21); APC's performance files are read with their units."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tailsitter_opt.cli import main
from tailsitter_opt.io import propeller_tables as pt
from tailsitter_opt.io.propeller_tables import read_uiuc_tables
from tailsitter_opt.model import bem

HEAD = "  J       CT       CP       eta\n"


def _uiuc(d, name, rows, head=HEAD):
    p = d / name
    p.write_text(head + "".join(" ".join(f"{v:g}" for v in r) + "\n" for r in rows))
    return p


def _cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    return rc, err


GOOD = [(0.2, 0.10, 0.07, 0.29), (0.4, 0.07, 0.06, 0.47)]


def test_uiuc_files_of_two_diameters_are_refused_by_name(tmp_path):
    a = _uiuc(tmp_path, "apcsf_8x6_kt01_4000.txt", GOOD)
    b = _uiuc(tmp_path, "apcsf_9x6_kt02_4000.txt", GOOD)
    with pytest.raises(ValueError, match=r"different diameters.*apcsf_8x6_kt01_4000\.txt is 8 in.*"
                                         r"apcsf_9x6_kt02_4000\.txt is 9 in"):
        read_uiuc_tables([a, b])


def test_uiuc_name_without_an_rpm_field_is_refused_not_read_as_the_pitch(tmp_path):
    for name in ("apcsf_8x6.txt", "8x6.txt"):
        p = _uiuc(tmp_path, name, GOOD)
        with pytest.raises(ValueError, match=rf"{name}: no rpm field in the file name"):
            read_uiuc_tables(p)
    # the explicit field is read, and rpm= still names a single file's speed
    assert set(read_uiuc_tables(_uiuc(tmp_path, "apcsf_8x6_kt01_5013.txt", GOOD)).rpm) == {5013.0}
    assert set(read_uiuc_tables(tmp_path / "8x6.txt", rpm=4000.0).rpm) == {4000.0}


@pytest.mark.parametrize("rows, match", [
    ([(0.2, 1e30, 0.07, 0.3)], r"kt01_4000\.txt:2: column CT = 1e\+30"),
    ([(0.2, 0.1, 0.07, 0.3), (0.4, 0.05, -0.01, 0.3)], r"kt01_4000\.txt:3: column CP = -0\.01 is negative"),
    ([(0.2, 0.1, 0.07, 0.3), (0.2, 0.09, 0.07, 0.3)], r"kt01_4000\.txt:3: column J = 0\.2 repeats"),
    ([(0.4, 0.1, 0.07, 0.3), (0.2, 0.09, 0.07, 0.3)], r"kt01_4000\.txt:3: column J = 0\.2 is below"),
])
def test_uiuc_implausible_or_unordered_rows_are_refused_with_file_and_line(tmp_path, rows, match):
    p = _uiuc(tmp_path, "apcsf_8x6_kt01_4000.txt", rows)
    with pytest.raises(ValueError, match=match):
        read_uiuc_tables(p)


def test_uiuc_point_given_twice_across_files_is_refused(tmp_path):
    a = _uiuc(tmp_path, "apcsf_8x6_kt01_4000.txt", GOOD)
    b = _uiuc(tmp_path, "apcsf_8x6_kt02_4000.txt", GOOD[:1])
    with pytest.raises(ValueError, match=r"rpm 4000, J 0\.2 is given twice"):
        read_uiuc_tables([a, b])


@pytest.mark.parametrize("d", ["inf", "1e6", "0", "-0.2", "nan"])
def test_import_uiuc_diameter_out_of_bounds_is_a_usage_error(tmp_path, capsys, d):
    p = _uiuc(tmp_path, "prop_kt01_4000.txt", GOOD)
    rc, err = _cli(capsys, "propeller", "import-uiuc", p, "--diameter", d, "--out", tmp_path / "o.csv")
    assert rc == 2 and "--diameter" in err and "within [0.01, 2] m" in err and "not in the file names" not in err
    assert not (tmp_path / "o.csv").exists()


def test_import_uiuc_diameter_contradicting_the_names_is_refused(tmp_path, capsys):
    p = _uiuc(tmp_path, "apcsf_8x6_kt01_4000.txt", GOOD)
    rc, err = _cli(capsys, "propeller", "import-uiuc", p, "--diameter", "0.3", "--out", tmp_path / "o.csv")
    assert rc == 2 and "0.3 m contradicts the file names' 8 in" in err
    # agreeing within 1 % is taken; a name without a diameter takes --diameter
    assert read_uiuc_tables(p, diameter_m=0.2035).diameter_m == 0.2035
    q = _uiuc(tmp_path, "prop_kt01_4000.txt", GOOD)
    rc, _ = _cli(capsys, "propeller", "import-uiuc", q, "--diameter", "0.25", "--out", tmp_path / "o.csv")
    assert rc == 0 and "# diameter_m: 0.2500" in (tmp_path / "o.csv").read_text()


# --------------------------------------------------------------------------------------------
# propeller build

def _pe0(path, blades="2", chord=(0.8, 0.6, 0.3), twist=(30.0, 20.0, 10.0)):
    rows = []
    for st, c, t in zip((1.0, 3.0, 4.75), chord, twist):
        vals = [st, c, 0, 0, 0, 0, 0.1, t, 0, 0, 0, 0, 0]
        rows.append(" ".join(f"{v:g}" for v in vals))
    path.write_text("8x4 test blade\n" + "\n".join(rows) +
                    f"\n RADIUS:  4.75\n HUBTRA:  1.00\n BLADES:  {blades}\n")
    return path


def test_apc_blade_count_must_be_whole(tmp_path):
    assert bem.BladeGeometry.from_apc_pe0(_pe0(tmp_path / "a.PE0")).n_blades == 2
    with pytest.raises(ValueError, match=r"BLADES: 2\.5 is not a whole number"):
        bem.BladeGeometry.from_apc_pe0(_pe0(tmp_path / "b.PE0", blades="2.5"))
    t = tmp_path / "t.csv"
    t.write_text("# n_blades: 3.5\nr_m,chord_m,twist_deg\n0.02,0.02,30\n0.1,0.01,10\n")
    with pytest.raises(ValueError, match=r"n_blades 3\.5 is not a whole number"):
        bem.BladeGeometry.from_table(t)


def test_zero_chord_blade_is_refused_but_a_pointed_tip_is_not(tmp_path):
    with pytest.raises(ValueError, match=r"chord is zero at station 1"):
        bem.BladeGeometry.from_apc_pe0(_pe0(tmp_path / "z.PE0", chord=(0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"chord is zero at station 2"):
        bem.BladeGeometry.from_apc_pe0(_pe0(tmp_path / "z2.PE0", chord=(0.8, 0.0, 0.3)))
    assert bem.BladeGeometry.from_apc_pe0(_pe0(tmp_path / "tip.PE0", chord=(0.8, 0.6, 0.0))).chord_m[-1] == 0


def test_twist_in_radians_is_refused_naming_the_unit(tmp_path, capsys):
    rad = tuple(math.radians(t) for t in (30.0, 20.0, 10.0))
    p = _pe0(tmp_path / "rad.PE0", twist=rad)
    with pytest.raises(ValueError, match=r"reads as radians \(30\.0 deg\)"):
        bem.BladeGeometry.from_apc_pe0(p)
    rc, err = _cli(capsys, "propeller", "build", p, "--rpm", "4000", "--out", tmp_path / "o.csv", "--no-progress")
    assert rc == 2 and "radians" in err and "\n" not in err


def test_build_refuses_a_huge_rpm_range_before_building_it(tmp_path, capsys):
    import resource
    p = _pe0(tmp_path / "a.PE0")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for rng in ("1000:1e9:1", "1000:50000:0.01"):
        rc, err = _cli(capsys, "propeller", "build", p, f"--rpm={rng}", "--out", tmp_path / "o.csv")
        assert rc == 2 and "--rpm" in err
    rc, err = _cli(capsys, "propeller", "build", p, "--rpm=1000:1e9:1", "--allow-large", "--out", tmp_path / "o.csv")
    assert rc == 2 and "(0, 60000] rev/min" in err
    rc, err = _cli(capsys, "propeller", "build", p, "--rpm=1000:50000:0.01", "--allow-large",
                   "--out", tmp_path / "o.csv")
    assert rc == 2 and "the limit even with --allow-large" in err
    # no range was materialised (1e9 float64 would be 8 GB; allow 200 MB of other growth)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000


# --------------------------------------------------------------------------------------------
# APC performance files

PER3 = """\
         9.5x4                    (95x4.dat)                                   01/02/20
         ====== PERFORMANCE DATA (versus advance ratio and MPH) ======
         DEFINITIONS:
         J=V/nD (advance ratio)
         Ct=T/(rho * n**2 * D**4) (thrust coef.)

         PROP RPM =       3000

         V          J           Pe         Ct          Cp          PWR         Torque      Thrust
       (mph)     (Adv Ratio)                                       (Hp)        (In-Lbf)     (Lbf)
         0.0        0.00      0.0000      0.1000      0.0400       0.010       0.210       0.500
         5.0        0.30      0.5000      0.0600      0.0360       0.009       0.190       0.300


         PROP RPM =       6000

         V          J           Pe         Ct          Cp          PWR         Torque      Thrust
       (mph)     (Adv Ratio)                                       (Hp)        (In-Lbf)     (Lbf)
         0.0        0.00      0.0000      0.1010      0.0410       0.080       0.840       2.000
        10.0        0.30      0.5100      0.0610      0.0365       0.070       0.760       1.200
        20.0        0.60     -0.0100     -0.0010      0.0100       0.020       0.210      -0.010
"""


def test_apc_per3_reader_parses_values_and_units(tmp_path):
    p = tmp_path / "PER3_84.dat"
    p.write_text(PER3)
    a = pt.read_apc_per3(p)
    assert a.diameter_m == pytest.approx(9.5 * 0.0254)
    assert list(a.rpm) == [3000, 3000, 6000, 6000, 6000]
    assert list(a.J) == [0.0, 0.3, 0.0, 0.3, 0.6]
    assert a.CT[3] == 0.061 and a.CP[4] == 0.01 and a.efficiency[1] == 0.5
    assert a.V_mps[3] == pytest.approx(10.0 * 0.44704)
    assert a.thrust_N[2] == pytest.approx(2.0 * 4.4482216152605)
    assert a.torque_Nm[2] == pytest.approx(0.84 * 0.1129848290276167)
    assert a.power_W[2] == pytest.approx(0.08 * 745.69987, rel=1e-6)
    t = a.table()
    assert t.CQ[2] == pytest.approx(0.041 / (2 * math.pi)) and t.diameter_m == a.diameter_m
    assert "PER3_84.dat" in t.source
    # a row outside a block, a bad width and a contradicting diameter are refused by line
    bad = PER3.replace("         0.0        0.00      0.0000      0.1000", "         0.0        0.00      0.1000")
    (tmp_path / "PER3_bad.dat").write_text(bad)
    with pytest.raises(ValueError, match=r"PER3_bad\.dat:11: expected 8 values"):
        pt.read_apc_per3(tmp_path / "PER3_bad.dat")
    with pytest.raises(ValueError, match=r"contradicts the title's 9.5x4"):
        pt.read_apc_per3(p, diameter_m=0.3)
    swapped = PER3.replace("20.0        0.60", "20.0        0.20")
    (tmp_path / "PER3_j.dat").write_text(swapped)
    with pytest.raises(ValueError, match=r"PER3_j\.dat:21: column J = 0\.2 is below"):
        pt.read_apc_per3(tmp_path / "PER3_j.dat")


def test_build_compare_takes_an_apc_performance_file(tmp_path, capsys):
    import json
    p = _pe0(tmp_path / "a.PE0")
    ref = tmp_path / "PER3_84.dat"
    ref.write_text(PER3)
    rc = main(["propeller", "build", str(p), "--rpm", "3000,6000", "--compare", str(ref), "--json",
               "--out", str(tmp_path / "o.csv")])
    out = capsys.readouterr()
    assert rc == 0, out.err
    cmp = json.loads(out.out)
    assert cmp["n_points"] == 5 and cmp["rpm_range"] == [3000.0, 6000.0]
    assert np.isfinite(cmp["ct_rel_rms"]) and np.isfinite(cmp["cp_rel_rms"])


def test_apc_per3_with_columns_after_the_eight_reads_the_eight(tmp_path):
    wide = []
    for line in PER3.splitlines():
        parts = line.split()
        if parts[:2] == ["V", "J"]:
            line += "      PWR         Torque      Thrust"
        elif parts and parts[0][0].isdigit() and len(parts) == 8:
            line += "       7.456       0.0237      2.224"
        wide.append(line)
    p = tmp_path / "PER3_wide.dat"
    p.write_text("\n".join(wide) + "\n")
    a = pt.read_apc_per3(p)
    assert a.J.size == 5 and a.thrust_N[2] == pytest.approx(2.0 * 4.4482216152605)
    (tmp_path / "PER3_short.dat").write_text("\n".join(wide).replace("       7.456       0.0237      2.224", "", 1))
    with pytest.raises(ValueError, match=r"PER3_short\.dat:11: expected 11 values"):
        pt.read_apc_per3(tmp_path / "PER3_short.dat")
