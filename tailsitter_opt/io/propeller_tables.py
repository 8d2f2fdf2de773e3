"""Propeller tables in and out: the project's CSV, the UIUC propeller database format, the TU Delft
BEM power table.

The project's table (read by :func:`tailsitter_opt.model.propulsion.load_propeller_table`) has
columns ``rpm, J, CT, CQ`` (plus ``V_mps, thrust_N, torque_Nm`` for reading convenience) and a
``# diameter_m: X`` header line; C_T = T/(rho n^2 D^4), C_Q = Q/(rho n^2 D^5), n in rev/s.

UIUC Propeller Data Site format (Brandt, Deters, Ananda and Selig, *UIUC Propeller Database*,
University of Illinois at Urbana-Champaign, m-selig.ae.illinois.edu/props/propDB.html): one text
file per rotor speed, a header line ``J CT CP eta`` then rows; the rpm is the last number of the
file name (``apcsf_9x4.7_1234rd_5013.txt`` is 5013 rpm) and the diameter in inches the first of
``DxP`` in it.  Static files (``..._static_...txt``, columns ``RPM CT CP``) give the J = 0 points.
UIUC's C_P = P/(rho n^3 D^5), so C_Q = C_P / (2 pi).

APC Propellers performance files (``PER3_95x45.dat``; :func:`read_apc_per3`): one block per rotor
speed, columns V (mph), J, Pe, Ct, Cp, power (hp), torque (in-lbf), thrust (lbf).

Plausibility bounds of an import (a value outside is refused with its file and line): diameter
within :data:`DIAMETER_BOUNDS_M` = [0.01, 2] m (a 0.4 in to 79 in propeller); rotor speed in
(0, 60000] rev/min; C_T within [-0.5, 0.5] and C_P within [0, 0.5] (a negative C_P is a
windmilling rotor, which a propeller table does not describe).  The bounds are several times what small propellers
give (APC's 9.5x4.5 file: static C_T 0.087, C_P 0.032), so that they catch a wrong column or unit,
not a real propeller.  Within a UIUC file J must increase strictly, and no (rpm, J) point may be
given twice in an import.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tailsitter_opt.model.propulsion import PropellerTable

__all__ = ["propeller_table_csv", "write_propeller_table", "read_uiuc_tables", "read_tudelft_bem_power",
           "read_apc_per3", "APCPerformance", "is_apc_per3", "check_diameter_m"]

INCH_M = 0.0254


def propeller_table_csv(table: PropellerTable, header_lines=(), rho: float = 1.225) -> str:
    """The CSV text of ``table`` (comment lines ``header_lines`` first; dimensional columns at
    air density ``rho`` [kg/m^3])."""
    D = table.diameter_m
    lines = [f"# {ln}".rstrip() for ln in header_lines]
    lines.append(f"# diameter_m: {D:.4f}")
    lines.append("# Columns: rpm [rev/min]; J = V/(n D) [-]; CT = T/(rho n^2 D^4) [-]; "
                 "CQ = Q/(rho n^2 D^5) = Cp/(2 pi) [-] (n in rev/s);")
    lines.append(f"#   V_mps [m/s], thrust_N [N], torque_Nm [N m] at rho = {rho} kg/m^3.")
    lines.append("rpm,J,CT,CQ,V_mps,thrust_N,torque_Nm")
    for rpm, J, ct, cq in zip(table.rpm, table.J, table.CT, table.CQ):
        n = rpm / 60.0
        lines.append(f"{rpm:.0f},{J:.4f},{ct:.6f},{cq:.8f},{J * n * D:.4f},"
                     f"{ct * rho * n * n * D ** 4:.5f},{cq * rho * n * n * D ** 5:.6f}")
    return "\n".join(lines) + "\n"


def write_propeller_table(table: PropellerTable, path, header_lines=(), rho: float = 1.225,
                          overwrite: bool = False) -> Path:
    """Write ``table`` as the project's CSV.  An existing file is only replaced with ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (pass --force / overwrite=True to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(propeller_table_csv(table, header_lines, rho))
    return path


