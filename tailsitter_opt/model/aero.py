"""Full-attitude airframe aerodynamics of the tail-sitter (paper eq. 20-31).

Conventions (Zhang et al. 2017, eq. 20-31)
------------------------------------------
Body x = nose (thrust axis, up in hover), y = right wing, z = belly.  Body airspeed
``u = R^T (v - w)``, ``V = |u|``, ``alpha = atan2(u_z, u_x)`` in -180..180 deg,
``beta = asin(u_y / V)`` in -90..90 deg (positive beta = wind from the right).  Body force

    f_a = [[-cos a, 0, sin a], [0, 1, 0], [-sin a, 0, -cos a]] @ [D, Y, L],
    D, Y, L = q S (C_D, C_Y, C_L),   M_a = q S cbar (C_l, C_m, C_n)  about the CG, body axes,

``q = rho V^2 / 2``.  Note that the force matrix depends on alpha only, so C_D / C_L are the
force components in the body x-z plane along / normal to the projection of the airspeed on
that plane, and C_Y is simply the body-y force coefficient.

What is in here
---------------
* :class:`AeroTable`: a wind-tunnel-style grid (airspeed x alpha x beta) of the six
  coefficients, with a CSV reader that validates user data (so real tunnel data can be dropped
  in) and a writer.
* :func:`build_flying_wing_table`: a physically grounded substitute for the paper's (unpublished)
  wind-tunnel data, built from the Sheldahl & Klimas (1981) 360-degree section data with
  finite-wing, post-stall, centre-of-pressure, sideslip, sweep and fin corrections (see its
  docstring for every correction and its citation).
* :class:`AeroFit` / :func:`fit_aero_table`: the paper's "group of carefully chosen basis
  functions": a linear least-squares fit on a tensor basis (Fourier in alpha, parity-respecting
  Fourier in beta, polynomial in a smoothly clamped normalised airspeed).  Evaluates on numpy or
  CasADi SX/MX, twice differentiable everywhere.
* :func:`load_default_fit`: the package's default table ``data/aero/flying_wing_naca0015.csv``,
  fitted and cached.
"""
from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tailsitter_opt._backend import ops, to_jsonable
from tailsitter_opt._paths import data_dir
from tailsitter_opt.model.table_csv import read_commented_csv

COEFFS = ("CL", "CD", "CY", "Cl", "Cm", "Cn")
PAPER_AIRSPEEDS = (2.9, 4.4, 6.0, 7.6, 9.2, 10.9, 12.5, 14.1, 15.7, 17.3, 18.9)  # m/s, the paper's Fig. 8

#: parity of each coefficient in beta (+1 even, -1 odd) for a left/right symmetric airframe
BETA_PARITY = {"CL": 1, "CD": 1, "CY": -1, "Cl": -1, "Cm": 1, "Cn": -1}

DEFAULT_TABLE_NAME = "flying_wing_naca0015.csv"
_CSV_COLUMNS = ("V_mps", "alpha_deg", "beta_deg") + COEFFS

# ---------------------------------------------------------------------------------------------
# Default airframe parameters (see build_flying_wing_table for the reasoning)
# ---------------------------------------------------------------------------------------------
DEFAULT_OSWALD_E = 0.85  # Raymer (1999) eq. 12.48 gives ~0.95 for a clean AR-3.5 straight wing; lowered for
#                          the non-elliptic planform and rotor/motor-pod interference (tip fins partly offset)
# rotors, motors, fins, struts, body, referenced to S (puts the Fig. 12 thrust minimum at 10.5 deg)
DEFAULT_CD0_PARASITIC = 0.08
DEFAULT_FIN_AREA_M2 = 0.030     # two fins / landing struts, 0.015 m^2 each (0.10 m chord x 0.15 m)
DEFAULT_FIN_ARM_M = 0.18        # fin centre of pressure aft of the CG
DEFAULT_FIN_ASPECT_RATIO = 1.5
DEFAULT_SWEEP_DEG = 15.0        # quarter-chord sweep
DEFAULT_SPANWISE_SMOOTHING_DEG = 3.0  # s.d. of the spanwise spread of local angle of attack


