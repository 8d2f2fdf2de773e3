#!/usr/bin/env python3
"""Derive the project's SI propeller tables from APC performance files.

Reads an APC Propellers (Landing Products) performance data file, e.g.
``../shared/data/apc/PER3_95x45.dat`` (one block per RPM, ``PROP RPM = 1000``,
columns V(mph) J Pe Ct Cp PWR(Hp) Torque(In-Lbf) Thrust(Lbf)) and writes
``data/propellers/apc_9.5x4.5.csv`` with columns

    rpm, J, CT, CQ, V_mps, thrust_N, torque_Nm

where CQ = Cp / (2 pi) (Q = P / omega), V_mps = V(mph) * 0.44704,
thrust_N = Thrust(lbf) * 4.4482216152605, torque_Nm = Torque(in-lbf) * 0.1129848290276167.
J, CT are copied as printed (J has two decimals).

Usage::

    python scripts/derive_propeller_table.py                     # 9.5x4.5 defaults
    python scripts/derive_propeller_table.py --all               # also the 9x4.5MR / 10x4.5MR neighbours
    python scripts/derive_propeller_table.py --source X.dat --out Y.csv [--diameter-in 9.5] [--force]

An existing output file that differs from what would be written is never
overwritten unless ``--force`` is given.
"""
from __future__ import annotations

import argparse
import io
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
APC_DIR = ROOT.parent / "shared" / "data" / "apc"
OUT_DIR = ROOT / "data" / "propellers"

MPH_TO_MPS = 0.44704
LBF_TO_N = 4.4482216152605
INLBF_TO_NM = 0.1129848290276167
INCH_TO_M = 0.0254

# (source file, output file, diameter [in], label)
KNOWN = {
    "PER3_95x45.dat": ("apc_9.5x4.5.csv", 9.5, "APC 9.5x4.5"),
    "PER3_9x45MR.dat": ("apc_9x4.5MR.csv", 9.0, "APC 9x4.5MR"),
    "PER3_10x45MR.dat": ("apc_10x4.5MR.csv", 10.0, "APC 10x4.5MR"),
}

_RPM_RE = re.compile(r"PROP\s+RPM\s*=\s*([0-9.]+)")


def parse_apc(path: Path):
    """Return (header_line, rows) with rows = [rpm, V_mph, J, Pe, Ct, Cp, hp, torque_inlbf, thrust_lbf]."""
    rows = []
    rpm = None
    text = path.read_text(errors="replace").splitlines()
    header = text[0].strip() if text else ""
    for lineno, line in enumerate(text, 1):
        m = _RPM_RE.search(line)
        if m:
            rpm = float(m.group(1))
            continue
        parts = line.split()
        if rpm is None or len(parts) != 8:
            continue
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            continue  # column header lines
        if any(math.isnan(v) for v in vals):
            raise ValueError(f"{path}:{lineno}: NaN in data row")
        rows.append([rpm] + vals)
    if not rows:
        raise ValueError(f"{path}: no 'PROP RPM =' data blocks found")
    return header, rows


def _iso_date(header: str) -> str:
    m = re.search(r"(\d{1,2})/(\d{1,2})/(\d{2})\b", header)
    if not m:
        return "unknown date"
    mo, day, yy = (int(g) for g in m.groups())
    return f"{2000 + yy:04d}-{mo:02d}-{day:02d}"


def render_csv(source: Path, diameter_in: float, label: str) -> str:
    header, rows = parse_apc(source)
    d_m = diameter_in * INCH_TO_M
    out = io.StringIO()
    w = out.write
    w(f"# {label} propeller performance table, SI units (tailsitter_opt)\n")
    w(f"# Source: APC Propellers / Landing Products performance data file {source.name}\n")
    w(f"#   (file header: '{' '.join(header.split())}'; dated {_iso_date(header)}).\n")
    w("#   These are APC's computed predictions (its vortex/blade-element software),\n")
    w("#   NOT test-stand measurements.\n")
    w(f"# diameter_m: {d_m:.4f}\n")
    w("# Derived by scripts/derive_propeller_table.py (do not edit by hand).\n")
    w("# Columns: rpm [rev/min]; J = V/(n D) [-] (as printed by APC, 2 decimals);\n")
    w("#   CT = T/(rho n^2 D^4) [-]; CQ = Q/(rho n^2 D^5) = Cp/(2 pi) [-] (n in rev/s);\n")
    w("#   V_mps = V(mph)*0.44704 [m/s]; thrust_N = Thrust(lbf)*4.4482216152605 [N];\n")
    w("#   torque_Nm = Torque(in-lbf)*0.1129848290276167 [N m].\n")
    w("# APC's dimensional columns correspond to rho ~= 1.2256 kg/m^3 (0.002378 slug/ft^3).\n")
    w("rpm,J,CT,CQ,V_mps,thrust_N,torque_Nm\n")
    for rpm, v_mph, J, _pe, ct, cp, _hp, tq, th in rows:
        cq = cp / (2.0 * math.pi)
        w(f"{rpm:.0f},{J:.2f},{ct:.4f},{cq:.7f},{v_mph * MPH_TO_MPS:.4f},"
          f"{th * LBF_TO_N:.4f},{tq * INLBF_TO_NM:.5f}\n")
    return out.getvalue()


def write_checked(text: str, out: Path, force: bool) -> str:
    if out.exists():
        old = out.read_text()
        if old == text:
            return "unchanged"
        if not force:
            raise FileExistsError(
                f"{out} exists and differs from the derived table; pass --force to overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return "written"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=APC_DIR / "PER3_95x45.dat",
                    help="APC PER3_*.dat file (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output CSV (default: data/propellers/<name>.csv for known files)")
    ap.add_argument("--diameter-in", type=float, default=None,
                    help="propeller diameter in inches (default: from the known file list)")
    ap.add_argument("--all", action="store_true",
                    help="derive all known APC files (9.5x4.5, 9x4.5MR, 10x4.5MR) into data/propellers/")
    ap.add_argument("--force", action="store_true", help="overwrite an existing, differing output")
    args = ap.parse_args(argv)

    jobs = []
    if args.all:
        for src, (outname, d_in, label) in KNOWN.items():
            jobs.append((APC_DIR / src, OUT_DIR / outname, d_in, label))
    else:
        known = KNOWN.get(args.source.name)
        d_in = args.diameter_in if args.diameter_in is not None else (known[1] if known else None)
        if d_in is None:
            ap.error("unknown source file: give --diameter-in")
        out = args.out if args.out is not None else (
            OUT_DIR / known[0] if known else ap.error("unknown source file: give --out"))
        label = known[2] if known else f"APC {args.source.stem}"
        jobs.append((args.source, out, d_in, label))

    rc = 0
    for src, out, d_in, label in jobs:
        try:
            status = write_checked(render_csv(src, d_in, label), out, args.force)
            print(f"{out}: {status}")
        except (FileExistsError, ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            rc = 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
