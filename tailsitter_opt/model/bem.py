"""Blade-element-momentum (BEM) propeller model: blade geometry -> C_T(J, rpm), C_Q(J, rpm).

The method is the classical blade-element-momentum theory of Glauert with Prandtl's tip- and
hub-loss factors, solved in the inflow angle alone by the one-unknown residual of Ning (2014),
"A simple solution method for the blade element momentum equations with guaranteed
convergence", *Wind Energy* 17(9) (the method of CCBlade), written here for a propeller
(thrust along the freestream direction, induction adding to the axial inflow).  Per blade station
at radius r (chord c, blade angle theta, ``B`` blades, local solidity s = B c / (2 pi r)):

* inflow angle phi (from the rotor plane), angle of attack alpha = theta - phi, relative speed W;
* section coefficients normal / tangential to the rotor plane
  c_n = c_l cos(phi) - c_d sin(phi) (thrust), c_t = c_l sin(phi) + c_d cos(phi) (torque);
* Prandtl factor F = F_tip F_hub, F_tip = (2/pi) acos(exp(-B (R - r) / (2 r sin(phi)))),
  F_hub = (2/pi) acos(exp(-B (r - R_hub) / (2 R_hub sin(phi))));
* axial and swirl induction from momentum = blade element:
  k = s c_n / (4 F sin^2 phi), a = k/(1 - k) (V_disk = V (1 + a));
  k' = s c_t / (4 F sin phi cos phi), a' = k'/(1 + k') (swirl factor, W cos phi = Omega r (1 - a'));
* residual (the kinematic identity tan phi = V (1 + a) / (Omega r (1 - a')), multiplied through
  so that it stays finite in hover, V = 0)::

      R(phi) = sin(phi) (1 - k) - (V / (Omega r)) cos(phi) (1 + k') = 0 ,

  R -> -inf as phi -> 0+ (positive section lift) and R > 0 at phi = pi/2, so the root is
  bracketed in (0, pi/2] and found by vectorised bisection (guaranteed convergence, Ning 2014);
* W = Omega r / ((1 + k') cos phi); dT = B/2 rho W^2 c c_n dr, dQ = B/2 rho W^2 c c_t r dr,
  integrated by the midpoint rule over ``n_stations`` annuli (cosine-spaced toward the tip).

The section polar (:class:`SectionPolar`) is a 360-degree table c_l(alpha), c_d(alpha), one or
more Reynolds numbers (linear in log Re between blocks, clamped), as QPROP / CCBlade take it.
Optional corrections: Prandtl-Glauert compressibility on
c_l, c_l / sqrt(1 - M^2) with the local Mach number of W (clipped at M = 0.7); and, for a polar
given at one Reynolds number only, QPROP's profile-drag scaling c_d (Re / Re_ref)^f (Drela,
*QPROP Formulation*, MIT 2006; QPROP's typical f = -0.5), applied in attached flow only (a logistic
weight in |alpha| centred on 16 deg, width 1.5 deg); off by default (f = 0: the polar is used as given).

Geometry (:class:`BladeGeometry`) comes from an APC ``*-PERF.PE0`` file (station radius, chord,
LE-TE twist) or a radius / chord / twist table.  A blade is refused (ValueError naming it) with a
non-integer blade count, a zero chord at any station but the tip, or twist whose largest magnitude
is at most pi/2 "degrees": no thrust-producing propeller has all its blade angles under 1.6 deg,
so such a column is read as radians given in the degree column, not as a blade.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tailsitter_opt.model.propulsion import PropellerTable

__all__ = ["SectionPolar", "BladeGeometry", "BEMSettings", "BEMSolution", "solve_bem",
           "propeller_coefficients", "thin_airfoil_polar", "build_propeller_table",
           "compare_with_table", "compare_with_power"]

INCH_M = 0.0254
SPEED_OF_SOUND_MPS = 340.3   # ISA sea level
KINEMATIC_VISCOSITY = 1.46e-5  # m^2/s, ISA sea level (mu 1.789e-5 / rho 1.225)


# =============================================================================================
# Section polar
# =============================================================================================
@dataclass(frozen=True, eq=False)
class SectionPolar:
    """A 360-degree section polar: ``cl[i, j]``, ``cd[i, j]`` at ``Re[i]`` and ``alpha_rad[j]``.

    ``alpha_rad`` covers -pi..pi (interpolation is periodic).  A single Reynolds number is
    allowed (``Re`` of length 1).  Angles in radians.
    """

    name: str
    alpha_rad: np.ndarray
    Re: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    source: str = ""

    def __post_init__(self):
        a = np.asarray(self.alpha_rad, float)
        Re = np.atleast_1d(np.asarray(self.Re, float))
        cl = np.atleast_2d(np.asarray(self.cl, float))
        cd = np.atleast_2d(np.asarray(self.cd, float))
        if a.ndim != 1 or a.size < 8:
            raise ValueError(f"section polar {self.name!r}: alpha needs at least 8 values")
        if np.any(np.diff(a) <= 0):
            raise ValueError(f"section polar {self.name!r}: alpha must increase strictly")
        if a[0] > -math.pi + 0.2 or a[-1] < math.pi - 0.2:
            raise ValueError(f"section polar {self.name!r}: alpha must span -180..180 deg "
                             f"(has {math.degrees(a[0]):.1f}..{math.degrees(a[-1]):.1f} deg)")
        if cl.shape != (Re.size, a.size) or cd.shape != cl.shape:
            raise ValueError(f"section polar {self.name!r}: cl/cd shape {cl.shape} does not match "
                             f"{Re.size} Reynolds numbers x {a.size} angles")
        if not (np.all(np.isfinite(cl)) and np.all(np.isfinite(cd))):
            raise ValueError(f"section polar {self.name!r}: NaN or infinite cl/cd")
        if np.any(Re <= 0) or np.any(np.diff(Re) <= 0):
            raise ValueError(f"section polar {self.name!r}: Reynolds numbers must be positive and increasing")
        object.__setattr__(self, "alpha_rad", a)
        object.__setattr__(self, "Re", Re)
        object.__setattr__(self, "cl", cl)
        object.__setattr__(self, "cd", cd)

    def evaluate(self, alpha_rad, Re=None):
        """(c_l, c_d) at ``alpha_rad`` [rad, any value: wrapped] and Reynolds number ``Re``."""
        alpha = (np.asarray(alpha_rad, float) + math.pi) % (2 * math.pi) - math.pi
        period = 2 * math.pi
        if self.Re.size == 1 or Re is None:
            return (np.interp(alpha, self.alpha_rad, self.cl[0], period=period),
                    np.interp(alpha, self.alpha_rad, self.cd[0], period=period))
        lr = np.log(self.Re)
        x = np.log(np.clip(np.broadcast_to(np.asarray(Re, float), alpha.shape), self.Re[0], self.Re[-1]))
        i = np.clip(np.searchsorted(lr, x) - 1, 0, lr.size - 2)
        w = (x - lr[i]) / (lr[i + 1] - lr[i])
        cl = np.zeros(alpha.shape)
        cd = np.zeros(alpha.shape)
        for k in np.unique(i):
            m = i == k
            for tab, out in ((self.cl, cl), (self.cd, cd)):
                lo = np.interp(alpha[m], self.alpha_rad, tab[k], period=period)
                hi = np.interp(alpha[m], self.alpha_rad, tab[k + 1], period=period)
                out[m] = (1 - w[m]) * lo + w[m] * hi
        return cl, cd

    @classmethod
    def from_file(cls, path, name: str | None = None) -> SectionPolar:
        """Read a 360-degree polar: rows ``alpha c_l c_d`` (whitespace or commas).

        Header lines that are not three numbers are skipped; a header line holding one number
        >= 1000 is taken as the polar's Reynolds number (the layout of the TU Delft
        ``blade_geometry_custom.dat`` file: name, Re, a flag, then rows); ``# name: X`` and
        ``# Re: X`` comment lines set them too.  A column header ``alpha_deg`` / ``alpha_rad``
        fixes the angle unit; otherwise angles are radians if every |alpha| <= pi + 0.01.
        Raises ``ValueError`` naming the file and line for a malformed row.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"section polar not found: {path}")
        rows, Re, title, unit = _parse_polar_lines(path)
        if len(rows) < 8:
            raise ValueError(f"{path}: fewer than 8 polar rows (alpha, cl, cd)")
        arr = np.array(rows)
        a = arr[:, 0]
        if unit == "deg" or (unit is None and np.max(np.abs(a)) > math.pi + 0.01):
            a = np.radians(a)
        order = np.argsort(a)
        a, cl, cd = a[order], arr[order, 1], arr[order, 2]
        keep = np.concatenate([[True], np.diff(a) > 1e-9])
        note = "" if Re else " (Reynolds number not given: 1e5 assumed)"
        return cls(name or title or path.stem, a[keep], np.array([Re or 1e5]), cl[keep][None], cd[keep][None],
                   source=str(path) + note)


