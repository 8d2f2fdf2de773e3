#!/usr/bin/env python3
"""Carry the Sheldahl & Klimas 360-degree section data in the package (data/airfoils/).

Source: Sheldahl, R. E. & Klimas, P. C. (1981), "Aerodynamic characteristics of seven symmetrical
airfoil sections through 180-degree angle of attack for use in aerodynamic analysis of vertical
axis wind turbines", Sandia SAND80-2114; the file NACA_0015.dat as distributed
with Sandia's CACTUS code (BSD-3-Clause), read from ../shared/data/airfoil/.  Rewritten, values
unchanged, as data/airfoils/sheldahl_naca0015.csv (columns Re, alpha_deg,
cl, cd), so that geometry files with airfoil = "sheldahl:NACA_0015" build outside the checkout.

    python scripts/derive_section_tables.py [--force] [--check]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tailsitter_opt.model.aero import read_section_data  # noqa: E402

SHARED = next((p for p in (ROOT.parent / "shared" / "data", Path("/work/shared/data")) if p.is_dir()),
              ROOT.parent / "shared" / "data")


def render(src: Path) -> str:
    title, Re, a, CL, CD = read_section_data(src)
    lines = [f"# Sheldahl & Klimas (1981), Sandia SAND80-2114: {title} section data through 180 deg",
             f"#   (wind-tunnel measurements and their extension), from {src.name} as distributed with",
             "#   Sandia's CACTUS code (BSD-3-Clause). Values unchanged; derived by scripts/derive_section_tables.py.",
             f"# name: {title}", "Re,alpha_deg,cl,cd"]
    for i, r in enumerate(Re):
        for j, x in enumerate(a):
            lines.append(f"{r:.6g},{x:.4f},{CL[i, j]:.4f},{CD[i, j]:.4f}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    rc = 0
    for name in ("NACA_0015",):
        out = ROOT / "data" / "airfoils" / f"sheldahl_{name.lower().replace('_', '')}.csv"
        text = render(SHARED / "airfoil" / f"{name}.dat")
        if out.exists() and out.read_text() == text:
            print(f"{out}: unchanged")
        elif args.check or (out.exists() and not args.force):
            print(f"{out}: {'differs' if out.exists() else 'missing'}" + ("" if args.check else "; pass --force"),
                  file=sys.stderr)
            rc = 1
        else:
            out.write_text(text)
            print(f"{out}: written")
    return rc


if __name__ == "__main__":
    sys.exit(main())
