"""The result of a sim-to-real diagnosis (:class:`DiagnosisResult`)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from tailsitter_opt._backend import to_jsonable

__all__ = ["DiagnosisResult"]


@dataclass
class DiagnosisResult:
    """What :func:`~tailsitter_opt.diagnosis.diagnose` found.  ``to_dict()`` has the JSON report
    (``gap``, ``where``, ``ranking``, ``gap_after``, ``verdict``, ``settings``, ...)."""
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

    @property
    def significant(self) -> bool:
        """Whether the log has a significant gap in any channel."""
        return bool(self.gap["significant"])

    def to_dict(self) -> dict:
        """The JSON report (strict JSON types)."""
        return to_jsonable({"verdict": self.verdict, "explained": self.explained, "winner": self.winner,
                            "gap": self.gap, "where": self.where, "ranking": self.ranking,
                            "gap_after": self.gap_after, "settings": self.settings, "timing": self.timing,
                            "notes": self.notes})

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
                lines.append(f"  {'+'.join(e['effects']):32s} share {e['share']:+.3f}  excess explained "
                             f"{e['excess_explained']:+.3f}  ({e.get('assessment', '')})")
            else:       # relative shares of a sub-floor residual mean nothing: show the mean squares
                lines.append(f"  {'+'.join(e['effects']):32s} held-out mean square {e['gap_region_ms_without']:.3g} "
                             f"-> {e['gap_region_ms_with']:.3g} (floor = 1)  ({e.get('assessment', '')})")
        return lines

    def summary(self) -> str:
        """A few readable lines: verdict, gap, where, ranking, notes."""
        lines = [self.verdict]
        g = self.gap
        lines.append(f"gap: normalised RMSE {g['rmse_normalised']:.3g} (1 = noise and resolution floor); "
                     f"significant channels: "
                     f"{', '.join(g['significant_channels']) or 'none'}")
        h = self.where.get("headline", {})
        if h:
            lines.append(f"where: channel {h['channel']} ({', '.join(h['channels'])}), regime {h['regime']}")
        lines += self._ranking_lines()
        for n in self.notes:
            lines.append(f"note: {n}")
        return "\n".join(lines)

    def plot(self, ax=None):
        """Gap by channel before and after the best fit (floor-normalised mean square); returns the Axes."""
        from tailsitter_opt.plots.diagnosis import plot_diagnosis
        return plot_diagnosis(self, ax=ax)

    def report(self, directory, force: bool = False):
        """Write ``report.md``, ``diagnosis.json`` and PNG plots into ``directory``."""
        from tailsitter_opt.diagnosis.report import write_report
        return write_report(self, directory, force=force)
