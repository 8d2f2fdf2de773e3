"""Sim-to-real gap diagnosis: where the model misses a flight log, which unmodelled effect
explains it, and how far the gap shrinks once that effect is added.

>>> import tailsitter_opt as tso
>>> res = tso.diagnose("flight.csv", tso.load_vehicle())      # doctest: +SKIP
>>> print(res.summary())                                        # doctest: +SKIP

Method
------
Equation error (where the gap lies, and the fits)
    The measured derivatives of velocity (NED), body rates and rotor speeds are taken with a
    *modulating function*: a Hann window ``h`` of width ``window_s`` (default 0.15 s, a low-pass
    with its first zero near 1 / (0.5 window) ~ 13 Hz): ``D_k = -sum_j h'(tau_j) x_{k+j} dt``.
    The model's derivatives ``f(x_j, u_j, w_j, p)`` (the model's own CasADi function, one call per
    sample) are smoothed by the same window, ``P_k = sum_j h(tau_j) f_j dt``.  By integration by
    parts ``D_k = P_k`` exactly for a perfect model and noise-free data (up to quadrature error),
    so no numerical differentiation of noisy data and no phase lag between the two.  The inputs
    are taken as held over each sample interval (zero-order hold): sample ``k`` uses the mean of
    ``u_{k-1}`` and ``u_k``, which is the trapezoid rule for the piecewise-constant input.
    The residuals are expressed as physical forces and moments:

    * ``F_x, F_y, F_z`` [N]: ``m R_k^T (D_v - P_v)``, body axes;
    * ``M_x, M_y, M_z`` [N m]: ``I (D_omega - P_omega)``, body axes;
    * ``Q_1..Q_n`` [N m]: ``I_r (D_sigma - P_sigma)``, the unexplained torque on each of the
      vehicle's ``n`` rotors (:func:`~tailsitter_opt.diagnosis.channels.channels_for`).

Noise level and the "no significant gap" test
    The white-noise level of each logged state is estimated from its fourth difference (robust:
    median absolute deviation; a fourth difference removes any cubic trend).  A fresh draw of
    that noise is added to the logged states and pushed through the residual computation
    (``n_noise_draws`` times): the spread gives each channel's noise floor ``s_c`` [N or N m]
    and, from its autocorrelation, the effective number of independent samples ``n_eff``.
    A channel has a *significant gap* when ``F_c = mean(r_c^2) / s_c^2`` exceeds 1 by more than
    ``z_threshold`` standard errors (``sqrt(2 / n_eff)``, one-sided; default 4, i.e. p < 3e-5
    per channel, Bonferroni-safe over the channels) AND by more than ``min_excess`` (default
    0.15: the gap's mean square at least 15 % of the noise's, so that quadrature error and
    slightly coloured noise do not count).  The test runs on all data and again on each regime
    (hover, transition, cruise) and near the ground (CG below ``near_ground_m``), each subset
    with its own noise floor from the same draws (noise propagates differently in each regime).
    Assumption: the logged states' noise is white; an estimator's low-frequency error would be
    seen as gap.

Resolution floor (clean logs)
    The noise floor alone is ~0 for simulator logs and tiny for very clean ones, and the method
    has its own error: quadrature of the window integrals and dynamics within a sample interval
    (e.g. a rotor spinning up during one 8 ms hold).  That error is *measured*: the nominal model
    is re-integrated (its own RK4 step) from the logged states over short overlapping segments
    (``4 K + 1`` samples, restarted from the log so the copy stays on the flown trajectory) under
    the logged held inputs and winds; that synthetic copy is exactly consistent with the nominal
    model, and its residual after the same filtering is the method's resolution ``s_res``
    (:func:`~tailsitter_opt.diagnosis.floors.resolution_floor`).  The floor of every test, score and normalisation is
    ``s^2 = s_noise^2 + s_res^2`` (per channel, and per subset for the subset tests): a gap is
    significant only above both.  For noisy logs ``s_res`` is negligible.

Input timing
    The equation error assumes each logged input is held until the next row.  When the log's
    sidecar gives a control rate faster than the log's sample rate, the controller changed the
    inputs between rows, unlogged: the equation error is biased (mostly in ``Q_1..Q_n``) and a
    gap may be spurious.  The diagnosis then warns (``UserWarning`` and a note), records it in
    ``gap["input_hold"]`` and marks a significant verdict as unreliable.

Candidates, fits and scores
    The held-out split is by operating condition (:mod:`.split`, ``heldout_by``): by default each
    regime (hover, transition, cruise) with enough data is left out in turn and predicted by the
    fit on the others (leave one regime out; each fold one Gauss-Newton step from the pooled fit
    on all regimes, whose parameters are reported); ``blocks``: one ``segment_s`` block in three of
    each regime; ``time``: the last third of each piece.  For each
    candidate effect a model ``Model(vehicle, effects=[candidate])`` is built and its parameters
    fitted on the training rows: bounded nonlinear least squares on the floor-normalised
    residuals (scipy's trust-region-reflective solver) with the exact Jacobian from CasADi.
    Effect states (e.g. a motor lag) are propagated along the log with the model's own RK4 step,
    with enough sub-steps per log interval to be stable at the stiffest rate the parameter bounds
    allow (``h |lambda| <= 2``; a 4 Hz log and a 10 ms lag need 13 instead of 2), and start at
    their steady values at the start of each piece.
    The parameter covariance is the heteroscedasticity and autocorrelation consistent
    (Newey-West) sandwich, so the intervals (95 %, +-1.96 sd) account for the correlation the
    window filter puts between neighbouring samples.  A parameter is flagged *not identifiable*
    when its interval is wider than half its bound range, or the scaled Jacobian is rank
    deficient.  Noise in the logged states biases the fit (errors in variables); this is
    estimated by SIMEX with one extra noise level (a fresh noise draw, one Gauss-Newton step;
    Cook & Stefanski 1994): the reported ``value`` is the bias-corrected estimate, ``fitted`` the
    least-squares one (used for re-simulation), and the bias is added to the interval's spread.
    Candidates are scored on the held-out rows (each predicted by a fit that did not train on
    it), in the *gap region* (the significant channels,
    on all data or, if the gap is local, in the subset where it is largest), and ranked by the
    normalised residual mean square there: ``share = 1 - RMSE_with / RMSE_without`` (the issue's
    measure) and the noise-corrected ``excess_explained = 1 - (MS_with - 1) / (MS_without - 1)``
    (capped at 1), MS the mean square of the floor-normalised residual.  A candidate *explains* the gap when
    the gap is significant and ``excess_explained >= explain_threshold`` (0.5).  When no single
    candidate does, pairs of the best ``n_pair_candidates`` are fitted jointly.  Each entry has an
    ``assessment``: ``explains``, ``explains part``, ``no improvement``, ``worsens the fit`` (held-out
    RMSE up by more than 1 % and MS up by more than ``min_excess`` floors) or, when there is no
    significant gap, ``no significant gap to explain``.  When most candidates worsen the fit, a
    note says the gap may be an artefact of the data rather than a missing effect.

What the fit leaves behind, several effects, characterisation, ambiguity
    Every fit is judged per channel and regime on the held-out rows, each channel against its own
    floor (:mod:`.scoring`): which cells stay significant, which become newly significant, and the
    per-channel excess explained (their mean is the channel score: no channel swamps another).
    Parameters have plausible ranges (:class:`~tailsitter_opt.model.effects.Parameter`); a fit
    outside them is reported as implausible and never explains.  Forward selection
    (:mod:`.selection`) adds effects while cells remain and an addition helps where it acts.  What
    is still left is characterised by sparse regression on a dictionary of physical regressors
    (:mod:`.characterise`) into an Effect the user can add and fly; explanations that fit equally
    well are named with the flight condition that would separate them (:mod:`.ambiguity`).  The
    verdict (:mod:`.verdict`) is ``no_gap``, ``explained``, ``ambiguous``, ``partly_explained`` or
    ``unexplained``; it never says "explained" while a significant cell remains.

Rollouts
    From logged states, the model is rolled out open loop under the logged inputs and winds
    for each horizon (0.1, 0.5, 1 s) from start points every ``rollout_stride_s`` in the
    held-out blocks; errors in position [m], velocity [m/s], attitude [rad] (angle of the
    error rotation), rates [rad/s] and rotor speeds [rad/s].  A tail-sitter is open-loop
    unstable, so long-horizon errors grow even for a perfect model with noisy initial states;
    they are reported before and after, not used for ranking.

Stages
    :func:`diagnose` runs residuals (:mod:`.equation_error`) -> floors (:mod:`.floors`) ->
    locate (:mod:`.locate`) -> rank (:mod:`.fit`) -> rollouts (:mod:`.rollouts`) -> result
    (:mod:`.result`); each stage returns a small frozen dataclass.

Speed
    The linear algebra of the diagnosis is on small matrices (a few parameters, tens of thousands
    of rows): it runs with one BLAS thread (``threadpoolctl``); a threaded OpenBLAS spent more time
    synchronising than computing (the 60 s, 100 Hz benchmark log: 21.0 s CPU with 2 threads, 13.5 s
    with one, measured in the same minute).

Wind
    Wind columns ``wind_n/e/d`` are used when the log has them (the simulator writes the true
    wind); otherwise still air is assumed and the report says so.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from tailsitter_opt.diagnosis.after import gap_after
from tailsitter_opt.diagnosis.ambiguity import rivals, separating_condition, trim_separation
from tailsitter_opt.diagnosis.channels import CHANNELS, REGIMES
from tailsitter_opt.diagnosis.characterise import characterise_remaining
from tailsitter_opt.diagnosis.data import LogData, as_log, as_vehicle, input_hold
from tailsitter_opt.diagnosis.equation_error import Evaluator, residual_channels
from tailsitter_opt.diagnosis.fit import ranking_entry
from tailsitter_opt.diagnosis.floors import compute_floors
from tailsitter_opt.diagnosis.gap import conditions, find_gap
from tailsitter_opt.diagnosis.rank import rank_candidates
from tailsitter_opt.diagnosis.result import DiagnosisResult
from tailsitter_opt.diagnosis.scoring import Scorer
from tailsitter_opt.diagnosis.settings import DiagnosisSettings
from tailsitter_opt.diagnosis.split import split_labels
from tailsitter_opt.diagnosis.verdict import decide
from tailsitter_opt.model.dynamics import Model
from tailsitter_opt.model.effects import Effect
from tailsitter_opt.model.effects_library import InputDelay, library

__all__ = ["diagnose", "DiagnosisResult", "DiagnosisSettings", "CHANNELS", "REGIMES"]


@dataclass(frozen=True)
class _Prepared:
    """The inputs made concrete: log, vehicle, candidate effects, nominal model, prepared data, notes."""
    vehicle: object
    cands: list
    base: Model
    data: LogData
    hold: dict | None
    notes: tuple


def _candidates(candidates, vehicle) -> list:
    if candidates is None:
        return library(vehicle=vehicle) + [InputDelay(n_rotors=vehicle.n_rotors)]
    cands = []
    for c in candidates:
        if isinstance(c, str):
            cands.extend([InputDelay(n_rotors=vehicle.n_rotors)] if c == "input_delay"
                         else library([c], vehicle=vehicle))
        elif isinstance(c, Effect):
            cands.append(c)
        else:
            raise TypeError(f"candidates must be Effect instances or library names, got {type(c).__name__}")
    names = [c.name for c in cands]
    if len(set(names)) != len(names):
        raise ValueError(f"candidate names must be unique, got {names}")
    return cands


def _without_carried(cands, vehicle) -> tuple:
    """The candidates less those the vehicle file already carries (``[[effect]]``: part of the
    nominal model, at the file's values), and a note per candidate left out."""
    carried = {e.name: e for e in vehicle.effects}
    keep = [c for c in cands if c.name not in carried]
    notes = []
    for c in cands:
        if c.name in carried:
            e = carried[c.name]
            vals = ", ".join(f"{k} = {v:.4g}" for k, v in e.values.items())
            notes.append(f"{c.name}: the vehicle file carries it ([[effect]] {e.index}: {vals}), so it is part of "
                         f"the nominal model and not tried again as a candidate (to re-fit it, remove its "
                         f"[[effect]] table)")
    if cands and not keep:
        raise ValueError(f"every candidate ({', '.join(c.name for c in cands)}) is an effect the vehicle file "
                         f"already carries; name others with --candidates")
    return keep, notes


def _prepare(log, vehicle, candidates, st) -> _Prepared:
    vehicle = as_vehicle(vehicle)
    log = as_log(log, vehicle)
    cands, carried_notes = _without_carried(_candidates(candidates, vehicle), vehicle)
    base = Model(vehicle)
    data = LogData(log, base, st)
    notes = ([] if data.rotor_estimate is None else [data.rotor_estimate.note]) + carried_notes
    hold = input_hold(log, data.dt)
    if hold is not None and not hold["held"]:
        warnings.warn(hold["message"], UserWarning, stacklevel=3)
        notes.append(hold["message"])
    if not data.has_wind:
        notes.append("the log has no wind columns: still air assumed")
    if len(data.pieces) > 1:
        notes.append(f"{len(data.pieces) - 1} gap(s) in time: the log is treated as {len(data.pieces)} "
                     f"separate pieces (no window or rollout spans a gap)")
    return _Prepared(vehicle, cands, base, data, hold, tuple(notes))


def _ambiguity(rk, fl, gapf, data, st):
    """Rivals of the selected explanation and, for each, the conditions that would separate them:
    on the logged regimes and bins, and on the trim curve (:mod:`.ambiguity`).  Returns
    ``(rivals, separation of the first rival (logged, with ``trim_curve``), separations of each)``."""
    sel = rk.selection
    if not (st.ambiguity and sel.entry is not None and not sel.entry["remaining"]):
        return [], None, []
    n_region = float(np.mean(fl.neff)) * gapf.region[0].size / max(data.centres.size, 1)
    rv = rivals(sel.entry, rk.entries, n_region)
    seps = []
    for e in rv:
        other = rk.fits.get(tuple(e["effects"]))
        if other is None:
            seps.append(None)
            continue
        sep = separating_condition(sel.fit.r, other.r, fl.s, data, gapf.cond, gapf.regimes) or {}
        sep["trim_curve"] = trim_separation(sel.fit, other, fl.s, data, fl, st)
        seps.append(sep)
    return rv, (seps[0] if seps else None), seps


def _uninformed_notes(fit) -> list:
    """Leave one regime out: the selected fit's parameters that the other regimes do not inform
    (their held-out score in that regime uses the pooled value: not validated out of regime)."""
    out = []
    for f in (fit.folds or []) if fit is not None else []:
        if f["uninformed"]:
            out.append(f"leaving {f['regime']} out, the other regimes do not inform {', '.join(f['uninformed'])}: "
                       f"its held-out score in {f['regime']} uses the value fitted with {f['regime']} "
                       f"(not validated outside that regime)")
    return out


def _split(data, base, st):
    cond, regimes = conditions(data, base, st)
    lab, desc, folds = split_labels(data, regimes, st)
    if folds is not None:
        data.set_folds(lab, folds)
    elif lab is not None:
        data.set_label(lab)
    desc.update(n_train=int(data.train.size), n_heldout=int(data.test.size))
    return cond, regimes, desc


def diagnose(log, vehicle=None, candidates=None, *, settings: DiagnosisSettings | None = None,
             rollouts: bool = True, progress: bool = False, **kw) -> DiagnosisResult:
    """Diagnose the sim-to-real gap of a flight log.

    Parameters
    ----------
    log : FlightLog or path
        A flight log in the documented format (:mod:`tailsitter_opt.io.flightlog`), or a ``.ulg``
        PX4 log (converted with :func:`tailsitter_opt.io.ulog.read_ulog`).
    vehicle : Vehicle or path, optional
        The nominal vehicle (default: the built-in one).
    candidates : sequence of Effect or str, optional
        The candidate effects (instances, or library names, or ``"input_delay"``); default the
        whole library (:func:`tailsitter_opt.model.effects_library.library`) and the input delay.
        Any user :class:`Effect` works.
    settings : DiagnosisSettings, optional
        Tuning; keyword arguments ``**kw`` override its fields (e.g. ``heldout_by="time"``).
    rollouts : bool
        Compute the multi-step rollout errors (before and after).
    progress : bool
        A progress bar on stderr.
    **kw
        Fields of :class:`DiagnosisSettings` to override.

    Returns
    -------
    DiagnosisResult
    """
    st = (settings or DiagnosisSettings()).replace(**kw)
    with threadpool_limits(limits=1, user_api="blas"):     # small matrices: threaded BLAS only spins
        return _diagnose(log, vehicle, candidates, st, rollouts, progress)


def _diagnose(log, vehicle, candidates, st, rollouts, progress) -> DiagnosisResult:
    T0 = time.perf_counter()
    pre = _prepare(log, vehicle, candidates, st)
    data, base = pre.data, pre.base
    notes = list(pre.notes)
    # residuals -> floors -> split -> locate
    ev0 = Evaluator(base, data)
    r0 = residual_channels(data, base, ev0.G(base.p0)[0])
    fl = compute_floors(data, ev0, r0, st)
    cond, regimes, split = _split(data, base, st)
    gapf = find_gap(data, base, r0, fl, st, pre.hold, cond, regimes)
    gapf.gap["log_import"] = (data.log.meta or {}).get("import")     # a PX4 import's per-signal table
    scorer = Scorer(data, fl, r0, gapf.subsets, gapf.sig, gapf.region, st)
    timing = {"prepare_s": time.perf_counter() - T0}
    # rank and select -> characterise -> ambiguity -> verdict
    rk = rank_candidates(pre.cands, pre.vehicle, data, r0, fl, gapf, st, scorer, progress=progress)
    timing["fits_s"] = time.perf_counter() - T0 - timing["prepare_s"]

    def make_entry(f):
        return ranking_entry(f, gapf.base_ms_test, r0, data, fl.s, st, gapf.region, gapf.significant, scorer)

    sel = rk.selection
    char, char_eff = ((), ())
    left = sel.entry["remaining"] if sel.entry is not None else scorer.remaining(r0)
    if st.characterise and gapf.significant and left:
        char, char_eff = characterise_remaining(sel, left, r0, pre.vehicle, data, fl, st, make_entry)
    rv, sep, seps = _ambiguity(rk, fl, gapf, data, st)
    vd = decide(rk.entries, sel, gapf.significant, gapf.where["headline"], st, pre.hold, rv, sep, char)
    notes += list(vd.notes) + _uninformed_notes(sel.fit)
    timing["open_world_s"] = time.perf_counter() - T0 - timing["prepare_s"] - timing["fits_s"]
    # rollouts and the gap after the selected effects (or the best candidate)
    top = sel.entry or (rk.entries[0] if rk.entries else None)
    fwin = sel.fit or (rk.fits.get(tuple(top["effects"])) if top else None)
    after, t_roll = gap_after(top, fwin, vd.explained, base, r0, fl, gapf, data, st, rollouts)
    where = gapf.where
    if t_roll is not None:
        where["rollout"] = after["rollout_before"]
        timing["rollouts_s"] = t_roll
    timing["total_s"] = time.perf_counter() - T0
    extra = {"residual": r0, "noise": fl.s, "centres": data.centres, "t": data.t, "regimes": gapf.regimes,
             "test": data.test, "residual_after": fwin.r if fwin is not None else None}
    open_world = {"verdict_kind": vd.kind, "selection": sel, "rivals": rv, "separation": sep, "separations": seps,
                  "characterised": char, "characterised_effects": char_eff, "split": split}
    return DiagnosisResult(gap=gapf.gap, where=where, ranking=rk.entries, gap_after=after, verdict=vd.text,
                           explained=vd.explained, winner=vd.winner, settings=dict(st.__dict__), timing=timing,
                           notes=notes, fits=rk.fits, extra=extra, open_world=open_world)
