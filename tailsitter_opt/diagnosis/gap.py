"""The gap of the nominal model: per-channel significance on all data and on each subset
(regimes, near the ground), where it lies, and the gap region the candidates are scored on."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tailsitter_opt.diagnosis.channels import channel_units, channels_for
from tailsitter_opt.diagnosis.floors import Floors, gap_stats
from tailsitter_opt.diagnosis.locate import flight_condition, headline, regime_labels, subsets, where

__all__ = ["GapFinding", "find_gap", "conditions"]


@dataclass(frozen=True)
class GapFinding:
    """The nominal model's gap: ``gap`` and ``where`` (the report's dicts), the per-sample
    ``regimes``, the significance mask ``sig`` (channels), the gap ``region`` (held-out rows,
    channel columns) and the held-out mean square ``base_ms_test`` of the normalised residual."""
    gap: dict
    where: dict
    regimes: np.ndarray
    sig: np.ndarray
    region: tuple
    base_ms_test: float
    subsets: dict
    cond: dict

    @property
    def significant(self) -> bool:
        return bool(self.sig.any())


def _subset_significance(r0, fl: Floors, subs, st, chans):
    sub_sig, sig = {}, np.zeros(len(chans), bool)
    for nm, idx in subs.items():
        Fs, zs, sgs = gap_stats(r0, fl.s, fl.neff, idx, st, fl.D, fl.Rr)
        sub_sig[nm] = {"significant_channels": [c for c, g in zip(chans, sgs) if g],
                       "ms_ratio": {c: float(v) for c, v in zip(chans, Fs)},
                       "z": {c: float(v) for c, v in zip(chans, zs)}, "n": int(idx.size)}
        sig = sig | sgs
    return sub_sig, sig


def _region(data, subs, sub_sig, sig, sig_all, n_ch):
    """The gap region: the significant channels, on the held-out samples of the data subset
    where they are significant (all data if significant there); scores are taken there."""
    significant = bool(sig.any())
    gch = np.flatnonzero(sig) if significant else np.arange(n_ch)
    if sig_all.any() or not significant:
        rows = np.arange(data.centres.size)
        region_name = ["all"]
    else:
        # the subset where the significant channels' excess is largest
        cand = [(max(v["ms_ratio"][c] for c in v["significant_channels"]), nm)
                for nm, v in sub_sig.items() if v["significant_channels"]]
        region_name = [max(cand)[1]]
        rows = subs[region_name[0]]
    rows = np.intersect1d(rows, data.test)
    if rows.size < 10:
        rows = data.test
    return (rows, gch), region_name


def _noise_model(fl: Floors, data, base, chans) -> dict | None:
    """The noise model the floors assumed (:meth:`~tailsitter_opt.diagnosis.floors.NoiseModel.to_dict`),
    with each channel's effective sample count and the correlation time it implies."""
    if fl.model is None:
        return None
    out = fl.model.to_dict(base.state_names[:data.nxb])
    M = max(int(data.centres.size), 1)
    out["channels"] = {c: {"n_eff": float(fl.neff[j]),
                           "correlation_time_s": float(M / max(fl.neff[j], 1e-12) * data.dt)}
                       for j, c in enumerate(chans)}
    return out


def conditions(data, base, st):
    """Per-sample flight condition (:func:`flight_condition`) and regime labels."""
    cond = flight_condition(data, base)
    return cond, regime_labels(cond, st)


def find_gap(*, data, base, r0, floors: Floors, settings, hold, cond, regimes) -> GapFinding:
    """Significance, where, headline and gap region of the nominal residual ``r0``.

    Every argument is keyword-only (the hand-off is named, not ordered).

    Parameters
    ----------
    data : LogData
        The prepared log (its train / held-out split set).
    base : Model
        The nominal model.
    r0 : ndarray (n, channels)
        The nominal residual channels [N, N m].
    floors : Floors
        Noise and resolution floors (:func:`~tailsitter_opt.diagnosis.floors.compute_floors`).
    settings : DiagnosisSettings
    hold : dict or None
        The input-hold check of the log, reported in the gap's dict.
    cond, regimes
        Per-sample flight condition and regime labels (:func:`conditions`).

    Returns
    -------
    GapFinding
    """
    fl, st = floors, settings
    chans = channels_for(data.n_rotors)
    units = channel_units(data.n_rotors)
    s = fl.s
    allidx = np.arange(r0.shape[0])
    subs = subsets(data, regimes, st)
    F, z, sig_all = gap_stats(r0, s, fl.neff, allidx, st)
    sub_sig, sig_sub = _subset_significance(r0, fl, subs, st, chans)
    sig = sig_all | sig_sub
    wh = where(data, r0, s, cond, regimes, sig, st)
    wh["headline"] = headline(wh, sig)
    base_ms_test = float(np.mean((r0[data.test] / s) ** 2))
    region, region_name = _region(data, subs, sub_sig, sig, sig_all, len(chans))
    gap = {"significant": bool(sig.any()),
           "significant_channels": [c for c, g in zip(chans, sig) if g],
           "rmse_normalised": float(math.sqrt(np.mean((r0 / s) ** 2))),
           "heldout_rmse_normalised": math.sqrt(base_ms_test),
           "channels": {c: {"rms": float(np.sqrt(np.mean(r0[:, j] ** 2))), "noise": float(fl.s_noise[j]),
                            "resolution": float(fl.s_res[j]), "floor": float(s[j]),
                            "ms_ratio": float(F[j]), "z": float(z[j]), "significant": bool(sig[j]),
                            "unit": units[c], "available": bool(data.available[j])} for j, c in enumerate(chans)},
           "test": (f"per channel, on all data and on each regime and near the ground: F = mean(r^2)/s^2 "
                    f"against the floor s^2 = s_noise^2 + s_res^2 (noise from {st.n_noise_draws} noise draws; "
                    f"resolution from the residual of a model-consistent re-integrated copy of the log); "
                    f"significant if (F-1)/se > {st.z_threshold} (se = sqrt(2/n_eff)) and F > 1 + {st.min_excess}"),
           "subsets": sub_sig,
           "gap_region": {"channels": [chans[j] for j in region[1]], "subsets": region_name,
                          "n_heldout": int(region[0].size)},
           "state_noise_estimate": {n: float(v) for n, v in zip(base.state_names[:data.nxb], fl.sx)},
           "noise_model": _noise_model(fl, data, base, chans),
           "filter": f"Hann modulating window, {2 * data.K + 1} samples ({(2 * data.K + 2) * data.dt:.3f} s)",
           "n_samples": int(data.N), "n_centres": int(r0.shape[0]), "dt": data.dt,
           "n_train": int(data.train.size), "n_heldout": int(data.test.size),
           "input_hold": hold}
    return GapFinding(gap, wh, regimes, sig, region, base_ms_test, subs, cond)
