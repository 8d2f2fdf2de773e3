"""Airborne data only: which rows of a flight log are landed, disarmed or in ground contact.

A log that sits on the ground (disarmed, the rotors at idle, the ground carrying the weight) is
no flight: the model's free-flight equations see the ground's reaction as a force equal to the
weight.  :func:`airborne_rows` marks the rows to leave out, by the first rule that applies:

1. **Flags** (a PX4 ULog import writes them, :mod:`tailsitter_opt.io.ulog`; a CSV may carry
   them too): ``landed`` (``vehicle_land_detected.landed`` or ``maybe_landed``),
   ``ground_contact`` (``vehicle_land_detected.ground_contact``) and ``armed``
   (``actuator_armed.armed``, else ``vehicle_status.arming_state == 2``).  Each is the fraction
   of the row's interval the flag held (0..1).  A row is on the ground when ``landed > 0``,
   ``ground_contact > 0`` or ``armed < 1``: any part of its interval counts.
2. **Thrust rule** (a log without any of those columns, e.g. the project's own CSV): a row is
   ground-like when the rotors cannot be carrying the vehicle, i.e. every duty ``pwm_i`` is at
   or below :data:`IDLE_DUTY`, or the rotors' static thrust (measured rotor speeds through the
   vehicle's propeller model) is under :data:`THRUST_FRACTION` of the weight; **and** the
   ground speed ``|v|`` is at most :data:`SPEED_TOL`.  A run of ground-like rows is left out
   when it lasts at least :data:`MIN_S` and its height ``p_d`` changes by at most
   :data:`HEIGHT_TOL` over it (a vehicle in the air with so little thrust falls: its speed
   passes :data:`SPEED_TOL` within a few tenths of a second).

Around every left-out stretch :data:`MARGIN_S` more is left out on each side (take-off and
touch-down: the land detector and the thrust rule both lag the ground's last contact).  The
result (:class:`AirborneSplit`) lists the airborne segments used and the left-out ones with
their reason and duration; a log with no airborne row is refused (``ValueError``, one line).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tailsitter_opt._backend import to_jsonable

__all__ = ["airborne_rows", "AirborneSplit", "FLAG_COLUMNS", "IDLE_DUTY", "THRUST_FRACTION", "SPEED_TOL",
           "HEIGHT_TOL", "MIN_S", "MARGIN_S"]

#: the flag columns of rule 1 (fraction of each row's interval the flag held)
FLAG_COLUMNS = ("landed", "ground_contact", "armed")
#: thrust rule: a duty at or below this is idle (PX4's disarmed 900 us maps to 0)
IDLE_DUTY = 0.05
#: thrust rule: static rotor thrust under this fraction of the weight carries no flight
THRUST_FRACTION = 0.3
#: thrust rule: largest ground speed [m/s] of a vehicle on the ground
SPEED_TOL = 0.3
#: thrust rule: largest height change [m] over a left-out run
HEIGHT_TOL = 0.2
#: thrust rule: shortest run [s] left out
MIN_S = 0.5
#: left out on each side of a ground stretch [s]
MARGIN_S = 0.5


@dataclass(frozen=True)
class AirborneSplit:
    """Which rows of a log are airborne.

    Attributes
    ----------
    keep : ndarray of bool (N,)
        The airborne rows (used by the diagnosis).
    rule : str
        ``"flags"`` (rule 1: land detector and arming state) or ``"thrust"`` (rule 2).
    used : tuple of dict
        Airborne segments: ``t0``, ``t1`` [s], ``duration_s``.
    left_out : tuple of dict
        Left-out segments: ``t0``, ``t1`` [s], ``duration_s``, ``reason``.
    total_s, used_s, left_out_s : float
        Durations [s] (rows times the median sample interval).
    """
    keep: np.ndarray
    rule: str
    used: tuple
    left_out: tuple
    total_s: float
    used_s: float
    left_out_s: float

    def to_dict(self) -> dict:
        """JSON-safe: the rule, the durations and both segment lists (not the row mask)."""
        return to_jsonable({"rule": self.rule, "total_s": self.total_s, "used_s": self.used_s,
                            "left_out_s": self.left_out_s, "used": list(self.used), "left_out": list(self.left_out)})

    def summary(self) -> str:
        """One line: how much was left out, and why."""
        if not self.left_out:
            return f"all {self.total_s:.3g} s airborne ({self._rule_text()})"
        segs = "; ".join(f"{s['t0']:.3g}..{s['t1']:.3g} s {s['reason']}" for s in self.left_out[:6])
        more = f"; and {len(self.left_out) - 6} more" if len(self.left_out) > 6 else ""
        return (f"{self.left_out_s:.3g} s of {self.total_s:.3g} s left out as not airborne "
                f"({self._rule_text()}): {segs}{more}")

    def _rule_text(self) -> str:
        return "land detector and arming state" if self.rule == "flags" else \
            f"thrust rule: duties <= {IDLE_DUTY:g} or thrust < {THRUST_FRACTION:g} weight, |v| <= {SPEED_TOL:g} m/s"


def _runs(mask):
    """(start, stop) index pairs of the runs of True in ``mask``."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _flags(log):
    """Rule 1: per row, the reason it is on the ground ('' airborne), or None without flag columns."""
    have = [c for c in FLAG_COLUMNS if c in log]
    if not have:
        return None
    N = len(log)
    why = np.full(N, "", dtype=object)
    for c in have:
        v = np.asarray(log[c], float)
        bad = v < 1.0 - 1e-9 if c == "armed" else v > 1e-9
        text = {"landed": "landed", "ground_contact": "ground contact", "armed": "disarmed"}[c]
        why[bad] = [text if not w else f"{w}, {text}" for w in why[bad]]
    return why