def _polar_comment(raw, lineno, path, state):
    m = re.match(r"#\s*(name|Re)\s*:\s*(.+)", raw.strip())
    if m and m.group(1) == "name":
        state["title"] = m.group(2).strip()
    elif m:
        try:
            state["Re"] = float(m.group(2))
        except ValueError:
            raise ValueError(f"{path}:{lineno}: bad Reynolds number {m.group(2)!r}") from None


def _parse_polar_lines(path):
    """Rows (alpha, cl, cd), Reynolds number, title and angle unit of a polar file."""
    rows, state = [], {"Re": None, "title": None, "unit": None}
    for lineno, raw in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if raw.lstrip().startswith("#"):
            _polar_comment(raw, lineno, path, state)
            continue
        parts = raw.replace(",", " ").split()
        if not parts:
            continue
        head = parts[0].lower()
        if head.startswith("alpha"):
            state["unit"] = "deg" if "deg" in head else "rad" if "rad" in head else None
            continue
        try:
            nums = [float(p) for p in parts]
        except ValueError:
            if rows:
                raise ValueError(f"{path}:{lineno}: not a number in row {raw.strip()!r}") from None
            state["title"] = state["title"] or raw.strip()
            continue
        if len(nums) == 3:
            rows.append(nums)
        elif rows:
            raise ValueError(f"{path}:{lineno}: expected 3 columns (alpha, cl, cd), got {len(nums)}")
        elif len(nums) == 1 and nums[0] >= 1000 and state["Re"] is None:
            state["Re"] = nums[0]
    return rows, state["Re"], state["title"], state["unit"]


