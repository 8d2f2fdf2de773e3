"""Plots of flight logs and of what a log import found; they draw what the objects hold."""
from __future__ import annotations

__all__ = ["plot_flightlog", "plot_import_report"]


def plot_flightlog(log, ax=None, columns=None):
    """Draw a flight log's columns against time.

    Parameters
    ----------
    log : FlightLog
    ax : matplotlib Axes, optional
        Draw ``columns`` (default: the PWM duties ``pwm_1 .. pwm_n``) on it.  Without it a new
        figure shows position, quaternion, body rates, rotor speeds (if measured) and duties.
    columns : list of str, optional
        The columns to draw on ``ax``.

    Returns
    -------
    matplotlib Axes (``ax`` given) or Figure
    """
    import matplotlib.pyplot as plt
    n = log.n_rotors
    if ax is not None:
        names = columns or [f"pwm_{i}" for i in range(1, n + 1)]
        for c in names:
            ax.plot(log.t, log[c], label=c)
        ax.set_xlabel("t [s]")
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
        return ax
    groups = [(["p_n", "p_e", "p_d"], "position [m]"), (["q_w", "q_x", "q_y", "q_z"], "quaternion [-]"),
              (["omega_x", "omega_y", "omega_z"], "body rates [rad/s]")]
    if log.rotor_speed_measured:
        groups.append(([f"sigma_{i}" for i in range(1, n + 1)], "rotor speed [rad/s]"))
    groups.append(([f"pwm_{i}" for i in range(1, n + 1)], "PWM duty [-]"))
    fig, axs = plt.subplots(len(groups), 1, figsize=(7, 2.2 * len(groups)), sharex=True)
    for a, (names, label) in zip(axs, groups):
        plot_flightlog(log, ax=a, columns=names)
        a.set_ylabel(label)
        a.set_xlabel("")
    axs[-1].set_xlabel("t [s]")
    fig.suptitle((log.meta or {}).get("source") or log.path or "flight log", fontsize=9)
    fig.tight_layout()
    return fig


def plot_import_report(report, ax=None):
    """Bar chart of each imported signal's sample rate [Hz], estimated signals hatched.

    Parameters
    ----------
    report : ImportReport
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib.pyplot as plt
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 0.35 * max(4, len(report.signals)) + 1))
    names = [s.signal for s in report.signals]
    rates = [s.rate_hz or 0.0 for s in report.signals]
    bars = ax.barh(names, rates)
    for b, s in zip(bars, report.signals):
        if s.status != "measured":
            b.set_hatch("//")
            b.set_alpha(0.5)
    ax.set_xlabel("sample rate [Hz] (hatched: estimated or unavailable)")
    ax.invert_yaxis()
    ax.grid(True, axis="x", alpha=0.3)
    return ax