def _read_columns(path: Path):
    header, rows, lines = None, [], []
    for lineno, raw in enumerate(path.read_text(errors="replace").splitlines(), 1):
        parts = raw.replace(",", " ").split()
        if not parts:
            continue
        if header is None:
            header = [p.strip().upper() for p in parts]
            continue
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"{path}:{lineno}: not a number in {raw.strip()!r}") from None
        if len(vals) != len(header):
            raise ValueError(f"{path}:{lineno}: expected {len(header)} values ({' '.join(header)}), got {len(vals)}")
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"{path}:{lineno}: non-finite value")
        rows.append(vals)
        lines.append(lineno)
    if header is None or not rows:
        raise ValueError(f"{path}: no header line or no data rows")
    return header, np.array(rows), lines


#: plausibility bounds of an imported table (documented in the module docstring)
DIAMETER_BOUNDS_M = (0.01, 2.0)
RPM_BOUNDS = (0.0, 60000.0)          # (exclusive, inclusive) rev/min
CT_BOUNDS = (-0.5, 0.5)
CP_BOUNDS = (0.0, 0.5)

_DXP = re.compile(r"(?:^|_)(\d+(?:\.\d+)?)x(\d+(?:\.\d+)?)")
_RPM_FIELD = re.compile(r"^(\d+)(?:rpm)?$", re.IGNORECASE)


def _uiuc_diameter_m(name: str):
    m = _DXP.search(Path(name).stem)
    return float(m.group(1)) * INCH_M if m else None


def _uiuc_rpm(path: Path):
    """The rpm of a UIUC wind-tunnel file name: its last ``_``-separated field when that field is
    a whole number (``apcsf_9x4.7_kt0921_5013.txt``: 5013), never a number of the ``DxP`` field."""
    fields = path.stem.split("_")
    if len(fields) < 2:
        return None
    m = _RPM_FIELD.match(fields[-1])
    return float(m.group(1)) if m else None


def check_diameter_m(value, what: str = "diameter_m") -> float:
    """``value`` as a propeller diameter [m] within :data:`DIAMETER_BOUNDS_M`, or a ValueError naming ``what``."""
    lo, hi = DIAMETER_BOUNDS_M
    try:
        d = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: not a number: {value!r}") from None
    if not (math.isfinite(d) and lo <= d <= hi):
        raise ValueError(f"{what}: a propeller diameter must be finite and within [{lo:g}, {hi:g}] m, got {value!r}")
    return d


def _check_coefficients(p: Path, lines, ct, cp):
    for nm, col, (lo, hi) in (("CT", ct, CT_BOUNDS), ("CP", cp, CP_BOUNDS)):
        bad = np.nonzero(~((col >= lo) & (col <= hi)))[0]
        if bad.size:
            i = int(bad[0])
            why = ("negative: a driven propeller absorbs power (windmilling points are outside a "
                   "propeller table)" if nm == "CP" and col[i] < 0 else f"outside the plausible [{lo}, {hi}]")
            raise ValueError(f"{p}:{lines[i]}: column {nm} = {col[i]:g} is {why}")


def _check_J(p, lines, J, what="J must increase strictly down a UIUC file"):
    if np.any(J < 0):
        i = int(np.nonzero(J < 0)[0][0])
        raise ValueError(f"{p}:{lines[i]}: column J = {J[i]:g} is a negative advance ratio")
    dj = np.diff(J)
    if np.any(dj <= 0):
        i = int(np.nonzero(dj <= 0)[0][0]) + 1
        how = "repeats" if dj[i - 1] == 0 else "is below"
        raise ValueError(f"{p}:{lines[i]}: column J = {J[i]:g} {how} the previous row's {J[i - 1]:g}; {what}")


