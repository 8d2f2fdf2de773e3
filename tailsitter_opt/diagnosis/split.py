"""The train / held-out split of a flight log, chosen by operating condition.

``regime`` (the default, ``auto``): the log's stretches of each regime (hover, transition,
cruise) are cut into blocks of ``segment_s`` and every ``heldout_every``-th block *of each
regime* is held out, so that every regime is both fitted and scored (stratified by regime; a
leave-one-regime-out split would triple the cost of every fit).  ``time``: the last third of each
contiguous piece held out.  ``blocks``: every ``heldout_every``-th block of the whole log (the
0.1 split).  The split used is stated in the result (``split``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["SPLITS", "split_labels"]

SPLITS = ("auto", "regime", "time", "blocks")


def _runs(mask):
    """(start, stop) of the runs of True in ``mask``."""
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _regime_labels(data, regimes, st):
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


def split_labels(data, regimes, st):
    """Per-sample held-out labels (1 held out) and the split's description, or (None, desc) for blocks."""
    by = "regime" if st.heldout_by == "auto" else st.heldout_by
    if by not in SPLITS:
        raise ValueError(f"heldout_by must be one of {SPLITS}, got {st.heldout_by!r}")
    if by == "blocks":
        return None, {"by": "blocks", "description": f"one block in {st.heldout_every} ({st.segment_s:g} s blocks) of "
                                                    f"the log held out"}
    if by == "time":
        lab = np.zeros(data.N, int)
        for a, b in data.pieces:
            lab[a + int(round(2 * (b - a) / 3)):b] = 1
        return lab, {"by": "time", "description": "the last third of each contiguous piece of the log held out"}
    lab = _regime_labels(data, regimes, st)
    return lab, {"by": "regime", "description": f"stratified by regime: each regime's stretches cut into blocks of "
                                               f"{st.segment_s:g} s, one block in {st.heldout_every} of each "
                                               f"regime held out (each regime fitted and scored)"}
