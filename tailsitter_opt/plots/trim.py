"""Plots of trim curves and of the modes across the transition corridor."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_trim_curve", "plot_eigenvalues_vs_pitch", "plot_trim_point", "plot_modes"]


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


def plot_trim_point(tp, ax=None):
    """Per-rotor thrust [N] (bars) and duty [-] (markers, right axis) of one trim point.

    Parameters
    ----------
    tp : TrimPoint
        The point to draw (an infeasible one gives an empty chart with its reason as title).
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure).

    Returns
    -------
    matplotlib Axes
        The thrust axis (the duty axis is ``ax.twin_pwm``).
    """
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(5.0, 3.5))
    T = np.asarray(tp.thrust_N, float)
    k = np.arange(1, T.size + 1)
    ax.bar(k, np.nan_to_num(T), color="tab:red", alpha=0.7, label="thrust")
    ax.set_xticks(k)
    ax.set_xlabel("rotor")
    ax.set_ylabel("thrust [N]")
    ax2 = ax.twinx()
    ax2.plot(k, tp.pwm, "ko", label="PWM duty")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("PWM duty [-]")
    if tp.feasible:
        ax.set_title(f"trim at pitch {tp.pitch_deg:g} deg, {tp.airspeed_mps:.2f} m/s")
    else:
        ax.set_title(f"infeasible: {tp.reason}"[:80], fontsize=8)
    ax.twin_pwm = ax2
    return ax


def plot_modes(ma, ax=None, zero_tol: float = 1e-8):
    """Eigenvalues of one linear model in the complex plane [1/s], labelled by mode.

    Parameters
    ----------
    ma : ModalAnalysis
        From :func:`tailsitter_opt.modal_analysis`.
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure).
    zero_tol : float
        Eigenvalues of smaller magnitude are drawn as open circles at the origin [1/s].

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.8))
    lam = np.asarray(ma.eigenvalues)
    zero = np.abs(lam) < zero_tol
    ax.plot(lam.real[~zero], lam.imag[~zero], "bx")
    if zero.any():
        ax.plot(np.zeros(zero.sum()), np.zeros(zero.sum()), "o", mfc="none", mec="k",
                label=f"{int(zero.sum())} zero modes")
        ax.legend(loc="best")
    for l, nm in zip(lam[~zero], np.asarray(ma.names, dtype=object)[~zero]):
        if l.imag >= 0:
            ax.annotate(nm, (l.real, l.imag), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.5, alpha=0.5)
    ax.set_xlabel("real part [1/s]")
    ax.set_ylabel("imaginary part [rad/s]")
    ax.set_title(ma.stability)
    ax.grid(True, alpha=0.3)
    return ax
