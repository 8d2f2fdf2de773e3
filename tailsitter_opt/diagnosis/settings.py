"""Tuning of the sim-to-real diagnosis (see :mod:`tailsitter_opt.diagnosis.pipeline` for the method)."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DiagnosisSettings"]


@dataclass
class DiagnosisSettings:
    """Tuning of :func:`~tailsitter_opt.diagnosis.diagnose` (the pipeline module docstring explains each)."""
    window_s: float = 0.15              # [s] Hann modulating window
    segment_s: float = 3.0              # [s] block length of the train / held-out split
    heldout_every: int = 3              # every n-th block is held out
    horizons_s: tuple = (0.1, 0.5, 1.0)  # [s] rollout horizons
    rollout_stride_s: float = 0.25      # [s] between rollout start points
    z_threshold: float = 4.0            # one-sided standard errors for a significant gap
    min_excess: float = 0.15            # least gap mean square / noise mean square
    explain_threshold: float = 0.5      # least noise-corrected share for "explains"
    n_pair_candidates: int = 3          # best singles tried in pairs when none explains
    pairs: bool = True
    n_noise_draws: int = 3
    hover_pitch_deg: float = 70.0       # pitch above: hover (unless fast)
    cruise_pitch_deg: float = 35.0      # pitch below: cruise
    near_ground_m: float = 2.0          # [m] CG height (above p_d = 0) counted as near the ground
    max_nfev: int = 30
    seed: int = 0

    def replace(self, **kw) -> DiagnosisSettings:
        """A copy with the fields ``kw`` changed (unknown names raise TypeError naming them)."""
        bad = [k for k in kw if not hasattr(self, k)]
        if bad:
            raise TypeError(f"diagnose() got unknown setting(s) {bad}")
        return DiagnosisSettings(**{**self.__dict__, **kw})
