"""The hand-offs between the stages of :func:`~tailsitter_opt.diagnosis.diagnose`.

The pipeline prepares the log and the nominal model, computes the nominal residuals and their
floors and locates the gap; :class:`Evidence` holds those results, read by every later stage
(rank, characterise, verdict, gap after).  Each later stage takes the evidence and its own
inputs and returns a small frozen dataclass (:class:`~tailsitter_opt.diagnosis.rank.Ranking`,
:class:`Ambiguity`, :class:`~tailsitter_opt.diagnosis.verdict.Verdict`, :class:`GapAfter`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Evidence", "Ambiguity", "GapAfter"]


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