# =============================================================================================
# Table
# =============================================================================================
@dataclass(frozen=True, eq=False)
class AeroTable:
    """Wind-tunnel-style grid of the six coefficients.

    ``data[c]`` has shape ``(len(airspeed_mps), len(alpha_deg), len(beta_deg))``.
    Angles in degrees, airspeed in m/s.
    """

    airspeed_mps: np.ndarray
    alpha_deg: np.ndarray
    beta_deg: np.ndarray
    data: dict
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        V = np.asarray(self.airspeed_mps, float)
        a = np.asarray(self.alpha_deg, float)
        b = np.asarray(self.beta_deg, float)
        object.__setattr__(self, "airspeed_mps", V)
        object.__setattr__(self, "alpha_deg", a)
        object.__setattr__(self, "beta_deg", b)
        shape = (V.size, a.size, b.size)
        d = {}
        for c in COEFFS:
            if c not in self.data:
                raise ValueError(f"AeroTable: coefficient {c!r} missing")
            arr = np.asarray(self.data[c], float)
            if arr.shape != shape:
                raise ValueError(f"AeroTable: {c} has shape {arr.shape}, expected {shape}")
            d[c] = arr
        object.__setattr__(self, "data", d)

    @property
    def shape(self):
        return (self.airspeed_mps.size, self.alpha_deg.size, self.beta_deg.size)

    def grid(self):
        """Meshgrid (V, alpha_deg, beta_deg), each of shape ``self.shape``."""
        return np.meshgrid(self.airspeed_mps, self.alpha_deg, self.beta_deg, indexing="ij")

    # ------------------------------------------------------------------ CSV
    def to_csv(self, path, overwrite: bool = False) -> Path:
        """Write the long-format CSV (``#`` header lines carry the metadata as JSON)."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists (pass overwrite=True)")
        path.write_text(self.to_csv_text())
        return path

    def to_csv_text(self) -> str:
        lines = []
        desc = self.meta.get("description")
        if desc:
            for ln in str(desc).splitlines():
                lines.append(f"# {ln}".rstrip())
        lines.append("# units: V_mps [m/s], alpha_deg, beta_deg [deg]; coefficients dimensionless "
                     "(forces / (q S), moments / (q S cbar) about the CG, body axes)")
        meta = {k: v for k, v in self.meta.items() if k != "description"}
        lines.append("# meta: " + json.dumps(to_jsonable(meta), sort_keys=True, default=str))
        lines.append(",".join(_CSV_COLUMNS))
        V, A, B = self.grid()
        cols = [V.ravel(), A.ravel(), B.ravel()] + [self.data[c].ravel() for c in COEFFS]
        for row in zip(*cols):
            lines.append(f"{row[0]:.4g},{row[1]:.6g},{row[2]:.6g}," +
                         ",".join(f"{x:.6f}" for x in row[3:]))
        return "\n".join(lines) + "\n"

    @classmethod
    def from_csv(cls, path) -> AeroTable:  # noqa: C901 - one check per way a user's table can be wrong
        """Read and validate a long-format table.

        Required columns ``V_mps, alpha_deg, beta_deg, CL, CD, CY, Cl, Cm, Cn`` (any order, extra
        columns ignored), lines starting with ``#`` are comments (``# meta: {json}`` is read back).
        Raises ``ValueError`` naming the problem: a missing column, a NaN/non-numeric entry
        (column and data row), alpha outside -180..180 or apparently in radians, beta outside
        -90..90 or apparently in radians, a grid that is not complete (every V x alpha x beta
        combination exactly once).
        """
        path = Path(path)
        tab = read_commented_csv(path, _CSV_COLUMNS, "airframe table")
        meta, desc = _table_meta(tab.comments)
        rows = tab.lines
        vals = np.column_stack([tab.columns[c] for c in _CSV_COLUMNS])
        Vc, Ac, Bc = vals[:, 0], vals[:, 1], vals[:, 2]
        if np.any(Vc < 0):
            raise ValueError(f"{path}: column 'V_mps' has negative airspeeds")
        if np.any(np.abs(Ac) > 180.0 + 1e-9):
            raise ValueError(f"{path}: column 'alpha_deg' outside -180..180 deg "
                             f"(range {Ac.min()}..{Ac.max()})")
        ua = np.unique(Ac)
        if ua.size > 4 and np.max(np.abs(ua)) <= math.pi + 1e-6:
            raise ValueError(f"{path}: column 'alpha_deg' looks like radians "
                             f"(max |alpha| = {np.max(np.abs(ua)):.4g}); give degrees")
        if np.any(np.abs(Bc) > 90.0 + 1e-9):
            raise ValueError(f"{path}: column 'beta_deg' outside -90..90 deg")
        ub = np.unique(Bc)
        if ub.size > 3 and np.max(np.abs(ub)) <= math.pi / 2 + 1e-6:
            raise ValueError(f"{path}: column 'beta_deg' looks like radians; give degrees")
        uV = np.unique(Vc)
        n = uV.size * ua.size * ub.size
        if n != len(rows):
            raise ValueError(f"{path}: grid not complete: {uV.size} airspeeds x {ua.size} alphas x "
                             f"{ub.size} betas = {n} combinations, but {len(rows)} rows")
        iV = np.searchsorted(uV, Vc)
        iA = np.searchsorted(ua, Ac)
        iB = np.searchsorted(ub, Bc)
        flat = (iV * ua.size + iA) * ub.size + iB
        counts = np.bincount(flat, minlength=n)
        if np.any(counts != 1):
            k = int(np.argmax(counts != 1))
            i, rem = divmod(k, ua.size * ub.size)
            ja, jb = divmod(rem, ub.size)
            raise ValueError(f"{path}: grid not complete: combination V={uV[i]}, alpha={ua[ja]}, "
                             f"beta={ub[jb]} appears {counts[k]} times")
        data = {}
        for j, c in enumerate(COEFFS):
            arr = np.empty(n)
            arr[flat] = vals[:, 3 + j]
            data[c] = arr.reshape(uV.size, ua.size, ub.size)
        if desc and "description" not in meta:
            meta["description"] = "\n".join(desc)
        meta.setdefault("source_file", str(path))
        return cls(uV, ua, ub, data, meta)


# =============================================================================================
# Section data (Sheldahl & Klimas 1981)
# =============================================================================================
def _table_meta(comments):
    """(meta dict from a ``# meta: {json}`` line, description lines) of an airframe table."""
    meta, desc = {}, []
    for _lineno, raw in comments:
        body = raw.strip()
        if body.startswith("meta:"):
            try:
                meta = json.loads(body[5:])
            except json.JSONDecodeError:
                meta = {}
        elif not body.startswith("units:"):
            desc.append(body)
    return meta, desc


def _default_airfoil_path() -> Path:
    here = Path(__file__).resolve()
    for p in (here.parents[1] / ".." / "shared" / "data" / "airfoil" / "NACA_0015.dat",
              Path("/work/shared/data/airfoil/NACA_0015.dat")):
        if p.exists():
            return p.resolve()
    raise FileNotFoundError("NACA_0015.dat (Sheldahl & Klimas 1981) not found; pass airfoil_path")


def read_section_data(path):
    """Read a CACTUS-format airfoil file -> (title, Re (nRe,), alpha_deg (nA,), CL, CD (nRe, nA)).

    All Reynolds blocks must share the same alpha grid (true for the Sheldahl & Klimas files).
    """
    path = Path(path)
    title, blocks, cur = path.stem, [], None
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.lower().startswith("title:"):
            title = line.split(":", 1)[1].strip()
        elif line.lower().startswith("reynolds number:"):
            cur = [float(line.split(":", 1)[1]), []]
            blocks.append(cur)
        elif cur is not None:
            parts = line.split()
            if len(parts) == 4:
                try:
                    cur[1].append([float(x) for x in parts])
                except ValueError:
                    pass
    if not blocks:
        raise ValueError(f"{path}: no 'Reynolds Number:' blocks")
    Re = np.array([b[0] for b in blocks])
    arrs = [np.array(b[1]) for b in blocks]
    a0 = arrs[0][:, 0]
    for arr in arrs:
        if arr.shape != arrs[0].shape or np.any(arr[:, 0] != a0):
            raise ValueError(f"{path}: Reynolds blocks have different alpha grids")
    order = np.argsort(Re)
    CL = np.array([arrs[i][:, 1] for i in order])
    CD = np.array([arrs[i][:, 2] for i in order])
    return title, Re[order], a0, CL, CD


def _section_interp(Re_tab, a_tab, CL_tab, CD_tab, alpha_deg, Re):
    """Section CL, CD at arbitrary alpha (deg, wrapped) and Re (linear in log Re, clamped)."""
    alpha = (np.asarray(alpha_deg, float) + 180.0) % 360.0 - 180.0
    Re = np.broadcast_to(np.clip(np.asarray(Re, float), Re_tab[0], Re_tab[-1]), alpha.shape)
    lr = np.log(Re_tab)
    x = np.log(Re)
    i = np.clip(np.searchsorted(lr, x) - 1, 0, len(lr) - 2)
    w = (x - lr[i]) / (lr[i + 1] - lr[i])
    out = []
    for tab in (CL_tab, CD_tab):
        lo = np.empty(alpha.shape)
        hi = np.empty(alpha.shape)
        for k in np.unique(i):
            m = i == k
            lo[m] = np.interp(alpha[m], a_tab, tab[k])
            hi[m] = np.interp(alpha[m], a_tab, tab[k + 1])
        out.append((1 - w) * lo + w * hi)
    return out[0], out[1]


def _smooth_section(a_tab, CL_tab, CD_tab, sigma_deg, step=0.5):
    """Resample the section polars on a uniform periodic alpha grid and convolve them with a
    Gaussian of standard deviation ``sigma_deg`` (periodic in alpha)."""
    a = np.arange(-180.0, 180.0, step)
    half = int(math.ceil(4 * sigma_deg / step))
    kx = np.arange(-half, half + 1) * step
    ker = np.exp(-0.5 * (kx / sigma_deg) ** 2)
    ker /= ker.sum()
    out = []
    for tab in (CL_tab, CD_tab):
        res = np.empty((tab.shape[0], a.size))
        for i in range(tab.shape[0]):
            y = np.interp(a, a_tab, tab[i], period=360.0)
            yp = np.concatenate([y[-half:], y, y[:half]])
            res[i] = np.convolve(yp, ker, mode="valid")
        out.append(np.concatenate([res, res[:, :1]], axis=1))
    return np.append(a, 180.0), out[0], out[1]


def _wing_normal_axial(a, Re, Re_tab, a_tab, CL_tab, CD_tab, tau, kappa, cdmax3, s_w, d_w,
                       vc_end_deg=55.0, a0=0.0):
    """Finite-wing body-normal / axial force coefficients (C_N along -z, C_A along -x) at the
    angles ``a`` [rad, a fine grid over -pi..pi] for one Reynolds number.  See steps 2-3 of
    :func:`build_flying_wing_table`; ``a0`` [rad] is the section's zero-lift angle (the induced
    angle is proportional to the lift, so to alpha - a0)."""
    ca, sa = np.cos(a), np.sin(a)
    W = 1.0 / (1.0 + np.exp((sa ** 2 - s_w) / d_w))
    delta = (1 - tau) * 0.5 * np.sin(2 * (a - a0)) * W
    CL2, CD2 = _section_interp(Re_tab, a_tab, CL_tab, CD_tab, np.degrees(a - delta),
                               np.full(a.shape, Re))
    CLa = CL2 * np.cos(delta) - CD2 * np.sin(delta)
    CDa = CD2 * np.cos(delta) + CL2 * np.sin(delta)
    CN = (CLa * ca + CDa * sa) * (W + (1 - W) * kappa)
    CA = CDa * ca - CLa * sa
    # Viterna & Corrigan (1982) post-stall branch between the finite-wing stall point and
    # ~vc_end_deg (replaces the 2D section's deep-stall trough, which a low-AR wing does not show)
    CLw = CN * ca - CA * sa
    CDw = CN * sa + CA * ca
    ad = np.degrees(a)
    idx = np.nonzero((ad > 3.0) & (ad < 35.0))[0]
    dec = np.nonzero(np.diff(CLw[idx]) < 0)[0]      # first local maximum = stall
    i_s = int(idx[dec[0]]) if dec.size else int(idx[np.argmax(CLw[idx])])
    a_s, cl_s, cd_s = a[i_s], CLw[i_s], CDw[i_s]
    A1 = cdmax3 / 2.0
    A2 = (cl_s - cdmax3 * math.sin(a_s) * math.cos(a_s)) * math.sin(a_s) / math.cos(a_s) ** 2
    B2 = (cd_s - cdmax3 * math.sin(a_s) ** 2) / math.cos(a_s)
    aa = np.clip(np.abs(a), a_s, math.radians(89.0))
    cl_vc = np.sign(a) * (A1 * np.sin(2 * aa) + A2 * np.cos(aa) ** 2 / np.sin(aa))
    cd_vc = cdmax3 * np.sin(aa) ** 2 + B2 * np.cos(aa)
    x = np.abs(ad)
    wv = (1.0 / (1.0 + np.exp(-(x - math.degrees(a_s)) / 1.0))
          / (1.0 + np.exp((x - vc_end_deg) / 4.0)))
    CLw = (1 - wv) * CLw + wv * cl_vc
    CDw = (1 - wv) * CDw + wv * cd_vc
    return CLw * ca + CDw * sa, CDw * ca - CLw * sa


# =============================================================================================
# Table builder
# =============================================================================================
def build_flying_wing_table(airfoil_path=None, span_m=0.90, chord_m=0.26, static_margin=0.05,
                            cd0_parasitic=DEFAULT_CD0_PARASITIC, fin_area_m2=DEFAULT_FIN_AREA_M2,
                            fin_arm_m=DEFAULT_FIN_ARM_M, sweep_deg=DEFAULT_SWEEP_DEG,
                            airspeeds=PAPER_AIRSPEEDS, alpha_step_deg=5.0,
                            beta_deg=(0, 15, 30, 45, 60, 75, 90), rho=1.225, nu=1.5e-5,
                            oswald_e=DEFAULT_OSWALD_E, fin_aspect_ratio=DEFAULT_FIN_ASPECT_RATIO,
                            stall_window_deg=(28.0, 7.0),
                            spanwise_smoothing_deg=DEFAULT_SPANWISE_SMOOTHING_DEG,
                            section=None, alpha_zero_lift_deg=0.0, cm0_section=0.0) -> AeroTable:
    """Build a full-attitude coefficient table for a low-aspect-ratio flying wing.

    Source: Sheldahl, R. E. & Klimas, P. C. (1981), *Aerodynamic characteristics of seven
    symmetrical airfoil sections through 180-degree angle of attack for use in aerodynamic analysis
    of vertical axis wind turbines*, Sandia SAND80-2114 (as distributed with Sandia's CACTUS code,
    BSD-3-Clause): section CL, CD for alpha -180..180 deg at Re 1e4..1e7.

    Steps and corrections, per airspeed V and sideslip beta (AR = b^2/S = b/cbar):

    1. **Reynolds number and cross-flow (independence) principle** (Hoerner, *Fluid-Dynamic
       Drag* 1965, ch. 3; Jones 1947 for swept/yawed wings): the wing section only sees the
       airspeed component normal to the span, V cos(beta), at the angle alpha (the alpha of
       eq. 22 is exactly the angle of that component in the body x-z plane).  Section data are
       looked up at Re = V cos(beta) cbar / nu, linearly in log Re between the Sheldahl & Klimas
       blocks (clamped to 1e4..1e7), and the wing's x-z forces and pitching moment scale with
       cos^2(beta).
    2. **Finite-wing lift slope (Helmbold 1942 / Prandtl lifting line)**:
       a_3D = a_2D / (1 + a_2D/(pi e AR)), a_2D = 2 pi.  Implemented as an induced angle
       delta(alpha) = (1 - a_3D/a_2D) * sin(2 alpha)/2 * W(alpha): the section is evaluated at
       alpha_2D = alpha - delta, which reduces the attached-flow slope both near alpha = 0 and in
       reversed flow near +-180 deg and delays stall by the induced angle (Anderson,
       *Fundamentals of Aerodynamics*, sec. 5.3).  W(alpha) = 1/(1+exp((sin^2 alpha -
       sin^2 a_w)/d)) with a_w = 28 deg, d from a 7 deg width, removes the correction beyond stall.
       The section force is tilted back by delta (force perpendicular to the local, downwashed
       flow), which is the **induced drag** C_Di = C_L delta ~ C_L^2/(pi e AR) in attached flow.

       Step 2b, **spanwise spread of the local angle of attack**: the section polars are convolved with
       a Gaussian of s.d. ``spanwise_smoothing_deg`` (3 deg) before use -- a strip-theory
       stand-in for the non-uniform downwash and progressive (tip-first) stall of a low-AR wing,
       which rounds the sharp 2D stall of the low-Re data (Re 5e4..3.3e5 here).
    3. **Post-stall, finite AR (Viterna & Corrigan 1982**, *Fixed pitch rotor performance of
       large HAWTs*, DOE/NASA workshop, Cleveland): C_D,max = 1.11 + 0.018 AR.  (a) From the
       finite-wing stall point (first C_L maximum above 3 deg, per Re) to ~55 deg the
       Viterna-Corrigan extrapolation C_L = C_D,max/2 sin 2a + A2 cos^2 a / sin a,
       C_D = C_D,max sin^2 a + B2 cos a (A2, B2 matched at stall) is blended in with smooth
       logistic weights; it replaces the 2D deep-stall trough, which a low-AR wing does not show.
       (b) Elsewhere the section's body-normal force C_N = C_L cos a + C_D sin a is scaled by
       W + (1-W) C_D,max / C_N,2D(90 deg), so that the flat-plate value at 90 deg (and, mirrored,
       in reversed flow) becomes C_D,max (1.17 for AR 3.5 instead of the 2D 1.8); the chordwise
       force is kept.
    4. **Centre of pressure**: symmetric section, so the aerodynamic centre is at the quarter
       chord in attached flow (the file's Cm25 is zero); for a flat plate the centre of
       pressure moves to mid chord at 90 deg (Hoerner & Borst, *Fluid-Dynamic Lift* 1975,
       ch. 3; also used by Viterna-type full-range models) and to the 3/4 chord (the reversed
       flow's quarter chord) at 180 deg: x_cp/c = 0.5 - 0.25 cos(alpha).  The CG lies
       ``static_margin`` chords ahead of the quarter chord, so C_m = -(x_cp - x_cg)/c * C_N
       (normal force only; the chordwise force acts through the CG on the chord line).
    5. **Parasitic drag** ``cd0_parasitic`` of rotors, motors, fins and body (referenced to S)
       acts along the airspeed (bluff bodies, direction independent), so it adds C_D0 cos(beta)
       to C_D and -C_D0 sin(beta) to C_Y.
    6. **Spanwise flow friction**: the spanwise airspeed component V sin(beta) rubs over both
       wing surfaces: C_Y += -C_D,2D(0, Re) sin(beta)|sin(beta)| (the section's zero-lift
       profile drag as friction estimate, Hoerner 1965 ch. 2).
    7. **Fins / landing-gear struts** (two, total area ``fin_area_m2``, in the body x-z plane,
       centre of pressure ``fin_arm_m`` aft of the CG, on the chord plane): low-AR flat plate
       normal force (Helmbold slope plus cross-flow term, Hoerner & Borst 1975 ch. 17 /
       Polhamus 1966): C_N,f = a_f sin(beta) cos^2(beta) + C_D,max,f sin(beta)|sin(beta)|,
       a_f = 2 pi AR_f/(2 + sqrt(AR_f^2 + 4)), C_D,max,f = 1.11 + 0.018 AR_f.  They give
       C_Y = -(S_f/S) C_N,f (C_Y < 0 for beta > 0) and C_n = +(S_f l_f)/(S cbar) C_N,f
       (weathercock stable: the nose yaws into a wind from the right).
    8. **Dihedral effect of sweep** (simple sweep theory; DATCOM 5.1.2.1; Etkin & Reid,
       *Dynamics of Flight* sec. 5.6): the upwind half wing sees the sweep Lambda - beta, so the
       half-wing normal forces differ by Delta C_N = C_N tan(Lambda) sin(2 beta) (referenced to
       S); acting at the half-wing centroid y_bar = 4 (b/2)/(3 pi) this gives
       C_l = -(y_bar/cbar) tan(Lambda) sin(2 beta) C_N: C_l,beta < 0 at positive lift.

    Other sections (used by :mod:`tailsitter_opt.model.airframe_build`): ``section`` =
    ``(title, source, Re (nRe,), alpha_deg (nA,), CL, CD (nRe, nA))`` replaces the file; a cambered
    section gives its zero-lift angle ``alpha_zero_lift_deg`` (the induced angle of step 2 is
    then proportional to alpha - alpha_0) and its moment about the quarter chord ``cm0_section``,
    added as ``cm0 cos^2(beta) W(alpha) (1 + cos alpha)/2`` (forward attached flow only).

    Not modelled: rotor slipstream, wing yaw moment from sweep, dynamic stall, fin-wing
    interference, ground effect.  C_L, C_D, C_m even and C_Y, C_l, C_n odd in beta by
    construction (left/right symmetric airframe), so only beta >= 0 is tabulated.
    """
    if section is not None:
        title, section_source, Re_tab, a_tab, CL_tab, CD_tab = section
        Re_tab, a_tab, CL_tab, CD_tab = (np.asarray(x, float) for x in (Re_tab, a_tab, CL_tab, CD_tab))
    else:
        if airfoil_path is None:
            airfoil_path = _default_airfoil_path()
        title, Re_tab, a_tab, CL_tab, CD_tab = read_section_data(airfoil_path)
        section_source = ("Sheldahl & Klimas (1981), SAND80-2114, section data "
                          f"{title} ({Path(airfoil_path).name}) as distributed with Sandia's CACTUS "
                          "(BSD-3-Clause)")
    a0 = math.radians(alpha_zero_lift_deg)
    if spanwise_smoothing_deg and spanwise_smoothing_deg > 0:
        a_tab, CL_tab, CD_tab = _smooth_section(a_tab, CL_tab, CD_tab, spanwise_smoothing_deg)

    S = span_m * chord_m
    AR = span_m / chord_m
    e = oswald_e
    a2 = 2 * math.pi
    a3 = a2 / (1 + a2 / (math.pi * e * AR))
    tau = a3 / a2
    cdmax3 = 1.11 + 0.018 * AR
    cn90_2d = float(np.mean([np.interp(90.0, a_tab, CD_tab[k]) for k in range(len(Re_tab))]))
    kappa = cdmax3 / cn90_2d
    x_cg = 0.25 - static_margin              # chord fractions from the leading edge
    ybar = 4 * (span_m / 2) / (3 * math.pi)  # half-wing lift centroid, elliptic loading
    lam = math.radians(sweep_deg)
    arf = fin_aspect_ratio
    af = 2 * math.pi * arf / (2 + math.sqrt(arf ** 2 + 4))
    cdmaxf = 1.11 + 0.018 * arf
    s_w = math.sin(math.radians(stall_window_deg[0])) ** 2
    d_w = (math.sin(math.radians(stall_window_deg[0] + stall_window_deg[1] / 2)) ** 2
           - math.sin(math.radians(stall_window_deg[0] - stall_window_deg[1] / 2)) ** 2) / 4.0

    nA = int(round(360.0 / alpha_step_deg))
    alpha_deg = np.linspace(-180.0, 180.0, nA + 1)
    V = np.asarray(airspeeds, float)
    B = np.asarray(beta_deg, float)
    Vg, Ag, Bg = np.meshgrid(V, alpha_deg, B, indexing="ij")
    a = np.radians(Ag)
    b = np.radians(Bg)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)

    # 1-3: finite wing in the x-z plane, cross-flow principle; evaluated per effective Re on a
    # fine alpha grid (for the stall point), then sampled at the table's alphas
    Re = np.maximum(Vg * cb * chord_m / nu, 1.0)
    a_fine = np.radians(np.arange(-180.0, 180.0 + 1e-9, 0.25))
    CN = np.empty(a.shape)
    CA = np.empty(a.shape)
    for iv in range(V.size):
        for ib in range(B.size):
            cn_f, ca_f = _wing_normal_axial(a_fine, float(Re[iv, 0, ib]), Re_tab, a_tab, CL_tab, CD_tab,
                                            tau, kappa, cdmax3, s_w, d_w, a0=a0)
            CN[iv, :, ib] = np.interp(a[iv, :, ib], a_fine, cn_f)
            CA[iv, :, ib] = np.interp(a[iv, :, ib], a_fine, ca_f)
    cx = -cb ** 2 * CA
    cz = -cb ** 2 * CN
    # 5: parasitic drag along the airspeed
    cx = cx - cd0_parasitic * cb * ca
    cz = cz - cd0_parasitic * cb * sa
    cy = -cd0_parasitic * sb
    # 6: spanwise friction
    _, CD0_2 = _section_interp(Re_tab, a_tab, CL_tab, CD_tab, np.zeros_like(a),
                               np.maximum(Vg * chord_m / nu, 1.0))
    cy = cy - CD0_2 * sb * np.abs(sb)
    # 7: fins
    CNf = af * sb * cb ** 2 + cdmaxf * sb * np.abs(sb)
    cy = cy - fin_area_m2 / S * CNf
    Cn = fin_area_m2 * fin_arm_m / (S * chord_m) * CNf
    # 4: pitching moment about the CG
    x_cp = 0.5 - 0.25 * ca
    Cm = -(x_cp - x_cg) * cb ** 2 * CN
    if cm0_section:
        Cm = Cm + cm0_section * cb ** 2 * (1.0 + ca) / 2 / (1.0 + np.exp((sa ** 2 - s_w) / d_w))
    # 8: sweep dihedral effect
    Cl = -(ybar / chord_m) * math.tan(lam) * np.sin(2 * b) * CN
    # body -> the paper's (D, Y, L)
    CD = -(cx * ca + cz * sa)
    CL = cx * sa - cz * ca
    data = {"CL": CL, "CD": CD, "CY": cy, "Cl": Cl, "Cm": Cm, "Cn": Cn}
    data = {k: np.where(np.abs(v) < 1e-12, 0.0, v) for k, v in data.items()}

    meta = {
        "source": section_source,
        "builder": "tailsitter_opt.model.aero.build_flying_wing_table",
        "corrections": [
            "cross-flow principle: section sees V cos(beta), Re = V cos(beta) c/nu (log-Re interp.)",
            "Helmbold/lifting-line slope a3D = a2D/(1+a2D/(pi e AR)) via induced angle; induced drag",
            "Viterna & Corrigan (1982) C_D,max = 1.11 + 0.018 AR post-stall normal force",
            "centre of pressure x_cp/c = 0.5 - 0.25 cos(alpha) (1/4 -> 1/2 -> 3/4 chord)",
            "parasitic drag C_D0 along the airspeed",
            "spanwise friction C_Y = -C_D,2D(0) sin(b)|sin(b)|",
            "two fins: low-AR flat plate (Helmbold + cross-flow), side force and yaw moment",
            "sweep dihedral effect C_l = -(ybar/c) tan(Lambda) sin(2 beta) C_N",
        ],
        "geometry": {"span_m": span_m, "chord_m": chord_m, "S_m2": S, "AR": AR,
                     "static_margin": static_margin, "oswald_e": e,
                     "cd0_parasitic": cd0_parasitic, "fin_area_m2": fin_area_m2,
                     "fin_arm_m": fin_arm_m, "fin_aspect_ratio": arf, "sweep_deg": sweep_deg,
                     "moment_reference": "CG; all three moments normalised by q S cbar"},
        "derived": {"a3D_per_rad": a3, "CDmax_3D": cdmax3, "CN90_2D": cn90_2d,
                    "fin_slope_per_rad": af, "Cn_beta_per_rad": fin_area_m2 * fin_arm_m /
                    (S * chord_m) * af},
        "air": {"rho": rho, "nu": nu},
    }
    return AeroTable(V, alpha_deg, B, data, meta)


