"""Figures of diagnosis results (sim-to-real gap, bench diagnosis, the self-test); they draw
what the results hold and compute nothing."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_diagnosis", "plot_bench", "plot_validation"]


def _axes(ax, figsize=(8, 3.2)):
    if ax is None:
        import matplotlib.pyplot as plt
        _, ax = plt.subplots(figsize=figsize)
    return ax


def plot_diagnosis(result, ax=None):
    """Mean square of each residual channel over its floor (1 = floor), before and after the best fit.

    Parameters
    ----------
    result : DiagnosisResult
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax)
    ch = result.gap["channels"]
    names = list(ch)
    before = [ch[c]["ms_ratio"] for c in names]
    x = np.arange(len(names))
    ax.bar(x - 0.2, before, 0.4, label="nominal model")
    ranking = result.ranking
    if ranking and ranking[0].channels:
        after = [ranking[0].channels[c]["after"] for c in names]
        ax.bar(x + 0.2, after, 0.4, label=f"with {ranking[0].name} (held out)")
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set_xticks(x, names)
    ax.set_yscale("log")
    ax.set_ylabel("MS / floor MS")
    ax.set_title(result.verdict[:90], fontsize=8)
    ax.legend(fontsize=7)
    return ax


def plot_bench(result, ax=None):
    """Held-out share of the bench gap each bench candidate explains.

    Parameters
    ----------
    result : BenchDiagnosis
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax)
    rk = result.ranking
    names = ["+".join(e.effects) for e in rk][::-1]
    ax.barh(names, [e.share if e.share is not None else np.nan for e in rk][::-1])
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("held-out share of the bench gap (1 - RMSE ratio)")
    ax.set_title(result.verdict[:90], fontsize=8)
    return ax


def plot_validation(result, ax=None):
    """Held-out gap shrink of each self-test case, coloured by whether the hidden effect was found.

    Parameters
    ----------
    result : ValidationResult
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax)
    cases = result.cases
    names = [c["truth_effect"] for c in cases]
    shrink = [c.get("heldout_gap_shrink", np.nan) for c in cases]
    colours = ["#3a923a" if c.get("top1") else "#c0392b" for c in cases]
    ax.barh(names, shrink, color=colours)
    ax.set_xlabel("held-out gap shrink (green: found first and explaining)")
    ax.set_title(f"withheld-effect check: top-1 accuracy {result.top1_accuracy:.2f}", fontsize=8)
    return ax
