"""Airframe geometry -> full-attitude aerodynamic table (the :class:`~tailsitter_opt.model.aero.AeroTable`
grid the model uses: the paper's airspeeds, alpha -180..180 deg, beta 0..90 deg).

Stages (each a function returning a small frozen dataclass):

1. :func:`section_data` -- the wing section's 360-degree polar on a set of Reynolds numbers:
   either the Sheldahl & Klimas (1981) wind-tunnel data (``airfoil = "sheldahl:NACA_0015"``,
   carried in ``data/airfoils/sheldahl_naca0015.csv``; other Sheldahl sections are read from a
   CACTUS-format file next to the geometry file or in ``../shared/data/airfoil/``) or,
   for any other section (a name of the UIUC coordinate database as shipped with AeroSandbox, or
   a Selig-format coordinate file), NeuralFoil (Sharpe & Hansman 2025, "NeuralFoil: an airfoil
   aerodynamics analysis tool using physics-informed machine learning", arXiv 2503.16323) in
   attached flow, -25..25 deg, continued to 360 degrees by :func:`extend_360`
   (Viterna & Corrigan 1982 to 90 deg, mirrored beyond as in NREL's AirfoilPrep, Hansen 2012).
2. :func:`drag_buildup` -- parasitic drag of the fins, pods, booms and listed bluff items
   (component build-up of Raymer, *Aircraft Design: A Conceptual Approach*, 6th ed. 2018,
   sec. 12.5: C_D0 = sum C_f FF Q S_wet / S_ref, fully turbulent C_f = 0.455 / (log10 Re)^2.58,
   FF = 1 + 60/f^3 + f/400 for bodies of fineness f, 1 + 0.6/(x/c)_m (t/c) + 100 (t/c)^4 for
   fins, (x/c)_m = 0.3).  The rotors are not in it: their drag is the propeller model's
   (C_T(J) and the H-force).  Acts along the airspeed (bluff, direction independent).
3. :func:`strip_table` -- the full-attitude strip / cross-flow model of
   :func:`tailsitter_opt.model.aero.build_flying_wing_table` (Helmbold lift slope, induced
   drag, Viterna-Corrigan finite-wing post-stall, centre-of-pressure travel, cross-flow
   principle in sideslip, low-AR fins, sweep dihedral effect; every step cited there) with the
   planform's numbers: area, mean aerodynamic chord, static margin from the MAC quarter chord,
   Oswald e of Raymer eq. 12.48 (straight) / 12.49 (swept > 30 deg), fins, the section's
   zero-lift angle, moment and the wing's mean incidence.
4. :func:`aerobuildup_attached` (``method.attached = "aerobuildup"``, the default; needs the
   ``geometry`` extra) -- AeroSandbox's AeroBuildup (Sharpe 2021, MIT thesis "AeroSandbox: a
   differentiable framework for aircraft design optimization"; NeuralFoil sections with
   lifting-line corrections) on the wing gives C_L, C_D, C_m at attached flow, |alpha| <= 16 deg
   and beta <= 40 deg, taken from its body-axis forces into the table's (D, L) (along / normal to
   the airspeed's projection on the x-z plane, not wind axes), plus the build-up drag of fins and
   bodies; it is blended into the strip table with a cosine taper: full weight for
   |alpha| <= 8 deg, none beyond 16 deg, full weight for beta <= 20 deg, none beyond 40 deg.  The
   fins stay the strip model's (normal force only: AeroBuildup's lifting-line fins would carry
   leading-edge suction, a forward force worth up to 0.03 in C_D at 20 deg sideslip here, which
   sharp-edged low-aspect-ratio fins do not develop; Polhamus 1966, NASA TN D-3767), and so do the
   lateral coefficients (C_Y, C_l, C_n).  ``attached = "strip"`` uses the strip model everywhere (no
   AeroSandbox needed with Sheldahl data).

Not modelled: rotor slipstream over the wing, wing dihedral and twist in the lateral
coefficients, control surfaces, fin-wing interference beyond Raymer's Q.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tailsitter_opt._paths import data_dir
from tailsitter_opt.model import aero
from tailsitter_opt.model.geometry import AirframeGeometry

__all__ = ["AirframeSettings", "SectionData", "DragBuildup", "section_data", "extend_360", "drag_buildup",
           "oswald_raymer", "strip_table", "read_section_csv", "aerobuildup_attached", "build_airframe_table",
           "compare_tables", "require_aerosandbox"]

EXTRA_HINT = "pip install 'tailsitter_opt[geometry]' (AeroSandbox with NeuralFoil)"


def require_aerosandbox():
    """Import AeroSandbox or raise ImportError naming the optional extra that provides it."""
    try:
        import aerosandbox as asb
    except ImportError:
        raise ImportError("this airframe build needs AeroSandbox (NeuralFoil section polars, AeroBuildup): "
                          f"{EXTRA_HINT}; or use airfoil = \"sheldahl:NACA_0015\" with "
                          "[method] attached = \"strip\"") from None
    return asb


@dataclass(frozen=True)
class AirframeSettings:
    """Grid and options of :func:`build_airframe_table`.

    ``airspeeds`` [m/s], ``alpha_step_deg``, ``beta_deg`` [deg]: the table grid (default the
    paper's, as the default table).  ``rho`` [kg/m^3], ``nu`` [m^2/s]: air.  ``section_re``: the
    Reynolds numbers of the NeuralFoil polars.  ``alpha_blend_deg`` / ``beta_blend_deg``: where
    the attached-flow weight falls from 1 to 0 (cosine taper).
    """

    airspeeds: tuple = aero.PAPER_AIRSPEEDS
    alpha_step_deg: float = 5.0
    beta_deg: tuple = (0, 15, 30, 45, 60, 75, 90)
    rho: float = 1.225
    nu: float = 1.5e-5
    section_re: tuple = (2e4, 5e4, 1e5, 2e5, 4e5, 1e6)
    alpha_blend_deg: tuple = (8.0, 16.0)
    beta_blend_deg: tuple = (20.0, 40.0)
    neuralfoil_model: str = "large"


# =============================================================================================
# 1. Section data
# =============================================================================================
@dataclass(frozen=True, eq=False)
class SectionData:
    """A 360-degree section polar: ``CL[i, j]``, ``CD[i, j]`` at ``Re[i]``, ``alpha_deg[j]``
    (-180..180), the zero-lift angle [deg] and the quarter-chord moment at zero lift."""

    title: str
    source: str
    kind: str
    Re: np.ndarray
    alpha_deg: np.ndarray
    CL: np.ndarray
    CD: np.ndarray
    alpha_zero_lift_deg: float = 0.0
    cm0: float = 0.0


def read_section_csv(path):
    """Read a multi-Reynolds 360-degree section table (columns ``Re, alpha_deg, cl, cd``, ``#``
    comments, ``# name: X``; the form of ``data/airfoils/sheldahl_*.csv``) ->
    (title, Re (nRe,), alpha_deg (nA,), CL, CD (nRe, nA)).  Every Reynolds block needs the same angles."""
    path = Path(path)
    title, rows = path.stem, []
    for lineno, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.strip()
        if line.startswith("# name:"):
            title = line.split(":", 1)[1].strip()
        if not line or line.startswith("#") or line.lower().startswith("re,"):
            continue
        try:
            rows.append([float(x) for x in line.split(",")])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: not a number in {line!r}") from None
        if len(rows[-1]) != 4:
            raise ValueError(f"{path}:{lineno}: expected 4 columns Re, alpha_deg, cl, cd")
    arr = np.array(rows)
    if arr.size == 0:
        raise ValueError(f"{path}: no data rows")
    Re = np.unique(arr[:, 0])
    blocks = [arr[arr[:, 0] == r] for r in Re]
    a = blocks[0][:, 1]
    if any(b.shape != blocks[0].shape or np.any(b[:, 1] != a) for b in blocks):
        raise ValueError(f"{path}: Reynolds blocks have different alpha grids")
    return title, Re, a, np.array([b[:, 2] for b in blocks]), np.array([b[:, 3] for b in blocks])


def _sheldahl_file(name: str, geom: AirframeGeometry) -> Path:
    packaged = data_dir() / "airfoils" / f"sheldahl_{name.lower().replace('_', '')}.csv"
    if packaged.is_file():
        return packaged
    cands = [geom.resolve(name), geom.resolve(f"{name}.dat")]
    here = Path(__file__).resolve()
    for base in (here.parents[2].parent / "shared" / "data" / "airfoil", Path("/work/shared/data/airfoil")):
        cands += [base / f"{name}.dat", base / name]
    for p in cands:
        if p.is_file():
            return p
    raise FileNotFoundError(f"geometry field 'wing.airfoil': Sheldahl file {name!r} not found "
                            "(looked next to the geometry file and in ../shared/data/airfoil/)")


def _vc_branch(x, a_s, cl_s, cd_s, cdmax):
    """Viterna & Corrigan (1982) for x in [a_s, pi/2] [rad], matched to (cl_s, cd_s) at a_s."""
    A1 = cdmax / 2.0
    A2 = (cl_s - cdmax * math.sin(a_s) * math.cos(a_s)) * math.sin(a_s) / math.cos(a_s) ** 2
    B2 = (cd_s - cdmax * math.sin(a_s) ** 2) / math.cos(a_s)
    x = np.clip(x, a_s, math.pi / 2)
    return A1 * np.sin(2 * x) + A2 * np.cos(x) ** 2 / np.sin(x), cdmax * np.sin(x) ** 2 + B2 * np.cos(x)


def _stall_index(a, cl, sign):
    """Index of the first local extremum of cl beyond 4 deg on the side ``sign`` (+1/-1)."""
    idx = np.nonzero(sign * a > 4.0)[0]
    idx = idx if sign > 0 else idx[::-1]
    y = sign * cl[idx]
    dec = np.nonzero(np.diff(y) < 0)[0]
    return int(idx[dec[0]]) if dec.size else int(idx[np.argmax(y)])


def extend_360(alpha_deg, cl, cd, cdmax: float = 1.8, reverse_factor: float = 0.7):
    """Continue an attached-flow polar (``alpha_deg`` covering at least -20..20) to -180..180 deg.

    Between the stall points (first c_l extremum beyond +-4 deg) the polar is kept; from stall to
    90 deg the Viterna & Corrigan (1982) extrapolation with C_D,max = ``cdmax`` (1.8: the 2D
    flat-plate value of the Sheldahl & Klimas data) takes over, matched in value at stall; from
    90 deg to 180 deg - alpha_s it is mirrored with c_l scaled by -``reverse_factor`` and in
    reversed attached flow c_l falls linearly to zero at 180 deg and c_d to twice the minimum
    drag (AirfoilPrep, Hansen 2012, NREL).  Returns (alpha_deg 0.5-deg grid, cl, cd).
    """
    a = np.asarray(alpha_deg, float)
    cl = np.asarray(cl, float)
    cd = np.asarray(cd, float)
    ip, ineg = _stall_index(a, cl, +1), _stall_index(a, cl, -1)
    grid = np.arange(-180.0, 180.0 + 1e-9, 0.5)
    x = np.radians(np.abs(grid))
    out_cl = np.empty(grid.shape)
    out_cd = np.empty(grid.shape)
    cd_rev = 2.0 * float(np.min(cd))
    for sign, i_s in ((+1, ip), (-1, ineg)):
        side = (grid > 0) if sign > 0 else (grid <= 0)
        a_s = math.radians(abs(a[i_s]))
        cls, cds = sign * cl[i_s], cd[i_s]
        vc_l, vc_d = _vc_branch(x, a_s, cls, cds, cdmax)
        rv_l, rv_d = _vc_branch(math.pi - x, a_s, cls, cds, cdmax)
        fwd = x <= math.pi / 2
        rev_att = x >= math.pi - a_s
        t = (math.pi - x) / a_s
        cl_side = np.where(fwd, vc_l, np.where(rev_att, -reverse_factor * cls * t, -reverse_factor * rv_l))
        cd_side = np.where(fwd, vc_d, np.where(rev_att, cd_rev + (cds - cd_rev) * t ** 2, rv_d))
        out_cl[side] = sign * cl_side[side]
        out_cd[side] = cd_side[side]
    att = (grid >= a[ineg]) & (grid <= a[ip])
    out_cl[att] = np.interp(grid[att], a, cl)
    out_cd[att] = np.interp(grid[att], a, cd)
    return grid, out_cl, out_cd


def _asb_airfoil(spec: str, geom: AirframeGeometry):
    asb = require_aerosandbox()
    if geom.wing.airfoil_coordinates is not None:
        af = asb.Airfoil(name=spec, coordinates=geom.wing.airfoil_coordinates)
        return af, "coordinates given in the geometry file"
    p = geom.resolve(spec)
    if p.is_file():
        return asb.Airfoil(name=p.stem, coordinates=str(p)), f"coordinates {p.name}"
    af = asb.Airfoil(spec)
    if af.coordinates is None:
        raise ValueError(f"geometry field 'wing.airfoil': {spec!r} is neither a coordinate file nor "
                         "a name in the UIUC airfoil database shipped with AeroSandbox")
    return af, f"UIUC airfoil database coordinates '{spec}' (as shipped with AeroSandbox)"


def _neuralfoil_section(spec, geom, settings):
    af, what = _asb_airfoil(spec, geom)
    a_att = np.arange(-25.0, 25.0 + 1e-9, 0.5)
    CL, CD, a0s, cm0s = [], [], [], []
    for Re in settings.section_re:
        r = af.get_aero_from_neuralfoil(alpha=a_att, Re=float(Re), mach=0.0, model_size=settings.neuralfoil_model,
                                        include_360_deg_effects=False)
        cl, cd, cm = (np.asarray(r[k], float) for k in ("CL", "CD", "CM"))
        grid, cl360, cd360 = extend_360(a_att, cl, cd)
        CL.append(cl360)
        CD.append(cd360)
        m = np.abs(a_att) <= 8
        a0 = float(np.interp(0.0, cl[m], a_att[m]))
        a0s.append(a0)
        cm0s.append(float(np.interp(a0, a_att, cm)))
    src = (f"NeuralFoil ({settings.neuralfoil_model}) polars of {what}, Re "
           f"{', '.join(f'{x:.0e}' for x in settings.section_re)}, -25..25 deg, extended to 360 deg "
           "(Viterna & Corrigan 1982; AirfoilPrep mirroring)")
    return SectionData(af.name, src, "neuralfoil", np.asarray(settings.section_re, float), grid, np.array(CL),
                       np.array(CD), float(np.median(a0s)), float(np.median(cm0s)))


def section_data(geom: AirframeGeometry, settings: AirframeSettings = AirframeSettings()) -> SectionData:
    """The wing section's 360-degree polar (stage 1 of the module docstring)."""
    spec = geom.wing.airfoil
    if spec.lower().startswith("sheldahl:"):
        path = _sheldahl_file(spec.split(":", 1)[1], geom)
        reader = read_section_csv if path.suffix == ".csv" else aero.read_section_data
        title, Re, a, CL, CD = reader(path)
        return SectionData(title, f"Sheldahl & Klimas (1981), SAND80-2114, {title} ({path.name}), as "
                           "distributed with Sandia's CACTUS (BSD-3-Clause)", "sheldahl", Re, a, CL, CD)
    return _neuralfoil_section(spec, geom, settings)


# =============================================================================================
# 2. Drag build-up
# =============================================================================================
@dataclass(frozen=True)
class DragBuildup:
    """Parasitic drag areas ``items`` = ((name, C_D A [m^2]), ...), their sum ``cd_area`` and
    ``cd0`` = cd_area / S_ref, at the reference airspeed ``v_ref`` [m/s]."""

    items: tuple
    cd_area: float
    cd0: float
    v_ref: float
    method: str = ("Raymer (2018) sec. 12.5 component build-up: fully turbulent C_f = 0.455/(log10 Re)^2.58, "
                   "body FF = 1 + 60/f^3 + f/400, fin FF = 1 + 0.6/0.3 (t/c) + 100 (t/c)^4, interference Q; "
                   "S_wet = pi d l (bodies), (1.977 + 0.52 t/c) S (fins)")

    def without(self, kind: str) -> float:
        """C_D A [m^2] of the items whose name does not start with ``kind``."""
        return float(sum(a for n, a in self.items if not n.startswith(kind)))


def _cf_turbulent(Re):
    return 0.455 / math.log10(max(Re, 1e4)) ** 2.58


def drag_buildup(geom: AirframeGeometry, v_ref: float = 12.5, nu: float = 1.5e-5) -> DragBuildup:
    """Parasitic drag of fins, pods, booms and extra items (stage 2), at airspeed ``v_ref`` [m/s]."""
    items = []
    for i, f in enumerate(geom.fins):
        c = 0.5 * (f.root_chord + f.tip_chord)
        tc = f.thickness_ratio
        ff = 1 + 0.6 / 0.3 * tc + 100 * tc ** 4
        swet = (1.977 + 0.52 * tc) * f.area                      # Raymer eq. 12.12: both sides
        items.append((f"fin[{i}]", _cf_turbulent(v_ref * c / nu) * ff * swet))
    counts = {"pod": 0, "boom": 0}
    for b in geom.bodies:
        fr = b.length / b.diameter
        ff = 1 + 60 / fr ** 3 + fr / 400
        swet = math.pi * b.diameter * b.length
        items.append((f"{b.kind}[{counts[b.kind]}]", _cf_turbulent(v_ref * b.length / nu) * ff * b.interference * swet))
        counts[b.kind] += 1
    for i, (cda, _src) in enumerate(geom.extra_drag):
        items.append((f"extra_drag[{i}]", float(cda)))
    total = float(sum(a for _, a in items))
    return DragBuildup(tuple((n, float(a)) for n, a in items), total, total / geom.reference_area, float(v_ref))


def oswald_raymer(aspect_ratio: float, sweep_le_deg: float) -> float:
    """Oswald efficiency: Raymer (2018) eq. 12.48, 1.78 (1 - 0.045 AR^0.68) - 0.64 (straight wing);
    eq. 12.49, 4.61 (1 - 0.045 AR^0.68) cos(Lambda_LE)^0.15 - 3.1 (Lambda_LE > 30 deg), linearly
    between 0 and 30 deg."""
    k = 1 - 0.045 * aspect_ratio ** 0.68
    e0 = 1.78 * k - 0.64
    e30 = 4.61 * k * math.cos(math.radians(30.0)) ** 0.15 - 3.1
    s = abs(sweep_le_deg)
    if s >= 30:
        return 4.61 * k * math.cos(math.radians(s)) ** 0.15 - 3.1
    return e0 + (e30 - e0) * s / 30.0


# =============================================================================================
# 3. Strip / cross-flow table
# =============================================================================================
def _mean_incidence_deg(geom: AirframeGeometry) -> float:
    """Chord-weighted mean incidence of the wing (linear twist root -> tip) [deg]."""
    w = geom.wing
    eta = np.linspace(0, 1, 201)
    c = w.root_chord + (w.tip_chord - w.root_chord) * eta
    inc = w.incidence_deg + w.twist_deg * eta
    return float(np.sum(c * inc) / np.sum(c))


def _shift_section(sec: SectionData, inc_deg: float):
    """Section tables as seen at body alpha: CL_wing(alpha) = CL_sec(alpha + incidence)."""
    a = np.arange(-180.0, 180.0 + 1e-9, 0.5)
    src = sec.alpha_deg
    CL = np.array([np.interp(a + inc_deg, src, row, period=360.0) for row in sec.CL])
    CD = np.array([np.interp(a + inc_deg, src, row, period=360.0) for row in sec.CD])
    return a, CL, CD


def _fin_numbers(geom: AirframeGeometry):
    if not geom.fins:
        return 0.0, 0.0, 1.5
    A = np.array([f.area for f in geom.fins])
    arm = float(np.sum(A * np.array([-f.x_cp for f in geom.fins])) / A.sum())
    ar = float(np.sum(A * np.array([f.aspect_ratio for f in geom.fins])) / A.sum())
    return float(A.sum()), arm, ar


def strip_table(geom: AirframeGeometry, sec: SectionData, drag: DragBuildup,
                settings: AirframeSettings = AirframeSettings()) -> aero.AeroTable:
    """The full-attitude strip / cross-flow table of the geometry (stage 3)."""
    w = geom.wing
    inc = _mean_incidence_deg(geom)
    a, CL, CD = _shift_section(sec, inc)
    tan_le = (w.root_le_x - w.x_le_at(0.5 * w.span)) / (0.5 * w.span)
    e = geom.method.get("oswald_e", oswald_raymer(w.aspect_ratio, math.degrees(math.atan(tan_le))))
    cd0 = geom.method.get("cd0_parasitic", drag.cd0)
    fin_area, fin_arm, fin_ar = _fin_numbers(geom)
    return aero.build_flying_wing_table(
        span_m=w.span, chord_m=w.mac, static_margin=w.static_margin, cd0_parasitic=cd0,
        fin_area_m2=fin_area, fin_arm_m=fin_arm, sweep_deg=w.sweep_deg, airspeeds=settings.airspeeds,
        alpha_step_deg=settings.alpha_step_deg, beta_deg=settings.beta_deg, rho=settings.rho, nu=settings.nu,
        oswald_e=e, fin_aspect_ratio=fin_ar, section=(sec.title, sec.source, sec.Re, a, CL, CD),
        alpha_zero_lift_deg=sec.alpha_zero_lift_deg - inc, cm0_section=sec.cm0)


# =============================================================================================
# 4. Attached flow: AeroBuildup
# =============================================================================================
def _taper(x, lo, hi):
    """1 for x <= lo, 0 for x >= hi, cosine in between."""
    t = np.clip((np.asarray(x, float) - lo) / (hi - lo), 0.0, 1.0)
    return 0.5 * (1 + np.cos(math.pi * t))


def _asb_airplane(geom: AirframeGeometry, wing_airfoil, with_fins: bool = False):
    """AeroSandbox airplane of the wing, and the fins if ``with_fins`` (asb geometry axes: x aft,
    y right, z up)."""
    asb = require_aerosandbox()
    w = geom.wing
    half = 0.5 * w.span
    dz = half * math.tan(math.radians(w.dihedral_deg))
    wing = asb.Wing(name="wing", symmetric=True, xsecs=[
        asb.WingXSec(xyz_le=[-w.root_le_x, 0.0, -w.z], chord=w.root_chord, twist=w.incidence_deg,
                     airfoil=wing_airfoil),
        asb.WingXSec(xyz_le=[-w.x_le_at(half), half, -w.z + dz], chord=w.tip_chord,
                     twist=w.incidence_deg + w.twist_deg, airfoil=wing_airfoil)])
    wings = [wing]
    for i, f in enumerate(geom.fins if with_fins else ()):
        t = int(round(100 * f.thickness_ratio))
        af = asb.Airfoil(f"naca00{t:02d}")
        sweep_dx = 0.25 * (f.root_chord - f.tip_chord)   # unswept quarter-chord line
        wings.append(asb.Wing(name=f"fin{i}", symmetric=False, xsecs=[
            asb.WingXSec(xyz_le=[-f.x_le, f.y, -f.z_root], chord=f.root_chord, airfoil=af),
            asb.WingXSec(xyz_le=[-f.x_le + sweep_dx, f.y, -(f.z_root + f.height)], chord=f.tip_chord, airfoil=af)]))
    return asb.Airplane(name=geom.name, xyz_ref=[0.0, 0.0, 0.0], wings=wings, s_ref=geom.reference_area,
                        c_ref=geom.reference_chord, b_ref=w.span)


def aerobuildup_attached(geom: AirframeGeometry, drag: DragBuildup, alpha_deg, beta_deg,
                         settings: AirframeSettings = AirframeSettings(), progress=None) -> dict:
    """C_L, C_D, C_m of the wing by AeroBuildup (+ the build-up drag of fins and bodies) on the
    table grid where the attached weight is non-zero; NaN elsewhere.  Stage 4."""
    asb = require_aerosandbox()
    spec = geom.wing.airfoil
    if spec.lower().startswith("sheldahl:"):
        af = asb.Airfoil(spec.split(":", 1)[1].replace("_", "").lower())
    else:
        af = _asb_airfoil(spec, geom)[0]
    plane = _asb_airplane(geom, af)
    V = np.asarray(settings.airspeeds, float)
    A, B = np.meshgrid(np.asarray(alpha_deg, float), np.asarray(beta_deg, float), indexing="ij")
    use = (np.abs(A) < settings.alpha_blend_deg[1]) & (B < settings.beta_blend_deg[1])
    out = {k: np.full((V.size,) + A.shape, np.nan) for k in ("CL", "CD", "Cm")}
    body_cd = drag.cd0                      # fins, pods, booms, extra items: the build-up
    a, b = np.radians(A[use]), np.radians(B[use])
    for iv, v in enumerate(V):
        op = asb.OperatingPoint(velocity=float(v), alpha=A[use], beta=B[use])
        r = asb.AeroBuildup(airplane=plane, op_point=op).run()
        # body-axis forces (asb body axes = ours: x nose, y right, z belly) -> the paper's (D, L),
        # which lie along / normal to the airspeed's projection on the x-z plane (not wind axes)
        qS = op.dynamic_pressure() * plane.s_ref
        cx = np.asarray(r["F_b"][0], float) / qS
        cz = np.asarray(r["F_b"][2], float) / qS
        out["CL"][iv][use] = cx * np.sin(a) - cz * np.cos(a)
        out["CD"][iv][use] = -(cx * np.cos(a) + cz * np.sin(a)) + body_cd * np.cos(b)
        out["Cm"][iv][use] = np.asarray(r["Cm"], float)
        if progress is not None:
            progress(iv + 1, V.size)
    return out


# =============================================================================================
# Whole build
# =============================================================================================
@dataclass(frozen=True, eq=False)
class AirframeTableBuild:
    """The table and what it was built from: section, drag build-up, planform numbers, weights."""

    table: aero.AeroTable
    section: SectionData
    drag: DragBuildup
    planform: dict
    attached_method: str
    attached: dict = field(default_factory=dict)


def _blend(strip: aero.AeroTable, att: dict, settings: AirframeSettings):
    A, B = np.meshgrid(strip.alpha_deg, strip.beta_deg, indexing="ij")
    w = _taper(np.abs(A), *settings.alpha_blend_deg) * _taper(B, *settings.beta_blend_deg)
    data = dict(strip.data)
    for k, arr in att.items():
        wk = np.where(np.isfinite(arr), w[None], 0.0)
        data[k] = (1 - wk) * strip.data[k] + wk * np.nan_to_num(arr)
    return data, w


def build_airframe_table(geom: AirframeGeometry, settings: AirframeSettings = AirframeSettings(),
                         progress=None) -> AirframeTableBuild:
    """Geometry -> full-attitude table (stages 1-4 of the module docstring).

    Parameters
    ----------
    geom : AirframeGeometry
        From :func:`tailsitter_opt.model.geometry.load_geometry`.
    settings : AirframeSettings
        Grid and options.
    progress : callable, optional
        ``progress(i, n)`` after each attached-flow airspeed.

    Returns
    -------
    AirframeTableBuild
    """
    sec = section_data(geom, settings)
    drag = drag_buildup(geom, v_ref=float(np.median(settings.airspeeds)), nu=settings.nu)
    strip = strip_table(geom, sec, drag, settings)
    method = geom.method.get("attached", "aerobuildup")
    att, wmax = {}, 0.0
    data = strip.data
    if method == "aerobuildup":
        att = aerobuildup_attached(geom, drag, strip.alpha_deg, strip.beta_deg, settings, progress)
        data, w = _blend(strip, att, settings)
        wmax = float(w.max())
    w = geom.wing
    planform = {"S_m2": w.area, "AR": w.aspect_ratio, "taper": w.taper, "mac_m": w.mac,
                "x_le_mac_m": w.x_le_mac, "static_margin": w.static_margin,
                "mean_incidence_deg": _mean_incidence_deg(geom),
                "oswald_e": strip.meta["geometry"]["oswald_e"],
                "cd0_parasitic": strip.meta["geometry"]["cd0_parasitic"],
                "fin_area_m2": strip.meta["geometry"]["fin_area_m2"], "fin_arm_m": strip.meta["geometry"]["fin_arm_m"],
                "section_alpha_zero_lift_deg": sec.alpha_zero_lift_deg, "section_cm0": sec.cm0}
    meta = dict(strip.meta)
    meta.update({"builder": "tailsitter_opt.model.airframe_build.build_airframe_table",
                 "geometry_file": geom.path, "geometry_name": geom.name, "attached_method": method,
                 "planform": planform, "drag_buildup": {"items": dict(drag.items), "cd0": drag.cd0,
                                                        "v_ref_mps": drag.v_ref, "method": drag.method},
                 "attached_blend": {"alpha_deg": list(settings.alpha_blend_deg),
                                    "beta_deg": list(settings.beta_blend_deg), "max_weight": wmax}})
    table = aero.AeroTable(strip.airspeed_mps, strip.alpha_deg, strip.beta_deg, data, meta)
    return AirframeTableBuild(table, sec, drag, planform, method, att)


def compare_tables(table: aero.AeroTable, ref: aero.AeroTable) -> dict:
    """Mean relative error mean|C - C_ref| / mean|C_ref| of each coefficient over the common grid
    (both tables on the same grid, else ``ValueError`` naming the axis)."""
    for nm in ("airspeed_mps", "alpha_deg", "beta_deg"):
        x, y = getattr(table, nm), getattr(ref, nm)
        if x.shape != y.shape or not np.allclose(x, y, atol=1e-6):
            raise ValueError(f"compare: the tables' {nm} grids differ ({x.size} vs {y.size} values)")
    out = {}
    for c in aero.COEFFS:
        d = np.abs(table.data[c] - ref.data[c])
        den = float(np.mean(np.abs(ref.data[c])))
        out[c] = float(np.mean(d) / den) if den > 0 else float("nan")
    return out
