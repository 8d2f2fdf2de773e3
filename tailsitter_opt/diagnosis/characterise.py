"""Characterising a gap no candidate explains: sparse regression of the remaining residual of a
channel on a documented dictionary of physical regressors, turned into an :class:`Effect`.

Dictionary (:data:`DICTIONARY`; SI, body axes; ``q_bar = rho V^2 / 2`` [Pa], ``V`` airspeed
[m/s], ``alpha, beta`` [rad], ``omega`` body rates [rad/s], ``sigma_i`` rotor speeds [rad/s],
``v_ax,i`` the axial inflow through rotor ``i`` [m/s]):

=================  ========================  ==================================================
term               regressor                 physical reading of its coefficient ``c``
=================  ========================  ==================================================
``const``          1                         a constant force / moment bias (CG, trim, mounting)
``qbar``           q_bar                     an aerodynamic coefficient bias (c / (S l_ref))
``qbar_alpha``     q_bar alpha               a slope error dC/dalpha (per rad)
``qbar_beta``      q_bar beta                a sideslip derivative error dC/dbeta (per rad)
``V_omega_x``      V omega_x                 roll damping C_lp = 4 c / (rho S b^2)
``V_omega_y``      V omega_y                 pitch damping C_mq = 4 c / (rho S cbar^2)
``V_omega_z``      V omega_z                 yaw damping C_nr = 4 c / (rho S b^2)
``omega_x/y/z``    omega                     a rate damping [N m s/rad] (hover)
``sigma2_sum``     sum_i sigma_i^2           a thrust-proportional term (all rotors)
``sigma2_i``       sigma_i^2                 rotor i: a torque (or thrust) coefficient error
``vax_sigma_i``    v_ax,i sigma_i            rotor i: an inflow (advance-ratio) dependence
=================  ========================  ==================================================

Force and moment channels use the airframe and rate terms and ``sigma2_sum``; a rotor channel
``Q_i`` uses ``const``, ``sigma2_i`` and ``vax_sigma_i``.  Delays are not in the dictionary: a
time-shifted input is the :class:`~tailsitter_opt.model.effects_library.InputDelay` candidate.

Method: the regressors are the model's own sensitivities (the Jacobian of the residual channel in
the term coefficients, through the same window filter), so the characterised term is exactly an
additive force, moment or rotor torque of :class:`ResidualTerms`.  Forward stepwise least squares
on the training rows picks at most ``max_terms`` terms, each kept only if the held-out mean square
of the channel drops by ``min_step_gain`` of its excess; the chosen terms are then fitted like a
candidate (jointly with any selected effects), with intervals and a held-out score.

Plausibility (:func:`vehicle_scales`, :func:`term_bound`).  A term is reported only if its
coefficient ``c`` is physically possible for the vehicle: at a plausible excursion ``x0`` of its
regressor (airspeed 30 m/s, body rate 2 rad/s, angle 1 rad, rotor speed the motors' no-load speed
``V_b / K_v``), ``|c| x0`` may not exceed the channel's authority (force: all rotors' static thrust
at that speed plus the weight; moment: that thrust on the largest rotor arm plus all rotors'
torque; rotor torque: one rotor's torque at that speed, times 3).  A term whose regressor is too
small in the log for even that largest coefficient to produce a tenth of the channel's floor is not
tried (it could fit the residual only with an absurd coefficient, e.g. a rate that is zero to
rounding in a longitudinal flight); and a chosen term must not explain more than 3 times the rms
of the residual it was fitted to (it would be cancelling another term, not explaining the gap).
A term that fails is named with its coefficient and the bound, and nothing is characterised.
"""
from __future__ import annotations

import numpy as np

from tailsitter_opt.diagnosis.channels import channels_for
from tailsitter_opt.diagnosis.equation_error import Evaluator, residual_jacobian
from tailsitter_opt.diagnosis.fit import fit_effects, ranking_entry
from tailsitter_opt.model.dynamics import Model
from tailsitter_opt.model.effects_residual import DICTIONARY, ResidualTerms, terms_for

__all__ = ["DICTIONARY", "ResidualTerms", "terms_for", "characterise_channel", "vehicle_scales", "term_bound"]

#: plausible regressor excursions (see the module docstring)
AIRSPEED_SCALE = 30.0     # m/s
RATE_SCALE = 2.0          # rad/s
ANGLE_SCALE = 1.0         # rad
#: a chosen term may explain at most this multiple of the rms of the residual it is fitted to
EXPLAINED_FACTOR = 3.0
#: a term is tried only if at its bound it could give this fraction of the channel's floor
MIN_FLOOR_FRACTION = 0.1
# DICTIONARY, ResidualTerms and terms_for live in tailsitter_opt.model.effects_residual (a vehicle file
# can carry a characterised residual); they are re-exported here.

