"""Plots of trim curves and of the modes across the transition corridor."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_trim_curve", "plot_eigenvalues_vs_pitch", "eigenvalues_along_curve"]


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


def eigenvalues_along_curve(vehicle, curve, **lin_kw):
    """(pitch [deg], eigenvalues [1/s]) of the linear models along a trim curve (feasible points)."""
    from .linear import linearize
    pitches, eigs = [], []
    for tp, sys_ in zip(curve, linearize(vehicle, curve, **lin_kw)):
        if sys_ is None:
            continue
        pitches.append(tp.pitch_deg)
        eigs.append(np.linalg.eigvals(np.asarray(sys_.A)))
    return np.array(pitches), eigs


def plot_eigenvalues_vs_pitch(vehicle, curve, ax=None, zero_tol: float = 1e-8, **lin_kw):
    """Root locus across the corridor: the eigenvalues of the linear model at each trim, in the
    complex plane [1/s], coloured by pitch [deg].  Zero eigenvalues (positions, heading) are
    left out.  ``lin_kw`` go to :func:`~tailsitter_opt.linearize` (e.g. ``motor_states=False``)."""
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.8))
    pitches, eigs = eigenvalues_along_curve(vehicle, curve, **lin_kw)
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
