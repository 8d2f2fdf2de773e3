"""Plots of trim curves and of the modes across the transition corridor."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_trim_curve", "plot_eigenvalues_vs_pitch"]


def plot_trim_curve(curve, ax=None, show_infeasible: bool = True):
    """The paper's Fig. 12: flight speed [m/s] and required total thrust [N] against pitch [deg],
    on two y axes.  Infeasible points are marked along the bottom axis.

    Returns the speed axis (the thrust axis is ``ax.twin_thrust``).
    """
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0))
    th = curve.pitch_deg
    ok = curve.feasible
    order = np.argsort(th)
    th, ok = th[order], ok[order]
    V = curve.airspeed_mps[order]
    T = curve.thrust_total_N[order]
    l1, = ax.plot(th, np.where(ok, V, np.nan), "b-", label="flight speed")
    ax.set_xlabel("pitch angle [deg]")
    ax.set_ylabel("flight speed [m/s]", color="b")
    ax.tick_params(axis="y", colors="b")
    ax2 = ax.twinx()
    l2, = ax2.plot(th, np.where(ok, T, np.nan), "r--", label="required thrust")
    ax2.set_ylabel("required total thrust [N]", color="r")
    ax2.tick_params(axis="y", colors="r")
    ax2.set_ylim(bottom=0)
    ax.set_ylim(bottom=0)
    handles = [l1, l2]
    if show_infeasible and (~ok).any():
        h = ax.plot(th[~ok], np.zeros((~ok).sum()), "kx", clip_on=False, label="cannot trim")[0]
        handles.append(h)
    ax.legend(handles=handles, loc="upper center")
    ax.grid(True, alpha=0.3)
    ax.set_title("Level-flight trim")
    ax.twin_thrust = ax2
    return ax


def plot_eigenvalues_vs_pitch(pitches, eigs, ax=None, zero_tol: float = 1e-8):
    """Root locus across the corridor: eigenvalues in the complex plane [1/s], coloured by pitch.

    Parameters
    ----------
    pitches : array_like
        Trim pitch of each linear model [deg].
    eigs : sequence of ndarray
        Eigenvalues of each linear model [1/s], e.g. from
        :func:`tailsitter_opt.analysis.linear.eigenvalues_along_curve`.
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure).
    zero_tol : float
        Eigenvalues of smaller magnitude (positions, heading) are left out [1/s].
    """
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.8))
    re, im, c = [], [], []
    for th, lam in zip(pitches, eigs):
        lam = lam[np.abs(lam) > zero_tol]
        re += list(lam.real)
        im += list(lam.imag)
        c += [th] * lam.size
    sc = ax.scatter(re, im, c=c, cmap="viridis", s=10)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.5, alpha=0.5)
    ax.set_xlabel("real part [1/s]")
    ax.set_ylabel("imaginary part [rad/s]")
    ax.set_title("Eigenvalues across the trim curve")
    ax.figure.colorbar(sc, ax=ax, label="pitch [deg]")
    ax.grid(True, alpha=0.3)
    return ax