def _check_rpm(p, lines, r_col):
    lo, hi = RPM_BOUNDS
    bad = np.nonzero(~((r_col > lo) & (r_col <= hi)))[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{p}:{lines[i]}: rpm {r_col[i]:g} is outside ({lo:g}, {hi:g}] rev/min")


def _uiuc_file(p: Path, rpm):
    """(rpm column, [J, CT, CP] array, line numbers) of one UIUC file, checked."""
    if not p.is_file():
        raise FileNotFoundError(f"UIUC propeller file not found: {p}")
    header, arr, lines = _read_columns(p)
    if header[:3] == ["RPM", "CT", "CP"]:
        r_col = arr[:, 0]
        out = np.column_stack([np.zeros(len(arr)), arr[:, 1], arr[:, 2]])
    elif header[:3] == ["J", "CT", "CP"]:
        r = _uiuc_rpm(p)
        r = float(rpm) if r is None and rpm is not None else r
        if r is None:
            raise ValueError(f"{p}: no rpm field in the file name (UIUC names end '_<rpm>.txt', "
                             f"e.g. apcsf_9x4.7_kt0921_5013.txt); rename the file or pass rpm=")
        r_col = np.full(len(arr), r)
        _check_J(p, lines, arr[:, 0])
        out = arr[:, :3]
    else:
        raise ValueError(f"{p}: header must start 'J CT CP' or 'RPM CT CP' (UIUC format), got {' '.join(header)}")
    _check_rpm(p, lines, r_col)
    _check_coefficients(p, lines, out[:, 1], out[:, 2])
    return r_col, out, lines


def _common_diameter(named: dict, diameter_m):
    """The one diameter of the files' names (all must agree), checked against a given one."""
    if named:
        (p0, d0), *rest = named.items()
        for p1, d1 in rest:
            if abs(d1 - d0) > 1e-9:
                raise ValueError(f"UIUC import: files of different diameters: {p0.name} is "
                                 f"{d0 / INCH_M:g} in, {p1.name} is {d1 / INCH_M:g} in; import each "
                                 f"propeller into its own table")
        if diameter_m is not None and abs(diameter_m - d0) > 0.01 * d0:
            raise ValueError(f"UIUC import: the given diameter {diameter_m:g} m contradicts the file names' "
                             f"{d0 / INCH_M:g} in ({d0:.4f} m, {p0.name})")
        diameter_m = d0 if diameter_m is None else diameter_m
    if diameter_m is None:
        raise ValueError("UIUC import: no diameter in the file names (no '_<D>x<P>' field); pass diameter_m")
    return check_diameter_m(diameter_m, f"diameter {diameter_m:g} m (from the file names)")


def _refuse_repeats(what, rpm_v, J, order, where):
    same = np.nonzero((np.diff(rpm_v[order]) == 0) & (np.diff(J[order]) == 0))[0]
    if same.size:
        a, b = order[same[0]], order[same[0] + 1]
        raise ValueError(f"{what}: the point rpm {rpm_v[a]:g}, J {J[a]:g} is given twice "
                         f"({where[a]} and {where[b]})")


def read_uiuc_tables(paths, diameter_m: float | None = None, rpm: float | None = None,
                     name: str | None = None) -> PropellerTable:
    """Import UIUC-format propeller files into one :class:`PropellerTable`.

    Parameters
    ----------
    paths : path or sequence of paths
        Files, or a folder (every ``*.txt`` in it).  Wind-tunnel files have columns
        ``J CT CP [eta]`` and the rpm as the last ``_``-separated field of the name
        (``..._kt0921_5013.txt``; or ``rpm`` if one file); static files have columns
        ``RPM CT CP`` (J = 0).
    diameter_m : float, optional
        Propeller diameter [m]; default from the file names (``..._9x4.7_...``: 9 in).  Where the
        names carry a diameter, a ``diameter_m`` more than 1 % off it is refused.
    rpm : float, optional
        Rotor speed [rev/min] of a single wind-tunnel file whose name does not carry it.
    name : str, optional
        Table name (default: the common file-name prefix).

    Returns
    -------
    PropellerTable
        rows sorted by rpm then J; C_Q = C_P / (2 pi).

    Raises
    ------
    ValueError
        naming the file (and line) of: files of different diameters; a wind-tunnel file whose name
        has no rpm field; a diameter, rpm, C_T or C_P outside the bounds of the module docstring;
        J not strictly increasing down a file; a (rpm, J) point given twice.
    """
    if isinstance(paths, (str, Path)):
        p = Path(paths)
        paths = sorted(p.glob("*.txt")) if p.is_dir() else [p]
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("UIUC import: no files given")
    if diameter_m is not None:
        diameter_m = check_diameter_m(diameter_m)
    named = {}                       # file -> diameter from its name
    cols, where = [], []
    for p in paths:
        r_col, arr, lines = _uiuc_file(p, rpm if len(paths) == 1 else None)
        d = _uiuc_diameter_m(p.name)
        if d is not None:
            named[p] = d
        cols.append((r_col, arr[:, 0], arr[:, 1], arr[:, 2]))
        where.extend(f"{p.name}:{ln}" for ln in lines)
    diameter_m = _common_diameter(named, diameter_m)
    rpm_v, J, CT, CP = (np.concatenate([c[k] for c in cols]) for k in range(4))
    order = np.lexsort((J, rpm_v))
    _refuse_repeats("UIUC import", rpm_v, J, order, where)
    stem = name or Path(paths[0]).stem.split("_static")[0]
    return PropellerTable(name=stem, diameter_m=float(diameter_m), rpm=rpm_v[order], J=J[order],
                          CT=CT[order], CQ=CP[order] / (2 * math.pi),
                          source="UIUC Propeller Database format: " + ", ".join(p.name for p in paths))


# ---------------------------------------------------------------------------------------------
# APC performance files (PER3_*.dat)
MPH_MPS = 0.44704
LBF_N = 4.4482216152605
INLBF_NM = 0.1129848290276167
HP_W = 745.69987158227022
_APC_RPM = re.compile(r"PROP\s+RPM\s*=\s*([0-9.eE+-]+)")
_APC_COLUMNS = ["V", "J", "PE", "CT", "CP", "PWR", "TORQUE", "THRUST"]


@dataclass(frozen=True, eq=False)
class APCPerformance:
    """An APC performance file read into SI units: per row ``rpm`` [rev/min], ``V_mps`` [m/s],
    ``J``, ``efficiency``, ``CT``, ``CP``, ``power_W``, ``torque_Nm``, ``thrust_N`` (1-D arrays),
    the diameter ``diameter_m`` (from the title line ``9.5x4.5``) and the title."""

    title: str
    diameter_m: float
    rpm: np.ndarray
    V_mps: np.ndarray
    J: np.ndarray
    efficiency: np.ndarray
    CT: np.ndarray
    CP: np.ndarray
    power_W: np.ndarray
    torque_Nm: np.ndarray
    thrust_N: np.ndarray
    source: str

    def table(self) -> PropellerTable:
        """The :class:`PropellerTable` (C_Q = C_P / (2 pi))."""
        return PropellerTable(name=f"APC {self.title}", diameter_m=self.diameter_m, rpm=self.rpm,
                              J=self.J, CT=self.CT, CQ=self.CP / (2 * math.pi), source=self.source)


def _apc_diameter(path, title, diameter_m):
    m = re.match(r"(\d+(?:\.\d+)?)x(\d+(?:\.\d+)?)", title)
    d_title = float(m.group(1)) * INCH_M if m else None
    if diameter_m is not None:
        diameter_m = check_diameter_m(diameter_m)
        if d_title is not None and abs(diameter_m - d_title) > 0.01 * d_title:
            raise ValueError(f"{path}: the given diameter {diameter_m:g} m contradicts the title's {title} "
                             f"({d_title:.4f} m)")
        return diameter_m
    if d_title is None:
        raise ValueError(f"{path}:1: no 'DxP' diameter in the title line {title!r} (APC format); pass diameter_m")
    return check_diameter_m(d_title, f"{path}: diameter")


def _apc_rpm(path, lineno, text):
    try:
        rpm = float(text)
    except ValueError:
        raise ValueError(f"{path}:{lineno}: bad rotor speed {text!r}") from None
    if not (math.isfinite(rpm) and RPM_BOUNDS[0] < rpm <= RPM_BOUNDS[1]):
        raise ValueError(f"{path}:{lineno}: PROP RPM = {text} is outside "
                         f"({RPM_BOUNDS[0]:g}, {RPM_BOUNDS[1]:g}] rev/min")
    return rpm


def _apc_rows(path, text):
    """([rpm, V, J, Pe, Ct, Cp, PWR, Torque, Thrust] rows, their line numbers) of an APC file."""
    rows, rpm, width, lines = [], None, 0, []
    for lineno, raw in enumerate(text, 1):
        mm = _APC_RPM.search(raw)
        if mm:
            rpm, width = _apc_rpm(path, lineno, mm.group(1)), 0
            continue
        parts = raw.split()
        if [q.upper() for q in parts[:8]] == _APC_COLUMNS:
            if rpm is None:
                raise ValueError(f"{path}:{lineno}: column header before any 'PROP RPM =' line")
            width = len(parts)        # 8 (as in ../shared/data/apc), or more columns after them
            continue
        try:
            vals = [float(q) for q in parts]
        except ValueError:
            continue                                  # definitions, unit lines
        if not vals:
            continue
        if not width:
            raise ValueError(f"{path}:{lineno}: data row outside a 'PROP RPM =' block with its column header")
        if len(vals) != width:
            raise ValueError(f"{path}:{lineno}: expected {width} values (V J Pe Ct Cp PWR Torque Thrust"
                             f"{' ...' if width > 8 else ''}), got {len(vals)}")
        if not all(math.isfinite(v) for v in vals[:8]):
            raise ValueError(f"{path}:{lineno}: non-finite value")
        rows.append([rpm] + vals[:8])
        lines.append(lineno)
    if not rows:
        raise ValueError(f"{path}: no 'PROP RPM =' data blocks (APC PER3 format)")
    return np.array(rows), lines


def read_apc_per3(path, diameter_m: float | None = None) -> APCPerformance:
    """Read an APC Propellers performance file (``PER3_95x45.dat``).

    Format (APC's, as in ``../shared/data/apc/`` and its README): a title line whose first word is
    ``DxP`` in inches (``9.5x4.5``, ``10x4.5MR``), definition lines, then one block per rotor speed
    headed ``PROP RPM = 1000`` with the column names ``V J Pe Ct Cp PWR Torque Thrust`` and units
    ``(mph) (Adv Ratio) (Hp) (In-Lbf) (Lbf)``; data rows have those 8 numbers (a header with
    further columns after these 8 is accepted, its rows must then have as many numbers; only the
    first 8 are read).  Converted to SI
    (1 mph = 0.44704 m/s, 1 hp = 745.7 W, 1 in-lbf = 0.11298 N m, 1 lbf = 4.44822 N); J, Pe,
    Ct = T/(rho n^2 D^4) and Cp = P/(rho n^3 D^5) as printed.  ``diameter_m`` overrides the title's
    diameter only if it agrees with it within 1 %.  A data row before any ``PROP RPM`` line, a row of
    another width inside a block, a non-finite value or J not increasing within a block is refused
    with the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"APC performance file not found: {path}")
    text = path.read_text(errors="replace").splitlines()
    title = text[0].split()[0] if text and text[0].split() else ""
    D = _apc_diameter(path, title, diameter_m)
    a, lines = _apc_rows(path, text)
    r, J = a[:, 0], a[:, 2]
    for rb in np.unique(r):
        blk = np.nonzero(r == rb)[0]
        _check_J(path, [lines[i] for i in blk], J[blk], f"J must increase within the block PROP RPM = {rb:g}")
    order = np.lexsort((J, r))
    _refuse_repeats(str(path), r, J, order, [f"line {ln}" for ln in lines])
    a, lines = a[order], [lines[i] for i in order]
    _check_coefficients(path, lines, a[:, 4], a[:, 5])
    return APCPerformance(title=title or path.stem, diameter_m=D, rpm=a[:, 0], V_mps=a[:, 1] * MPH_MPS,
                          J=a[:, 2], efficiency=a[:, 3], CT=a[:, 4], CP=a[:, 5], power_W=a[:, 6] * HP_W,
                          torque_Nm=a[:, 7] * INLBF_NM, thrust_N=a[:, 8] * LBF_N,
                          source=f"APC Propellers performance file {path.name} ({' '.join(text[0].split())})")


def is_apc_per3(path) -> bool:
    """Whether ``path`` looks like an APC performance file (a ``PROP RPM =`` line in its first 200 lines)."""
    try:
        with open(path, errors="replace") as fh:
            for _, line in zip(range(200), fh):
                if _APC_RPM.search(line):
                    return True
    except OSError:
        return False
    return False


def read_tudelft_bem_power(path):
    """The TU Delft MAVLab BEM power table (``BEM.mat``, struct ``data``: ``airspeed`` [m/s],
    ``rpm`` [rev/min], ``power`` [W], NaN where the authors' solution failed) ->
    (airspeed_mps, rpm, power_W) 1-D arrays of the finite points.  Needs scipy."""
    from scipy.io import loadmat
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"TU Delft BEM table not found: {path}")
    d = loadmat(str(path), squeeze_me=True, struct_as_record=False)["data"]
    V, n, P = (np.asarray(getattr(d, k), float).ravel() for k in ("airspeed", "rpm", "power"))
    ok = np.isfinite(P) & np.isfinite(V) & np.isfinite(n)
    return V[ok], n[ok], P[ok]
