"""Campaigns: Monte Carlo robustness campaigns and design sweeps, in process or on Dask.

This layer sits above ``transition`` (the ``transition`` scenario flies an optimised trajectory)
and below ``cli``.  :func:`montecarlo` (:mod:`.montecarlo`), :func:`sweep` (:mod:`.sweep`), the
per-run perturbations (:mod:`.perturbations`) and the campaign scenarios (:mod:`.scenarios`).
"""
from tailsitter_opt.campaign.montecarlo import MonteCarloResult, montecarlo
from tailsitter_opt.campaign.perturbations import Perturbations, parse_perturb

__all__ = ["montecarlo", "MonteCarloResult", "Perturbations", "parse_perturb"]