def _thrust_rule(log, weight, thrust):
    """Rule 2: per row, the reason it is on the ground ('' airborne)."""
    t = log.t
    U = log.inputs()
    idle = np.all(U <= IDLE_DUTY, axis=1)
    low = np.zeros(len(log), bool)
    if thrust is not None and weight and log.rotor_speed_measured:
        sig = log.stack([f"sigma_{i}" for i in range(1, log.n_rotors + 1)])
        low = np.asarray(thrust(sig), float).sum(axis=1) < THRUST_FRACTION * weight
    v = np.linalg.norm(log.stack(["v_n", "v_e", "v_d"]), axis=1)
    cand = (idle | low) & (v <= SPEED_TOL)
    why = np.full(len(log), "", dtype=object)
    dt = log.dt
    h = np.asarray(log["p_d"], float)
    for a, b in _runs(cand):
        if (t[b - 1] - t[a] + dt) >= MIN_S - 1e-9 and np.ptp(h[a:b]) <= HEIGHT_TOL:
            why[a:b] = "idle, at rest" if idle[a:b].all() else "thrust under weight fraction, at rest"
    return why


def airborne_rows(log, weight: float | None = None, thrust=None) -> AirborneSplit:
    """The airborne rows of ``log`` and the left-out segments (see the module docstring).

    Parameters
    ----------
    log : FlightLog
    weight : float, optional
        The vehicle's weight [N] (the thrust rule's thrust fraction; without it only idle duties count).
    thrust : callable, optional
        ``thrust(sigma)`` -> static thrust [N] per rotor, for rotor speeds ``sigma`` (N, n) [rad/s].

    Returns
    -------
    AirborneSplit

    Raises
    ------
    ValueError
        No airborne row: one line naming the log, its duration and why.
    """
    t = np.asarray(log.t, float)
    N = t.size
    dt = log.dt
    why = _flags(log)
    rule = "flags"
    if why is None:
        why, rule = _thrust_rule(log, weight, thrust), "thrust"
    ground = why != ""
    # the margin around each ground stretch
    reason = why.copy()
    m = int(round(MARGIN_S / dt)) if dt > 0 else 0
    for a, b in _runs(ground):
        lo, hi = max(0, a - m), min(N, b + m)
        for k in (*range(lo, a), *range(b, hi)):
            if not reason[k]:
                reason[k] = "take-off / touch-down margin"
        ground[lo:hi] = True
    keep = ~ground
    src = (log.meta or {}).get("source") or log.path or "flight log"
    if not keep.any():
        kinds = sorted({r for r in reason if r})
        raise ValueError(f"{src}: no airborne data: all {t[-1] - t[0] + dt:.3g} s of the log are on the ground "
                         f"({'; '.join(kinds)}; by the "
                         f"{'land detector and arming state' if rule == 'flags' else 'thrust rule'}): "
                         f"nothing to diagnose")

    def segs(mask, with_reason):
        out = []
        for a, b in _runs(mask):
            d = {"t0": float(t[a]), "t1": float(t[b - 1]), "duration_s": float((b - a) * dt)}
            if with_reason:
                d["reason"] = ", ".join(dict.fromkeys(x for r in reason[a:b] for x in str(r).split(", ") if x))
            out.append(d)
        return tuple(out)

    return AirborneSplit(keep, rule, segs(keep, False), segs(ground, True), float(N * dt),
                         float(keep.sum() * dt), float(ground.sum() * dt))
