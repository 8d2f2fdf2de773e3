"""Forward selection of several effects at once.

Start from the plausible single candidate with the best channel score (the mean over the gap
channels of each one's held-out excess explained, :meth:`Scorer.channel_score`); while
significant (channel, regime) cells remain on held-out data, try adding each other plausible
candidate that, alone, explained part of a remaining channel (the best ``n_pair_candidates``),
fitted jointly with the effects chosen so far; keep the best addition only if it raises the
channel score by ``min_step_gain``, stays plausible and makes no channel newly significant.
Stop when nothing significant remains, nothing helps, or ``max_effects`` are chosen.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tailsitter_opt.diagnosis.fit import fit_effects
from tailsitter_opt.diagnosis.stages import RankingEntry

__all__ = ["Selection", "forward_select"]


@dataclass(frozen=True)
class Selection:
    """The chosen effects (names, in order), their joint fit and ranking entry
    (:class:`~tailsitter_opt.diagnosis.stages.RankingEntry`), and the steps."""
    effects: list
    fit: object
    entry: RankingEntry | None
    steps: list = field(default_factory=list)
    joint: list = field(default_factory=list)       # ranking entries of the joint fits tried


def _usable(e, st) -> bool:
    return bool(e.plausible and not e.newly_significant and (e.channel_score or 0.0) > st.min_step_gain)


def _step_candidates(entries, chosen, remaining, st):
    rem = {c["channel"] for c in remaining}
    out = []
    for nm, e in entries.items():
        if nm in chosen or not e.plausible:
            continue
        ce = e.channel_excess or {}
        gains = [ce[c]["excess_explained"] for c in rem if c in ce]
        if gains and max(gains) > st.min_step_gain:
            out.append((max(gains), nm))
    out.sort(reverse=True)
    return [nm for _, nm in out[:st.n_pair_candidates]]


def forward_select(fits, entries, vehicle, data, fl, st, make_entry) -> Selection:
    """Forward selection over the single-candidate ``fits`` / ``entries`` (dicts by name).

    ``make_entry(fit)`` builds a ranking entry for a joint fit.  Returns a :class:`Selection`."""
    pool = [nm for nm, e in entries.items() if _usable(e, st)]
    if not pool:
        return Selection([], None, None, [])
    first = max(pool, key=lambda n: (entries[n].channel_score, -entries[n].gap_region_ms_with))
    chosen, cur_fit, cur = [first], fits[first], entries[first]
    steps = [{"added": first, "channel_score": cur.channel_score, "remaining": cur.remaining}]
    joint = []
    while cur.remaining and len(chosen) < st.max_effects:
        best = None
        for nm in _step_candidates(entries, chosen, cur.remaining, st):
            effs = list(cur_fit.effects) + list(fits[nm].effects)
            f = fit_effects(effs, vehicle, data, fl.s, st, x0=np.r_[cur_fit.p, fits[nm].p],
                            noise=(fl.sx, np.random.default_rng(st.seed + 2)))
            e = make_entry(f)
            joint.append(e)
            ok = e.plausible and not e.newly_significant and \
                e.channel_score >= cur.channel_score + st.min_step_gain
            if ok and (best is None or e.channel_score > best[1].channel_score):
                best = (nm, e, f)
        if best is None:
            break
        chosen.append(best[0])
        cur_fit, cur = best[2], best[1]
        steps.append({"added": best[0], "channel_score": cur.channel_score, "remaining": cur.remaining})
    return Selection(chosen, cur_fit, cur, steps, joint)