def thin_airfoil_polar(cl_alpha_per_rad: float = 2 * math.pi, cd: float = 0.0, name="thin airfoil") -> SectionPolar:
    """An idealised 360-degree polar c_l = (cl_alpha/2) sin(2 alpha) (= cl_alpha alpha near 0), constant c_d.

    For tests against momentum theory (``cd = 0``: no profile losses); not a real section.
    """
    a = np.linspace(-math.pi, math.pi, 3601)
    return SectionPolar(name, a, np.array([1e5]), (0.5 * cl_alpha_per_rad * np.sin(2 * a))[None],
                        np.full((1, a.size), float(cd)), source="idealised (thin-airfoil slope)")


# =============================================================================================
# Blade geometry
# =============================================================================================
@dataclass(frozen=True, eq=False)
class BladeGeometry:
    """A propeller blade: stations ``r_m`` [m] with chord ``chord_m`` [m] and blade angle
    ``twist_deg`` [deg, from the rotor plane to the section's chord line]; tip radius
    ``radius_m``, hub radius ``hub_radius_m``, ``n_blades``."""

    name: str
    radius_m: float
    hub_radius_m: float
    n_blades: int
    r_m: np.ndarray
    chord_m: np.ndarray
    twist_deg: np.ndarray
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        r = np.asarray(self.r_m, float)
        c = np.asarray(self.chord_m, float)
        t = np.asarray(self.twist_deg, float)
        if r.ndim != 1 or r.size < 2 or c.shape != r.shape or t.shape != r.shape:
            raise ValueError(f"blade {self.name!r}: need matching 1-D radius, chord, twist arrays (>= 2 stations)")
        for nm, x in (("radius", r), ("chord", c), ("twist", t)):
            if not np.all(np.isfinite(x)):
                raise ValueError(f"blade {self.name!r}: {nm} has NaN or infinite values")
        if np.any(np.diff(r) <= 0):
            raise ValueError(f"blade {self.name!r}: station radii must increase strictly")
        if np.any(c < 0):
            raise ValueError(f"blade {self.name!r}: negative chord")
        if np.any(c[:-1] == 0):
            i = int(np.nonzero(c[:-1] == 0)[0][0])
            raise ValueError(f"blade {self.name!r}: chord is zero at station {i + 1} (r = {r[i]:.4g} m); "
                             f"only the tip station may have zero chord")
        amax = float(np.max(np.abs(t)))
        if 0 < amax <= math.pi / 2:
            raise ValueError(f"blade {self.name!r}: twist: the largest blade angle is {amax:.3g} deg, which "
                             f"reads as radians ({math.degrees(amax):.1f} deg); the twist column is in "
                             f"degrees (a propeller's blade angles are tens of degrees near the root)")
        if not (self.radius_m > 0 and 0 <= self.hub_radius_m < self.radius_m):
            raise ValueError(f"blade {self.name!r}: need 0 <= hub radius < tip radius "
                             f"(got {self.hub_radius_m}, {self.radius_m})")
        if r[-1] > self.radius_m * (1 + 1e-6) or r[0] < self.hub_radius_m * (1 - 1e-6):
            raise ValueError(f"blade {self.name!r}: stations must lie between hub and tip radius")
        if not isinstance(self.n_blades, (int, float, np.integer, np.floating)) or \
                not math.isfinite(self.n_blades) or int(self.n_blades) != self.n_blades or self.n_blades < 1:
            raise ValueError(f"blade {self.name!r}: n_blades must be a positive integer, got {self.n_blades}")
        if np.any(np.abs(t) >= 90):
            raise ValueError(f"blade {self.name!r}: twist must be within (-90, 90) deg")
        object.__setattr__(self, "r_m", r)
        object.__setattr__(self, "chord_m", c)
        object.__setattr__(self, "twist_deg", t)
        object.__setattr__(self, "n_blades", int(self.n_blades))

    @property
    def diameter_m(self) -> float:
        return 2.0 * self.radius_m

    def pitch_at(self, r_frac: float = 0.75) -> float:
        """Geometric pitch 2 pi r tan(theta) [m] at ``r_frac`` R."""
        r = r_frac * self.radius_m
        return 2 * math.pi * r * math.tan(math.radians(float(np.interp(r, self.r_m, self.twist_deg))))

    @classmethod
    def from_apc_pe0(cls, path) -> BladeGeometry:
        """Read an APC ``*-PERF.PE0`` geometry file: stations (in) with chord (in) and the LE-TE
        twist (deg, column ``TWIST``), ``RADIUS:``, ``HUBTRA:`` (hub transition, in) and ``BLADES:``."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"blade geometry not found: {path}")
        text = path.read_text(errors="replace").splitlines()
        rows, R, hub, nb = [], None, None, None
        for line in text:
            m = re.match(r"\s*(RADIUS|HUBTRA|BLADES):\s*([0-9.]+)", line)
            if m:
                val = float(m.group(2))
                R, hub, nb = ((val, hub, nb) if m.group(1) == "RADIUS" else
                              (R, val, nb) if m.group(1) == "HUBTRA" else (R, hub, val))
                continue
            parts = line.split()
            if len(parts) == 13:
                try:
                    rows.append([float(p) for p in parts])
                except ValueError:
                    continue
        if not rows:
            raise ValueError(f"{path}: no station rows (13 columns: STATION CHORD ... TWIST ...)")
        for key, val in (("RADIUS", R), ("HUBTRA", hub), ("BLADES", nb)):
            if val is None:
                raise ValueError(f"{path}: missing '{key}:' line")
        if nb != int(nb) or nb < 1:
            raise ValueError(f"{path}: BLADES: {nb:g} is not a whole number of blades")
        arr = np.array(rows)
        title = text[0].split()[0] if text and text[0].split() else path.stem
        return cls(name=f"APC {title}", radius_m=R * INCH_M, hub_radius_m=min(hub, arr[0, 0]) * INCH_M,
                   n_blades=int(nb), r_m=arr[:, 0] * INCH_M, chord_m=arr[:, 1] * INCH_M,
                   twist_deg=arr[:, 7], source=f"APC Propellers geometry file {path.name}",
                   meta={"thickness_ratio": arr[:, 6].tolist()})

    @classmethod
    def from_table(cls, path, *, radius_m: float | None = None, hub_radius_m: float | None = None,
                   n_blades: int | None = None, name: str | None = None) -> BladeGeometry:
        """Read a radius / chord / twist table (CSV with a header naming the columns).

        Columns either ``r_m, chord_m, twist_deg`` (metres) or ``r_R, c_R, twist_deg``
        (fractions of the tip radius; then ``radius_m`` is required, or a ``# radius_m: X``
        comment line).  ``# n_blades: N`` (default 2) and ``# hub_radius_m: X`` comment lines are
        read too; the keyword arguments override them.  The hub radius defaults to the first station.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"blade geometry not found: {path}")
        header, rows, kv = None, [], {}
        for lineno, raw in enumerate(path.read_text().splitlines(), 1):
            line = raw.strip()
            if not line:
                continue
            if line.startswith("#"):
                m = re.match(r"#\s*(radius_m|hub_radius_m|n_blades)\s*:\s*(\S+)", line)
                if m:
                    try:
                        kv[m.group(1)] = float(m.group(2))
                    except ValueError:
                        raise ValueError(f"{path}:{lineno}: bad value for {m.group(1)}: {m.group(2)!r}") from None
                continue
            cells = [c.strip() for c in line.replace(";", ",").split(",")]
            if header is None:
                header = cells
                continue
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                raise ValueError(f"{path}:{lineno}: not a number in {line!r}") from None
        if header is None or not rows:
            raise ValueError(f"{path}: no header or no data rows")
        cols = {h: i for i, h in enumerate(header)}
        arr = np.array(rows)
        R = radius_m if radius_m is not None else kv.get("radius_m")
        if {"r_m", "chord_m", "twist_deg"} <= set(cols):
            r, c = arr[:, cols["r_m"]], arr[:, cols["chord_m"]]
            R = R if R is not None else float(r[-1])
        elif {"r_R", "c_R", "twist_deg"} <= set(cols):
            if R is None:
                raise ValueError(f"{path}: columns r_R, c_R need the tip radius (radius_m)")
            r, c = arr[:, cols["r_R"]] * R, arr[:, cols["c_R"]] * R
        else:
            raise ValueError(f"{path}: need columns r_m, chord_m, twist_deg or r_R, c_R, twist_deg (have {header})")
        hub = hub_radius_m if hub_radius_m is not None else kv.get("hub_radius_m", float(r[0]))
        nb = n_blades if n_blades is not None else kv.get("n_blades", 2)
        if not (math.isfinite(nb) and nb == int(nb) and nb >= 1):
            raise ValueError(f"{path}: n_blades {nb:g} is not a whole number of blades")
        nb = int(nb)
        return cls(name=name or path.stem, radius_m=float(R), hub_radius_m=float(hub), n_blades=nb,
                   r_m=r, chord_m=c, twist_deg=arr[:, cols["twist_deg"]], source=str(path))


