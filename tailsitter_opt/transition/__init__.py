"""Optimal hover-to-cruise transitions: the problem, its transcriptions, the result."""
from __future__ import annotations

from tailsitter_opt.transition.optimize import (
    OBJECTIVES,
    Trajectory,
    TransitionError,
    closed_loop_check,
    optimize_transition,
    step_command_transition,
)

__all__ = ["OBJECTIVES", "Trajectory", "TransitionError", "closed_loop_check", "optimize_transition",
           "step_command_transition"]