def residual_name(vehicle, channel) -> str:
    """``residual_<channel>``, or with a suffix ``_2``, ``_3``, ... when the vehicle file already
    carries an effect of that name (a characterised residual from an earlier diagnosis)."""
    taken = {e.name for e in getattr(vehicle, "effects", ())}
    name, k = f"residual_{channel}", 1
    while name in taken:
        k += 1
        name = f"residual_{channel}_{k}"
    return name


def vehicle_scales(vehicle) -> dict:
    """The vehicle's scales for the plausibility check: ``sigma_max`` [rad/s] (no-load speed
    V_b / K_v), per-rotor static thrust ``T_max`` [N] and torque ``Q_max`` [N m] there, the largest
    rotor arm ``arm`` [m], and the channel authorities ``F`` [N], ``M`` [N m], ``Q`` [N m]."""
    sig = float(vehicle.battery_voltage) / float(vehicle.back_emf_constant)
    prop = Model(vehicle).propeller
    T, Q = (abs(float(np.asarray(v))) for v in prop.thrust_torque(sig, 0.0, vehicle.air_density))
    n = int(vehicle.n_rotors)
    arm = max(float(np.linalg.norm(r.position)) for r in vehicle.rotors)
    F = n * T + float(vehicle.mass) * 9.80665
    return {"sigma_max": sig, "T_max": T, "Q_max": Q, "arm": arm, "n": n, "F": F, "M": n * T * arm + n * Q,
            "Q": 3 * Q}


def term_bound(channel: str, term: str, scales: dict) -> float:
    """Largest plausible ``|c|`` of ``term`` in ``channel`` (units of the coefficient)."""
    V, w, a, sg = AIRSPEED_SCALE, RATE_SCALE, ANGLE_SCALE, scales["sigma_max"]
    q = 0.5 * 1.225 * V ** 2
    x0 = {"const": 1.0, "qbar": q, "qbar_alpha": q * a, "qbar_beta": q * a, "sigma2_sum": scales["n"] * sg ** 2,
          "sigma2": sg ** 2, "vax_sigma": V * sg}.get(term)
    if x0 is None:
        x0 = V * w if term.startswith("V_omega_") else w
    auth = scales["Q"] if channel.startswith("Q_") else scales["F"] if channel.startswith("F_") else scales["M"]
    return auth / x0


def _implausible(channel, names, coef, Phi_chosen, y, scales):
    """A message naming the first implausible chosen term, or None."""
    unit = "N" if channel.startswith("F_") else "N m"
    ry = float(np.sqrt(np.mean(y ** 2)))
    for k, (nm, c) in enumerate(zip(names, coef)):
        b = term_bound(channel, nm, scales)
        if not abs(c) <= b:
            return (f"{channel}: the best dictionary term {nm} has coefficient {c:.4g}, beyond the vehicle's "
                    f"plausible |c| <= {b:.3g} (its authority at a plausible excursion of the regressor): "
                    f"not reported")
        part = float(np.sqrt(np.mean((c * Phi_chosen[:, k]) ** 2)))
        if part > EXPLAINED_FACTOR * ry:
            return (f"{channel}: the best dictionary term {nm} (coefficient {c:.4g}) would explain "
                    f"{part:.3g} {unit} rms of a residual of {ry:.3g} {unit} rms: not reported")
    return None


def _design(vehicle, data, channel, terms):
    """Regressors of ``terms`` in ``channel`` units (M, n_terms): minus the residual's Jacobian."""
    eff = ResidualTerms(channel, terms, name=residual_name(vehicle, channel))
    model = Model(vehicle, effects=[eff])
    ev = Evaluator(model, data)
    _, J = ev.GJ(np.zeros(len(terms)))
    Jr = residual_jacobian(data, model, J)
    j = channels_for(data.n_rotors).index(channel)
    return -Jr[:, j, :]


