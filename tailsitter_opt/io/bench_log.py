"""Propulsion bench logs: one motor and propeller in a wind tunnel.

    A CSV with a header line; columns (SI, one row per sample): ``airspeed`` [m/s] (tunnel speed
    into the propeller's front), ``rpm`` [rev/min] (or ``sigma`` [rad/s]), ``voltage`` [V],
    ``current`` [A], and where measured ``thrust`` [N], ``torque`` [N m], ``pwm`` [-], ``t`` [s].
    :func:`read_bench_log` validates them (naming the column); :func:`diagnose_bench` compares
    them with the vehicle's propeller and motor model alone and ranks bench candidates (thrust
    and torque scale, a tunnel-speed (blockage) factor, motor resistance and back-EMF errors,
    bearing friction) by the held-out share of the gap they explain, with confidence intervals.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["BenchLog", "read_bench_log"]


@dataclass
class BenchLog:
    """A propulsion bench log: one motor and propeller in a wind tunnel (SI units)."""
    airspeed: np.ndarray     # [m/s]
    sigma: np.ndarray        # [rad/s]
    voltage: np.ndarray      # [V]
    current: np.ndarray      # [A]
    thrust: np.ndarray | None = None   # [N]
    torque: np.ndarray | None = None   # [N m]
    pwm: np.ndarray | None = None
    t: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self):
        return self.sigma.size


def read_bench_log(path_or_columns) -> BenchLog:
    """Read and validate a bench log CSV (or a dict of columns); see the module docstring."""
    if isinstance(path_or_columns, dict):
        cols, src = {k: np.asarray(v, float) for k, v in path_or_columns.items()}, "bench log"
    else:
        from tailsitter_opt.io.flightlog import read_csv_columns
        path = Path(path_or_columns)
        cols, src = read_csv_columns(path, "bench log"), str(path)
    if "sigma" not in cols and "rpm" in cols:
        if np.nanmax(np.abs(cols["rpm"])) < 300:
            raise ValueError(f"{src}: column 'rpm' peaks at {np.nanmax(np.abs(cols['rpm'])):.0f}: is it rev/s or "
                             f"rad/s? give rev/min as 'rpm' or rad/s as 'sigma'")
        cols["sigma"] = cols["rpm"] * 2 * math.pi / 60
    missing = [c for c in ("airspeed", "sigma", "voltage", "current") if c not in cols]
    if missing:
        raise ValueError(f"{src}: missing required column(s) {missing} (rotor speed as 'rpm' or 'sigma')")
    n = cols["sigma"].size
    for k, v in cols.items():
        if v.size != n:
            raise ValueError(f"{src}: column '{k}' has {v.size} rows, 'sigma' has {n}")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"{src}: column '{k}' has NaN/inf at row {bad[0]}")
    if "pwm" in cols and (cols["pwm"].min() < 0 or cols["pwm"].max() > 1):
        raise ValueError(f"{src}: column 'pwm' outside [0, 1]: duties are fractions")
    if "thrust" not in cols and "torque" not in cols and "pwm" not in cols:
        warnings.warn(f"{src}: neither thrust, torque nor pwm measured: only the current can be checked")
    return BenchLog(cols["airspeed"], cols["sigma"], cols["voltage"], cols["current"], cols.get("thrust"),
                    cols.get("torque"), cols.get("pwm"), cols.get("t"), {"source": src})
