"""Plots of tables built from geometry: propeller coefficients against J, airframe coefficients against alpha."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_propeller_build", "plot_airframe_build"]


def plot_propeller_build(build, ax=None, rpms=None):
    """C_T and C_P = 2 pi C_Q against the advance ratio J for a few rotor speeds of a
    :class:`~tailsitter_opt.analysis.builds.PropellerBuild` (lines), with the reference table's
    points (markers) if it was compared.  Returns the C_T axis (C_P on ``ax.twin_cp``)."""
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0))
    t = build.table
    all_rpm = np.unique(t.rpm)
    show = all_rpm[np.linspace(0, all_rpm.size - 1, min(4, all_rpm.size)).round().astype(int)] if rpms is None else rpms
    ax2 = ax.twinx()
    for k, r in enumerate(show):
        m = t.rpm == r
        col = f"C{k}"
        ax.plot(t.J[m], t.CT[m], "-", color=col, label=f"{r:.0f} rpm")
        ax2.plot(t.J[m], 2 * np.pi * t.CQ[m], "--", color=col)
        ref = build.reference
        if ref is not None and np.any(ref.rpm == r):
            mr = ref.rpm == r
            ax.plot(ref.J[mr], ref.CT[mr], "o", color=col, ms=3)
            ax2.plot(ref.J[mr], 2 * np.pi * ref.CQ[mr], "s", color=col, ms=3, mfc="none")
    ax.axhline(0.0, color="0.6", lw=0.5)
    ax.set_xlabel("advance ratio J")
    ax.set_ylabel("C_T (solid)")
    ax2.set_ylabel("C_P (dashed)")
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(f"BEM: {build.blade.name}" + (" (markers: reference)" if build.reference is not None else ""))
    ax.twin_cp = ax2
    return ax


def plot_airframe_build(build, ax=None, airspeed_mps=None):
    """C_L, C_D and C_m against alpha at beta = 0 of an
    :class:`~tailsitter_opt.analysis.builds.AirframeBuild` at one airspeed (default the middle
    one), with the reference table dashed if it was compared.  Returns the Axes."""
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0))
    t = build.table
    iv = t.airspeed_mps.size // 2 if airspeed_mps is None else int(np.argmin(np.abs(t.airspeed_mps - airspeed_mps)))
    ib = int(np.argmin(np.abs(t.beta_deg)))
    for c, col in (("CL", "C0"), ("CD", "C1"), ("Cm", "C2")):
        ax.plot(t.alpha_deg, t.data[c][iv, :, ib], "-", color=col, label=c)
        ref = build.reference
        if ref is not None:
            ax.plot(ref.alpha_deg, ref.data[c][iv, :, ib], "--", color=col, lw=0.8)
    ax.axhline(0.0, color="0.6", lw=0.5)
    ax.set_xlabel("alpha [deg]")
    ax.set_ylabel("coefficient")
    ax.set_xlim(-180, 180)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{build.geometry_name}, V = {t.airspeed_mps[iv]:.1f} m/s, beta = {t.beta_deg[ib]:.0f} deg"
                 + (" (dashed: reference)" if build.reference is not None else ""))
    return ax