# =============================================================================================
# Solver
# =============================================================================================
@dataclass(frozen=True)
class BEMSettings:
    """Options of :func:`solve_bem`.

    ``n_stations`` annuli (cosine-spaced toward the tip); ``tip_loss`` / ``hub_loss`` Prandtl
    factors; ``compressibility`` Prandtl-Glauert c_l / sqrt(1 - M^2) (M clipped at 0.7);
    ``re_exponent`` QPROP's profile-drag scaling (Re/Re_ref)^f for a single-Re polar (0 = off);
    ``iterations`` of bisection (the bracket (0, pi/2] shrinks by 2^-iterations).
    """

    n_stations: int = 40
    tip_loss: bool = True
    hub_loss: bool = True
    compressibility: bool = True
    re_exponent: float = 0.0
    iterations: int = 56
    kinematic_viscosity: float = KINEMATIC_VISCOSITY
    speed_of_sound: float = SPEED_OF_SOUND_MPS


@dataclass(frozen=True, eq=False)
class BEMSolution:
    """Thrust ``T`` [N], torque ``Q`` [N m] (shape of the operating points) and per station
    ``phi`` [rad], ``alpha`` [rad], ``v_axial`` [m/s] (axial speed at the disk), ``dT`` [N/m],
    ``dQ`` [N] (shape ops + (n_stations,)), the stations ``r`` [m] and ``bracketed`` (False where
    the residual had no sign change; those stations carry no load)."""

    T: np.ndarray
    Q: np.ndarray
    r: np.ndarray
    phi: np.ndarray
    alpha: np.ndarray
    v_axial: np.ndarray
    dT: np.ndarray
    dQ: np.ndarray
    bracketed: np.ndarray


