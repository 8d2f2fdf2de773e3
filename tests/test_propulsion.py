"""Tests for tailsitter_opt.model.propulsion and scripts/derive_propeller_table.py."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tailsitter_opt._paths import data_dir
from tailsitter_opt.model.propulsion import (
    PropellerModel,
    PropellerTable,
    load_propeller_table,
    motor_current_quasi_static,
    motor_current_rate,
    rotor_acceleration,
)

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "derive_propeller_table.py"
APC_DIR = ROOT.parent / "shared" / "data" / "apc"
CSV = data_dir() / "propellers" / "apc_9.5x4.5.csv"

# APC's dimensional columns use this density (0.002378 slug/ft^3), see test_apc_density.
RHO_APC = 1.2256


@pytest.fixture(scope="module")
def table() -> PropellerTable:
    return load_propeller_table("apc_9.5x4.5")


@pytest.fixture(scope="module")
def model(table) -> PropellerModel:
    return PropellerModel.from_table(table)


def _csv_columns(path: Path) -> dict:
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    head = lines[0].split(",")
    data = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    return {h: data[:, k] for k, h in enumerate(head)}


# ------------------------------------------------------------------ table / loader
def test_table_loaded(table):
    assert table.name == "apc_9.5x4.5"
    assert table.diameter_m == pytest.approx(0.2413)
    assert table.rpm.shape == table.J.shape == table.CT.shape == table.CQ.shape == (750,)
    assert "PER3_95x45.dat" in table.source
    assert table.rpm.min() == 1000 and table.rpm.max() == 25000


@pytest.mark.parametrize("name", ["apc_9x4.5MR", "apc_10x4.5MR"])
def test_neighbour_tables_fit(name):
    t = load_propeller_table(name)
    m = PropellerModel.from_table(t, rpm_max=10000.0)
    rep = m.fit_report()
    # measured: CT max 0.0012 / 0.0014, CQ max 0.00016 / 0.00013 (9x4.5MR / 10x4.5MR)
    assert rep["ct_max_abs_err"] < 0.0015
    assert rep["cq_max_abs_err"] < 0.0002


def test_apc_density():
    """Ct and the Thrust (lbf) column agree for rho = 1.2256 kg/m^3, not 1.225 (to 0.1 %)."""
    c = _csv_columns(CSV)
    D = 0.2413
    n = c["rpm"] / 60.0
    sel = c["thrust_N"] > 2.0  # enough digits in the lbf column
    rho = c["thrust_N"][sel] / (c["CT"][sel] * n[sel] ** 2 * D ** 4)
    assert np.median(rho) == pytest.approx(RHO_APC, abs=0.0005)
    assert abs(np.median(rho) - 1.225) > 0.0004
    selq = c["torque_Nm"] > 0.2
    rho_q = c["torque_Nm"][selq] / (c["CQ"][selq] * n[selq] ** 2 * D ** 5)
    assert np.median(rho_q) == pytest.approx(RHO_APC, abs=0.0005)


def _broken(tmp_path, transform, name="broken.csv"):
    lines = CSV.read_text().splitlines()
    out = tmp_path / name
    out.write_text("\n".join(transform(lines)) + "\n")
    return out


def test_loader_missing_column(tmp_path):
    def drop_cq(lines):
        res = []
        for ln in lines:
            if ln.startswith("#"):
                res.append(ln)
            else:
                cells = ln.split(",")
                res.append(",".join(cells[:3] + cells[4:]))
        return res
    p = _broken(tmp_path, drop_cq)
    with pytest.raises(ValueError, match=r"broken\.csv.*CQ"):
        load_propeller_table(str(p))


def test_loader_nan(tmp_path):
    def nan_ct(lines):
        k = next(i for i, ln in enumerate(lines) if ln.startswith("rpm,"))
        cells = lines[k + 5].split(",")
        cells[2] = "nan"
        lines[k + 5] = ",".join(cells)
        return lines
    p = _broken(tmp_path, nan_ct)
    with pytest.raises(ValueError, match=r"broken\.csv.*CT"):
        load_propeller_table(str(p))


def test_loader_negative_rpm(tmp_path):
    def neg(lines):
        k = next(i for i, ln in enumerate(lines) if ln.startswith("rpm,"))
        lines[k + 1] = "-" + lines[k + 1]
        return lines
    p = _broken(tmp_path, neg)
    with pytest.raises(ValueError, match=r"broken\.csv.*rpm"):
        load_propeller_table(str(p))


# ------------------------------------------------------------------ fit quality
def test_fit_reproduces_apc_points(model, table):
    """Measured (deg_J=5, deg_rpm=3, rpm<=16000, 480 points): CT max 0.00093 / mean 0.00032,
    CQ max 0.00024 / mean 0.000038.  The CT floor is set by APC printing J with 2 decimals."""
    rep = model.fit_report()
    assert rep["n_points_fitted"] == 480
    assert rep["ct_max_abs_err"] < 0.0010
    assert rep["ct_mean_abs_err"] < 0.00035
    assert rep["cq_max_abs_err"] < 0.00027
    assert rep["cq_mean_abs_err"] < 0.000045
    # independent recomputation on the points themselves
    m = table.rpm <= 16000
    assert np.max(np.abs(model.ct(table.J[m], table.rpm[m]) - table.CT[m])) < 0.0010
    # windmill point: CT crosses zero at J ~ 0.67 (APC rows with CT ~ 0 at J = 0.66-0.68)
    for rpm, Jw in rep["windmill_J"].items():
        assert 0.66 <= Jw <= 0.68, (rpm, Jw)


def test_thrust_falls_with_J(model):
    J = np.linspace(0.0, 0.68, 69)
    for rpm in np.arange(1000.0, 16001.0, 500.0):
        ct = model.ct(J, np.full_like(J, rpm))
        assert np.all(np.diff(ct) < 0), rpm
    # and beyond the data: still falling past windmill
    J2 = np.linspace(0.68, 5.0, 50)
    assert np.all(np.diff(model.ct(J2, 6000.0 + 0 * J2)) < 0)


def test_static_thrust_matches_apc_newtons(model):
    c = _csv_columns(CSV)
    for rpm in (4000.0, 6000.0, 10000.0):
        row = np.nonzero((c["rpm"] == rpm) & (c["J"] == 0.0))[0][0]
        sigma = rpm * 2 * math.pi / 60
        T, Q = model.thrust_torque(sigma, 0.0, RHO_APC)
        # measured: T within 0.2 %, Q within 1.4 % (APC prints 3 decimals of lbf / in-lbf,
        # i.e. up to 2.5 % of the 4000 rpm torque, plus the fit error)
        assert T == pytest.approx(c["thrust_N"][row], rel=0.004)
        assert Q == pytest.approx(c["torque_Nm"][row], rel=0.02)
    # hover point of the default vehicle: ~3.7 N per prop near 6000 rpm
    T6, _ = model.thrust_torque(6000 * 2 * math.pi / 60, 0.0, 1.225)
    assert 3.4 < T6 < 4.0


# ------------------------------------------------------------------ smoothness / robustness
def _fun(model):
    s, v = ca.SX.sym("s"), ca.SX.sym("v")
    x = ca.vertcat(s, v)
    T, Q = model.thrust_torque(s, v, 1.225)
    out = ca.vertcat(T, Q)
    H_T, _ = ca.hessian(T, x)
    H_Q, _ = ca.hessian(Q, x)
    return ca.Function("f", [s, v], [out, ca.jacobian(out, x), H_T, H_Q])


@pytest.mark.parametrize("sigma,v", [
    (0.0, 0.0), (0.0, 15.0), (0.0, -15.0), (1e-3, 20.0),  # sigma -> 0
    (600.0, -10.0), (300.0, -20.0),                         # J < 0
    (600.0, 20.0), (100.0, 20.0), (50.0, 30.0),             # J well past windmill
    (600.0, 0.0), (2000.0, 5.0), (-50.0, 3.0),              # J = 0 boundary, high rpm, sigma<0
])
def test_finite_value_jacobian_hessian(model, sigma, v):
    f = _fun(model)
    for a in f(sigma, v):
        arr = np.array(a)
        assert np.all(np.isfinite(arr)), (sigma, v, arr)


def test_zero_speed_limit(model):
    for v in (-20.0, 0.0, 20.0):
        T, Q = model.thrust_torque(np.array([0.0, 1e-4, 1e-2]), v + 0 * np.zeros(3), 1.225)
        assert T[0] == 0.0 and Q[0] == 0.0
        assert np.all(np.abs(T) < 1e-4) and np.all(np.abs(Q) < 1e-5)
    # J stays bounded thanks to sigma0
    J = model.advance_ratio(np.linspace(0, 50, 501), 20.0 + np.zeros(501))
    assert np.all(np.isfinite(J)) and np.max(J) < 2 * math.pi * 20 / (0.2413 * 2 * model.sigma0) + 1e-9


def test_sign_past_windmill_and_reverse_flow(model):
    sigma = 6000 * 2 * math.pi / 60
    T_w, Q_w = model.thrust_torque(sigma, 2 * 0.95 * sigma * 0.2413 / (2 * math.pi), 1.225)  # J=1.9
    assert T_w < 0 and Q_w < 0
    T0, Q0 = model.thrust_torque(sigma, 0.0, 1.225)
    Tb, Qb = model.thrust_torque(sigma, -30.0, 1.225)  # J ~ -1.3
    assert T0 < Tb < 1.15 * T0  # bounded continuation for flow from behind
    assert 0.8 * Q0 < Qb < 1.2 * Q0


@pytest.mark.parametrize("Jb_attr", ["J_hi", "J_lo"])
def test_c2_across_extrapolation_boundaries(model, Jb_attr):
    J, r = ca.SX.sym("J"), ca.SX.sym("r")
    for c in (model.ct(J, r), model.cq(J, r)):
        d1 = ca.jacobian(c, J)
        d2 = ca.jacobian(d1, J)
        f = ca.Function("f", [J, r], [c, d1, d2])
        Jb = getattr(model, Jb_attr)
        for rpm in (800.0, 6000.0, 20000.0):
            lo = [float(x) for x in f(Jb - 1e-7, rpm)]
            hi = [float(x) for x in f(Jb + 1e-7, rpm)]
            for a, b in zip(lo, hi):
                assert abs(a - b) < 1e-5 * max(1.0, abs(a)), (Jb_attr, rpm, lo, hi)


def test_rpm_clamp_is_smooth_and_bounded(model):
    rpm = np.linspace(-5000, 60000, 6501)
    for fn in (model.ct, model.cq):
        y = fn(0.3 + 0 * rpm, rpm)
        assert np.all(np.isfinite(y))
        assert np.max(np.abs(np.diff(y, 2))) < 1e-6  # no kinks at the clamp edges
    # frozen-ish beyond the fitted range
    assert model.ct(0.3, 40000.0) == pytest.approx(model.ct(0.3, 17000.0), abs=0.003)


def test_casadi_numpy_agree(model):
    rng = np.random.default_rng(0)
    J = rng.uniform(-2.0, 3.0, 200)
    rpm = rng.uniform(-1000.0, 30000.0, 200)
    Js, rs = ca.SX.sym("J"), ca.SX.sym("r")
    f = ca.Function("f", [Js, rs], [model.ct(Js, rs), model.cq(Js, rs)])
    ct_c, cq_c = (np.array(a).ravel() for a in f.map(200)(J, rpm))
    np.testing.assert_allclose(model.ct(J, rpm), ct_c, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(model.cq(J, rpm), cq_c, rtol=1e-12, atol=1e-14)
    # MX and DM in -> CasADi out; float in -> float out
    sm, vm = ca.MX.sym("s"), ca.MX.sym("v")
    g = ca.Function("g", [sm, vm], list(model.thrust_torque(sm, vm, 1.2)))
    sig = rng.uniform(0, 1500, 20)
    vel = rng.uniform(-25, 25, 20)
    T_np, Q_np = model.thrust_torque(sig, vel, 1.2)
    for k in range(20):
        Tk, Qk = g(sig[k], vel[k])
        assert float(Tk) == pytest.approx(T_np[k], rel=1e-12, abs=1e-14)
        assert float(Qk) == pytest.approx(Q_np[k], rel=1e-12, abs=1e-14)
    assert isinstance(model.ct(ca.DM(0.2), ca.DM(5000)), ca.DM)
    assert isinstance(model.ct(0.2, 5000), float)
    assert isinstance(model.thrust_torque(600.0, 3.0, 1.2)[0], float)
    assert model.advance_ratio(600.0, 3.0) == pytest.approx(2 * math.pi * 3 / (600 * 0.2413), rel=1e-4)


def test_graph_small(table):
    m = PropellerModel.from_table(load_propeller_table("apc_9.5x4.5"))
    s, v = ca.SX.sym("s"), ca.SX.sym("v")
    f = ca.Function("f", [s, v], list(m.thrust_torque(s, v, 1.225)))
    assert f.n_instructions() < 400


# ------------------------------------------------------------------ motor
def test_motor_equations():
    i = motor_current_quasi_static(0.5, 12.0, 400.0, 0.01, 0.1)
    assert i == pytest.approx((6.0 - 4.0) / 0.1)
    assert motor_current_rate(i, 0.5, 12.0, 400.0, 0.01, 0.1, 1e-4) == pytest.approx(0.0, abs=1e-9)
    assert rotor_acceleration(10.0, 400.0, 0.05, 0.01, 1e-5, 1e-4) == pytest.approx(
        (0.1 - 0.004 - 0.05) / 1e-4)
    u = ca.SX.sym("u")
    assert isinstance(motor_current_quasi_static(u, 12.0, 400.0, 0.01, 0.1), ca.SX)


# ------------------------------------------------------------------ derivation script
needs_apc = pytest.mark.skipif(not (APC_DIR / "PER3_95x45.dat").exists(),
                               reason="APC source files not available")


@needs_apc
def test_derivation_round_trip(tmp_path):
    out = tmp_path / "t.csv"
    r = subprocess.run([sys.executable, str(SCRIPT), "--source", str(APC_DIR / "PER3_95x45.dat"),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_text() == CSV.read_text()
    text = CSV.read_text()
    for needle in ("APC Propellers / Landing Products", "PER3_95x45.dat", "2014-12-25",
                   "computed predictions", "diameter_m: 0.2413", "derive_propeller_table.py"):
        assert needle in text


@needs_apc
def test_derivation_refuses_overwrite(tmp_path):
    out = tmp_path / "t.csv"
    out.write_text("user data\n")
    cmd = [sys.executable, str(SCRIPT), "--source", str(APC_DIR / "PER3_95x45.dat"), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode != 0 and "--force" in r.stderr
    assert out.read_text() == "user data\n"
    r = subprocess.run(cmd + ["--force"], capture_output=True, text=True)
    assert r.returncode == 0
    assert out.read_text() == CSV.read_text()
