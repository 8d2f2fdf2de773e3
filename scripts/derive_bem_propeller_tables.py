#!/usr/bin/env python3
"""Derive propeller tables from blade geometry with the project's BEM (tailsitter_opt.model.bem).

Sources
-------
* TU Delft MAVLab 8-inch propeller (the Cyclone 2 tail-sitter's propulsion set), data CC-BY-4.0:
  Ntouros, Kelley and Smeur, "Airspeed estimation for UAVs using only propeller feedback", 2025,
  arXiv 2507.03456 (repository tudelft/propeller_airspeed_sensor), read from
  ../shared/data/real/tudelft_wind_tunnel/: blade geometry (README, copied to
  data/geometry/tudelft_8in_blade.csv), the authors' 360-degree modified Clark-Y polar
  (blade_geometry_custom.dat, Re 5e4) and their BEM power table (BEM.mat, the validation).
* APC 9.5x4.5 blade geometry, APC Propellers (Landing Products), 95x45-PERF.PE0 (2022-05-18),
  read from ../shared/data/apc/; validated against APC's PER3_95x45.dat (data/propellers/apc_9.5x4.5.csv).

Writes
------
* data/airfoils/clarky_tudelft_360.csv   the polar in the project's form (alpha_deg, cl, cd)
* data/propellers/tudelft_8in_bem.csv    C_T(J, rpm), C_Q(J, rpm), 1000..10000 rpm
* data/propellers/apc_9.5x4.5_bem.csv    the same from APC's geometry, 1000..15000 rpm

and prints the validation figures as one JSON object.  A differing existing file is only
replaced with --force.

    python scripts/derive_bem_propeller_tables.py [--force] [--check]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tailsitter_opt.io.propeller_tables import propeller_table_csv, read_tudelft_bem_power  # noqa: E402
from tailsitter_opt.model import bem  # noqa: E402
from tailsitter_opt.model.propulsion import load_propeller_table  # noqa: E402

SHARED = next((p for p in (ROOT.parent / "shared" / "data", Path("/work/shared/data")) if p.is_dir()),
              ROOT.parent / "shared" / "data")
TUD = SHARED / "real" / "tudelft_wind_tunnel"
DATA = ROOT / "data"

TUD_CITE = ("Ntouros, Kelley & Smeur (2025), arXiv 2507.03456; TU Delft MAVLab "
            "tudelft/propeller_airspeed_sensor, CC-BY-4.0")


def polar_csv(polar: bem.SectionPolar) -> str:
    lines = ["# Modified Clark-Y 360-degree section polar (the TU Delft MAVLab BEM's 'CLARKY MOD w/ rotation').",
             f"# Source: {TUD_CITE}; file blade_geometry_custom.dat (alpha in rad there).",
             "# Derived by scripts/derive_bem_propeller_tables.py (do not edit by hand).",
             f"# name: {polar.name}", f"# Re: {polar.Re[0]:.0f}", "alpha_deg,cl,cd"]
    for a, cl, cd in zip(np.degrees(polar.alpha_rad), polar.cl[0], polar.cd[0]):
        lines.append(f"{a:.4f},{cl:.5f},{cd:.5f}")
    return "\n".join(lines) + "\n"


def write_checked(text: str, out: Path, force: bool, check: bool) -> str:
    if out.exists():
        if out.read_text() == text:
            return "unchanged"
        if check:
            return "DIFFERS"
        if not force:
            raise FileExistsError(f"{out} exists and differs; pass --force to overwrite")
    elif check:
        return "MISSING"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return "written"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="overwrite differing outputs")
    ap.add_argument("--check", action="store_true", help="only check that the outputs are up to date")
    args = ap.parse_args(argv)
    settings = bem.BEMSettings()
    report = {"settings": settings.__dict__}
    status = {}

    polar = bem.SectionPolar.from_file(TUD / "blade_geometry_custom.dat")
    status["clarky_tudelft_360.csv"] = write_checked(polar_csv(polar), DATA / "airfoils" / "clarky_tudelft_360.csv",
                                                     args.force, args.check)
    polar = bem.SectionPolar.from_file(DATA / "airfoils" / "clarky_tudelft_360.csv")

    # --- TU Delft 8-inch blade
    blade = bem.BladeGeometry.from_table(DATA / "geometry" / "tudelft_8in_blade.csv", name="TU Delft 8-inch")
    V, n, P = read_tudelft_bem_power(TUD / "BEM.mat")
    report["tudelft_vs_authors_bem_power"] = bem.compare_with_power(blade, polar, V, n, P, settings=settings)
    report["tudelft_vs_authors_bem_power_no_compressibility"] = bem.compare_with_power(
        blade, polar, V, n, P, settings=bem.BEMSettings(compressibility=False))
    tab = bem.build_propeller_table(blade, polar, np.arange(1000.0, 10001.0, 500.0), settings=settings)
    fig = report["tudelft_vs_authors_bem_power"]
    hdr = ["TU Delft MAVLab 8-inch propeller (2 blades, D = 0.2032 m), BEM table (tailsitter_opt.model.bem).",
           f"Source: {TUD_CITE}: blade geometry (data/geometry/tudelft_8in_blade.csv) and the authors'",
           "  modified Clark-Y 360-degree polar (data/airfoils/clarky_tudelft_360.csv).",
           "Derived by scripts/derive_bem_propeller_tables.py (do not edit by hand); BEM with Prandtl tip and",
           "  hub loss, Prandtl-Glauert compressibility, polar as given (Re 5e4).",
           f"Validation: shaft power vs the authors' BEM.mat ({fig['n_points']} points, 0.1-35 m/s, "
           f"1000-10000 rpm): rel. rms {fig['cp_rel_rms']:.3f},",
           "  P/P_ref 5/50/95 % = " + "/".join(f"{x:.3f}" for x in fig["power_ratio_p5_p50_p95"]) + ".",
           "  No thrust reference exists for this propeller (the authors' table has power only)."]
    status["tudelft_8in_bem.csv"] = write_checked(propeller_table_csv(tab, hdr),
                                                  DATA / "propellers" / "tudelft_8in_bem.csv", args.force, args.check)

    # --- APC 9.5x4.5 from its geometry file
    apc = bem.BladeGeometry.from_apc_pe0(SHARED / "apc" / "95x45-PERF.PE0")
    ref = load_propeller_table("apc_9.5x4.5")
    for lo, hi in ((1000, 12000), (1000, 16000)):
        report[f"apc95x45_vs_PER3_{lo}_{hi}rpm"] = bem.compare_with_table(apc, polar, ref, rpm_range=(lo, hi),
                                                                          settings=settings)
    tab = bem.build_propeller_table(apc, polar, np.arange(1000.0, 15001.0, 1000.0), settings=settings)
    fig = report["apc95x45_vs_PER3_1000_12000rpm"]
    hdr = ["APC 9.5x4.5 BEM table (tailsitter_opt.model.bem) from APC's blade geometry file 95x45-PERF.PE0",
           "  (APC Propellers / Landing Products, 2022-05-18; chord and LE-TE twist), with the modified Clark-Y",
           f"  polar of {TUD_CITE} (data/airfoils/clarky_tudelft_360.csv).",
           "Derived by scripts/derive_bem_propeller_tables.py (do not edit by hand).",
           f"Against APC's PER3_95x45.dat, 1000-12000 rpm ({fig['n_points']} points): C_T rel. rms "
           f"{fig['ct_rel_rms']:.3f}, C_P rel. rms {fig['cp_rel_rms']:.3f};",
           f"  static C_T {100 * fig['ct_static_rel_err']:+.1f} %, static C_P {100 * fig['cp_static_rel_err']:+.1f} %."]
    status["apc_9.5x4.5_bem.csv"] = write_checked(propeller_table_csv(tab, hdr),
                                                  DATA / "propellers" / "apc_9.5x4.5_bem.csv", args.force, args.check)
    report["files"] = status
    print(json.dumps(report, indent=1, default=lambda o: o if not isinstance(o, float) or math.isfinite(o) else None))
    return 1 if any(v in ("DIFFERS", "MISSING") for v in status.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