def _stations(blade: BladeGeometry, n: int):
    """Annulus midpoints and widths, cosine-spaced toward the tip."""
    r0, R = max(blade.hub_radius_m, blade.r_m[0]), blade.radius_m
    s = 0.5 * (1 - np.cos(np.linspace(0.0, math.pi, n + 1)))
    s = 0.5 * (s + np.linspace(0.0, 1.0, n + 1))       # half cosine, half uniform
    edges = r0 + (R - r0) * s
    return 0.5 * (edges[1:] + edges[:-1]), np.diff(edges)


def _prandtl(B, R, r_hub, r, sphi, tip, hub):
    s = np.maximum(np.abs(sphi), 1e-9)
    F = np.ones(np.broadcast(r, s).shape)
    if tip:
        F = F * (2 / math.pi) * np.arccos(np.clip(np.exp(-0.5 * B * (R - r) / (r * s)), 0.0, 1.0))
    if hub and r_hub > 0:
        F = F * (2 / math.pi) * np.arccos(np.clip(np.exp(-0.5 * B * (r - r_hub) / (r_hub * s)), 0.0, 1.0))
    return np.maximum(F, 1e-6)


class _Loads:
    """Section loads at an inflow angle (shared by the residual and the final integration)."""

    def __init__(self, blade, polar, settings, r, theta, chord, V, omega_r):
        self.blade, self.polar, self.st = blade, polar, settings
        self.r, self.theta, self.chord = r, theta, chord
        self.V, self.omega_r = V, omega_r
        self.sol = blade.n_blades * chord / (2 * math.pi * r)

    def coefficients(self, phi):
        st = self.st
        alpha = self.theta - phi
        sphi, cphi = np.sin(phi), np.cos(phi)
        # Reynolds and Mach numbers from the geometric speed sqrt(V^2 + (Omega r)^2) (the induced
        # speeds change them by a few per cent only; keeps the residual a function of phi alone)
        W0 = np.sqrt(self.V ** 2 + self.omega_r ** 2)
        Re = np.maximum(W0 * self.chord / st.kinematic_viscosity, 1.0)
        cl, cd = self.polar.evaluate(alpha, Re)
        if st.re_exponent and self.polar.Re.size == 1:
            w = 1.0 / (1.0 + np.exp((np.abs(np.degrees(alpha)) - 16.0) / 1.5))
            cd = cd * (1 - w + w * (Re / self.polar.Re[0]) ** st.re_exponent)
        if st.compressibility:
            M = np.minimum(W0 / st.speed_of_sound, 0.7)
            cl = cl / np.sqrt(1 - M ** 2)
        cn = cl * cphi - cd * sphi
        ct = cl * sphi + cd * cphi
        F = _prandtl(self.blade.n_blades, self.blade.radius_m, self.blade.hub_radius_m, self.r, sphi,
                     st.tip_loss, st.hub_loss)
        k = self.sol * cn / (4 * F * sphi ** 2)
        kp = self.sol * ct / (4 * F * sphi * cphi)
        return alpha, cn, ct, k, kp

    def residual(self, phi):
        _, _, _, k, kp = self.coefficients(phi)
        return np.sin(phi) * (1 - k) - (self.V / self.omega_r) * np.cos(phi) * (1 + kp)


