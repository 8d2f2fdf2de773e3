"""Ranking the candidate effects, each fitted alone and scored on held-out data in the gap
region, then the forward selection of several at once (:mod:`tailsitter_opt.diagnosis.selection`)."""
from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass

import numpy as np

from tailsitter_opt.diagnosis.fit import fit_effects, ranking_entry, region_ms
from tailsitter_opt.diagnosis.selection import Selection, forward_select

__all__ = ["Ranking", "rank_candidates"]


@dataclass(frozen=True)
class Ranking:
    """``fits`` (effect names tuple -> Fit), ``entries`` (the ranking rows,
    :class:`~tailsitter_opt.diagnosis.stages.RankingEntry`, best first) and the forward ``selection``."""
    fits: dict
    entries: list
    selection: Selection


def rank_candidates(cands, ev, progress=False) -> Ranking:
    """Fit every candidate, rank on held-out data, select several effects where one is not enough.

    ``ev`` is the :class:`~tailsitter_opt.diagnosis.stages.Evidence` of the gap search."""
    vehicle, data, fl, st = ev.vehicle, ev.data, ev.floors, ev.settings
    s, region, significant = fl.s, ev.gap.region, ev.gap.significant
    fits = {}
    it = cands
    if progress:

        from tqdm import tqdm
        it = tqdm(cands, desc="candidates", file=sys.stderr)
    for c in it:
        try:
            fits[(c.name,)] = fit_effects([c], vehicle, data, s, st,
                                          noise=(fl.sx, np.random.default_rng(st.seed + 1)))
        except ValueError as e:  # e.g. a model evaluation that is not finite on this log
            warnings.warn(f"candidate {c.name}: its fit failed on this log ({e}); left out of the ranking",
                          stacklevel=2)
    singles = sorted(fits.values(), key=lambda f: region_ms(f.r_heldout, s, region))

    def entry(f):
        return ranking_entry(f, ev)

    ranking = [entry(f) for f in singles]
    sel = Selection([], None, None, [])
    if significant and singles:
        by_name = {e.effects[0]: e for e in ranking}
        fit_by_name = {f.names[0]: f for f in singles}
        sel = forward_select(fit_by_name, by_name, vehicle, data, fl, st if st.pairs else st.replace(max_effects=1),
                             entry)
        for e in sel.joint:
            ranking.append(e)
        if sel.fit is not None and len(sel.effects) > 1:
            fits[tuple(sel.fit.names)] = sel.fit
        ranking.sort(key=lambda e: e.gap_region_ms_with)
    return Ranking(fits, ranking, sel)
