"""What a fit leaves behind, per channel and regime, each channel against its own floor.

:class:`Scorer` holds the nominal gap (floors, subsets, significance) and judges any fitted
residual on the held-out rows: which (channel, regime) cells stay significant (``remaining``),
which channels became significant that were not (``newly_significant``), the per-channel excess
explained ``e_c = (MS_c,before - MS_c,after) / (MS_c,before - 1)`` on the gap region, and their
mean over the gap channels (``channel_score``): every channel counts the same, so a channel with a
large normalised gap cannot swamp another.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tailsitter_opt.diagnosis.channels import channels_for
from tailsitter_opt.diagnosis.floors import gap_stats

__all__ = ["Scorer", "plausibility"]


def plausibility(model, p) -> list:
    """Names of the parameters of ``model`` whose values ``p`` lie outside their plausible range."""
    return [nm for nm, q, v in zip(model.param_names, model.params, p) if not q.is_plausible(float(v))]


@dataclass(frozen=True)
class Scorer:
    """Judge of fitted residuals against the nominal gap (see the module docstring)."""
    data: object
    fl: object
    r0: np.ndarray
    subsets: dict
    sig_before: np.ndarray
    region: tuple
    st: object

    @property
    def channels(self) -> list:
        return channels_for(self.data.n_rotors)

    def _cells(self, r):
        """(subset name, held-out rows) over which a fitted residual is judged."""
        te = self.data.test
        out = [("all", te)]
        for nm, idx in self.subsets.items():
            rows = np.intersect1d(idx, te)
            if rows.size >= 4 * (2 * self.data.K + 1):
                out.append((nm, rows))
        return out

    def _cell_stats(self, r, D=None):
        """{(subset, channel index): (ratio F, significant)} of residual ``r`` on the held-out cells,
        against the floor of the model that produced ``r``: its own noise draws ``D`` (and the
        method's resolution) when given, else the nominal model's."""
        fl, st = self.fl, self.st
        D = fl.D if D is None else D
        s = np.sqrt(np.mean(D ** 2, axis=(0, 1)) + fl.s_res ** 2)
        s = np.where(s > 0, s, 1e-12)
        out = {}
        for nm, rows in self._cells(r):
            if nm == "all":
                F, _, sig = gap_stats(r, s, fl.neff, rows, st)
            else:
                F, _, sig = gap_stats(r, s, fl.neff, rows, st, D, fl.Rr)
            for j in range(F.size):
                out[(nm, j)] = (float(F[j]), bool(sig[j]))
        return out

    @property
    def _before(self):
        cache = self.__dict__.get("_before_cache")
        if cache is None:
            cache = self._cell_stats(self.r0)
            object.__setattr__(self, "_before_cache", cache)
        return cache

    def remaining(self, r, D=None) -> list:
        """Significant (channel, regime) cells of residual ``r`` on the held-out rows, largest first.

        A cell counts when it is significant (the gap test) and the fit left more than
        ``remaining_fraction`` (default 10 %) of the nominal model's excess there
        (``F - 1 > f (F_0 - 1)``): a fit that removed over 90 % of a cell's excess has explained it
        even if the rest sits a little above a floor estimated from white noise (a constant gyro
        bias, for one, is not white and leaves a few per cent through any rate-dependent term)."""
        before = self._before
        out = []
        for (nm, j), (F, sig) in self._cell_stats(r, D).items():
            F0, sig0 = before[(nm, j)]
            stays = self.sig_before[j] and F - 1 > self.st.remaining_fraction * (F0 - 1)
            made = not sig0 and not self.sig_before[j] and F - F0 > max(self.st.min_excess, 0.25 * F0)
            if sig and (stays or made):
                out.append({"channel": self.channels[j], "regime": nm, "ratio_to_floor": F,
                            "nominal_ratio_to_floor": F0})
        out.sort(key=lambda c: -c["ratio_to_floor"])
        return out

    def newly_significant(self, remaining) -> list:
        """Channels the fit made significant: significant after in a cell where the nominal model
        was not, and by more than ``min_excess`` and a quarter of the nominal ratio above it."""
        before = self._before
        new = set()
        for c in remaining:
            j = self.channels.index(c["channel"])
            F0, sig0 = before[(c["regime"], j)]
            if not sig0 and not self.sig_before[j] and c["ratio_to_floor"] - F0 > max(self.st.min_excess, 0.25 * F0):
                new.add(c["channel"])
        return sorted(new)

    def channel_excess(self, r) -> dict:
        """Per gap channel: held-out MS over the floor before and after, and the excess explained."""
        rows, cols = self.region
        s = self.fl.s
        out = {}
        for j in cols:
            b = float(np.mean((self.r0[rows, j] / s[j]) ** 2))
            a = float(np.mean((r[rows, j] / s[j]) ** 2))
            e = (b - a) / (b - 1) if b > 1 else 0.0
            out[self.channels[j]] = {"before": b, "after": a, "excess_explained": float(np.clip(e, -1.0, 1.0))}
        return out

    def channel_score(self, r) -> float:
        """Mean over the gap channels of each one's excess explained (each channel counts the same)."""
        ce = self.channel_excess(r)
        return float(np.mean([v["excess_explained"] for v in ce.values()])) if ce else 0.0

    def worsened(self, r) -> list:
        """Channels whose held-out MS over the floor rose by more than ``min_excess`` (on all held-out rows)."""
        te = self.data.test
        s = self.fl.s
        b = np.mean((self.r0[te] / s) ** 2, axis=0)
        a = np.mean((r[te] / s) ** 2, axis=0)
        return [c for c, x, y in zip(self.channels, b, a) if y - x > self.st.min_excess and y > 1 + self.st.min_excess]