def solve_bem(blade: BladeGeometry, polar: SectionPolar, airspeed_mps, rpm, rho: float = 1.225,
              settings: BEMSettings = BEMSettings()) -> BEMSolution:
    """Solve the BEM equations at axial airspeeds ``airspeed_mps`` [m/s, >= 0] and rotor speeds
    ``rpm`` [rev/min, > 0] (broadcast together), air density ``rho`` [kg/m^3].

    Returns
    -------
    BEMSolution
        Thrust [N] and torque [N m] per operating point, station data (see the class).
    """
    V, n_rpm = np.broadcast_arrays(np.asarray(airspeed_mps, float), np.asarray(rpm, float))
    if np.any(V < 0) or not np.all(np.isfinite(V)):
        raise ValueError("airspeed_mps: must be finite and >= 0 (axial inflow from the front)")
    if np.any(n_rpm <= 0) or not np.all(np.isfinite(n_rpm)):
        raise ValueError("rpm: must be finite and positive")
    r, dr = _stations(blade, settings.n_stations)
    chord = np.interp(r, blade.r_m, blade.chord_m)
    theta = np.radians(np.interp(r, blade.r_m, blade.twist_deg))
    omega = n_rpm * (2 * math.pi / 60.0)
    Vx = V[..., None]
    omega_r = omega[..., None] * r
    loads = _Loads(blade, polar, settings, r, theta, chord, Vx, omega_r)
    lo = np.full(omega_r.shape, 1e-6)
    hi = np.full(omega_r.shape, 0.5 * math.pi)
    R_lo, R_hi = loads.residual(lo), loads.residual(hi)
    ok = (R_lo < 0) & (R_hi > 0)
    for _ in range(settings.iterations):
        mid = 0.5 * (lo + hi)
        neg = loads.residual(mid) < 0
        lo = np.where(neg, mid, lo)
        hi = np.where(neg, hi, mid)
    phi = 0.5 * (lo + hi)
    alpha, cn, ct, k, kp = loads.coefficients(phi)
    W = omega_r / ((1 + kp) * np.cos(phi))
    q = 0.5 * rho * W ** 2 * chord * blade.n_blades
    dT = np.where(ok, q * cn, 0.0)
    dQ = np.where(ok, q * ct * r, 0.0)
    return BEMSolution(T=np.sum(dT * dr, -1), Q=np.sum(dQ * dr, -1), r=r, phi=phi, alpha=alpha,
                       v_axial=W * np.sin(phi), dT=dT, dQ=dQ, bracketed=ok)


