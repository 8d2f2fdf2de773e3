"""Benchmark: tables from geometry.

Prints one JSON object: the BEM propeller table of the APC 9.5x4.5 (1000-15000 rpm, J step 0.02) by
the vectorised bisection of ``tailsitter_opt.model.bem``, against the baseline a user would otherwise
write (scipy's brentq on the same residual, station by station, point by point) on a subset, scaled
per point; and the airframe builds of the two packaged geometry files (strip model with Sheldahl
data; AeroBuildup at attached flow), with and without the model's fit.
"""
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from tailsitter_opt._paths import data_dir
from tailsitter_opt.model import aero, bem
from tailsitter_opt.model.airframe_build import build_airframe_table
from tailsitter_opt.model.geometry import load_geometry

SHARED = next((p for p in (Path(__file__).resolve().parents[2] / "shared" / "data", Path("/work/shared/data"))
               if p.is_dir()), None)


def brentq_point(blade, polar, st, V, rpm, r, theta, chord):
    omega_r = rpm * 2 * math.pi / 60 * r
    T = 0.0
    for i in range(r.size):
        loads = bem._Loads(blade, polar, st, r[i:i + 1], theta[i:i + 1], chord[i:i + 1], V, omega_r[i:i + 1])
        phi = brentq(lambda p, L=loads: float(L.residual(np.array([p]))[0]), 1e-6, math.pi / 2, xtol=1e-12)
        T += float(loads.coefficients(np.array([phi]))[1][0])
    return T


def main():
    out = {}
    polar = bem.SectionPolar.from_file(data_dir() / "airfoils" / "clarky_tudelft_360.csv")
    blade = (bem.BladeGeometry.from_apc_pe0(SHARED / "apc" / "95x45-PERF.PE0") if SHARED else
             bem.BladeGeometry.from_table(data_dir() / "geometry" / "tudelft_8in_blade.csv"))
    st = bem.BEMSettings()
    t0 = time.perf_counter()
    tab = bem.build_propeller_table(blade, polar, np.arange(1000.0, 15001.0, 1000.0), settings=st)
    t_vec = time.perf_counter() - t0
    r, _ = bem._stations(blade, st.n_stations)
    chord = np.interp(r, blade.r_m, blade.chord_m)
    theta = np.radians(np.interp(r, blade.r_m, blade.twist_deg))
    sub = np.arange(0, tab.J.size, max(1, tab.J.size // 20))
    t0 = time.perf_counter()
    for k in sub:
        brentq_point(blade, polar, st, tab.J[k] * tab.rpm[k] / 60 * blade.diameter_m, tab.rpm[k], r, theta, chord)
    t_bq = (time.perf_counter() - t0) / sub.size * tab.J.size
    out["bem_table"] = {"blade": blade.name, "points": int(tab.J.size), "stations": st.n_stations,
                        "vectorised_s": t_vec, "baseline_brentq_per_station_s_scaled": t_bq,
                        "speedup": t_bq / t_vec}
    for name in ("zhang2017", "zhang2017_reflexed"):
        g = load_geometry(data_dir() / "geometry" / f"{name}.toml")
        try:
            t0 = time.perf_counter()
            b = build_airframe_table(g)
            t_build = time.perf_counter() - t0
            t0 = time.perf_counter()
            aero.fit_aero_table(b.table)
            out[f"airframe_{name}"] = {"attached": b.attached_method, "points": int(np.prod(b.table.shape)),
                                       "build_s": t_build, "fit_s": time.perf_counter() - t0}
        except (ImportError, FileNotFoundError) as e:
            out[f"airframe_{name}"] = {"skipped": str(e)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
