"""tailsitter_opt: flight dynamics and control of quadrotor tail-sitter VTOL aircraft.

One symbolic CasADi model (:class:`Model`, paper eqs. 1-31) and, on it, trim, linearisation,
transition optimisation, closed-loop simulation and sim-to-real diagnosis.

>>> import tailsitter_opt as tso
>>> veh = tso.load_vehicle()          # the reference paper's vehicle
>>> model = tso.Model(veh)            # xdot = model.f(x, u, w, p)
"""
from __future__ import annotations

import importlib

from . import attitude, effects
from .dynamics import Model
from .effects import Effect, EffectTerms, HForce, Parameter
from .vehicle import Vehicle, load_vehicle

__version__ = "0.1.0"

# Capabilities built on the model, imported on first use (keeps `import tailsitter_opt` fast).
_LAZY = {
    "trim": "trimming", "trim_curve": "trimming", "TrimPoint": "trimming", "TrimCurve": "trimming",
    "linearize": "linear", "as_iosystem": "linear", "modal_analysis": "linear",
    "simulate": "simulation", "simulate_batch": "simulation", "Scenario": "simulation",
    "SimResult": "simulation", "SimulationError": "simulation",
    "Reference": "commands",
    "optimize_transition": "transition", "Trajectory": "transition",
    "TransitionError": "transition", "step_command_transition": "transition",
    "diagnose": "diagnosis", "DiagnosisResult": "diagnosis", "DiagnosisSettings": "diagnosis",
    "read_log": "flightlog", "write_log": "flightlog",
}

__all__ = ["Model", "Vehicle", "load_vehicle", "attitude", "effects", "Effect", "EffectTerms",
           "HForce", "Parameter", *_LAZY]


def __getattr__(name):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'tailsitter_opt' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{mod}", __name__), name)
