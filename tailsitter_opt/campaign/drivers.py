"""Which drawn quantity drives a campaign's altitude error and its failures.

A Monte Carlo campaign draws, per run, a CG offset, a mass and thrust scale, a motor lag, a
battery resistance and a mean wind (:mod:`tailsitter_opt.campaign.perturbations`).
:func:`perturbation_drivers` ranks them by how strongly each one orders the runs' largest altitude
error: per drawn quantity ``q`` (its deviation ``d = q - q_0`` from the nominal value ``q_0``: 1 for
a scale, 0 otherwise),

* ``rho_signed``: Spearman's rank correlation of ``d`` with ``altitude_error_max_m`` (sign:
  which side of nominal hurts, e.g. a negative value for ``cg_dx`` means a CG towards the tail);
* ``rho_abs``: the same for ``|d|`` (a quantity that hurts on both sides);
* ``mean_exceeding`` / ``mean_within``: the mean of ``d`` over the runs whose error exceeds
  ``threshold_m`` and over the others (None when there is no such run);
* ``auc_failure``: the probability that a failed run has a larger ``|d|`` than a successful one
  (0.5: no information; None without both kinds of run).

With a few hundred runs a rank correlation below about 0.15 in magnitude is within sampling noise
(its standard error is about ``1 / sqrt(runs - 1)``, 0.07 at 200 runs): the result states that
error with each ranking.  Correlation is not cause: two quantities drawn independently (as these
are) cannot stand in for each other, but a driver that acts only together with another (a CG
offset on two axes at once) shows up weakly in each.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tailsitter_opt._backend import to_jsonable
from tailsitter_opt.plots.campaign import plot_drivers

__all__ = ["perturbation_drivers", "DriversResult"]

#: drawn columns that are scales (nominal 1); every other drawn column has nominal 0
_SCALE_PREFIXES = ("mass_scale", "thrust_scale_")
_DRAWN_PREFIXES = ("cg_d", "mass_scale", "thrust_scale_", "motor_lag_s", "battery_resistance_ohm", "wind_speed_mps")


def _ranks(a: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties sharing their mean rank."""
    from scipy.stats import rankdata
    return rankdata(a)


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    ra, rb = _ranks(a), _ranks(b)
    sa, sb = ra.std(), rb.std()
    if sa == 0 or sb == 0:
        return None
    return float(np.mean((ra - ra.mean()) * (rb - rb.mean())) / (sa * sb))


@dataclass(frozen=True)
class DriversResult:
    """Drawn quantities ranked by how strongly they order the altitude error (module docstring).

    Parameters
    ----------
    rows : list of dict
        Per drawn quantity, ranked by ``max(|rho_signed|, |rho_abs|)``: ``quantity``, ``nominal``,
        ``rho_signed``, ``rho_abs``, ``mean_exceeding``, ``mean_within``, ``auc_failure``.
    runs : int
        Runs of the campaign.
    threshold_m : float
        Altitude-error threshold [m] of the exceeding/within split.
    exceeding : int
        Runs whose largest altitude error exceeds ``threshold_m``.
    failed : int
        Failed runs.
    settings : dict
        The campaign's settings.
    """
    rows: list
    runs: int
    threshold_m: float
    exceeding: int
    failed: int
    settings: dict

    @property
    def rank_noise(self) -> float:
        """Standard error of a rank correlation under no association, ``1 / sqrt(runs - 1)``."""
        return 1.0 / math.sqrt(max(self.runs - 1, 1))

    def to_dict(self) -> dict:
        """JSON-safe dict of every field, with :attr:`rank_noise`."""
        return to_jsonable({"rows": self.rows, "runs": self.runs, "threshold_m": self.threshold_m,
                            "exceeding": self.exceeding, "failed": self.failed, "rank_noise": self.rank_noise,
                            "settings": self.settings})

    def summary(self, top: int = 5) -> str:
        """The ``top`` drivers, one line each."""
        s = self.settings
        lines = [f"drivers of the altitude error: {s.get('scenario')} ({s.get('controller')} controller), "
                 f"{self.runs} runs, {self.exceeding} above {self.threshold_m:g} m, {self.failed} failed; "
                 f"rank correlations within +-{2 * self.rank_noise:.2f} are noise (2 sigma)"]
        for r in self.rows[:top]:
            auc = "-" if r["auc_failure"] is None else f"{r['auc_failure']:.2f}"
            fmt = lambda v: "-" if v is None else f"{v:+.2f}"
            mean = lambda v: "-" if v is None else f"{v:+.4g}"
            lines.append(f"  {r['quantity']:24s} rho {fmt(r['rho_signed'])} (|dev| {fmt(r['rho_abs'])}), mean dev "
                         f"{mean(r['mean_exceeding'])} above vs {mean(r['mean_within'])} within, failure AUC {auc}")
        return "\n".join(lines)

    def plot(self, ax=None):
        """Rank correlations per quantity (:func:`tailsitter_opt.plots.campaign.plot_drivers`)."""
        return plot_drivers(self, ax=ax)


def perturbation_drivers(result, threshold_m: float = 1.0) -> DriversResult:
    """Rank the drawn quantities of a campaign by how they order its altitude error.

    Parameters
    ----------
    result : MonteCarloResult
        A finished campaign (:func:`~tailsitter_opt.campaign.montecarlo.montecarlo`).
    threshold_m : float
        Altitude error [m] splitting the runs into exceeding and within (default 1 m, the
        campaigns' p95 target).

    Returns
    -------
    DriversResult

    Raises
    ------
    ValueError
        Fewer than 3 runs, a non-positive threshold, or a table without drawn columns.
    """
    if not (math.isfinite(threshold_m) and threshold_m > 0):
        raise ValueError(f"threshold_m must be positive, got {threshold_m}")
    rows = result.rows
    if len(rows) < 3:
        raise ValueError(f"perturbation_drivers needs at least 3 runs, got {len(rows)}")
    names = [c for c in result.columns if c.startswith(_DRAWN_PREFIXES)]
    if not names:
        raise ValueError(f"the campaign table has no drawn columns (columns: {result.columns})")
    err = result.column("altitude_error_max_m").astype(float)
    ok = result.column("success").astype(bool)
    above = err > threshold_m
    out = []
    for q in names:
        nominal = 1.0 if q.startswith(_SCALE_PREFIXES) else 0.0
        d = result.column(q).astype(float) - nominal
        a = np.abs(d)
        auc = None
        if ok.any() and (~ok).any():
            af, asu = a[~ok], a[ok]
            auc = float(((af[:, None] > asu[None, :]).sum() + 0.5 * (af[:, None] == asu[None, :]).sum())
                        / (af.size * asu.size))
        out.append({"quantity": q, "nominal": nominal, "rho_signed": _spearman(d, err), "rho_abs": _spearman(a, err),
                    "mean_exceeding": float(d[above].mean()) if above.any() else None,
                    "mean_within": float(d[~above].mean()) if (~above).any() else None,
                    "auc_failure": auc})
    strength = lambda r: max(abs(r["rho_signed"] or 0.0), abs(r["rho_abs"] or 0.0))
    out.sort(key=strength, reverse=True)
    return DriversResult(rows=out, runs=len(rows), threshold_m=float(threshold_m), exceeding=int(above.sum()),
                         failed=int((~ok).sum()), settings=dict(result.settings))
