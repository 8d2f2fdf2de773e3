"""What the log cannot tell apart: explanations that fit the held-out gap equally well (within
the uncertainty of the held-out mean square), and the flight condition where their predictions
differ most, computed on the logged regimes and bins of airspeed and pitch: the manoeuvre that
would separate them."""
from __future__ import annotations

import math

import numpy as np

from tailsitter_opt.diagnosis.channels import REGIMES
from tailsitter_opt.diagnosis.locate import BINS

__all__ = ["rivals", "separating_condition"]


def _se(ms, n):
    return ms * math.sqrt(2.0 / max(n, 1.0))


def rivals(winner: dict, entries: list, neff_region: float) -> list:
    """Entries (other effect sets) that explain the gap as well as ``winner`` within their uncertainty."""
    w = set(winner["effects"])
    ms_w = winner["gap_region_ms_with"]
    out = []
    for e in entries:
        eff = set(e["effects"])
        if eff == w or eff <= w or w <= eff:
            continue
        if not e.get("plausible", True) or e.get("remaining") or e.get("newly_significant"):
            continue
        if e.get("assessment") != "explains":
            continue
        d = e["gap_region_ms_with"] - ms_w
        if d <= 2 * math.hypot(_se(ms_w, neff_region), _se(e["gap_region_ms_with"], neff_region)):
            out.append(e)
    return out


def separating_condition(r_a, r_b, s, data, cond, regimes) -> dict:
    """Where the two fits' residuals (hence their predictions) differ most: regime and bins."""
    c = data.centres
    d2 = np.sum(((r_a - r_b) / s) ** 2, axis=1)
    cells = []
    reg_c = regimes[c]
    for rg in REGIMES:
        m = reg_c == rg
        if m.sum() >= 10:
            cells.append((float(d2[m].mean()), f"regime {rg}", int(m.sum())))
    var = {"airspeed_mps": cond["airspeed"], "pitch_deg": np.degrees(cond["pitch"])}
    for name, v in var.items():
        edges = BINS[name]
        vc = v[c]
        for a, b in zip(edges[:-1], edges[1:]):
            m = (vc >= a) & (vc < b)
            if m.sum() >= 10:
                cells.append((float(d2[m].mean()), f"{name.split('_')[0]} {a}..{b} {name.split('_')[1]}",
                              int(m.sum())))
    if not cells:
        return {}
    cells.sort(reverse=True)
    best = cells[0]
    return {"condition": best[1], "prediction_difference_ms": best[0], "n_samples": best[2],
            "all": [{"condition": x[1], "prediction_difference_ms": x[0], "n_samples": x[2]} for x in cells[:6]],
            "advice": (f"their predictions differ most in {best[1]} (mean squared difference {best[0]:.3g} floors "
                       f"over {best[2]} samples): a flight with more of that condition would separate them")}
