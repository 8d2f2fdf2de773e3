"""The hand-offs between the stages of :func:`~tailsitter_opt.diagnosis.diagnose`.

The pipeline prepares the log and the nominal model, computes the nominal residuals and their
floors and locates the gap; :class:`Evidence` holds those results, read by every later stage
(rank, characterise, verdict, gap after).  Each later stage takes the evidence and its own
inputs and returns a small frozen dataclass (:class:`~tailsitter_opt.diagnosis.rank.Ranking`,
:class:`Ambiguity`, :class:`~tailsitter_opt.diagnosis.verdict.Verdict`, :class:`GapAfter`).
One row of the ranking, a candidate's fit scored on held-out data, is a :class:`RankingEntry`;
its :meth:`~RankingEntry.to_dict` is the row of the JSON report's ``ranking``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Evidence", "RankingEntry", "Ambiguity", "GapAfter"]

#: the fields a :class:`RankingEntry` has only when it was scored against the nominal gap's cells
#: (the evidence carries a :class:`~tailsitter_opt.diagnosis.scoring.Scorer`); first in the JSON row
_SCORED = ("remaining", "newly_significant", "worsened_channels", "channel_excess", "channel_score")


@dataclass(frozen=True)
class Evidence:
    """What the stages after the gap search read.

    Parameters
    ----------
    vehicle : Vehicle
        The nominal vehicle.
    data : LogData
        The prepared log (its held-out split set).
    base : Model
        The nominal model.
    r0 : ndarray (n, channels)
        The nominal residual channels [N, N m].
    floors : Floors
        Noise and resolution floors (:mod:`.floors`).
    gap : GapFinding
        Where the gap is and whether it is significant (:mod:`.gap`).
    settings : DiagnosisSettings
    scorer : Scorer
        Per-channel scoring against the floors (:mod:`.scoring`).
    hold : dict or None
        The input-hold check of the log (:func:`~tailsitter_opt.diagnosis.data.input_hold`).
    """
    vehicle: object
    data: object
    base: object
    r0: np.ndarray
    floors: object
    gap: object
    settings: object
    scorer: object
    hold: dict | None


@dataclass(frozen=True)
class RankingEntry:
    """One row of the ranking: a fit of one candidate effect (or of several jointly) scored on
    the held-out rows of the gap region (:func:`~tailsitter_opt.diagnosis.fit.ranking_entry`).

    Mean squares are of the residual divided by its channel's floor (noise and resolution), so
    1 is the floor; "share" and "excess" are fractions (1 = all of it).

    Parameters
    ----------
    effects : list of str
        The effect names fitted (one, or several for a joint fit of the forward selection).
    plausible : bool
        Every fitted parameter lies in its plausible range.
    implausible_parameters : list of str
        The parameters that do not.
    share : float
        Held-out RMSE share explained in the gap region, ``1 - sqrt(MS_with / MS_without)``.
    excess_explained : float
        Held-out excess over the floor explained, ``1 - (MS_with - 1) / (MS_without - 1)``,
        capped at 1 (0 when there is no excess).
    excess_explained_raw : float
        The same without the cap (above 1: the fit went below the floor estimate).
    gap_region_ms_without, gap_region_ms_with : float
        Held-out mean square in the gap region, nominal model and with the fit [floor units].
    heldout_rmse_without, heldout_rmse_with : float
        Held-out RMS over all rows and channels, nominal and with the fit [floor units].
    train_ms : float
        Mean square on the training rows with the fit [floor units].
    explains : bool
        The gap is significant, ``excess_explained`` reaches the settings' ``explain_threshold``,
        every parameter is plausible and no channel became newly significant.
    assessment : str
        In words: ``explains``, ``explains part``, ``worsens the fit``, ``no improvement``,
        ``no significant gap to explain`` or ``implausible fit (not an explanation)``.
    parameters : list of dict
        Per parameter: ``name``, ``value`` (bias-corrected), ``fitted``, ``noise_bias``, ``sd``,
        ``ci95``, ``bounds``, ``unit``, ``identifiable``, ``at_bound``, ``plausible_range``,
        ``plausible``, ``plausible_reason`` (values in the parameter's ``unit``).
    identifiable : bool
        Every parameter is identifiable (95 % interval under half its bounds' span, full rank).
    channels : dict
        Per channel: held-out mean square ``before`` and ``after`` [floor units].
    solver_status : str
        The least-squares solver's status and message.
    nfev : int
        Residual evaluations of the fit.
    fit_s : float
        Time of the fit [s].
    folds : list of dict or None
        Per leave-one-regime-out fold: ``heldout_regime``, ``parameters``, ``uninformed``,
        ``heldout_change_rms`` [floor units], ``evaluated``; None without folds.
    remaining : list of dict or None
        Significant (channel, regime) cells left on held-out data, largest first: ``channel``,
        ``regime``, ``ratio_to_floor``, ``nominal_ratio_to_floor``.  This and the next four are
        None when the row was not scored against the gap's cells (no scorer).
    newly_significant : list of str or None
        Channels the fit made significant.
    worsened_channels : list of str or None
        Channels whose held-out mean square rose by more than ``min_excess``.
    channel_excess : dict or None
        Per gap channel: held-out ``before``, ``after`` [floor units] and ``excess_explained``.
    channel_score : float or None
        Mean over the gap channels of their ``excess_explained`` (the forward selection's score).
    """
    effects: list
    plausible: bool
    implausible_parameters: list
    share: float
    excess_explained: float
    excess_explained_raw: float
    gap_region_ms_without: float
    gap_region_ms_with: float
    heldout_rmse_without: float
    heldout_rmse_with: float
    train_ms: float
    explains: bool
    assessment: str
    parameters: list
    identifiable: bool
    channels: dict
    solver_status: str
    nfev: int
    fit_s: float
    folds: list | None = None
    remaining: list | None = None
    newly_significant: list | None = None
    worsened_channels: list | None = None
    channel_excess: dict | None = None
    channel_score: float | None = None

    @property
    def heldout_ms(self) -> float:
        """The held-out mean square the ranking sorts on, ``gap_region_ms_with`` [floor units]."""
        return self.gap_region_ms_with

    @property
    def name(self) -> str:
        """The effect names joined by ``+``."""
        return "+".join(self.effects)

    def to_dict(self) -> dict:
        """The row of the JSON report's ``ranking`` (the scored fields only when scored)."""
        out = {k: getattr(self, k) for k in _SCORED} if self.remaining is not None else {}
        out.update(plausible=self.plausible, implausible_parameters=self.implausible_parameters,
                   effects=self.effects, share=self.share, excess_explained=self.excess_explained,
                   excess_explained_raw=self.excess_explained_raw,
                   gap_region_ms_without=self.gap_region_ms_without, gap_region_ms_with=self.gap_region_ms_with,
                   heldout_rmse_without=self.heldout_rmse_without, heldout_rmse_with=self.heldout_rmse_with,
                   train_ms=self.train_ms, heldout_ms=self.heldout_ms, explains=self.explains,
                   assessment=self.assessment, parameters=self.parameters, identifiable=self.identifiable,
                   channels=self.channels, solver_status=self.solver_status, nfev=self.nfev, fit_s=self.fit_s,
                   folds=self.folds)
        return out


@dataclass(frozen=True)
class Ambiguity:
    """Rivals of the selected explanation: ``rivals`` (ranking rows that explain as well),
    ``separations`` (per rival, the conditions that would separate it, or None) and
    ``separation`` (the first rival's, or None)."""
    rivals: tuple = ()
    separations: tuple = ()

    @property
    def separation(self):
        return self.separations[0] if self.separations else None


@dataclass(frozen=True)
class GapAfter:
    """The gap after the best fit: ``report`` (the result's ``gap_after`` dict) and the time of
    the rollouts [s] (None when none were run)."""
    report: dict
    rollout_s: float | None = None
