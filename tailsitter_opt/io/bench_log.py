"""Propulsion bench logs: one motor and propeller on a stand or in a wind tunnel.

Formats
-------
CSV
    A header line, then one row per sample (``#`` comment lines allowed).  Column names may carry
    a unit suffix, after an underscore or in brackets: ``airspeed``, ``airspeed_mps``,
    ``airspeed_m/s``, ``airspeed [m/s]`` and ``airspeed (m/s)`` all name the tunnel speed.  Known
    units (converted to SI): m/s, mps, km/h; rpm, rad/s, radps; V, mV; A, mA; N, g, kgf; N m, Nm,
    N*m, Nmm; s, ms; W; - (duty fraction), % (duty percent).  A bare name is taken in SI (rotor
    speed as ``rpm`` [rev/min] or ``sigma`` [rad/s]).
MATLAB
    ``.mat`` with a struct of equal-length fields (:func:`tailsitter_opt.io.mat.read_mat_struct`),
    e.g. the TU Delft MAVLab wind-tunnel run (``airspeed``, ``rpm``, ``voltage``, ``current``,
    ``t``, ``fs``).

Columns (SI after conversion): ``airspeed`` [m/s] (tunnel speed into the propeller's front),
``sigma`` [rad/s] (from ``rpm``), ``voltage`` [V], ``current`` [A], and where measured
``thrust`` [N], ``torque`` [N m], ``pwm`` [-], ``t`` [s].

Current kind
------------
A bench's current sensor usually sits in the DC supply line, before the ESC: it measures the
*supply* current ``P_electrical / V``, not the motor winding current.  The log declares which
by a column ``supply_current`` or ``motor_current`` (instead of ``current``), a comment line
``# current_kind: supply`` (or ``motor``), or the caller's ``current_kind``; the default for a
bench log is ``supply``.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tailsitter_opt.io.flightlog import read_csv_columns
from tailsitter_opt.io.mat import read_mat_struct

__all__ = ["BenchLog", "read_bench_log", "CURRENT_KINDS", "UNIT_FACTORS"]

#: what a bench log's current is: the DC supply current into the ESC, or the motor winding current
CURRENT_KINDS = ("supply", "motor")

#: unit suffix -> (quantity, factor to SI)
UNIT_FACTORS = {
    "m/s": ("speed", 1.0), "mps": ("speed", 1.0), "km/h": ("speed", 1 / 3.6), "kmh": ("speed", 1 / 3.6),
    "rpm": ("rpm", 1.0), "rad/s": ("rate", 1.0), "radps": ("rate", 1.0),
    "v": ("voltage", 1.0), "mv": ("voltage", 1e-3),
    "a": ("current", 1.0), "ma": ("current", 1e-3),
    "n": ("force", 1.0), "g": ("force", 9.80665e-3), "kgf": ("force", 9.80665),
    "nm": ("torque", 1.0), "n m": ("torque", 1.0), "n*m": ("torque", 1.0), "nmm": ("torque", 1e-3),
    "s": ("time", 1.0), "ms": ("time", 1e-3), "w": ("power", 1.0),
    "-": ("fraction", 1.0), "%": ("fraction", 0.01),
}

#: base name -> the quantity its unit must measure
_QUANTITY = {"airspeed": "speed", "rpm": "rpm", "sigma": "rate", "voltage": "voltage", "current": "current",
             "supply_current": "current", "motor_current": "current", "thrust": "force", "torque": "torque",
             "t": "time", "time": "time", "pwm": "fraction", "duty": "fraction", "power": "power"}
_ALIASES = {"time": "t", "duty": "pwm", "rotor_speed": "sigma", "omega": "sigma", "tunnel_speed": "airspeed"}


@dataclass
class BenchLog:
    """A propulsion bench log: one motor and propeller (SI units).

    ``current_kind`` says what ``current`` is: ``"supply"`` (DC supply current into the ESC) or
    ``"motor"`` (winding current)."""
    airspeed: np.ndarray     # [m/s]
    sigma: np.ndarray        # [rad/s]
    voltage: np.ndarray      # [V]
    current: np.ndarray      # [A]
    thrust: np.ndarray | None = None   # [N]
    torque: np.ndarray | None = None   # [N m]
    pwm: np.ndarray | None = None
    t: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    current_kind: str = "supply"

    def __len__(self):
        return self.sigma.size

    def subset(self, idx) -> BenchLog:
        """The rows ``idx`` (index array or mask) as a new log."""
        def take(v):
            return None if v is None else np.asarray(v)[idx]
        return BenchLog(take(self.airspeed), take(self.sigma), take(self.voltage), take(self.current),
                        take(self.thrust), take(self.torque), take(self.pwm), take(self.t), dict(self.meta),
                        self.current_kind)


_SUFFIX = re.compile(r"^(?P<base>.+?)\s*[\[(](?P<unit>[^\])]+)[\])]\s*$")


def _split_name(name: str):
    """(base name, unit or None) of a column name with an optional unit suffix."""
    n = name.strip()
    m = _SUFFIX.match(n)
    if m:
        return m.group("base").strip().lower(), m.group("unit").strip()
    low = n.lower()
    if low in _QUANTITY or low in _ALIASES:
        return low, None
    for unit in sorted(UNIT_FACTORS, key=len, reverse=True):
        for sep in ("_", " "):
            if low.endswith(sep + unit):
                base = low[: -len(unit) - 1]
                if base in _QUANTITY or base in _ALIASES:
                    return base, unit
    return low, None


def _normalise_columns(cols: dict, src: str) -> dict:
    """Column names without unit suffixes, values in SI (see the module docstring)."""
    out = {}
    for name, v in cols.items():
        base, unit = _split_name(name)
        base = _ALIASES.get(base, base)
        if unit is not None:
            key = unit.lower()
            if key not in UNIT_FACTORS:
                raise ValueError(f"{src}: column '{name}': unknown unit '{unit}'; known: {sorted(UNIT_FACTORS)}")
            qty, fac = UNIT_FACTORS[key]
            want = _QUANTITY.get(base)
            if want is not None and want != qty and not (base == "sigma" and qty == "rpm"):
                raise ValueError(f"{src}: column '{name}': unit '{unit}' is not a unit of {want}")
            if base == "sigma" and qty == "rpm":
                base, fac = "rpm", 1.0
            v = np.asarray(v, float) * fac
        if base in out:
            raise ValueError(f"{src}: columns '{name}' and another both give '{base}'")
        out[base] = np.asarray(v, float)
    return out


def _current_kind(cols, declared, src):
    kinds = [k for k in ("supply", "motor") if f"{k}_current" in cols]
    if len(kinds) > 1 or (kinds and "current" in cols):
        raise ValueError(f"{src}: give one current column (current, supply_current or motor_current)")
    if kinds:
        if declared is not None and declared != kinds[0]:
            raise ValueError(f"{src}: column '{kinds[0]}_current' but current_kind={declared!r}")
        cols["current"] = cols.pop(f"{kinds[0]}_current")
        return kinds[0]
    kind = declared or "supply"
    if kind not in CURRENT_KINDS:
        raise ValueError(f"current_kind must be one of {CURRENT_KINDS}, got {kind!r}")
    return kind


def _comment_kind(path: Path):
    with path.open() as fh:
        for ln in fh:
            m = re.match(r"\s*#\s*current_kind\s*[:=]\s*(\w+)", ln)
            if m:
                return m.group(1).lower()
    return None


def _read_source(path_or_columns, current_kind):
    """(columns, source name, declared current kind, meta) from a dict, a CSV or a .mat file."""
    if isinstance(path_or_columns, dict):
        return {k: np.asarray(v, float) for k, v in path_or_columns.items()}, "bench log", current_kind, {}
    path = Path(path_or_columns)
    if path.suffix.lower() == ".mat":
        cols, scalars = read_mat_struct(path)
        return cols, str(path), current_kind, {"scalars": scalars}
    cols = read_csv_columns(path, "bench log")
    declared = current_kind or _comment_kind(path)
    return cols, str(path), declared, {}


def _check_columns(cols, src):
    if "sigma" not in cols and "rpm" in cols:
        if np.nanmax(np.abs(cols["rpm"])) < 300:
            raise ValueError(f"{src}: column 'rpm' peaks at {np.nanmax(np.abs(cols['rpm'])):.0f}: is it rev/s or "
                             f"rad/s? give rev/min as 'rpm' or rad/s as 'sigma'")
        cols["sigma"] = cols["rpm"] * 2 * math.pi / 60
    missing = [c for c in ("airspeed", "sigma", "voltage", "current") if c not in cols]
    if missing:
        odd = [k for k in cols if k not in _QUANTITY and k not in ("sigma",)]
        hint = f"; not understood: {odd}" if odd else ""
        raise ValueError(f"{src}: missing required column(s) {missing} (rotor speed as 'rpm' or 'sigma'; "
                         f"unit suffixes such as 'airspeed_mps' or 'current [A]' are accepted){hint}")
    n = cols["sigma"].size
    for k, v in cols.items():
        if v.size != n:
            raise ValueError(f"{src}: column '{k}' has {v.size} rows, 'sigma' has {n}")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"{src}: column '{k}' has NaN/inf at row {bad[0]}")
    neg = np.flatnonzero(cols["airspeed"] < 0)
    if neg.size:
        raise ValueError(f"{src}: column 'airspeed' is negative ({cols['airspeed'][neg[0]]:.4g} m/s) at row "
                         f"{neg[0]}: the tunnel speed into the propeller's front is >= 0 (set a sensor's "
                         f"offset at standstill to 0)")
    if "pwm" in cols and (cols["pwm"].min() < 0 or cols["pwm"].max() > 1):
        raise ValueError(f"{src}: column 'pwm' outside [0, 1]: duties are fractions")


def read_bench_log(path_or_columns, current_kind: str | None = None) -> BenchLog:
    """Read and validate a bench log.

    Parameters
    ----------
    path_or_columns : str, Path or dict
        A CSV file, a ``.mat`` file, or a dict of columns (see the module docstring).
    current_kind : {"supply", "motor"}, optional
        What the current column measures, when the log does not say (default ``"supply"``).

    Returns
    -------
    BenchLog

    Raises
    ------
    ValueError
        Naming the file and the column: a missing column, an unknown unit, unequal lengths,
        NaN/inf, a negative tunnel speed (with its row), a duty outside [0, 1].
    """
    raw, src, declared, meta = _read_source(path_or_columns, current_kind)
    cols = _normalise_columns(raw, src)
    kind = _current_kind(cols, declared, src)
    _check_columns(cols, src)
    if "thrust" not in cols and "torque" not in cols and "pwm" not in cols:
        warnings.warn(f"{src}: neither thrust, torque nor pwm measured: only the current can be checked",
                      stacklevel=2)
    return BenchLog(cols["airspeed"], cols["sigma"], cols["voltage"], cols["current"], cols.get("thrust"),
                    cols.get("torque"), cols.get("pwm"), cols.get("t"), {"source": src, **meta}, kind)
