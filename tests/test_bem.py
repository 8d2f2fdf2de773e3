"""Blade-element-momentum propeller model: momentum theory, APC and TU Delft references, table I/O."""
import math
from pathlib import Path

import numpy as np
import pytest

from tailsitter_opt._paths import data_dir
from tailsitter_opt.io.propeller_tables import propeller_table_csv, read_uiuc_tables
from tailsitter_opt.model import bem
from tailsitter_opt.model.propulsion import PropellerModel, load_propeller_table

ROOT = Path(__file__).resolve().parents[1]
SHARED = next((p for p in (ROOT.parent / "shared" / "data", Path("/work/shared/data")) if p.is_dir()),
              ROOT.parent / "shared" / "data")
PE0 = SHARED / "apc" / "95x45-PERF.PE0"
TUD = SHARED / "real" / "tudelft_wind_tunnel"
POLAR = data_dir() / "airfoils" / "clarky_tudelft_360.csv"


@pytest.fixture(scope="module")
def polar():
    return bem.SectionPolar.from_file(POLAR)


def _ideal_blade(lam_tip=0.02, cl_design=0.5, R=0.15, omega=600.0, n=600):
    """Hover-ideal blade (Gessow & Myers 1952, ch. 3): uniform design inflow v0 = lam_tip Omega R,
    phi(r) = atan(v0 / (Omega r)), constant section c_l, chord from the annulus balance
    4 sin^2(phi) = s c_l cos(phi) (F = 1, c_d = 0)."""
    r = np.linspace(0.2 * R, R, n)
    v0 = lam_tip * omega * R
    phi = np.arctan(v0 / (omega * r))
    alpha_d = 0.5 * math.asin(cl_design / math.pi)           # thin_airfoil_polar: c_l = pi sin(2 alpha)
    s = 4 * np.sin(phi) ** 2 / (cl_design * np.cos(phi))
    blade = bem.BladeGeometry("ideal", R, 0.2 * R, 2, r, 2 * math.pi * r * s / 2, np.degrees(phi + alpha_d))
    return blade, v0, omega


def test_ideal_blade_reproduces_momentum_theory_in_hover():
    blade, v0, omega = _ideal_blade()
    st = bem.BEMSettings(n_stations=200, tip_loss=False, hub_loss=False, compressibility=False)
    rho = 1.2
    sol = bem.solve_bem(blade, bem.thin_airfoil_polar(), 0.0, omega * 60 / (2 * math.pi), rho, st)
    assert sol.bracketed.all()
    T, P = float(sol.T), float(sol.Q) * omega
    A = math.pi * (blade.radius_m ** 2 - blade.hub_radius_m ** 2)
    # induced power of the uniform inflow: P = T v0 (exact for c_d = 0 whatever the swirl)
    assert P == pytest.approx(T * v0, rel=1e-4)
    # axial momentum: T = 2 rho A v^2 with v = v0 cos^2(phi) (the swirl factor 1/(1 + tan^2 phi))
    phi = np.arctan(v0 / (omega * sol.r))
    assert np.allclose(sol.v_axial, v0 * np.cos(phi) ** 2, rtol=1e-4)
    fm = T ** 1.5 / (math.sqrt(2 * rho * A) * P)
    assert fm == pytest.approx(1.0, abs=0.01)        # ideal rotor: figure of merit -> 1 as lambda -> 0
    # a constant-chord, constant-angle blade of the same thrust class is less efficient
    flat = bem.BladeGeometry("flat", blade.radius_m, blade.hub_radius_m, 2, blade.r_m,
                             np.full(blade.r_m.size, 0.02), np.full(blade.r_m.size, 12.0))
    s2 = bem.solve_bem(flat, bem.thin_airfoil_polar(), 0.0, omega * 60 / (2 * math.pi), rho, st)
    fm2 = float(s2.T) ** 1.5 / (math.sqrt(2 * rho * A) * float(s2.Q) * omega)
    assert fm2 < fm - 0.03


