"""A characterised residual as an effect: ``sum_k c_k phi_k`` added to one force, moment or rotor
torque channel, with the regressors ``phi_k`` of a documented dictionary.

The sim-to-real diagnosis (:mod:`tailsitter_opt.diagnosis.characterise`) finds such terms by
sparse regression of what its candidates leave; a vehicle file carries them as
``[[effect]] kind = "residual"`` entries (:mod:`tailsitter_opt.model.effects_file`).  They live in
the model layer so that the vehicle loader can rebuild them.

Dictionary (:data:`DICTIONARY`; SI, body axes; ``q_bar = rho V^2 / 2`` [Pa], ``V`` airspeed
[m/s], ``alpha, beta`` [rad], ``omega`` body rates [rad/s], ``sigma_i`` rotor speeds [rad/s],
``v_ax,i`` the axial inflow through rotor ``i`` [m/s]); force and moment channels use the
airframe and rate terms and ``sigma2_sum``, a rotor channel ``Q_i`` uses ``const``, ``sigma2``
and ``vax_sigma`` (of that rotor).
"""
from __future__ import annotations

import casadi as ca

from tailsitter_opt.model.effects import Effect, EffectTerms, Parameter

__all__ = ["DICTIONARY", "ResidualTerms", "terms_for", "channel_unit", "check_channel", "AIRFRAME_CHANNELS"]

#: the force and moment channels a residual can act in (a rotor channel is ``Q_1 .. Q_n``)
AIRFRAME_CHANNELS = ("F_x", "F_y", "F_z", "M_x", "M_y", "M_z")

#: term -> (regressor unit, reading); see the module docstring
DICTIONARY = {
    "const": ("1", "a constant bias"),
    "qbar": ("Pa", "an aerodynamic coefficient bias"),
    "qbar_alpha": ("Pa rad", "an angle-of-attack slope error"),
    "qbar_beta": ("Pa rad", "a sideslip derivative error"),
    "V_omega_x": ("m rad/s^2", "roll damping"), "V_omega_y": ("m rad/s^2", "pitch damping"),
    "V_omega_z": ("m rad/s^2", "yaw damping"),
    "omega_x": ("rad/s", "roll-rate damping"), "omega_y": ("rad/s", "pitch-rate damping"),
    "omega_z": ("rad/s", "yaw-rate damping"),
    "sigma2_sum": ("rad^2/s^2", "a term proportional to the rotors' thrust"),
    "sigma2": ("rad^2/s^2", "a torque coefficient error of the rotor"),
    "vax_sigma": ("m rad/s^2", "an inflow (advance-ratio) dependence of the rotor"),
}
_AIRFRAME_TERMS = ("const", "qbar", "qbar_alpha", "qbar_beta", "V_omega_x", "V_omega_y", "V_omega_z",
                   "omega_x", "omega_y", "omega_z", "sigma2_sum")
_ROTOR_TERMS = ("const", "sigma2", "vax_sigma")


def terms_for(channel: str) -> tuple:
    """The dictionary terms tried on ``channel``."""
    return _ROTOR_TERMS if channel.startswith("Q_") else _AIRFRAME_TERMS


def channel_unit(channel: str) -> str:
    """The unit of ``channel``: ``"N"`` for a force, ``"N m"`` for a moment or rotor torque."""
    return "N" if channel.startswith("F_") else "N m"


def check_channel(channel, n_rotors: int) -> str:
    """``channel`` if it is one a residual can act in on a vehicle of ``n_rotors``, else ValueError."""
    rotor = [f"Q_{i + 1}" for i in range(n_rotors)]
    if channel not in AIRFRAME_CHANNELS + tuple(rotor):
        raise ValueError(f"channel {channel!r} is not one of {', '.join(AIRFRAME_CHANNELS + tuple(rotor))}")
    return channel


def _regressor(term, ctx, rotor):
    V = ctx.airspeed
    if term == "const":
        return 1
    if term == "qbar":
        return ctx.dynamic_pressure
    if term == "qbar_alpha":
        return ctx.dynamic_pressure * ctx.alpha
    if term == "qbar_beta":
        return ctx.dynamic_pressure * ctx.beta
    if term.startswith("V_omega_"):
        return V * ctx.omega["xyz".index(term[-1])]
    if term.startswith("omega_"):
        return ctx.omega["xyz".index(term[-1])]
    if term == "sigma2_sum":
        return ca.sumsqr(ctx.rotor_speed)
    if term == "sigma2":
        return ctx.rotor_speed[rotor] ** 2
    if term == "vax_sigma":
        return ctx.rotor_axial_speed[rotor] * ctx.rotor_speed[rotor]
    raise ValueError(f"unknown dictionary term {term!r}; known: {list(DICTIONARY)}")


class ResidualTerms(Effect):
    """A characterised residual: ``channel`` gets ``sum_k c_k phi_k`` added (force [N] or moment
    [N m] about body axes, or the load torque of rotor ``i`` [N m]), with the dictionary
    regressors ``phi_k`` of :data:`DICTIONARY`.  Add it to a :class:`~tailsitter_opt.Model` and fly it
    like any effect.

    Parameters
    ----------
    channel : str
        ``F_x .. M_z`` or ``Q_i``.
    terms : sequence of str
        Dictionary terms.
    values : sequence of float, optional
        Coefficients (default 0), in the channel's unit over the regressor's.
    bounds : sequence of float, optional
        Symmetric bound ``|c_k| <= bounds[k]`` of each coefficient.
    name : str, optional
        The effect's name (default ``residual_<channel>``).
    """
    description = "a characterised residual (dictionary terms)"

    def __init__(self, channel: str, terms, values=None, bounds=None, name: str | None = None):
        self.channel = channel
        self.terms_ = tuple(terms)
        unknown = [t for t in self.terms_ if t not in terms_for(channel)]
        if unknown:
            raise ValueError(f"residual on {channel}: unknown term(s) {unknown}; {channel} takes "
                             f"{list(terms_for(channel))}")
        self.name = name or f"residual_{channel}"
        vals = [0.0] * len(self.terms_) if values is None else [float(v) for v in values]
        bnd = [1e6] * len(self.terms_) if bounds is None else [float(b) for b in bounds]
        unit = channel_unit(channel)
        self.parameters = tuple(Parameter(t, v, -b, b, f"{unit} / {DICTIONARY[t][0]}", DICTIONARY[t][1])
                                for t, v, b in zip(self.terms_, vals, bnd))

    def terms(self, ctx, p):
        rotor = int(self.channel[2:]) - 1 if self.channel.startswith("Q_") else None
        expr = 0
        for t in self.terms_:
            expr = expr + p[t] * _regressor(t, ctx, rotor)
        z3 = [0, 0, 0]
        if self.channel.startswith("F_"):
            z3["xyz".index(self.channel[-1])] = expr
            return EffectTerms(force_body=ca.vertcat(*z3))
        if self.channel.startswith("M_"):
            z3["xyz".index(self.channel[-1])] = expr
            return EffectTerms(moment_body=ca.vertcat(*z3))
        n = ctx.vehicle.n_rotors
        q = [0] * n
        q[rotor] = expr
        return EffectTerms(rotor_torque=ca.vertcat(*q))


