"""The gap after the best candidate: held-out RMS by channel and regime, significance after, rollouts."""
from __future__ import annotations

import math
import time

import numpy as np

from tailsitter_opt.diagnosis.channels import REGIMES, channel_units, channels_for
from tailsitter_opt.diagnosis.floors import gap_stats
from tailsitter_opt.diagnosis.rollouts import rollout_errors
from tailsitter_opt.diagnosis.stages import GapAfter

__all__ = ["gap_after"]


def _by_regime(fwin, r0, s, data, regimes, chans):
    te = data.test
    reg_c = regimes[data.centres]
    per_reg = {}
    for rg in REGIMES:
        m = np.zeros(r0.shape[0], bool)
        m[te] = True
        m &= reg_c == rg
        if m.sum() < 10:
            continue
        per_reg[rg] = {"before": {c: float(np.mean((r0[m, j] / s[j]) ** 2)) for j, c in enumerate(chans)},
                       "after": {c: float(np.mean((fwin.r_heldout[m, j] / s[j]) ** 2)) for j, c in enumerate(chans)}}
    return per_reg


def gap_after(ev, top, fwin, explained, rollouts=True) -> GapAfter:
    """The gap after the best fit ``fwin`` (ranking row ``top``) against the evidence ``ev``
    (:class:`~tailsitter_opt.diagnosis.stages.Evidence`), with the rollouts if ``rollouts``."""
    if fwin is None:
        return GapAfter({})
    base, r0, fl, gapf, data, st = ev.base, ev.r0, ev.floors, ev.gap, ev.data, ev.settings
    s = fl.s
    te = data.test
    chans = channels_for(data.n_rotors)
    units = channel_units(data.n_rotors)
    out = {"effects": top.effects, "applied": explained, "identifiable": bool(top.identifiable),
           "heldout_rmse_before": math.sqrt(gapf.base_ms_test), "heldout_rmse_after": fwin.test_rmse,
           "share": top.share, "excess_explained": top.excess_explained,
           "by_channel": {c: {"before_rms": float(np.sqrt(np.mean(r0[te, j] ** 2))),
                              "after_rms": float(np.sqrt(np.mean(fwin.r_heldout[te, j] ** 2))),
                              "unit": units[c]} for j, c in enumerate(chans)},
           "by_regime_ms_ratio": _by_regime(fwin, r0, s, data, gapf.regimes, chans)}
    _, _, siga = gap_stats(fwin.r, s, fl.neff, np.arange(r0.shape[0]), st)
    out["significant_channels_after"] = [c for c, g in zip(chans, siga) if g]
    if not rollouts:
        return GapAfter(out)
    t1 = time.perf_counter()
    out["rollout_before"] = rollout_errors(base, base.p0, data, st)
    z_of = None
    if fwin.evaluator.nz:
        _, z_of = fwin.evaluator.G(fwin.p)
    out["rollout_after"] = rollout_errors(fwin.model, fwin.p, data, st, z_of=z_of)
    return GapAfter(out, time.perf_counter() - t1)
