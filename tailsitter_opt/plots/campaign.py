"""Plots of campaigns: Monte Carlo altitude-error histogram, success over wind, sweep maps."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_montecarlo", "plot_success", "plot_sweep", "plot_authority", "plot_drivers"]


def _ax(ax, **kw):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt
    return plt.subplots(**kw)[1]


def _finish_campaign_axes(ax, s, xlabel, ylabel):
    """Labels, the campaign's title (scenario, controller, turbulence), legend and grid."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{s['scenario']}, {s['controller']} controller, {s['turbulence']} turbulence", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return ax


def plot_montecarlo(result, ax=None):
    """Histogram of each run's largest altitude error [m], failed runs stacked in red."""
    ax = _ax(ax, figsize=(6, 3.5))
    err = result.column("altitude_error_max_m")
    ok = result.column("success").astype(bool)
    bins = np.linspace(0.0, max(float(err.max()) if err.size else 1.0, 1e-3), 30)
    ax.hist([err[ok], err[~ok]], bins=bins, stacked=True, color=["C0", "C3"], label=["success", "failed"])
    return _finish_campaign_axes(ax, result.settings, "largest |p_d - p_d,ref| per run [m]", "runs")


def plot_success(grid, ax=None, label=None):
    """Success rate [%] per mean-wind bin (a :meth:`MonteCarloResult.success_grid` dict)."""
    ax = _ax(ax, figsize=(6, 3.5))
    b = np.asarray(grid["wind_bins_mps"], float)
    rate = np.array([np.nan if r is None else r for r in grid["success_rate"]], float)
    ax.plot(b, 100 * rate, "o-", label=label or grid["turbulence"])
    ax.set_xlabel("mean wind bin start [m/s]")
    ax.set_ylabel("success [%]")
    ax.set_ylim(-5, 105)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_sweep(result, ax=None, metric=None):
    """A sweep's metric over its (one or two) swept parameters: a line or an image."""
    ax = _ax(ax, figsize=(6, 4))
    metric = metric or result.metric
    names = result.parameters
    vals = [result.values[n] for n in names]
    z = np.asarray(result.grid(metric), float)
    if len(names) == 1:
        ax.plot(vals[0], z, "o-")
        ax.set_xlabel(names[0])
        ax.set_ylabel(metric)
    else:
        im = ax.pcolormesh(np.asarray(vals[1], float), np.asarray(vals[0], float), z, shading="nearest")
        ax.set_xlabel(names[1])
        ax.set_ylabel(names[0])
        ax.figure.colorbar(im, ax=ax, label=metric)
    ax.set_title(f"sweep: {result.job}", fontsize=9)
    ax.grid(True, alpha=0.3)
    return ax


def plot_authority(result, ax=None):
    """Each run's moment margin at trim [rad/s^2] against its CG offset in the body x-y plane [cm],
    failed runs in red."""
    ax = _ax(ax, figsize=(6, 3.5))
    m = result.column("margin").astype(float)
    ok = result.column("success").astype(bool)
    cg = 100 * np.hypot(result.column("cg_dx").astype(float), result.column("cg_dy").astype(float))
    ax.scatter(cg[ok], m[ok], s=10, color="C0", label="success")
    ax.scatter(cg[~ok], m[~ok], s=18, color="C3", marker="x", label="failed")
    return _finish_campaign_axes(ax, result.settings, "CG offset in the body x-y plane [cm]",
                                 "smallest moment headroom at trim [rad/s^2]")


def plot_drivers(result, ax=None):
    """Rank correlation of each drawn quantity (signed deviation and its magnitude) with the largest
    altitude error, strongest at the top, with the +-2 sigma band of no association."""
    own = ax is None
    ax = _ax(ax, figsize=(7, 4))
    if own:
        ax.figure.subplots_adjust(left=0.3)
    rows = result.rows[::-1]
    y = np.arange(len(rows))
    val = lambda r, k: 0.0 if r[k] is None else r[k]
    band = 2 * result.rank_noise
    ax.axvspan(-band, band, color="0.9", zorder=0, label="noise (2 sigma)")
    ax.barh(y - 0.2, [val(r, "rho_signed") for r in rows], height=0.4, color="C0", zorder=2, label="deviation")
    ax.barh(y + 0.2, [val(r, "rho_abs") for r in rows], height=0.4, color="C1", zorder=2, label="|deviation|")
    ax.set_xlim(-1.0, 1.0)
    ax.set_yticks(y)
    ax.set_yticklabels([r["quantity"] for r in rows], fontsize=7)
    return _finish_campaign_axes(ax, result.settings, "Spearman rank correlation with the altitude error", "")