def _stepwise(Phi, y, s, data, st, base=None, caps=None):
    """Forward stepwise least squares: (chosen column indices, coefficients, held-out MS path).

    ``base`` (M, k): regressors always in the fit (the linearised parameters of effects already
    selected, so that they can re-adjust while a dictionary term is added).  ``caps`` (n_terms,):
    the terms' plausible |coefficient| bounds; a term that could not give ``MIN_FLOOR_FRACTION``
    of the floor ``s`` at its bound is not tried."""
    tr, te = data.train, data.test
    B = np.zeros((Phi.shape[0], 0)) if base is None else base

    def solve(cols):
        A = np.hstack([B, Phi[:, cols]])
        coef = np.linalg.lstsq(A[tr], y[tr], rcond=None)[0] if A.shape[1] else np.zeros(0)
        return coef, A

    def heldout_ms(A, coef):
        """Held-out MS; leave one regime out: each held-out row predicted by the fold without it."""
        e = y - A @ coef
        for f in getattr(data, "folds", None) or ():
            cf = np.linalg.lstsq(A[f.train], y[f.train], rcond=None)[0] if A.shape[1] else coef
            e[f.test] = y[f.test] - A[f.test] @ cf
        return float(np.mean((e[te] / s) ** 2))

    coef0, A0 = solve([])
    ms_te = heldout_ms(A0, coef0)
    chosen, path, best_coef = [], [], np.zeros(0)
    rms = np.sqrt(np.mean(Phi[tr] ** 2, axis=0))
    cap = np.full(Phi.shape[1], np.inf) if caps is None else np.asarray(caps, float)
    usable = [k for k in range(Phi.shape[1]) if rms[k] > 0 and cap[k] * rms[k] >= MIN_FLOOR_FRACTION * s]
    while len(chosen) < st.max_terms:
        trial = None
        for k in usable:
            if k in chosen:
                continue
            coef, A = solve(chosen + [k])
            ms_tr = float(np.mean(((y[tr] - A[tr] @ coef) / s) ** 2))
            if trial is None or ms_tr < trial[0]:
                trial = (ms_tr, k, coef, A)
        if trial is None:
            break
        ms_new = heldout_ms(trial[3], trial[2])
        if ms_te - ms_new < st.min_step_gain * max(ms_te - 1.0, 1e-12):
            break
        chosen, best_coef, ms_te = chosen + [trial[1]], trial[2][B.shape[1]:], ms_new
        path.append(ms_new)
    return chosen, best_coef, path


def _selected_columns(base_fit, data, channel):
    """Linearised regressors of the selected effects' parameters in ``channel`` (M, np) at their fit."""
    if base_fit is None or not base_fit.p.size:
        return None
    _, J = base_fit.evaluator.GJ(base_fit.p)
    Jr = residual_jacobian(data, base_fit.model, J)
    return -Jr[:, channels_for(data.n_rotors).index(channel), :]


def characterise_channel(channel, y, vehicle, data, fl, st, base=None):
    """Sparse regression of the residual ``y`` (M,) of ``channel`` on its dictionary terms
    (with the always-in regressors ``base``, see :func:`_stepwise`).

    Returns ``None`` (nothing held-out validated), ``(None, message)`` (the chosen terms fail the
    plausibility check of the module docstring) or ``(ResidualTerms effect with the OLS values
    and bounds, the stepwise held-out MS path)``."""
    terms = terms_for(channel)
    Phi = _design(vehicle, data, channel, terms)
    j = channels_for(data.n_rotors).index(channel)
    scales = vehicle_scales(vehicle)
    caps = [term_bound(channel, t, scales) for t in terms]
    chosen, coef, path = _stepwise(Phi, y, fl.s[j], data, st, base, caps)
    if not chosen:
        return None
    names = [terms[k] for k in chosen]
    why = _implausible(channel, names, coef, Phi[:, chosen], y, scales)
    if why is not None:
        return None, why
    bounds = [max(20 * abs(c), 1e-9) for c in coef]
    return ResidualTerms(channel, names, coef, bounds, name=residual_name(vehicle, channel)), path


