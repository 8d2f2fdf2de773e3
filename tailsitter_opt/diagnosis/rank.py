"""Ranking the candidate effects: each fitted alone, then (when none explains the gap) pairs of
the best ``n_pair_candidates`` fitted jointly; ranked by the held-out mean square in the gap region."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tailsitter_opt.diagnosis.fit import fit_effects, ranking_entry, region_ms

__all__ = ["Ranking", "rank_candidates"]


@dataclass(frozen=True)
class Ranking:
    """``fits`` (effect names tuple -> Fit) and ``entries`` (ranking rows, best first)."""
    fits: dict
    entries: list


def rank_candidates(cands, vehicle, data, r0, fl, gapf, st, progress=False) -> Ranking:
    """Fit every candidate (and pairs when no single one explains), rank on held-out data."""
    s, region, significant = fl.s, gapf.region, gapf.significant
    fits = {}
    it = cands
    if progress:
        import sys

        from tqdm import tqdm
        it = tqdm(cands, desc="candidates", file=sys.stderr)
    for c in it:
        fits[(c.name,)] = fit_effects([c], vehicle, data, s, st, noise=(fl.sx, np.random.default_rng(st.seed + 1)))
    singles = sorted(fits.values(), key=lambda f: region_ms(f.r, s, region))

    def entry(f):
        return ranking_entry(f, gapf.base_ms_test, r0, data, s, st, region, significant)

    ranking = [entry(f) for f in singles]
    if st.pairs and significant and ranking and not ranking[0]["explains"] and len(singles) > 1:
        top = singles[:st.n_pair_candidates]
        for i in range(len(top)):
            for j in range(i + 1, len(top)):
                a, b = top[i], top[j]
                f = fit_effects([a.effects[0], b.effects[0]], vehicle, data, s, st, x0=np.r_[a.p, b.p],
                                noise=(fl.sx, np.random.default_rng(st.seed + 2)))
                fits[(a.names[0], b.names[0])] = f
                ranking.append(entry(f))
        ranking.sort(key=lambda e: e["gap_region_ms_with"])
    return Ranking(fits, ranking)
