"""The verdict of a diagnosis in words, and the notes that qualify it."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Verdict", "decide"]


@dataclass(frozen=True)
class Verdict:
    """``text`` (one line), ``explained``, ``winner`` (effect names) and ``notes`` to add."""
    text: str
    explained: bool
    winner: list
    notes: tuple


def _ambiguity(ranking, top, winner):
    """Another candidate (not a superset of the winner) that explains the excess almost as well."""
    rivals = [e for e in ranking[1:] if e["explains"] and not set(winner) <= set(e["effects"])
              and top["share"] > 0 and e["share"] >= 0.8 * top["share"]]
    if not rivals:
        return "", ()
    names = ", ".join("+".join(e["effects"]) for e in rivals[:2])
    text = (f"; {names} explains it nearly as well (share {100 * rivals[0]['share']:.0f}%): "
            f"this log does not clearly tell them apart")
    note = (f"ambiguous: {names} also explains the held-out excess gap; a log that exercises the "
            f"conditions where they differ (e.g. the effect's driving variable over a wider range) "
            f"would separate them")
    return text, (note,)


def _quality_notes(ranking, significant, st):
    notes = []
    n_worse = sum(e["assessment"] == "worsens the fit" for e in ranking)
    if significant and ranking and n_worse > len(ranking) / 2:
        notes.append(f"{n_worse} of {len(ranking)} candidates worsen the held-out fit: the gap may be an artefact "
                     f"of the data or its timing rather than a missing effect (the fits chase something that "
                     f"does not generalise)")
    if significant and ranking and ranking[0]["gap_region_ms_without"] < 1 + st.min_excess:
        notes.append(f"the held-out blocks hardly contain the gap (held-out mean square "
                     f"{ranking[0]['gap_region_ms_without']:.3g} of the floor's in the gap region): the candidates' "
                     f"held-out scores cannot tell them apart; a longer log with the gap's conditions repeated "
                     f"would")
    return notes


def decide(ranking, significant, head, st, hold) -> Verdict:
    """The verdict from the ranking (best first) and the gap's headline."""
    explained = bool(significant and ranking and ranking[0]["explains"])
    top = ranking[0] if ranking else None
    notes = []
    if not significant:
        text = ("no significant gap: the model matches the log to within the noise level and the "
                "method's resolution")
        winner = []
    elif explained:
        winner = top["effects"]
        text = (f"gap explained by {' + '.join(winner)}: {100 * top['excess_explained']:.0f}% of the held-out "
                f"excess gap (share {100 * top['share']:.0f}% of the RMSE); largest in {head['channel']} during "
                f"{head['regime']}")
        amb, amb_notes = _ambiguity(ranking, top, winner)
        text += amb
        notes += amb_notes
    else:
        winner = []
        text = (f"no candidate explains the gap (best: {'+'.join(top['effects'])}, "
                f"{100 * top['excess_explained']:.0f}% of the excess); the gap lies in "
                f"{', '.join(head['channels'])}, mostly during {head['regime']}")
    notes += _quality_notes(ranking, significant, st)
    if significant and hold is not None and not hold["held"]:
        text += " [unreliable: the inputs are not held over the log interval; see notes]"
    return Verdict(text, explained, winner, tuple(notes))
