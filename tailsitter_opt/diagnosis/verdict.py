"""The verdict of a diagnosis, from what the fit leaves behind, and the notes that qualify it.

Kinds: ``no_gap`` (no channel significant); ``explained`` (the selected effects leave no
significant (channel, regime) cell on held-out data, make none newly significant, and every
parameter is plausible); ``ambiguous`` (explained, but another explanation fits as well within
its uncertainty: both are named with the condition that would separate them);
``partly_explained`` (effects were selected but cells remain: which are listed); ``unexplained``
(no candidate helps).  A verdict never says "explained" while a significant cell remains.

Words: an effect whose held-out share is below :data:`~tailsitter_opt.diagnosis.fit.NO_CHANGE`
(1 %) does not explain any part of the gap, whatever its per-channel score (the verdict is then
``unexplained``, not ``partly_explained``); the top of the ranking is called "best" only when its
parameters are identifiable on the log (otherwise other values fit as well, and the verdict says
that no candidate is best).
"""
from __future__ import annotations

from dataclasses import dataclass

from tailsitter_opt.diagnosis.fit import NO_CHANGE, closest_words

__all__ = ["Verdict", "decide", "VERDICT_KINDS"]

VERDICT_KINDS = ("no_gap", "explained", "partly_explained", "ambiguous", "unexplained")


@dataclass(frozen=True)
class Verdict:
    """``kind`` (one of :data:`VERDICT_KINDS`), ``text`` (one line), ``explained``, ``winner``
    (effect names) and ``notes`` to add."""
    kind: str
    text: str
    explained: bool
    winner: list
    notes: tuple


def _quality_notes(ranking, significant, st):
    notes = []
    n_worse = sum(e.assessment == "worsens the fit" for e in ranking)
    if significant and ranking and n_worse > len(ranking) / 2:
        notes.append(f"{n_worse} of {len(ranking)} candidates worsen the held-out fit: the gap may be an artefact "
                     f"of the data or its timing rather than a missing effect (the fits chase something that "
                     f"does not generalise)")
    if significant and ranking and ranking[0].gap_region_ms_without < 1 + st.min_excess:
        notes.append(f"the held-out blocks hardly contain the gap (held-out mean square "
                     f"{ranking[0].gap_region_ms_without:.3g} of the floor's in the gap region): the candidates' "
                     f"held-out scores cannot tell them apart; a longer log with the gap's conditions repeated "
                     f"would")
    implaus = [("+".join(e.effects), e.implausible_parameters) for e in ranking
               if e.implausible_parameters and e.share > 0.01]
    if significant and implaus:
        notes.append("implausible fits (parameters outside their plausible range; not explanations): "
                     + "; ".join(f"{n} ({', '.join(p)})" for n, p in implaus[:4]))
    return notes


def _cells(rem, k=3) -> str:
    return ", ".join(f"{c['channel']} in {c['regime']} ({c['ratio_to_floor']:.3g} x floor)" for c in rem[:k])


def decide(ev, ranking, ambiguity, characterised=()) -> Verdict:
    """The verdict on the evidence ``ev`` (:class:`~tailsitter_opt.diagnosis.stages.Evidence`)
    from the ``ranking`` (:class:`~tailsitter_opt.diagnosis.rank.Ranking`: its forward selection
    and remaining cells), the ``ambiguity`` (:class:`~tailsitter_opt.diagnosis.stages.Ambiguity`)
    and the characterised terms."""
    selection, st, hold = ranking.selection, ev.settings, ev.hold
    significant, head = ev.gap.significant, ev.gap.where["headline"]
    rivals, separation = ambiguity.rivals, ambiguity.separation
    ranking = ranking.entries
    notes = []
    chosen = list(selection.effects) if selection is not None else []
    entry = selection.entry if selection is not None else None
    if not significant:
        kind, winner = "no_gap", []
        text = "no significant gap: the model matches the log to within the noise level and the method's resolution"
    elif chosen and not entry.remaining:
        winner = chosen
        share = f"{100 * entry.channel_score:.0f}% of the held-out excess per channel (mean)"
        text = (f"gap explained by {' + '.join(chosen)}: {share}, nothing significant left on held-out data; "
                f"largest in {head['channel']} during {head['regime']}")
        kind = "explained"
        if rivals:
            kind = "ambiguous"
            names = ", ".join("+".join(e.effects) for e in rivals[:2])
            text += f"; {names} explains it as well within the uncertainty: this log does not tell them apart"
            adv = (separation or {}).get("advice", "")
            tc = ((separation or {}).get("trim_curve") or {}).get("advice")
            adv = "; ".join(x for x in (adv, tc) if x)
            notes.append(f"ambiguous: {' + '.join(chosen)} or {names}" + (f"; {adv}" if adv else ""))
    elif chosen and entry.share >= NO_CHANGE:
        kind, winner = "partly_explained", []
        text = (f"no candidate explains the gap fully: {' + '.join(chosen)} explains part "
                f"({100 * entry.channel_score:.0f}% of the held-out excess per channel); left: "
                f"{_cells(entry.remaining)}")
    elif chosen:
        kind, winner = "unexplained", []
        text = (f"no candidate explains the gap: {' + '.join(chosen)} does not explain it (held-out share "
                f"{entry.share:.2g}, below {NO_CHANGE:g}, though {100 * entry.channel_score:.0f}% of the "
                f"held-out excess per channel); the gap lies in {', '.join(head['channels'])}, mostly during "
                f"{head['regime']}")
    else:
        kind, winner = "unexplained", []
        best = closest_words(ranking[0].effects, ranking[0].assessment, ranking[0].identifiable) if ranking else ""
        text = (f"no candidate explains the gap{best}; the gap lies in {', '.join(head['channels'])}, mostly "
                f"during {head['regime']}")
    if characterised and kind in ("partly_explained", "unexplained"):
        text += "; characterised: " + "; ".join(c["reading"] for c in characterised[:2])
    notes += _quality_notes(ranking, significant, st)
    lagged = {"input_delay", "motor_lag"} & (set(chosen) | {n for e in rivals for n in e.effects})
    if significant and lagged:
        notes.append("a transport delay (input_delay) and a first-order lag (motor_lag) are nearly equivalent "
                     "below 1/tau (the same phase to first order): only fast duty steps separate them")
    if significant and hold is not None and not hold["held"]:
        text += " [unreliable: the inputs are not held over the log interval; see notes]"
    return Verdict(kind, text, kind in ("explained", "ambiguous"), winner, tuple(notes))
