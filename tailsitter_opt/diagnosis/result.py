"""The result of a sim-to-real diagnosis (:class:`DiagnosisResult`)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from tailsitter_opt._backend import to_jsonable
from tailsitter_opt.diagnosis.report import write_report
from tailsitter_opt.plots.diagnosis import plot_diagnosis

__all__ = ["DiagnosisResult"]


def _heldout_of(entry):
    if entry is None:
        return None
    return {"share": entry.share, "excess_explained": entry.excess_explained,
            "channel_excess": entry.channel_excess, "remaining": entry.remaining}


@dataclass
class DiagnosisResult:
    """What :func:`~tailsitter_opt.diagnosis.diagnose` found.  ``to_dict()`` has the JSON report
    (``gap``, ``where``, ``ranking``, ``gap_after``, ``verdict``, ``verdict_kind``, ``explained_by``,
    ``alternatives``, ``remaining``, ``characterised``, ``split``, ``settings``, ...).

    Parameters
    ----------
    gap : dict
        The nominal model's gap per channel (noise and resolution floors, significance).
    where : dict
        Where it lies: by channel, regime and bins; whiteness; cross-correlations; headline.
    ranking : list of RankingEntry
        Every fitted candidate (and joint fit), best first, with its held-out scores
        (:class:`~tailsitter_opt.diagnosis.stages.RankingEntry`; ``to_dict()`` gives each as a dict).
    gap_after : dict
        Held-out residual after the selected effects (or the best candidate), rollouts.
    verdict : str
        One line.
    explained : bool
        Whether the gap is explained (``verdict_kind`` explained or ambiguous).
    winner : list of str
        The effects that explain it (empty otherwise).
    settings : dict
        The :class:`DiagnosisSettings` used.
    timing : dict
        Seconds per stage.
    notes : list of str
        Qualifications of the verdict.
    fits : dict
        Effect names tuple -> fit (models, parameters, residuals); not in the JSON.
    extra : dict
        Arrays for the report's plots; not in the JSON.
    open_world : dict
        Selection, rivals, characterisation and split (read through the properties).
    airborne : dict
        The airborne segments used and the left-out ones (landed, disarmed, ground contact), with
        the rule that found them and the seconds left out
        (:meth:`tailsitter_opt.io.airborne.AirborneSplit.to_dict`).
    """
    gap: dict
    where: dict
    ranking: list
    gap_after: dict
    verdict: str
    explained: bool
    winner: list
    settings: dict
    timing: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    fits: dict = field(default_factory=dict, repr=False)
    extra: dict = field(default_factory=dict, repr=False)
    open_world: dict = field(default_factory=dict, repr=False)
    airborne: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ the open-world answer
    @property
    def verdict_kind(self) -> str:
        """``no_gap``, ``explained``, ``partly_explained``, ``ambiguous`` or ``unexplained``."""
        return self.open_world.get("verdict_kind", "explained" if self.explained else
                                   ("no_gap" if not self.significant else "unexplained"))

    @property
    def explained_by(self) -> list:
        """What the diagnosis found: selected effects (with the channels each explains) and
        characterised residual terms (marked ``characterised``)."""
        sel = self.open_world.get("selection")
        out = []
        if sel is not None and sel.entry is not None and self.significant:
            for nm in sel.effects:
                single = next((e for e in self.ranking if e.effects == [nm]), None)
                ce = (single.channel_excess if single is not None else None) or {}
                out.append({"effect": nm, "characterised": False,
                            "channels": [c for c, v in ce.items() if v["excess_explained"] > 0.25]})
        for c in self.characterised:
            if c.get("terms"):
                out.append({"effect": c["effect"], "characterised": True, "channels": [c["channel"]],
                            "terms": [t["term"] for t in c["terms"]]})
        return out

    @property
    def alternatives(self) -> list:
        """Explanations the log cannot tell apart from the selected one, each with the condition
        that would separate them: on the logged data (``separating_condition``, ``advice``) and on
        the trim curve (``trim_curve``: pitch, airspeed, height, difference in floor units)."""
        rv = self.open_world.get("rivals", [])
        seps = list(self.open_world.get("separations") or [])
        seps += [self.open_world.get("separation")] * (len(rv) - len(seps))
        out = []
        for e, sep in zip(rv, seps):
            sep = sep or {}
            tc = dict(sep.get("trim_curve") or {})
            out.append({"effects": e.effects, "gap_region_ms_with": e.gap_region_ms_with,
                        "separating_condition": sep.get("condition"), "advice": sep.get("advice"),
                        "trim_curve": tc or None})
        return out

    @property
    def remaining(self) -> list:
        """(channel, regime, ratio to floor) cells still significant on held-out data after the selection."""
        if not self.significant:
            return []
        sel = self.open_world.get("selection")
        if sel is not None and sel.entry is not None:
            return list(sel.entry.remaining)
        return [{"channel": c, "regime": "all", "ratio_to_floor": v["ms_ratio"]}
                for c, v in self.gap["channels"].items() if v["significant"]]

    @property
    def characterised(self) -> list:
        """Characterised residual terms per channel (JSON-safe dicts)."""
        return [{k: v for k, v in c.items() if k != "entry"} | {"heldout": _heldout_of(c.get("entry"))}
                for c in self.open_world.get("characterised", ())]

    @property
    def characterised_effects(self) -> list:
        """The characterised residuals as :class:`~tailsitter_opt.diagnosis.characterise.ResidualTerms`
        effects with their fitted coefficients: add them to a Model and fly."""
        return list(self.open_world.get("characterised_effects", ()))

    @property
    def split(self) -> dict:
        """The train / held-out split used."""
        return dict(self.open_world.get("split", {}))

    def selected_entries(self) -> list:
        """The ranking entry of the selected effects (joint fit), as a one-element list (or empty)."""
        sel = self.open_world.get("selection")
        return [sel.entry] if sel is not None and sel.entry is not None and self.significant else []

    @property
    def significant(self) -> bool:
        """Whether the log has a significant gap in any channel."""
        return bool(self.gap["significant"])

    def to_dict(self) -> dict:
        """The JSON report (strict JSON types)."""
        return to_jsonable({"verdict": self.verdict, "explained": self.explained, "winner": self.winner,
                            "verdict_kind": self.verdict_kind, "explained_by": self.explained_by,
                            "alternatives": self.alternatives, "remaining": self.remaining,
                            "characterised": self.characterised, "split": self.split,
                            "gap": self.gap, "where": self.where,
                            "ranking": [e.to_dict() for e in self.ranking],
                            "gap_after": self.gap_after, "airborne": self.airborne, "settings": self.settings,
                            "timing": self.timing, "notes": self.notes})

    def to_json(self, **kw) -> str:
        """:meth:`to_dict` as a JSON string (``kw`` go to :func:`json.dumps`)."""
        return json.dumps(self.to_dict(), **kw)

    def _ranking_lines(self) -> list:
        lines = []
        if self.significant:
            lines.append("ranking (held-out):")
        else:
            lines.append("candidates (held-out; there is no significant gap, so any change a fit makes "
                         "below the floor is fitting noise, not evidence):")
        for e in self.ranking[:10]:
            if self.significant:
                lines.append(f"  {e.name:32s} share {e.share:+.3f}  excess explained "
                             f"{e.excess_explained:+.3f}  ({e.assessment})")
            else:       # relative shares of a sub-floor residual mean nothing: show the mean squares
                lines.append(f"  {e.name:32s} held-out mean square {e.gap_region_ms_without:.3g} "
                             f"-> {e.gap_region_ms_with:.3g} (floor = 1)  ({e.assessment})")
        return lines

    def summary(self) -> str:
        """A few readable lines: verdict, gap, where, ranking, notes."""
        lines = [f"[{self.verdict_kind}] {self.verdict}"]
        g = self.gap
        lines.append(f"gap: normalised RMSE {g['rmse_normalised']:.3g} (1 = noise and resolution floor); "
                     f"significant channels: "
                     f"{', '.join(g['significant_channels']) or 'none'}")
        h = self.where.get("headline", {})
        if h and self.significant:
            lines.append(f"where: channel {h['channel']} ({', '.join(h['channels'])}), regime {h['regime']}")
        for c in self.remaining[:4]:
            lines.append(f"left: {c['channel']} in {c['regime']}, {c['ratio_to_floor']:.3g} x floor")
        for c in self.characterised:
            lines.append(f"characterised: {c['reading']}")
        for a in self.alternatives:
            lines.append(f"alternative: {'+'.join(a['effects'])} ({a.get('advice') or ''})")
            if (a.get("trim_curve") or {}).get("advice"):
                lines.append(f"  {a['trim_curve']['advice']}")
        if self.split.get("description"):
            lines.append(f"held-out split: {self.split['description']}")
        lines += self._ranking_lines()
        for n in self.notes:
            lines.append(f"note: {n}")
        return "\n".join(lines)

    def plot(self, ax=None):
        """Gap by channel before and after the best fit (floor-normalised mean square); returns the Axes."""
        return plot_diagnosis(self, ax=ax)

    def report(self, directory, force: bool = False):
        """Write ``report.md``, ``diagnosis.json`` and PNG plots into ``directory``."""
        return write_report(self, directory, force=force)
