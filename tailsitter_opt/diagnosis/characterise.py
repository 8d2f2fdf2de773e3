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
"""
from __future__ import annotations

import numpy as np

from tailsitter_opt.diagnosis.channels import channels_for
from tailsitter_opt.diagnosis.equation_error import Evaluator, residual_jacobian
from tailsitter_opt.diagnosis.fit import fit_effects
from tailsitter_opt.model.dynamics import Model
from tailsitter_opt.model.effects_residual import DICTIONARY, ResidualTerms, terms_for

__all__ = ["DICTIONARY", "ResidualTerms", "terms_for", "characterise_channel"]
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


def _design(vehicle, data, channel, terms):
    """Regressors of ``terms`` in ``channel`` units (M, n_terms): minus the residual's Jacobian."""
    eff = ResidualTerms(channel, terms, name=residual_name(vehicle, channel))
    model = Model(vehicle, effects=[eff])
    ev = Evaluator(model, data)
    _, J = ev.GJ(np.zeros(len(terms)))
    Jr = residual_jacobian(data, model, J)
    j = channels_for(data.n_rotors).index(channel)
    return -Jr[:, j, :]


def _stepwise(Phi, y, s, data, st, base=None):
    """Forward stepwise least squares: (chosen column indices, coefficients, held-out MS path).

    ``base`` (M, k): regressors always in the fit (the linearised parameters of effects already
    selected, so that they can re-adjust while a dictionary term is added)."""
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
    usable = [k for k in range(Phi.shape[1]) if np.linalg.norm(Phi[tr, k]) > 0]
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

    Returns ``None`` (nothing held-out validated) or ``(ResidualTerms effect with the OLS values
    and bounds, the stepwise held-out MS path)``."""
    terms = terms_for(channel)
    Phi = _design(vehicle, data, channel, terms)
    j = channels_for(data.n_rotors).index(channel)
    chosen, coef, path = _stepwise(Phi, y, fl.s[j], data, st, base)
    if not chosen:
        return None
    names = [terms[k] for k in chosen]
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


def characterise_remaining(selection, remaining, r0, vehicle, data, fl, st, make_entry) -> tuple:
    """Characterise each channel of ``remaining`` (cells left significant after the ``selection``,
    or the nominal gap's when nothing was selected; at most 3 channels).

    Returns ``(entries, effects)``: per channel a dict with the terms (coefficient, 95 % interval,
    unit, reading), the held-out score of the selected effects plus the characterised term (a
    ranking entry) and what remains; and the :class:`ResidualTerms` effects with the fitted values."""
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
        f = fit_effects(base_effects + [eff], vehicle, data, fl.s, st,
                        x0=np.r_[base_p, [q.value for q in eff.parameters]],
                        noise=(fl.sx, np.random.default_rng(st.seed + 3)))
        e = make_entry(f)
        pars = [q for q in e["parameters"] if q["name"].startswith(eff.name + ".")]
        fitted = ResidualTerms(ch, eff.terms_, [q["value"] for q in pars], [q.upper for q in eff.parameters],
                               name=eff.name)
        terms = [{"term": q["name"].split(".", 1)[1], "coefficient": q["value"], "ci95": q["ci95"], "unit": q["unit"],
                  "reading": reading(ch, q["name"].split(".", 1)[1], q["value"], vehicle)} for q in pars]
        entries.append({"channel": ch, "effect": eff.name, "characterised": True, "terms": terms,
                        "reading": "; ".join(t["reading"] for t in terms), "heldout_ms_path": path,
                        "with_effects": [x.name for x in base_effects], "entry": e,
                        "remaining_after": e["remaining"]})
        effects.append(fitted)
    return tuple(entries), tuple(effects)
