"""Readable report of a sim-to-real diagnosis: Markdown with PNG plots, plus the JSON.

``write_report(result, directory)`` writes ``report.md``, ``diagnosis.json``,
``residuals.png`` (residual channels over time, before and after the winning effect),
``ranking.png`` (held-out share of each candidate), ``regimes.png`` (gap by channel and regime)
and ``rollout.png`` (rollout errors by horizon).  Existing files are only replaced with
``force=True``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tailsitter_opt._backend import to_jsonable
from tailsitter_opt.diagnosis.channels import REGIMES
from tailsitter_opt.io.ulog import signal_table_markdown

__all__ = ["write_report"]

_FILES = ("report.md", "diagnosis.json", "residuals.png", "ranking.png", "regimes.png", "rollout.png")


def _fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}g}"
    return str(v)


def write_report(result, directory, force: bool = False) -> Path:
    """Write the report of a :class:`~tailsitter_opt.diagnosis.DiagnosisResult` into ``directory``.

    Parameters
    ----------
    result : DiagnosisResult
    directory : str or Path
        Created if needed.
    force : bool
        Replace existing report files.

    Returns
    -------
    Path
        The path of ``report.md``.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    clash = [f for f in _FILES if (d / f).exists()]
    if clash and not force:
        raise FileExistsError(f"{d}: {clash} exist; pass force=True (CLI: --force) to replace them")
    (d / "diagnosis.json").write_text(json.dumps(to_jsonable(result.to_dict()), indent=1))
    _plot_residuals(result, d)
    _plot_ranking(result, d)
    _plot_regimes(result, d)
    _plot_rollouts(result, d)
    out = d / "report.md"
    out.write_text("\n".join(_markdown(result)))
    return out


def _winner(result) -> str:
    return "+".join(result.gap_after.get("effects", [])) or "-"


def _plot_residuals(result, d):
    """Residual channels over time, before and after the selected effects (or the closest fit), regimes shaded."""
    import matplotlib.pyplot as plt
    ex = result.extra
    r0, cidx, t = ex["residual"], ex["centres"], ex["t"]
    ra = ex.get("residual_after")
    tc = t[cidx]
    regimes = ex["regimes"][cidx]
    chans = list(result.gap["channels"])
    groups = [("force [N]", [0, 1, 2]), ("moment [N m]", [3, 4, 5]),
              ("rotor torque [N m]", list(range(6, len(chans))))]
    fig, axes = plt.subplots(len(groups), 1, figsize=(11, 8), sharex=True)
    colours = {"hover": "#dde8f7", "transition": "#f7efdd", "cruise": "#e0f2e0"}
    jump = np.diff(tc, prepend=tc[0]) > 2 * result.gap["dt"]
    for ax, (lab, idx) in zip(axes, groups):
        for rg, col in colours.items():
            m = regimes == rg
            if m.any():
                ax.fill_between(tc, 0, 1, where=m, color=col, transform=ax.get_xaxis_transform(), step="mid",
                                linewidth=0, label=rg if ax is axes[0] else None)
        for j in idx:
            ax.plot(tc, np.where(jump, np.nan, r0[:, j]), lw=0.7, label=f"{chans[j]} before")
            if ra is not None:
                ax.plot(tc, np.where(jump, np.nan, ra[:, j]), lw=0.7, ls="--", label=f"{chans[j]} after")
        ax.set_ylabel(lab)
        ax.legend(fontsize=6, ncol=4, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"equation-error residuals (before: nominal model; after: with {_winner(result)})")
    fig.tight_layout()
    fig.savefig(d / "residuals.png", dpi=110)
    plt.close(fig)


