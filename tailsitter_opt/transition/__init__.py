"""Optimal hover-to-cruise transitions: the problem, its transcriptions, the result.

* :mod:`~tailsitter_opt.transition.spec`: what is asked (end points, objective, bounds) and the solver settings;
* :mod:`~tailsitter_opt.transition.transcription`: :class:`Collocation`, :class:`MultipleShooting`;
* :mod:`~tailsitter_opt.transition.structured_nlp`: sparse NLP assembly (knows nothing of tail-sitters);
* :mod:`~tailsitter_opt.transition.problem`: the transition's NLP on one grid;
* :mod:`~tailsitter_opt.transition.guess`: initial guesses;
* :mod:`~tailsitter_opt.transition.check`: independent re-check, closed-loop check, step command;
* :mod:`~tailsitter_opt.transition.trajectory`: the :class:`Trajectory` result;
* :mod:`~tailsitter_opt.transition.optimize`: :func:`optimize_transition`, read as its stages.
"""
from __future__ import annotations

from tailsitter_opt.transition.check import closed_loop_check, step_command_transition
from tailsitter_opt.transition.optimize import WorkEstimate, estimate_work, optimize_transition
from tailsitter_opt.transition.spec import MAX_NLP_VARIABLES, OBJECTIVES, TransitionSettings
from tailsitter_opt.transition.trajectory import Trajectory, TransitionError
from tailsitter_opt.transition.transcription import Collocation, MultipleShooting

__all__ = ["OBJECTIVES", "Trajectory", "TransitionError", "closed_loop_check", "optimize_transition",
           "step_command_transition", "Collocation", "MultipleShooting", "TransitionSettings", "estimate_work",
           "WorkEstimate", "MAX_NLP_VARIABLES"]