# =============================================================================================
# Fit
# =============================================================================================
_CLAMP_K = 8.0
DEFAULT_ATTACHED_WEIGHT = 0.0


def _smooth_clamp(s, lib):
    """Smooth clamp of s to about [-1, 1] (C-infinity).

    s is first squashed by 4 tanh(s/4) (identity to 1% inside |s| <= 1, keeps exp() bounded),
    then clamped with a softplus difference of sharpness k = 8:
    -1 + (log(1+e^{k(s+1)}) - log(1+e^{k(s-1)}))/k.  Within the table's airspeeds the map is
    monotonic and smooth; beyond it levels off at +-1 (the edge values are used).
    """
    k = _CLAMP_K
    t = 4.0 * lib.tanh(s / 4.0)
    return -1.0 + (lib.log(1.0 + lib.exp(k * (t + 1.0))) - lib.log(1.0 + lib.exp(k * (t - 1.0)))) / k


@dataclass(frozen=True, eq=False)
class AeroFit:
    """Smooth fitted coefficient model.

    ``weights[c]`` has shape ``(1 + 2 n_alpha_harmonics, n_beta_terms, airspeed_degree + 1)``:
    coefficient c = sum_{k,j,m} w[k,j,m] A_k(alpha) B_j(beta) P_m(s(V)), with
    A = (1, cos a, sin a, cos 2a, sin 2a, ...), B_j = cos(2 j beta) for even coefficients
    (CL, CD, Cm) and sin((2j+1) beta) for odd ones (CY, Cl, Cn), P_m = s^m,
    s = smooth_clamp((V - V_mid)/V_half) with V_mid, V_half from the table's airspeed range.
    """

    weights: dict
    n_alpha_harmonics: int
    n_beta_terms: int
    airspeed_degree: int
    v_min: float
    v_max: float
    report: dict = field(default_factory=dict)
    table: AeroTable | None = None
    fit_time_s: float = float("nan")
    meta: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ evaluation
    def _s(self, V, lib):
        vmid = 0.5 * (self.v_max + self.v_min)
        vhalf = max(0.5 * (self.v_max - self.v_min), 1e-9)
        return _smooth_clamp((V - vmid) / vhalf, lib)

    def coefficients(self, V, alpha, beta):
        """(CL, CD, CY, Cl, Cm, Cn) at airspeed V [m/s], alpha, beta [RADIANS].

        numpy (arrays broadcast) or CasADi SX/MX/DM in, the same kind out.  Smooth (C-infinity)
        in all arguments, periodic in alpha, parity in beta by construction.  V outside the
        table's range is clamped smoothly (see :func:`_smooth_clamp`).
        """
        lib = ops(V, alpha, beta)
        if not lib.casadi:
            V, alpha, beta = np.broadcast_arrays(np.asarray(V, float), np.asarray(alpha, float),
                                                 np.asarray(beta, float))
        A = [1.0 + 0.0 * alpha]
        for k in range(1, self.n_alpha_harmonics + 1):
            A += [lib.cos(k * alpha), lib.sin(k * alpha)]
        Be = [lib.cos(2 * j * beta) for j in range(self.n_beta_terms)]
        Bo = [lib.sin((2 * j + 1) * beta) for j in range(self.n_beta_terms)]
        s = self._s(V, lib)
        P = [1.0 + 0.0 * s]
        for _ in range(self.airspeed_degree):
            P.append(P[-1] * s)
        out = []
        for c in COEFFS:
            w = self.weights[c]
            Bl = Be if BETA_PARITY[c] > 0 else Bo
            tot = 0.0
            for m, Pm in enumerate(P):
                inner_m = 0.0
                for j, Bj in enumerate(Bl):
                    inner = 0.0
                    for k, Ak in enumerate(A):
                        wk = float(w[k, j, m])
                        if wk != 0.0:
                            inner = inner + wk * Ak
                    inner_m = inner_m + Bj * inner
                tot = tot + Pm * inner_m
            out.append(tot)
        return tuple(out)

    def evaluate_deg(self, V, alpha_deg, beta_deg):
        """numpy convenience: dict coefficient -> array, angles in degrees."""
        vals = self.coefficients(np.asarray(V, float), np.radians(alpha_deg), np.radians(beta_deg))
        return dict(zip(COEFFS, vals))

    # ------------------------------------------------------------------ diagnostics
    def residual_report(self) -> dict:
        """Per coefficient, over the whole table grid:
        ``mean_residual`` = mean|fit - data| / mean|data| (the paper's "mean residual", our
        definition), ``max_abs`` = max|fit - data|, ``rms`` = sqrt(mean (fit - data)^2),
        ``mean_abs_data``.  Computed at fit time (stored with the fit)."""
        return {c: dict(v) for c, v in self.report.items()}

    # ------------------------------------------------------------------ cache
    def to_json(self, path) -> Path:
        path = Path(path)
        d = {"weights": {c: self.weights[c].tolist() for c in COEFFS},
             "n_alpha_harmonics": self.n_alpha_harmonics, "n_beta_terms": self.n_beta_terms,
             "airspeed_degree": self.airspeed_degree, "v_min": self.v_min, "v_max": self.v_max,
             "report": self.report, "fit_time_s": self.fit_time_s, "meta": self.meta}
        path.write_text(json.dumps(to_jsonable(d), default=str))
        return path

    @classmethod
    def from_json(cls, path) -> AeroFit:
        d = json.loads(Path(path).read_text())
        return cls(weights={c: np.asarray(d["weights"][c], float) for c in COEFFS},
                   n_alpha_harmonics=int(d["n_alpha_harmonics"]),
                   n_beta_terms=int(d["n_beta_terms"]), airspeed_degree=int(d["airspeed_degree"]),
                   v_min=float(d["v_min"]), v_max=float(d["v_max"]), report=d.get("report", {}),
                   table=None, fit_time_s=float(d.get("fit_time_s", float("nan"))),
                   meta=d.get("meta", {}))