def _plot_ranking(result, d):
    import matplotlib.pyplot as plt
    rk = result.ranking
    fig, ax = plt.subplots(figsize=(8, 0.35 * max(len(rk), 3) + 1.2))
    names = [e.name for e in rk][::-1]
    ax.barh(names, [e.excess_explained for e in rk][::-1], color="#4a7bb7", label="excess explained")
    ax.barh(names, [e.share for e in rk][::-1], color="#e08a3c", height=0.4, label="share (1 - RMSE ratio)")
    ax.axvline(result.settings["explain_threshold"], color="k", ls=":", lw=1)
    lowest = min([e.excess_explained for e in rk] + [e.share for e in rk] + [0])
    ax.set_xlim(max(-1.0, min(-0.1, lowest - 0.05)), 1.05)     # a share below -1 (fit much worse) is cut at -1
    ax.set_xlabel("held-out share of the gap")
    if not result.significant:
        ax.set_title("no significant gap: the shares measure fitting noise only", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(d / "ranking.png", dpi=110)
    plt.close(fig)


def _plot_regimes(result, d):
    import matplotlib.pyplot as plt
    chans = list(result.gap["channels"])
    byr = result.where["by_regime"]
    rgs = [rg for rg in REGIMES if rg in byr]
    after = result.gap_after.get("by_regime_ms_ratio", {})
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for ax, title, src in ((axes[0], "before (all data)", {rg: byr[rg]["ms_ratio"] for rg in rgs}),
                           (axes[1], f"after, held out ({_winner(result)})", {rg: after[rg]["after"] for rg in after})):
        rr = [rg for rg in rgs if rg in src]
        M = np.array([[src[rg][c] for c in chans] for rg in rr]) if rr else np.zeros((0, len(chans)))
        im = ax.imshow(np.log10(np.maximum(M, 1e-3)) if M.size else np.zeros((1, len(chans))), aspect="auto",
                       cmap="magma_r", vmin=0, vmax=max(1.0, float(np.log10(max(M.max(), 1))) if M.size else 1))
        ax.set_xticks(range(len(chans)), chans, fontsize=7)
        ax.set_yticks(range(len(rr)), rr)
        ax.set_title(title, fontsize=9)
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                ax.text(j, i, f"{M[i, j]:.2g}", ha="center", va="center", fontsize=6)
        fig.colorbar(im, ax=ax, label="log10 MS / noise MS")
    fig.tight_layout()
    fig.savefig(d / "regimes.png", dpi=110)
    plt.close(fig)


_QTY = [("position_m", "position [m]"), ("velocity_mps", "velocity [m/s]"), ("attitude_rad", "attitude [rad]"),
        ("rates_radps", "rates [rad/s]")]


def _plot_rollouts(result, d):
    import matplotlib.pyplot as plt
    rb, ra_ = result.gap_after.get("rollout_before"), result.gap_after.get("rollout_after")
    fig, axes = plt.subplots(1, 4, figsize=(12, 2.8))
    if rb:
        hs = [h for h in rb if rb[h]]
        for ax, (k, lab) in zip(axes, _QTY):
            ax.plot([float(h) for h in hs], [rb[h].get(k, np.nan) for h in hs], "o-", label="nominal")
            if ra_:
                ax.plot([float(h) for h in hs], [ra_[h].get(k, np.nan) if ra_.get(h) else np.nan for h in hs],
                        "s--", label=f"with {_winner(result)}")
            ax.set_xlabel("horizon [s]")
            ax.set_title(lab, fontsize=9)
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(d / "rollout.png", dpi=110)
    plt.close(fig)


def _md_gap(result) -> list:
    g = result.gap
    L = ["## The gap", "",
         f"{g['n_samples']} samples at {1 / g['dt']:.0f} Hz; {g['filter']}; {g['n_train']} training and "
         f"{g['n_heldout']} held-out residual samples.  Test: {g['test']}.", "",
         "| channel | RMS | noise floor | resolution floor | MS / floor MS | z | significant |",
         "|---|---|---|---|---|---|---|"]
    for c, v in g["channels"].items():
        L.append(f"| {c} [{v['unit']}] | {v['rms']:.3g} | {v['noise']:.3g} | {_fmt(v.get('resolution'))} | "
                 f"{v['ms_ratio']:.3g} | {v['z']:.3g} | {'yes' if v['significant'] else ''} |")
    return L + _md_noise_model(g.get("noise_model"))


def _md_noise_model(nm) -> list:
    """The noise model the floors assumed, and why (``gap['noise_model']``)."""
    if not nm:
        return []
    L = ["", f"**Noise model: {nm['kind']}** ({nm['source']}).  {nm['why']}."]
    col = {k: v for k, v in nm["states"].items() if v["spectrum"] != "white"}
    if col:
        L.append("Low-passed: " + ", ".join(
            f"{k} ({v['spectrum']}, {v['bandwidth_hz']:.3g} Hz, order {v['order']}, std {v['std']:.3g})"
            for k, v in col.items()) + ".")
    ch = nm.get("channels") or {}
    if ch:
        L.append("Correlation time of each channel's noise residual (from the effective sample count): "
                 + ", ".join(f"{c} {v['correlation_time_s'] * 1e3:.0f} ms" for c, v in ch.items()) + ".")
    return L


def _md_where(result) -> list:
    chans = list(result.gap["channels"])
    h = result.where.get("headline", {})
    L = ["", "## Where it lies", ""]
    if result.significant:
        L += [f"Largest in **{h.get('channel')}** (then {', '.join(h.get('channels', [])[1:]) or '-'}), "
              f"mostly during **{h.get('regime')}**.", ""]
    else:
        L += ["No channel has a significant gap: the residual is at the noise and resolution floor "
              "everywhere (the table below shows how close).", ""]
    L += ["![residuals](residuals.png)", "", "![regimes](regimes.png)", "",
          "| regime | seconds | " + " | ".join(chans) + " |", "|---|---|" + "---|" * len(chans)]
    for rg, v in result.where["by_regime"].items():
        L.append(f"| {rg} | {v['seconds']:.1f} | " + " | ".join(f"{v['ms_ratio'][c]:.3g}" for c in chans) + " |")
    L += ["", "(mean square of the residual over the floor's, noise and resolution combined; 1 = floor only)", ""]
    wt = result.where.get("whiteness", {})
    if wt:
        L += ["Whiteness (residual decimated by the window; Ljung-Box, 10 lags): "
              + ", ".join(f"{c} {'white' if v['white'] else 'coloured'} (p={v['p_value']:.2g})"
                          for c, v in wt.items()), ""]
    cc = result.where.get("cross_correlation", {})
    if result.significant and cc and h.get("channel") in cc:
        row = cc[h["channel"]]
        top = sorted(((abs(v), k, v) for k, v in row.items() if not k.startswith("rotor_acceleration_best")),
                     reverse=True)[:5]
        L += [f"Strongest correlations of {h['channel']}: " + ", ".join(f"{k} {v:+.2f}" for _, k, v in top)
              + f"; best lag against rotor acceleration {row['rotor_acceleration_best_lag_s']:+.3f} s.", ""]
    return L


def _md_param(q) -> str:
    nm = q["name"].split(".", 1)[-1]
    s = f"{nm} = {q['value']:.4g} [{q['ci95'][0]:.4g}, {q['ci95'][1]:.4g}] {q['unit']}"
    if not q["identifiable"]:
        s += " (not identifiable)"
    if q.get("at_bound"):
        s += " (at bound)"
    if q.get("plausible") is False:
        s += " (implausible)"
    return s


def _md_ranking(result) -> list:
    L = ["## Which effect", "", "![ranking](ranking.png)", "",
         "| rank | effect(s) | held-out share | excess explained | assessment | parameters (95 % CI) |",
         "|---|---|---|---|---|---|"]
    for i, e in enumerate(result.ranking, 1):
        ps = "; ".join(_md_param(q) for q in e.parameters)
        L.append(f"| {i} | {e.name} | {e.share:.3f} | {e.excess_explained:.3f} | {e.assessment} | {ps} |")
    return L


def _md_after(result) -> list:
    ga = result.gap_after
    if not ga:
        return []
    applied = ("" if ga["applied"] else ", the closest fit, not explaining" if ga.get("identifiable", True)
               else ", the closest fit, not explaining and not identifiable on this log")
    L = ["", f"## How far it shrinks ({'+'.join(ga['effects'])}{applied})",
         "", f"Held-out normalised RMSE {ga['heldout_rmse_before']:.3g} -> {ga['heldout_rmse_after']:.3g}; "
         f"significant channels after: {', '.join(ga['significant_channels_after']) or 'none'}.", "",
         "| channel | RMS before | RMS after |", "|---|---|---|"]
    for c, v in ga["by_channel"].items():
        L.append(f"| {c} [{v['unit']}] | {v['before_rms']:.3g} | {v['after_rms']:.3g} |")
    if ga.get("rollout_before"):
        L += ["", "![rollout](rollout.png)", "", "| horizon [s] | position [m] | velocity [m/s] | attitude [rad] | "
              "rates [rad/s] |", "|---|---|---|---|---|"]
        for hz, v in ga["rollout_before"].items():
            a = (ga.get("rollout_after") or {}).get(hz) or {}
            if v:
                L.append(f"| {hz} | " + " | ".join(f"{_fmt(v.get(k))} -> {_fmt(a.get(k))}" for k, _ in _QTY) + " |")
    return L


_KIND_WORDS = {
    "no_gap": "There is no significant gap: the model matches the log to within the noise and the method's resolution.",
    "explained": "The gap is explained: with the effects below, no channel stays significant on held-out data.",
    "ambiguous": "The gap is explained, but the log cannot tell the explanations below apart.",
    "partly_explained": "The gap is only partly explained: the effects below help, but the cells listed remain.",
    "unexplained": "No candidate explains the gap.",
}


def _md_findings(result) -> list:
    L = ["## What the diagnosis found", "", _KIND_WORDS.get(result.verdict_kind, ""), ""]
    sp = result.split
    if sp:
        L += [f"Held-out split: {sp.get('description', sp.get('by'))}.", ""]
    if result.verdict_kind == "no_gap":
        return L
    eb = [e for e in result.explained_by if not e["characterised"]]
    if eb:
        L += ["Effects found (the channels each explains):", ""]
        L += [f"- **{e['effect']}**: {', '.join(e['channels']) or '-'}" for e in eb] + [""]
    for a in result.alternatives:
        L += [f"- Equally good: **{'+'.join(a['effects'])}**. On the logged data: {a.get('advice') or '-'}"]
        tc = a.get("trim_curve") or {}
        if tc.get("advice"):
            L += [f"  On the trim curve: {tc['advice']}."]
    if result.alternatives:
        L.append("")
    if result.remaining:
        L += ["What is left (held out; mean square over the channel's own floor):", "",
              "| channel | regime | ratio to floor |", "|---|---|---|"]
        L += [f"| {c['channel']} | {c['regime']} | {c['ratio_to_floor']:.3g} |" for c in result.remaining[:12]] + [""]
    for c in result.characterised:
        if c.get("terms"):
            L += [f"Characterised residual in {c['channel']} (an Effect to add and fly, "
                  f"`result.characterised_effects`):", ""]
            L += [f"- {t['reading']} (coefficient {t['coefficient']:.4g} [{t['ci95'][0]:.4g}, {t['ci95'][1]:.4g}] "
                  f"{t['unit']})" for t in c["terms"]]
            h = c.get("heldout") or {}
            if h:
                L.append(f"- held out: share {h['share']:.3f}, excess explained {h['excess_explained']:.3f}")
            L.append("")
        else:
            L += [f"- {c['reading']}", ""]
    return L


def _md_airborne(air) -> list:
    """The airborne segments used and the left-out ones (landed, disarmed, ground contact)."""
    if not air:
        return []
    rule = "land detector and arming state" if air.get("rule") == "flags" else "thrust rule (idle duties or " \
        "thrust under a fraction of the weight, at rest)"
    L = ["", "## Airborne data", "",
         f"Used {air['used_s']:.3g} s of {air['total_s']:.3g} s; left out {air['left_out_s']:.3g} s as not "
         f"airborne (by the {rule}).", "", "| segment | from [s] | to [s] | duration [s] | |", "|---|---|---|---|---|"]
    for s in air.get("used") or []:
        L.append(f"| used | {s['t0']:.3f} | {s['t1']:.3f} | {s['duration_s']:.3g} | |")
    for s in air.get("left_out") or []:
        L.append(f"| left out | {s['t0']:.3f} | {s['t1']:.3f} | {s['duration_s']:.3g} | {s['reason']} |")
    return L


def _markdown(result) -> list:
    L = ["# Sim-to-real gap diagnosis", "", f"**{result.verdict}**", ""]
    if result.notes:
        L += ["Notes: " + "; ".join(result.notes), ""]
    L += _md_findings(result) + _md_gap(result) + _md_where(result) + _md_ranking(result) + _md_after(result)
    L += _md_airborne(result.airborne)
    imp = result.gap.get("log_import")
    if imp:
        L += ["", f"## The log: PX4 ULog import ({imp.get('rate_hz', float('nan')):.4g} Hz rows)", ""]
        L += signal_table_markdown(imp)
    L += ["", f"Timing: {result.timing.get('total_s', float('nan')):.1f} s.", ""]
    return L
