"""Truth effects outside the library, flown into synthetic logs by several test modules."""
import casadi as ca

from tailsitter_opt.model.effects import Effect, EffectTerms, Parameter


class QbarPitchMoment(Effect):
    """Truth outside the library: a pitching-moment coefficient bias, M_y = c q_bar."""
    name = "qbar_pitch_moment"

    def __init__(self, c=1.5e-3):
        self.parameters = (Parameter("c", c, -1.0, 1.0, "N m/Pa"),)

    def terms(self, ctx, p):
        return EffectTerms(moment_body=ca.vertcat(0, p["c"] * ctx.dynamic_pressure, 0))
