#!/usr/bin/env python
"""Derive the default full-attitude aerodynamic table of the tail-sitter.

Source: Sheldahl, R. E. & Klimas, P. C. (1981), "Aerodynamic characteristics of seven symmetrical
airfoil sections through 180-degree angle of attack for use in aerodynamic analysis of vertical
axis wind turbines", Sandia National Laboratories, SAND80-2114 -- NACA 0015 section data as
distributed with Sandia's CACTUS code (BSD-3-Clause), read from ../shared/data/airfoil/.
The finite-wing, post-stall, centre-of-pressure, sideslip, sweep and fin corrections are those of
tailsitter_opt.model.aero.build_flying_wing_table (documented and cited there and in data/aero/README.md).

Writes data/aero/flying_wing_naca0015.csv (long format, SI units, degrees).  Refuses to overwrite
a differing existing file unless --force is given.

    python scripts/derive_aero_table.py [--airfoil PATH] [--out PATH] [--force]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tailsitter_opt._paths import data_dir  # noqa: E402
from tailsitter_opt.model import aero  # noqa: E402

HEADER = """\
Tail-sitter flying-wing full-attitude aerodynamic coefficients (substitute for the unpublished
wind-tunnel data of Zhang et al., AIAA 2017). Derived by scripts/derive_aero_table.py.
Source: Sheldahl & Klimas (1981), Sandia SAND80-2114, NACA 0015 section data through 180 deg,
as distributed with Sandia's CACTUS code (BSD-3-Clause).
Corrections: cross-flow principle (V cos beta, Re = V cos(beta) c/nu, log-Re interpolation);
Helmbold / lifting-line slope a3D = a2D/(1+a2D/(pi e AR)) with induced drag; spanwise Gaussian
smoothing of the section polars; Viterna & Corrigan (1982) post-stall, C_D,max = 1.11+0.018 AR;
centre of pressure 1/4 -> 1/2 -> 3/4 chord; parasitic drag C_D0; spanwise friction; two fins
(low-AR flat plate); sweep dihedral effect. Moments about the CG, all normalised by q S cbar.
Axes: body x nose, y right wing, z belly; alpha = atan2(u_z,u_x), beta = asin(u_y/V) (eq. 20-31).
Geometry: b = {span} m, cbar = {chord} m, S = {S:.4f} m^2, AR = {AR:.3f}, static margin {sm} cbar,
e = {e}, C_D0 = {cd0}, fins {fa} m^2 at {fl} m aft of CG, sweep {sw} deg.
Only beta >= 0 is tabulated: CL, CD, Cm are even and CY, Cl, Cn odd in beta."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--airfoil", type=Path, default=ROOT.parent / "shared" / "data" / "airfoil" / "NACA_0015.dat")
    ap.add_argument("--out", type=Path, default=data_dir() / "aero" / aero.DEFAULT_TABLE_NAME)
    ap.add_argument("--force", action="store_true", help="overwrite a differing existing file")
    args = ap.parse_args(argv)

    table = aero.build_flying_wing_table(airfoil_path=args.airfoil)
    g = table.meta["geometry"]
    meta = dict(table.meta)
    meta["description"] = HEADER.format(span=g["span_m"], chord=g["chord_m"], S=g["S_m2"], AR=g["AR"],
                                        sm=g["static_margin"], e=g["oswald_e"], cd0=g["cd0_parasitic"],
                                        fa=g["fin_area_m2"], fl=g["fin_arm_m"], sw=g["sweep_deg"])
    meta["source_file"] = f"shared/data/airfoil/{args.airfoil.name}"
    table = aero.AeroTable(table.airspeed_mps, table.alpha_deg, table.beta_deg, table.data, meta)
    text = table.to_csv_text()
    out = args.out
    if out.exists():
        if out.read_text() == text:
            print(f"{out}: up to date")
            return 0
        if not args.force:
            print(f"{out} exists and differs; pass --force to overwrite", file=sys.stderr)
            return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out} ({table.shape[0]} airspeeds x {table.shape[1]} alphas x {table.shape[2]} betas)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