def _basis(alpha_rad, beta_rad, s, nh, nb, deg, parity):
    """Design matrix (N, (1+2nh) * nb * (deg+1)) ordered like AeroFit.weights[c].ravel()."""
    A = [np.ones_like(alpha_rad)]
    for k in range(1, nh + 1):
        A += [np.cos(k * alpha_rad), np.sin(k * alpha_rad)]
    if parity > 0:
        Bl = [np.cos(2 * j * beta_rad) for j in range(nb)]
    else:
        Bl = [np.sin((2 * j + 1) * beta_rad) for j in range(nb)]
    P = [s ** m for m in range(deg + 1)]
    A, Bl, P = np.stack(A, -1), np.stack(Bl, -1), np.stack(P, -1)
    return np.einsum("nk,nj,nm->nkjm", A, Bl, P).reshape(alpha_rad.size, -1)


def fit_aero_table(table: AeroTable, n_alpha_harmonics: int = 8, n_beta_terms: int = 3,
                   airspeed_degree: int = 1, attached_weight: float = DEFAULT_ATTACHED_WEIGHT,
                   ) -> AeroFit:
    """Linear least-squares fit of every coefficient of ``table`` on the tensor basis of
    :class:`AeroFit`.

    Grid points in attached flow (|alpha| < ~20 deg and |alpha| > ~160 deg, where a fixed-wing
    flight spends its time and where the Fig. 12 trim lives) get the least-squares weight
    ``1 + attached_weight`` (smooth window in sin^2 alpha), all others weight 1.  The residual
    report is unweighted."""
    t0 = time.perf_counter()
    Vg, Ag, Bg = table.grid()
    V, a, b = Vg.ravel(), np.radians(Ag.ravel()), np.radians(Bg.ravel())
    vmin, vmax = float(table.airspeed_mps.min()), float(table.airspeed_mps.max())
    if vmax - vmin < 1e-9:
        airspeed_degree = 0
    probe = AeroFit({}, n_alpha_harmonics, n_beta_terms, airspeed_degree, vmin, vmax)
    s = probe._s(V, ops())
    shape = (1 + 2 * n_alpha_harmonics, n_beta_terms, airspeed_degree + 1)
    wls = np.sqrt(1.0 + attached_weight / (1.0 + np.exp((np.sin(a) ** 2 - np.sin(np.radians(20.0)) ** 2)
                                                        / 0.02)))
    weights, preds = {}, {}
    for parity in (1, -1):
        X = _basis(a, b, s, n_alpha_harmonics, n_beta_terms, airspeed_degree, parity)
        cs = [c for c in COEFFS if BETA_PARITY[c] == parity]
        Y = np.stack([table.data[c].ravel() for c in cs], -1)
        Wt, *_ = np.linalg.lstsq(X * wls[:, None], Y * wls[:, None], rcond=None)
        P = X @ Wt
        for i, c in enumerate(cs):
            weights[c] = Wt[:, i].reshape(shape)
            preds[c] = P[:, i]
    fit_time = time.perf_counter() - t0
    report = {}
    for c in COEFFS:
        d = table.data[c].ravel()
        r = preds[c] - d
        mad = float(np.mean(np.abs(d)))
        report[c] = {"mean_residual": float(np.mean(np.abs(r)) / mad) if mad > 0 else float("nan"),
                     "max_abs": float(np.max(np.abs(r))), "rms": float(np.sqrt(np.mean(r ** 2))),
                     "mean_abs_data": mad}
    meta = {"table_meta": {k: v for k, v in table.meta.items() if k != "description"},
            "residual_definition": "mean|fit - data| / mean|data| over the whole grid"}
    return AeroFit(weights, n_alpha_harmonics, n_beta_terms, airspeed_degree, vmin, vmax,
                   report, table, fit_time, meta)