def reading(channel: str, term: str, value: float, vehicle) -> str:
    """A physical reading of the coefficient ``value`` of ``term`` in ``channel``."""
    S, cbar, b, rho = vehicle.reference_area, vehicle.mean_chord, vehicle.span, vehicle.air_density
    ax = channel[-1]
    lref = {"x": b, "y": cbar, "z": b}.get(ax, 1.0)
    coef = {"F": "force", "M": "moment"}.get(channel[0], "torque")
    if channel.startswith(("F_", "M_")):
        name = {"F_x": "C_X", "F_y": "C_Y", "F_z": "C_Z", "M_x": "C_l", "M_y": "C_m", "M_z": "C_n"}[channel]
        den = S if channel.startswith("F_") else S * lref
        if term == "qbar":
            return f"{channel} ~ {value:.4g} * q_bar: a {name} bias of {value / den:+.4g}"
        if term == "qbar_alpha":
            return f"{channel} ~ {value:.4g} * q_bar * alpha: a {name}_alpha error of {value / den:+.4g} per rad"
        if term == "qbar_beta":
            return f"{channel} ~ {value:.4g} * q_bar * beta: a {name}_beta error of {value / den:+.4g} per rad"
        if term.startswith("V_omega_"):
            k = term[-1]
            l2 = {"x": b, "y": cbar, "z": b}[k] ** 2
            d = {"x": "C_lp", "y": "C_mq", "z": "C_nr"}[k] if channel.startswith("M_") else f"d{name}/d(omega_{k})"
            return (f"{channel} ~ {value:.4g} * V * omega_{k}: a rate derivative {d} = "
                    f"{4 * value / (rho * S * l2):+.4g} "
                    f"(missing quasi-steady damping)")
        if term.startswith("omega_"):
            return f"{channel} ~ {value:.4g} * omega_{term[-1]}: a rate damping of {value:+.4g} {coef} per rad/s"
        if term == "sigma2_sum":
            return f"{channel} ~ {value:.4g} * sum sigma_i^2: a {coef} proportional to the rotors' thrust"
        return f"{channel} ~ {value:.4g}: a constant {coef} bias of {value:+.4g}"
    if term == "sigma2":
        return f"{channel} ~ {value:.4g} * sigma^2: a torque coefficient error of rotor {channel[2:]}"
    if term == "vax_sigma":
        return f"{channel} ~ {value:.4g} * v_axial * sigma: an inflow dependence of rotor {channel[2:]}'s torque"
    return f"{channel} ~ {value:.4g}: a constant load torque on rotor {channel[2:]}"


def characterise_remaining(ev, selection, remaining) -> tuple:
    """Characterise each channel of ``remaining`` (cells left significant after the ``selection``,
    or the nominal gap's when nothing was selected; at most 3 channels), on the evidence ``ev``
    (:class:`~tailsitter_opt.diagnosis.stages.Evidence`).

    Returns ``(entries, effects)``: per channel a dict with the terms (coefficient, 95 % interval,
    unit, reading), the held-out score of the selected effects plus the characterised term (a
    ranking entry) and what remains; and the :class:`ResidualTerms` effects with the fitted values."""
    r0, vehicle, data, fl, st = ev.r0, ev.vehicle, ev.data, ev.floors, ev.settings
    base_fit = selection.fit if selection is not None else None
    base_effects = list(base_fit.effects) if base_fit is not None else []
    base_p = base_fit.p if base_fit is not None else np.zeros(0)
    r_now = base_fit.r if base_fit is not None else r0
    chans = []
    for c in remaining:
        if c["channel"] not in chans:
            chans.append(c["channel"])
    entries, effects = [], []
    allc = channels_for(data.n_rotors)
    for ch in chans[:3]:
        got = characterise_channel(ch, r_now[:, allc.index(ch)], vehicle, data, fl, st,
                                   _selected_columns(base_fit, data, ch))
        if got is None:
            entries.append({"channel": ch, "terms": [], "reading": f"{ch}: no dictionary term validated on "
                            f"held-out data (the gap there is not a simple function of the flight condition)"})
            continue
        eff, path = got
        if eff is None:
            entries.append({"channel": ch, "terms": [], "implausible": True, "reading": path})
            continue
        f = fit_effects(base_effects + [eff], vehicle, data, fl.s, st,
                        x0=np.r_[base_p, [q.value for q in eff.parameters]],
                        noise=(fl.sx, np.random.default_rng(st.seed + 3)))
        e = ranking_entry(f, ev)
        pars = [q for q in e.parameters if q["name"].startswith(eff.name + ".")]
        fitted = ResidualTerms(ch, eff.terms_, [q["value"] for q in pars], [q.upper for q in eff.parameters],
                               name=eff.name)
        terms = [{"term": q["name"].split(".", 1)[1], "coefficient": q["value"], "ci95": q["ci95"], "unit": q["unit"],
                  "reading": reading(ch, q["name"].split(".", 1)[1], q["value"], vehicle)} for q in pars]
        entries.append({"channel": ch, "effect": eff.name, "characterised": True, "terms": terms,
                        "reading": "; ".join(t["reading"] for t in terms), "heldout_ms_path": path,
                        "with_effects": [x.name for x in base_effects], "entry": e,
                        "remaining_after": e.remaining})
        effects.append(fitted)
    return tuple(entries), tuple(effects)
