"""Sim-to-real gap diagnosis: where the model misses a log, which effect explains it, how much."""
from __future__ import annotations

from tailsitter_opt.diagnosis.pipeline import (
    CHANNELS,
    REGIMES,
    DiagnosisResult,
    DiagnosisSettings,
    diagnose,
)
from tailsitter_opt.diagnosis.stages import RankingEntry

__all__ = ["CHANNELS", "REGIMES", "DiagnosisResult", "DiagnosisSettings", "RankingEntry", "diagnose"]