def propeller_coefficients(blade: BladeGeometry, polar: SectionPolar, J, rpm, rho: float = 1.225,
                           settings: BEMSettings = BEMSettings()):
    """(C_T, C_Q, bracketed_fraction) at advance ratios ``J`` = V/(n D) and rotor speeds ``rpm``.

    C_T = T/(rho n^2 D^4), C_Q = Q/(rho n^2 D^5), n in rev/s (the table format of
    :mod:`tailsitter_opt.model.propulsion`).
    """
    J, n_rpm = np.broadcast_arrays(np.asarray(J, float), np.asarray(rpm, float))
    n = n_rpm / 60.0
    D = blade.diameter_m
    sol = solve_bem(blade, polar, J * n * D, n_rpm, rho, settings)
    CT = sol.T / (rho * n ** 2 * D ** 4)
    CQ = sol.Q / (rho * n ** 2 * D ** 5)
    return CT, CQ, np.mean(sol.bracketed, axis=-1)


def build_propeller_table(blade: BladeGeometry, polar: SectionPolar, rpms, *, dJ: float = 0.02,
                          J_max: float | None = None, rho: float = 1.225,
                          settings: BEMSettings = BEMSettings(), progress=None) -> PropellerTable:
    """The C_T(J, rpm), C_Q(J, rpm) table of :mod:`tailsitter_opt.model.propulsion` from BEM.

    Per rotor speed in ``rpms`` [rev/min], J runs from 0 in steps ``dJ`` up to the first point
    past the windmill point (C_T < 0), as APC's tables do, or to ``J_max`` if given.
    ``progress(i, n)`` is called after each rotor speed (for a progress bar).
    """
    rpms = np.atleast_1d(np.asarray(rpms, float))
    if rpms.size == 0 or np.any(rpms <= 0):
        raise ValueError("rpms: need one or more positive rotor speeds [rev/min]")
    if not dJ > 0:
        raise ValueError(f"dJ: must be positive, got {dJ}")
    top = J_max if J_max is not None else max(2.5 * blade.pitch_at(0.75) / blade.diameter_m, 0.5)
    Jg = np.arange(0.0, top + 0.5 * dJ, dJ)
    out = {"rpm": [], "J": [], "CT": [], "CQ": []}
    for i, rpm in enumerate(rpms):
        CT, CQ, ok = propeller_coefficients(blade, polar, Jg, np.full(Jg.shape, rpm), rho, settings)
        if J_max is None:
            neg = np.nonzero(CT < 0)[0]
            last = int(neg[0]) if neg.size else Jg.size - 1
        else:
            last = Jg.size - 1
        keep = slice(0, last + 1)
        out["rpm"].append(np.full(last + 1, rpm))
        out["J"].append(Jg[keep])
        out["CT"].append(CT[keep])
        out["CQ"].append(CQ[keep])
        if progress is not None:
            progress(i + 1, rpms.size)
    cat = {k: np.concatenate(v) for k, v in out.items()}
    return PropellerTable(name=blade.name, diameter_m=blade.diameter_m, rpm=cat["rpm"], J=cat["J"],
                          CT=cat["CT"], CQ=cat["CQ"],
                          source=f"BEM (tailsitter_opt.model.bem) of {blade.source}; polar {polar.name} "
                                 f"({polar.source})")


