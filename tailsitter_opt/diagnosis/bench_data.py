"""A bench log prepared for the bench diagnosis: time gaps, steady-state points, exclusions and
the held-out split by operating condition.

Steady state: with a time column, the log is averaged over windows of ``window_s``; a window is
a steady point when its rotor-speed rate (the slope of a line fitted to the window's rpm) is below
``steady_rpm_rate`` [rpm/s] and its neighbour windows agree within ``steady_rpm_jump`` [rpm];
the others are transients, counted and reported, not fitted (the bench model is the steady motor
and propeller).  Without a time column each row is taken as a steady point.  Points below
``min_rpm`` (an idling or stopped motor, where the ESC's own control and windmilling dominate) or
outside the propeller table's advance-ratio range are excluded and counted.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["BenchSettings", "BenchPoints", "prepare_bench", "bench_split"]


@dataclass(frozen=True)
class BenchSettings:
    """Tuning of the bench diagnosis."""
    window_s: float = 0.2              # [s] averaging window of a time-stamped log
    steady_rpm_rate: float = 400.0     # [rpm/s] largest rpm slope of a steady window
    steady_rpm_jump: float = 150.0     # [rpm] largest rpm step to a neighbour window (else transient)
    min_rpm: float = 2000.0            # [rpm] points below are excluded (idle / stopped motor)
    level_tolerance: float = 1.0       # [m/s] tunnel speeds closer than this are one level
    min_level_points: int = 5          # fewest points a level needs to be held out on its own
    heldout_by: str = "auto"           # auto | airspeed | time | blocks
    heldout_level: float | None = None  # [m/s] hold out only this tunnel speed (airspeed split)
    n_blocks: int = 12                 # blocks of the "blocks" split
    heldout_every: int = 3             # every n-th block held out ("blocks")
    z_threshold: float = 4.0
    min_excess: float = 0.15
    explain_threshold: float = 0.5
    max_effects: int = 3               # forward selection: at most this many candidates together


@dataclass(frozen=True)
class BenchPoints:
    """Steady operating points (SI): tunnel speed, rotor speed, voltage, current, optional
    thrust / torque / duty, time, level (tunnel-speed level index), and the bookkeeping."""
    airspeed: np.ndarray
    sigma: np.ndarray
    voltage: np.ndarray
    current: np.ndarray
    thrust: np.ndarray | None
    torque: np.ndarray | None
    pwm: np.ndarray | None
    t: np.ndarray
    level: np.ndarray
    levels: np.ndarray
    info: dict

    def __len__(self):
        return self.sigma.size


def _gaps(t, src):
    """Time gaps (steps over 1.5 median steps): warn and return (n, largest [s])."""
    if t is None or t.size < 3:
        return 0, 0.0, []
    d = np.diff(t)
    if np.any(d <= 0):
        bad = int(np.flatnonzero(d <= 0)[0])
        raise ValueError(f"{src}: column 't' does not increase at row {bad + 1}")
    med = float(np.median(d))
    gi = np.flatnonzero(d > 1.5 * med)
    if gi.size:
        warnings.warn(f"{src}: {gi.size} gap(s) in time (largest {d[gi].max():.3g} s at t = {t[gi[0]]:.6g} s, "
                      f"median step {med:.3g} s): no averaging window spans a gap", UserWarning, stacklevel=3)
    return int(gi.size), float(d[gi].max()) if gi.size else 0.0, gi


def _windows(bench, st, gi):
    """Window index ranges (start, stop) that do not span a time gap."""
    t = bench.t
    dt = float(np.median(np.diff(t)))
    w = max(1, int(round(st.window_s / dt)))
    edges = np.r_[0, gi + 1, t.size]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        for s0 in range(a, b - w + 1, w):
            out.append((s0, s0 + w))
    return out, w * dt


def _average(bench, wins):
    def mean(v):
        if v is None:
            return None
        c = np.cumsum(np.r_[0.0, np.asarray(v, float)])
        a = np.array([w[0] for w in wins])
        b = np.array([w[1] for w in wins])
        return (c[b] - c[a]) / (b - a)
    return {k: mean(getattr(bench, k)) for k in ("airspeed", "sigma", "voltage", "current", "thrust", "torque",
                                                   "pwm", "t")}


def _rpm_slope(bench, wins):
    rpm = bench.sigma * 60 / (2 * np.pi)
    out = np.zeros(len(wins))
    for i, (a, b) in enumerate(wins):
        tt = bench.t[a:b] - bench.t[a:b].mean()
        den = float(np.dot(tt, tt))
        out[i] = float(np.dot(tt, rpm[a:b] - rpm[a:b].mean()) / den) if den > 0 else 0.0
    return out


def _levels(v, tol):
    """Cluster tunnel speeds into levels (sorted level values, per point level index)."""
    order = np.sort(v)
    lv = []
    for x in order:
        if not lv or x - lv[-1][-1] > tol:
            lv.append([x])
        else:
            lv[-1].append(x)
    centres = np.array([np.median(g) for g in lv])
    idx = np.argmin(np.abs(v[:, None] - centres[None, :]), axis=1)
    return centres, idx


def prepare_bench(bench, prop, st: BenchSettings) -> BenchPoints:
    """Steady points of a bench log (see the module docstring); raises ValueError when too little is left."""
    src = bench.meta.get("source", "bench log")
    info = {"n_rows": int(len(bench))}
    n_gap, gmax, gi = _gaps(bench.t, src)
    info.update(n_time_gaps=n_gap, largest_gap_s=gmax)
    if bench.t is not None and len(bench) >= 10:
        wins, wdur = _windows(bench, st, gi)
        avg = _average(bench, wins)
        slope = _rpm_slope(bench, wins)
        rpm = avg["sigma"] * 60 / (2 * np.pi)
        jump = np.maximum(np.abs(np.diff(rpm, prepend=rpm[:1])), np.abs(np.diff(rpm, append=rpm[-1:])))
        steady = (np.abs(slope) < st.steady_rpm_rate) & (jump < st.steady_rpm_jump)
        info.update(mode="windows", window_s=wdur, n_windows=len(wins), n_transient=int((~steady).sum()),
                    transient_fraction=float((~steady).mean()) if len(wins) else 0.0)
    else:
        avg = {k: (None if getattr(bench, k) is None else np.asarray(getattr(bench, k), float))
               for k in ("airspeed", "sigma", "voltage", "current", "thrust", "torque", "pwm")}
        avg["t"] = np.arange(len(bench), dtype=float)
        steady = np.ones(len(bench), bool)
        info.update(mode="rows (no time column: each row taken as a steady point)", n_transient=0,
                    transient_fraction=0.0)
    rpm = avg["sigma"] * 60 / (2 * np.pi)
    low = rpm < st.min_rpm
    J = prop.advance_ratio(avg["sigma"], avg["airspeed"])
    outside = (J > prop.J_hi) | (J < prop.J_lo)
    keep = steady & ~low & ~outside
    info.update(n_excluded_low_rpm=int((steady & low).sum()),
                n_excluded_outside_table=int((steady & ~low & outside).sum()),
                min_rpm=st.min_rpm, table_J_range=[prop.J_lo, prop.J_hi])
    sel = {k: (None if v is None else v[keep]) for k, v in avg.items()}
    n = int(keep.sum())
    pts = np.unique(np.round(np.column_stack([sel["sigma"], sel["airspeed"]]), 1), axis=0) if n else np.zeros((0, 2))
    if n < 8 or len(pts) < 3:
        raise ValueError(f"{src}: too little information for a bench diagnosis: {n} steady point(s) at "
                         f"{len(pts)} distinct operating condition(s) (need at least 8 points at 3 conditions; "
                         f"{info.get('n_transient', 0)} transient window(s), {info['n_excluded_low_rpm']} below "
                         f"{st.min_rpm:g} rpm, {info['n_excluded_outside_table']} outside the propeller table)")
    levels, lev = _levels(sel["airspeed"], st.level_tolerance)
    info.update(n_points=n, n_conditions=int(len(pts)), levels_mps=[float(x) for x in levels],
                points_per_level=[int((lev == i).sum()) for i in range(levels.size)])
    return BenchPoints(sel["airspeed"], sel["sigma"], sel["voltage"], sel["current"], sel["thrust"], sel["torque"],
                       sel["pwm"], sel["t"], lev, levels, info)


def bench_split(pts: BenchPoints, st: BenchSettings):
    """Folds ``[(name, train mask, test mask)]`` and the split's description.

    ``airspeed``: leave one tunnel-speed level out (every level with ``min_level_points``, or only
    ``heldout_level``); ``time``: the last third held out; ``blocks``: every ``heldout_every``-th
    of ``n_blocks`` row blocks.  ``auto``: airspeed when two or more levels qualify, else time."""
    n = len(pts)
    counts = np.bincount(pts.level, minlength=pts.levels.size)
    ok = [i for i in range(pts.levels.size) if counts[i] >= st.min_level_points]
    kind = st.heldout_by
    if kind == "auto":
        kind = "airspeed" if len(ok) >= 2 else "time"
    if kind == "airspeed":
        if st.heldout_level is not None:
            i = int(np.argmin(np.abs(pts.levels - st.heldout_level)))
            if abs(pts.levels[i] - st.heldout_level) > st.level_tolerance:
                raise ValueError(f"heldout_level {st.heldout_level:g} m/s: no tunnel-speed level there; levels "
                                 f"{[round(float(x), 2) for x in pts.levels]}")
            ok = [i]
        elif len(ok) < 2:
            raise ValueError(f"heldout_by='airspeed' needs two tunnel-speed levels with {st.min_level_points} "
                             f"points; levels {[round(float(x), 2) for x in pts.levels]} have {counts.tolist()}")
        folds = [(f"{pts.levels[i]:.3g} m/s", pts.level != i, pts.level == i) for i in ok]
        desc = {"by": "airspeed", "heldout_levels_mps": [float(pts.levels[i]) for i in ok],
                "description": "leave one tunnel-speed level out: fitted on the other levels, scored on it"}
    elif kind == "time":
        cut = int(round(2 * n / 3))
        te = np.arange(n) >= cut
        folds = [("last third", ~te, te)]
        desc = {"by": "time", "description": "fitted on the first two thirds of the steady points, scored on the last"}
    elif kind == "blocks":
        blk = (np.arange(n) * st.n_blocks) // n
        te = (blk % st.heldout_every) == st.heldout_every - 1
        folds = [("blocks", ~te, te)]
        desc = {"by": "blocks", "description": f"every {st.heldout_every}th of {st.n_blocks} blocks of rows held "
                                               f"out (mixes operating conditions)"}
    else:
        raise ValueError(f"heldout_by must be one of auto, airspeed, time, blocks; got {st.heldout_by!r}")
    return folds, desc