@functools.cache
def load_default_fit() -> AeroFit:
    """Fit of ``data/aero/flying_wing_naca0015.csv`` (cached in-process)."""
    return fit_aero_table(AeroTable.from_csv(data_dir() / "aero" / DEFAULT_TABLE_NAME))


def level_flight_thrust_to_weight(CL, CD, theta):
    """T/W = C_D / (C_L cos(theta) + C_D sin(theta)) in level flight without wind (alpha = theta,
    beta = 0, thrust along body x); MODEL.md's Fig. 12 check."""
    return CD / (CL * np.cos(theta) + CD * np.sin(theta))


@functools.lru_cache(maxsize=16)
def _load_fit_cached(path_str: str, mtime: float) -> AeroFit:
    return fit_aero_table(AeroTable.from_csv(path_str))


def load_fit(name_or_path: str = DEFAULT_TABLE_NAME) -> AeroFit:
    """Fit of an aero table given by name (``data/aero/<name>.csv``) or by path (cached per file).

    This is how a vehicle file's ``airframe.aero_table`` reaches the model: a user with real
    wind-tunnel data in the grid form of :class:`AeroTable` points that field at their CSV.
    """
    p = Path(name_or_path)
    if not p.is_file():
        base = data_dir() / "aero"
        p = base / (p.name if p.suffix == ".csv" else f"{p.name}.csv")
    if not p.is_file():
        raise FileNotFoundError(f"aero table not found: {p} (vehicle field 'airframe.aero_table')")
    return _load_fit_cached(str(p.resolve()), p.stat().st_mtime)
