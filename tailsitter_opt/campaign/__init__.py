"""Campaigns over many runs: Monte Carlo robustness and design sweeps (on Dask)."""
