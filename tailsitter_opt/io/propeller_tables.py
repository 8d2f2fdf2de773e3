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
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from tailsitter_opt.model.propulsion import PropellerTable

__all__ = ["propeller_table_csv", "write_propeller_table", "read_uiuc_tables", "read_tudelft_bem_power"]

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
    header, rows = None, []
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
    if header is None or not rows:
        raise ValueError(f"{path}: no header line or no data rows")
    return header, np.array(rows)


def _uiuc_diameter_m(name: str):
    m = re.search(r"_(\d+(?:\.\d+)?)x(\d+(?:\.\d+)?)", name)
    return float(m.group(1)) * INCH_M if m else None


def read_uiuc_tables(paths, diameter_m: float | None = None, rpm: float | None = None,
                     name: str | None = None) -> PropellerTable:
    """Import UIUC-format propeller files into one :class:`PropellerTable`.

    Parameters
    ----------
    paths : path or sequence of paths
        Files, or a folder (every ``*.txt`` in it).  Wind-tunnel files have columns
        ``J CT CP [eta]`` and the rpm as the last number of the name (or ``rpm`` if one file);
        static files have columns ``RPM CT CP`` (J = 0).
    diameter_m : float, optional
        Propeller diameter [m]; default from the file name (``..._9x4.7_...``: 9 in).
    rpm : float, optional
        Rotor speed [rev/min] of a single wind-tunnel file whose name does not carry it.
    name : str, optional
        Table name (default: the common file-name prefix).

    Returns
    -------
    PropellerTable
        rows sorted by rpm then J; C_Q = C_P / (2 pi).
    """
    if isinstance(paths, (str, Path)):
        p = Path(paths)
        paths = sorted(p.glob("*.txt")) if p.is_dir() else [p]
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("UIUC import: no files given")
    rpm_all, J_all, CT_all, CP_all = [], [], [], []
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"UIUC propeller file not found: {p}")
        header, arr = _read_columns(p)
        if diameter_m is None:
            diameter_m = _uiuc_diameter_m(p.name)
        if header[:3] == ["RPM", "CT", "CP"]:
            rpm_all.append(arr[:, 0])
            J_all.append(np.zeros(len(arr)))
        elif header[:3] == ["J", "CT", "CP"]:
            nums = re.findall(r"(\d+(?:\.\d+)?)", p.stem)
            r = rpm if (rpm is not None and len(paths) == 1) else (float(nums[-1]) if nums else None)
            if r is None or not r > 0:
                raise ValueError(f"{p}: rpm not in the file name (pass rpm=)")
            rpm_all.append(np.full(len(arr), r))
            J_all.append(arr[:, 0])
        else:
            raise ValueError(f"{p}: header must start 'J CT CP' or 'RPM CT CP' (UIUC format), got {' '.join(header)}")
        CT_all.append(arr[:, 1])
        CP_all.append(arr[:, 2])
    if diameter_m is None or not diameter_m > 0:
        raise ValueError("UIUC import: diameter not in the file names; pass diameter_m")
    rpm_v, J, CT, CP = (np.concatenate(x) for x in (rpm_all, J_all, CT_all, CP_all))
    if np.any(rpm_v <= 0):
        raise ValueError("UIUC import: column RPM has non-positive values")
    if np.any(J < 0):
        raise ValueError("UIUC import: column J has negative advance ratios")
    order = np.lexsort((J, rpm_v))
    stem = name or Path(paths[0]).stem.split("_static")[0]
    return PropellerTable(name=stem, diameter_m=float(diameter_m), rpm=rpm_v[order], J=J[order],
                          CT=CT[order], CQ=CP[order] / (2 * math.pi),
                          source="UIUC Propeller Database format: " + ", ".join(p.name for p in paths))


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