def _rel_rms(x, ref):
    ref = np.asarray(ref, float)
    den = math.sqrt(float(np.mean(ref ** 2)))
    return math.sqrt(float(np.mean((np.asarray(x, float) - ref) ** 2))) / den if den > 0 else float("nan")


def compare_with_table(blade: BladeGeometry, polar: SectionPolar, ref: PropellerTable, *,
                       rpm_range=(0.0, math.inf), rho: float = 1.225,
                       settings: BEMSettings = BEMSettings()) -> dict:
    """BEM at the (J, rpm) points of a reference table (within ``rpm_range`` [rev/min]).

    Returns ``ct_rel_rms`` = rms(C_T - C_T,ref) / rms(C_T,ref) and ``cp_rel_rms`` (the same for
    C_P = 2 pi C_Q) over the compared points, the static (J = 0) mean relative errors
    ``ct_static_rel_err`` / ``cp_static_rel_err``, and ``n_points``.
    """
    m = (ref.rpm >= rpm_range[0]) & (ref.rpm <= rpm_range[1])
    if abs(ref.diameter_m - blade.diameter_m) > 0.02 * blade.diameter_m:
        raise ValueError(f"compare: reference table diameter {ref.diameter_m:.4f} m differs from the "
                         f"blade's {blade.diameter_m:.4f} m")
    if not m.any():
        raise ValueError(f"compare: no reference points with rpm in {rpm_range}")
    CT, CQ, _ = propeller_coefficients(blade, polar, ref.J[m], ref.rpm[m], rho, settings)
    s = ref.J[m] == 0
    out = {"ct_rel_rms": _rel_rms(CT, ref.CT[m]), "cp_rel_rms": _rel_rms(CQ, ref.CQ[m]),
           "n_points": int(m.sum()), "rpm_range": [float(ref.rpm[m].min()), float(ref.rpm[m].max())],
           "J_range": [float(ref.J[m].min()), float(ref.J[m].max())]}
    if s.any():
        out["ct_static_rel_err"] = float(np.mean(CT[s] / ref.CT[m][s] - 1))
        out["cp_static_rel_err"] = float(np.mean(CQ[s] / ref.CQ[m][s] - 1))
    return out


def compare_with_power(blade: BladeGeometry, polar: SectionPolar, airspeed_mps, rpm, power_W, *,
                       rho: float = 1.225, settings: BEMSettings = BEMSettings()) -> dict:
    """BEM shaft power against a power table (e.g. the TU Delft authors' BEM): ``cp_rel_rms`` =
    rms(P - P_ref) / rms(P_ref) (equal to that of C_P at a common density), the 5 / 50 / 95 %
    percentiles of P / P_ref and ``n_points``."""
    V, n, P = (np.asarray(x, float) for x in (airspeed_mps, rpm, power_W))
    sol = solve_bem(blade, polar, V, n, rho, settings)
    Pb = sol.Q * n * (2 * math.pi / 60.0)
    ratio = Pb[P > 0.05 * P.max()] / P[P > 0.05 * P.max()]
    return {"cp_rel_rms": _rel_rms(Pb, P), "n_points": int(P.size),
            "power_ratio_p5_p50_p95": [float(x) for x in np.percentile(ratio, [5, 50, 95])]}
