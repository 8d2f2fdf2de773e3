"""The train / held-out split of a flight log, chosen by operating condition.

``regime`` (the default, ``auto``): **leave one regime out**.  Each regime (hover, transition,
cruise) with enough data (at least ``min_regime_s`` of scored samples whose whole window lies in
the regime) is held out in turn: the fit is made on the other regimes' samples and scored on it;
the held-out residual of every held-out sample is the one of the fold that left its regime out,
and the held-out scores (ranking, what remains, verdict) are taken on that cross-validated
residual (:attr:`~tailsitter_opt.diagnosis.fit.Fit.r_heldout`).  The parameters reported are the
pooled fit's (all regimes).  A regime with too little data is named in the split, stays in every
fold's training rows and is not scored held out; with fewer than two regimes to hold out the split
falls back to ``blocks``.  Windows straddling two regimes are in no held-out set.

Cost: each fold starts from the pooled fit (:func:`~tailsitter_opt.diagnosis.fit.fit_effects`)
and takes one Gauss-Newton step on its own training rows with the pooled fit's Jacobian (no new
Jacobian); the held-out rows are then evaluated with the model at the fold's parameters (one model
pass per fold), or by the linear prediction when the step moves them by less than
:data:`~tailsitter_opt.diagnosis.fit.LINEAR_FOLD` = 0.05 floor RMS (its second-order error is far
smaller).  On the self-test flights the step lands within 0.001 of a 95 % half-width of a full
refit on the fold's rows (motor lag, aerodynamic scales).  A parameter the fold's training rows do
not inform (its Fisher information there below ``FOLD_INFORMED`` = 1 % of the pooled one, e.g. a
ground-effect strength when the only near-ground flying is in the hover left out) keeps its
pooled value in that fold, is listed (``uninformed``) and named in a note: its held-out score in
that regime is not a test outside the regime.

``blocks``: stratified by regime: each regime's stretches are cut into blocks of ``segment_s``
and every ``heldout_every``-th block *of each regime* is held out, so that every regime is both
fitted and scored.  ``time``: the last third of each contiguous piece held out.  (``airspeed``
is the bench runs' leave-one-tunnel-speed-out split,
:func:`~tailsitter_opt.diagnosis.bench_data.bench_split`.)
The split used is stated in the result (``split``) and the report.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tailsitter_opt.diagnosis.channels import REGIMES

__all__ = ["SPLITS", "FOLD_INFORMED", "Fold", "split_labels"]

SPLITS = ("auto", "regime", "time", "blocks")
#: a fold's parameter is informed when its Fisher information on the fold's training rows is at
#: least this fraction of that on all training rows
FOLD_INFORMED = 0.01


@dataclass(frozen=True)
class Fold:
    """One fold of the leave-one-regime-out split: the regime held out, its training and held-out
    centre rows (indices into the residual rows)."""
    name: str
    train: np.ndarray
    test: np.ndarray


def _runs(mask):
    """(start, stop) of the runs of True in ``mask``."""
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _stratified_labels(data, regimes, st):
    lab = np.zeros(data.N, int)
    n_per = max(1, int(round(st.segment_s / data.dt)))
    for rg in np.unique(regimes):
        count = 0
        for a, b in data.pieces:
            for r0, r1 in _runs(regimes[a:b] == rg):
                r0, r1 = a + r0, a + r1
                nblk = max(1, int(round((r1 - r0) / n_per)))
                edges = np.linspace(r0, r1, nblk + 1).astype(int)
                for e0, e1 in zip(edges[:-1], edges[1:]):
                    lab[e0:e1] = 1 if count % st.heldout_every == st.heldout_every - 1 else 0
                    count += 1
    return lab


def _window_regimes(data, regimes):
    """Per residual row: the regime of its whole window, or None where the window straddles two."""
    win = np.asarray(regimes, object)[data._window_cols].reshape(data.centres.size, -1)
    first = win[:, 0]
    same = np.all(win == first[:, None], axis=1)
    return np.where(same, first, None)


def _loro(data, regimes, st):
    """Leave-one-regime-out folds, or None (fewer than two regimes with enough data) and the counts."""
    wr = _window_regimes(data, regimes)
    n_min = max(4 * (2 * data.K + 1), int(round(st.min_regime_s / data.dt)))
    counts = {rg: int(np.sum(wr == rg)) for rg in REGIMES}
    ok = [rg for rg in REGIMES if counts[rg] >= n_min]
    small = {rg: counts[rg] for rg in REGIMES if 0 < counts[rg] < n_min}
    if len(ok) < 2:
        return None, counts, small, n_min
    win = np.asarray(regimes, object)[data._window_cols].reshape(data.centres.size, -1)
    folds = []
    for rg in ok:
        test = np.flatnonzero(wr == rg)
        train = np.flatnonzero(~np.any(win == rg, axis=1))     # windows touching no sample of the regime
        folds.append(Fold(rg, train, test))
    return folds, counts, small, n_min


def _blocks(data, regimes, st, note=None):
    lab = _stratified_labels(data, regimes, st)
    desc = {"by": "blocks", "description": f"stratified by regime: each regime's stretches cut into blocks of "
                                          f"{st.segment_s:g} s, one block in {st.heldout_every} of each regime "
                                          f"held out (each regime fitted and scored)"}
    if note:
        desc["description"] += f" ({note})"
        desc["fallback_from"] = "regime"
    return lab, desc, None


def split_labels(data, regimes, st):
    """The split: ``(per-sample held-out label, description dict, folds or None)``.

    The label is 1 on held-out samples, 0 on training ones (leave one regime out: the rollouts'
    start blocks); the folds (leave one regime out) are :class:`Fold` rows of the residual."""
    by = "regime" if st.heldout_by == "auto" else st.heldout_by
    if by == "airspeed":
        raise ValueError("heldout_by='airspeed' is for bench runs (diagnose_bench); a flight log splits by "
                         "regime, time or blocks")
    if by not in SPLITS:
        raise ValueError(f"heldout_by must be one of {SPLITS}, got {st.heldout_by!r}")
    if by == "time":
        lab = np.zeros(data.N, int)
        for a, b in data.pieces:
            lab[a + int(round(2 * (b - a) / 3)):b] = 1
        return lab, {"by": "time", "description": "the last third of each contiguous piece of the log held out"}, None
    if by == "blocks":
        return _blocks(data, regimes, st)
    folds, counts, small, n_min = _loro(data, regimes, st)
    secs = {rg: round(n * data.dt, 2) for rg, n in counts.items()}
    if folds is None:
        have = ", ".join(f"{rg} {secs[rg]:g} s" for rg in REGIMES if counts[rg]) or "none"
        return _blocks(data, regimes, st, note=f"leave-one-regime-out needs two regimes with at least "
                                               f"{n_min * data.dt:g} s of data; the log has {have}")
    held = [f.name for f in folds]
    lab = _stratified_labels(data, regimes, st)      # rollout start points only (as many as with blocks)
    desc = {"by": "regime", "folds": held, "seconds_by_regime": secs,
            "too_little_data": {rg: round(n * data.dt, 2) for rg, n in small.items()},
            "min_regime_s": float(n_min * data.dt),
            "description": (f"leave one regime out: {', '.join(held)} each held out in turn, fitted on the "
                            f"other regimes (one Gauss-Newton step from the pooled fit, the held-out rows evaluated "
                            f"at the fold's parameters), scores on the pooled held-out residual; parameters "
                            f"from the pooled fit; rollouts (the pooled fit, in-sample) start in one block in "
                            f"{st.heldout_every} of each regime")}
    if small:
        desc["description"] += ("; " + ", ".join(f"{rg} ({v:g} s)" for rg, v in desc["too_little_data"].items())
                                + f" below {n_min * data.dt:g} s: always trained on, not scored held out")
    return lab, desc, folds
