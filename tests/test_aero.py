"""Tests of tailsitter_opt.model.aero: default table physics, fit quality and smoothness, CSV checks."""
import math

import casadi as ca
import numpy as np
import pytest

from tailsitter_opt.model import aero
from tailsitter_opt.model.aero import COEFFS, AeroTable, load_default_fit

# Measured on the default table (8 alpha harmonics, 3 beta terms, linear in V):
# CL 8.5 %, CD 1.3 % (the paper: 10 % and 8 %).  Bounds leave a little head-room.
CL_MEAN_RESIDUAL_BOUND = 0.10
CD_MEAN_RESIDUAL_BOUND = 0.03


@pytest.fixture(scope="module")
def fit():
    return load_default_fit()


@pytest.fixture(scope="module")
def table(fit):
    return fit.table


def _random_points(n=200, seed=1):
    rng = np.random.default_rng(seed)
    V = rng.uniform(0.0, 25.0, n)
    a = rng.uniform(-math.pi, math.pi, n)
    b = rng.uniform(0.0, math.pi / 2, n)
    return V, a, b


def test_beta_parity_of_fit(fit):
    V, a, b = _random_points()
    plus = dict(zip(COEFFS, fit.coefficients(V, a, b)))
    minus = dict(zip(COEFFS, fit.coefficients(V, a, -b)))
    for c in ("CY", "Cl", "Cn"):
        np.testing.assert_allclose(minus[c], -plus[c], atol=1e-12, err_msg=c)
        assert np.max(np.abs(plus[c])) > 1e-3, c  # not trivially zero
    for c in ("CL", "CD", "Cm"):
        np.testing.assert_allclose(minus[c], plus[c], atol=1e-12, err_msg=c)


def test_table_physics(table):
    A = table.alpha_deg
    i0, ip, im = [int(np.argmin(np.abs(A - x))) for x in (0.0, 180.0, -180.0)]
    b0 = 0
    CL, CD = table.data["CL"], table.data["CD"]
    for i in (i0, ip, im):
        assert np.all(np.abs(CL[:, i, :]) < 1e-6)
    # lift positive in attached flow, C_D > 0 everywhere
    i10 = int(np.argmin(np.abs(A - 10.0)))
    assert np.all(CL[:, i10, b0] > 0.3)
    assert np.all(CD > 0.0) or np.all(CD[:, :, table.beta_deg < 90] > 0)
    assert np.all(CD[:, :, table.beta_deg < 90] > 0.0)
    # C_D maximal near +-90 deg
    for iv in range(table.shape[0]):
        amax = abs(A[int(np.argmax(CD[iv, :, b0]))])
        assert 75.0 <= amax <= 105.0
    # sideslip signs: C_Y < 0, C_n > 0 (weathercock), C_l < 0 at positive lift
    i15 = int(np.argmin(np.abs(table.beta_deg - 15.0)))
    assert np.all(table.data["CY"][:, :, i15] < 0)
    assert np.all(table.data["Cn"][:, :, i15] > 0)
    assert np.all(table.data["Cl"][:, i10, i15] < 0)
    # static stability in pitch: dCm/dalpha < 0 around alpha = 0
    i5 = int(np.argmin(np.abs(A - 5.0)))
    assert np.all(table.data["Cm"][:, i5, b0] < table.data["Cm"][:, i0, b0])


def test_residual_report_matches_recomputation(fit, table):
    rep = fit.residual_report()
    Vg, Ag, Bg = table.grid()
    pred = dict(zip(COEFFS, fit.coefficients(Vg, np.radians(Ag), np.radians(Bg))))
    for c in COEFFS:
        d = table.data[c]
        r = pred[c] - d
        assert rep[c]["mean_residual"] == pytest.approx(np.mean(np.abs(r)) / np.mean(np.abs(d)), rel=1e-6)
        assert rep[c]["max_abs"] == pytest.approx(np.max(np.abs(r)), rel=1e-6, abs=1e-12)
        assert rep[c]["rms"] == pytest.approx(np.sqrt(np.mean(r ** 2)), rel=1e-6, abs=1e-12)


def test_mean_residual_bounds(fit):
    rep = fit.residual_report()
    assert rep["CL"]["mean_residual"] < CL_MEAN_RESIDUAL_BOUND
    assert rep["CD"]["mean_residual"] < CD_MEAN_RESIDUAL_BOUND


@pytest.mark.parametrize("kind", [ca.SX, ca.MX])
def test_numeric_and_casadi_agree(fit, kind):
    V, a, b = _random_points(30, seed=3)
    b = b * np.sign(np.random.default_rng(4).uniform(-1, 1, b.size))
    num = fit.coefficients(V, a, b)
    x = kind.sym("x", 3)
    out = fit.coefficients(x[0], x[1], x[2])
    assert all(isinstance(o, kind) for o in out)
    f = ca.Function("f", [x], [ca.vertcat(*out)])
    for k in range(V.size):
        val = np.array(f([V[k], a[k], b[k]])).ravel()
        np.testing.assert_allclose(val, [n[k] for n in num], rtol=1e-9, atol=1e-10)