def test_tip_loss_reduces_thrust_and_loads_vanish_at_tip(polar):
    blade = bem.BladeGeometry("constant chord", 0.12, 0.012, 2, [0.012, 0.12], [0.02, 0.02], [25.0, 12.0])
    rpm = 6000.0
    with_loss = bem.solve_bem(blade, polar, 2.0, rpm)
    without = bem.solve_bem(blade, polar, 2.0, rpm, settings=bem.BEMSettings(tip_loss=False))
    assert with_loss.T < 0.97 * without.T
    ratio = with_loss.dT / without.dT
    assert ratio[-1] < 0.5 and ratio[len(ratio) // 3] > 0.95     # the loss sits at the tip
    assert np.all(np.diff(ratio[len(ratio) // 2:]) < 0)


@pytest.mark.skipif(not PE0.is_file(), reason="../shared/data/apc not present")
def test_apc_95x45_geometry_against_apc_per3(polar):
    """BEM of APC's own 9.5x4.5 geometry (PE0) against APC's PER3 table, 1000-12000 rpm.

    Measured when written: C_T rel. rms 0.113, C_P rel. rms 0.096, static C_T +7.2 %, static C_P
    +0.7 % (the section polar is a modified Clark-Y at Re 5e4, not APC's own section data)."""
    blade = bem.BladeGeometry.from_apc_pe0(PE0)
    assert blade.radius_m == pytest.approx(4.75 * 0.0254)
    assert blade.n_blades == 2
    assert blade.pitch_at(0.75) / 0.0254 == pytest.approx(4.6, abs=0.3)   # "4.5" nominal, LE-TE
    ref = load_propeller_table("apc_9.5x4.5")
    c = bem.compare_with_table(blade, polar, ref, rpm_range=(1000, 12000))
    assert c["n_points"] == 360
    assert c["ct_rel_rms"] < 0.12
    assert c["cp_rel_rms"] < 0.10
    assert abs(c["ct_static_rel_err"]) < 0.08
    assert abs(c["cp_static_rel_err"]) < 0.03


@pytest.mark.skipif(not (TUD / "BEM.mat").is_file(), reason="../shared/data/real/tudelft_wind_tunnel not present")
def test_tudelft_8in_against_authors_bem_power(polar):
    """Measured when written on every 3rd point: rel. rms 0.031 with compressibility (0.015 without,
    as the authors' CCBlade run); P/P_ref median 1.023."""
    from tailsitter_opt.io.propeller_tables import read_tudelft_bem_power
    V, n, P = read_tudelft_bem_power(TUD / "BEM.mat")
    blade = bem.BladeGeometry.from_table(data_dir() / "geometry" / "tudelft_8in_blade.csv")
    assert blade.diameter_m == pytest.approx(0.2032)
    c = bem.compare_with_power(blade, polar, V[::3], n[::3], P[::3])
    assert c["cp_rel_rms"] < 0.035
    c0 = bem.compare_with_power(blade, polar, V[::3], n[::3], P[::3],
                                settings=bem.BEMSettings(compressibility=False))
    assert c0["cp_rel_rms"] < 0.02


def test_shipped_tudelft_table_is_reproduced(polar):
    tab = load_propeller_table("tudelft_8in_bem")
    blade = bem.BladeGeometry.from_table(data_dir() / "geometry" / "tudelft_8in_blade.csv")
    m = np.isin(tab.rpm, [3000.0, 8000.0])
    CT, CQ, ok = bem.propeller_coefficients(blade, polar, tab.J[m], tab.rpm[m])
    assert ok.min() == 1.0
    assert np.allclose(CT, tab.CT[m], atol=2e-6)
    assert np.allclose(CQ, tab.CQ[m], atol=2e-8)
    fit = PropellerModel.from_table(tab).fit_report()
    assert fit["ct_max_abs_err"] < 2e-3
    # torque falls with J at fixed rpm past the power peak (the wind-tunnel trend)
    s = tab.rpm == 8000.0
    assert tab.CQ[s][-1] < 0.5 * tab.CQ[s].max()


def test_table_round_trip_and_uiuc_import(tmp_path, polar):
    blade = bem.BladeGeometry.from_table(data_dir() / "geometry" / "tudelft_8in_blade.csv")
    tab = bem.build_propeller_table(blade, polar, [4000.0, 6000.0], dJ=0.1)
    assert tab.CT[-1] < 0 < tab.CT[0]           # runs to the first point past the windmill state
    p = tmp_path / "t.csv"
    p.write_text(propeller_table_csv(tab, ["test"]))
    back = load_propeller_table(p)
    assert np.allclose(back.CT, tab.CT, atol=1e-6) and back.diameter_m == pytest.approx(blade.diameter_m, abs=1e-4)
    # UIUC format: one file per rpm (J CT CP eta) plus a static file (RPM CT CP)
    d = tmp_path / "uiuc"
    d.mkdir()
    (d / "apcsf_8x6_1234rd_4000.txt").write_text("  J       CT       CP       eta\n"
                                                 "0.2 0.100 0.070 0.286\n0.4 0.070 0.060 0.467\n")
    (d / "apcsf_8x6_1234rd_6000.txt").write_text("  J       CT       CP       eta\n0.2 0.105 0.072 0.292\n")
    (d / "apcsf_8x6_static_1234rd.txt").write_text("RPM  CT  CP\n4000 0.12 0.075\n6000 0.125 0.077\n")
    u = read_uiuc_tables(d)
    assert u.diameter_m == pytest.approx(8 * 0.0254)
    assert list(u.rpm) == [4000, 4000, 4000, 6000, 6000]
    assert list(u.J) == [0.0, 0.2, 0.4, 0.0, 0.2]
    assert u.CQ[1] == pytest.approx(0.070 / (2 * math.pi))
    (d / "bad_8x6_5000.txt").write_text("J CT\n0.1 0.1\n")
    with pytest.raises(ValueError, match="header must start"):
        read_uiuc_tables(d / "bad_8x6_5000.txt")


def test_bad_inputs_name_the_problem(tmp_path):
    p = tmp_path / "b.csv"
    p.write_text("r_m,chord_m,twist_deg\n0.02,0.01,30\n0.05,-0.01,20\n")
    with pytest.raises(ValueError, match="negative chord"):
        bem.BladeGeometry.from_table(p)
    p.write_text("r_R,c_R,twist_deg\n0.2,0.1,30\n1.0,0.05,10\n")
    with pytest.raises(ValueError, match="radius_m"):
        bem.BladeGeometry.from_table(p)
    q = tmp_path / "p.dat"
    q.write_text("alpha_deg,cl,cd\n" + "".join(f"{a},{0.1 * a},0.02\n" for a in range(-10, 11)))
    with pytest.raises(ValueError, match="-180..180"):
        bem.SectionPolar.from_file(q)
    pe0 = tmp_path / "x.PE0"
    pe0.write_text("9x4\n" + " ".join(["1.0"] * 13) + "\n" + " ".join(["2.0"] * 13) + "\n BLADES:  2\n")
    with pytest.raises(ValueError, match="RADIUS"):
        bem.BladeGeometry.from_apc_pe0(pe0)
    with pytest.raises(ValueError, match="rpm"):
        bem.solve_bem(bem.BladeGeometry("b", 0.1, 0.01, 2, [0.02, 0.1], [0.01, 0.01], [20, 10]),
                      bem.thin_airfoil_polar(), 1.0, 0.0)


def test_vectorised_bisection_matches_brentq_per_station(polar):
    """An independent root finder: scipy's brentq on the same residual, station by station."""
    from scipy.optimize import brentq
    blade = bem.BladeGeometry.from_table(data_dir() / "geometry" / "tudelft_8in_blade.csv")
    st = bem.BEMSettings(n_stations=25)
    V, rpm = 9.0, 6000.0
    sol = bem.solve_bem(blade, polar, V, rpm, settings=st)
    r, dr = bem._stations(blade, st.n_stations)
    chord = np.interp(r, blade.r_m, blade.chord_m)
    theta = np.radians(np.interp(r, blade.r_m, blade.twist_deg))
    omega_r = rpm * 2 * math.pi / 60 * r
    phis = []
    for i in range(r.size):
        loads = bem._Loads(blade, polar, st, r[i:i + 1], theta[i:i + 1], chord[i:i + 1], V, omega_r[i:i + 1])
        phis.append(brentq(lambda p, L=loads: float(L.residual(np.array([p]))[0]), 1e-6, math.pi / 2, xtol=1e-14))
    assert np.allclose(sol.phi, phis, atol=1e-10)
    assert sol.bracketed.all()