def _tw_min_deg(CL, CD, theta):
    den = CL * np.cos(theta) + CD * np.sin(theta)
    tw = np.where(den > 0, CD / np.where(den > 0, den, 1.0), np.inf)
    return math.degrees(theta[int(np.argmin(tw))])


def test_level_flight_thrust_to_weight_minimum(fit):
    theta = np.radians(np.arange(1.0, 90.01, 0.1))
    for V in aero.PAPER_AIRSPEEDS:
        CL, CD, *_ = fit.coefficients(np.full_like(theta, V), theta, 0 * theta)
        assert 10.0 <= _tw_min_deg(CL, CD, theta) <= 14.0, V
        tw90 = CD[-1] / (CL[-1] * 0 + CD[-1])
        assert tw90 == pytest.approx(1.0)
    # trim-consistent airspeed for a 15 N vehicle: W = q S (C_L + C_D tan theta).  The faster
    # (lower-drag, higher-Re) flight at low pitch pulls this minimum ~1 deg lower (10.6 deg
    # measured with C_D0 = 0.08, against 11.4-12.0 deg at the fixed airspeeds above).
    W, S, rho = 15.0, 0.234, 1.225
    V = np.full_like(theta, 12.0)
    for _ in range(30):
        CL, CD, *_ = fit.coefficients(V, theta, 0 * theta)
        q = W / (S * np.maximum(CL + CD * np.tan(theta), 1e-3))
        V = np.sqrt(2 * q / rho)
    assert 10.0 <= _tw_min_deg(CL, CD, theta) <= 14.0


def test_casadi_hessian_finite(fit):
    x = ca.SX.sym("x", 3)
    out = ca.vertcat(*fit.coefficients(x[0], x[1], x[2]))
    H = ca.Function("H", [x], [ca.jacobian(ca.jacobian(ca.sum1(out * np.arange(1, 7)), x), x)])
    for V in (0.0, 2.0, 10.0, 30.0, 200.0):
        for a in (0.0, math.pi, -math.pi):
            for b in (0.0, math.pi / 2, -math.pi / 2):
                h = np.array(H([V, a, b]))
                assert np.all(np.isfinite(h)), (V, a, b)


def test_csv_roundtrip(table, tmp_path):
    p = table.to_csv(tmp_path / "t.csv")
    t2 = AeroTable.from_csv(p)
    for c in COEFFS:
        np.testing.assert_allclose(t2.data[c], table.data[c], atol=1e-6)
    with pytest.raises(FileExistsError):
        table.to_csv(p)


def _small_csv(tmp_path, transform=None, alpha_scale=1.0, drop=None):
    lines = ["# test", "V_mps,alpha_deg,beta_deg,CL,CD,CY,Cl,Cm,Cn"]
    for V in (5.0, 10.0):
        for a in (-180.0, -90.0, 0.0, 90.0, 180.0):
            for b in (0.0, 45.0):
                vals = [V, a * alpha_scale, b, 0.1, 0.5, -0.1, 0.0, 0.0, 0.01]
                lines.append(",".join(str(v) for v in vals))
    if transform:
        lines = transform(lines)
    if drop is not None:
        hdr = lines[1].split(",")
        k = hdr.index(drop)
        lines = lines[:1] + [",".join(x for j, x in enumerate(l.split(",")) if j != k) for l in lines[1:]]
    p = tmp_path / "u.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_from_csv_accepts_valid(tmp_path):
    t = AeroTable.from_csv(_small_csv(tmp_path))
    assert t.shape == (2, 5, 2)


def test_from_csv_missing_column(tmp_path):
    with pytest.raises(ValueError, match="Cm"):
        AeroTable.from_csv(_small_csv(tmp_path, drop="Cm"))


def test_from_csv_nan(tmp_path):
    def put_nan(lines):
        f = lines[5].split(",")
        f[4] = "nan"  # CD
        lines[5] = ",".join(f)
        return lines
    with pytest.raises(ValueError, match=r"'CD'.*row 4"):
        AeroTable.from_csv(_small_csv(tmp_path, transform=put_nan))


def test_from_csv_alpha_radians(tmp_path):
    with pytest.raises(ValueError, match="alpha_deg.*radians"):
        AeroTable.from_csv(_small_csv(tmp_path, alpha_scale=math.pi / 180.0 * 0.999))


def test_from_csv_alpha_out_of_range(tmp_path):
    with pytest.raises(ValueError, match="alpha_deg"):
        AeroTable.from_csv(_small_csv(tmp_path, alpha_scale=1.5))


def test_from_csv_incomplete_grid(tmp_path):
    with pytest.raises(ValueError, match="grid not complete"):
        AeroTable.from_csv(_small_csv(tmp_path, transform=lambda ls: ls[:-1]))


def test_json_cache_roundtrip(fit, tmp_path):
    p = fit.to_json(tmp_path / "fit.json")
    f2 = aero.AeroFit.from_json(p)
    V, a, b = _random_points(20, seed=7)
    for x, y in zip(fit.coefficients(V, a, b), f2.coefficients(V, a, b)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-14)
    assert f2.residual_report()["CL"] == fit.residual_report()["CL"]
