"""tailsitter_opt: flight dynamics and control of quadrotor tail-sitter VTOL aircraft.

One symbolic CasADi model (:class:`Model`, paper eqs. 1-31) and, on it, trim, linearisation,
transition optimisation, closed-loop simulation and sim-to-real diagnosis.

>>> import tailsitter_opt as tso
>>> veh = tso.load_vehicle()          # the reference paper's vehicle
>>> model = tso.Model(veh)            # xdot = model.f(x, u, w, p)
"""
from __future__ import annotations

import importlib

__version__ = "0.2.0"

# Every public name is imported on first use: `import tailsitter_opt` loads neither numpy nor
# CasADi, and a command imports only what it uses.  Inside the package, imports sit at the top of
# their module; the few kept inside functions (heavy or optional dependencies: matplotlib,
# python-control, scipy, dask, tqdm, pyulog, pygame, aerosandbox; the CLI's capabilities) are
# listed, with their measured cost, in LAZY_IMPORTS of tests/test_architecture.py, which refuses
# any other.
_LAZY = {
    "Model": "model.dynamics", "Vehicle": "model.vehicle", "load_vehicle": "model.vehicle",
    "Effect": "model.effects", "EffectTerms": "model.effects", "HForce": "model.effects",
    "Parameter": "model.effects",
    "trim": "analysis.trim", "trim_curve": "analysis.trim", "TrimPoint": "analysis.trim",
    "TrimCurve": "analysis.trim",
    "linearize": "analysis.linear", "as_iosystem": "analysis.linear", "modal_analysis": "analysis.linear",
    "simulate": "sim.simulator", "simulate_batch": "sim.simulator", "Scenario": "sim.simulator",
    "SimResult": "sim.simulator", "SimulationError": "sim.simulator",
    "Reference": "sim.setpoints",
    "optimize_transition": "transition", "Trajectory": "transition",
    "TransitionError": "transition", "step_command_transition": "transition",
    "diagnose": "diagnosis", "DiagnosisResult": "diagnosis", "DiagnosisSettings": "diagnosis",
    "read_log": "io.flightlog", "write_log": "io.flightlog",
    "montecarlo": "campaign.montecarlo", "MonteCarloResult": "campaign.montecarlo",
    "authority_margins": "campaign.authority", "AuthorityResult": "campaign.authority",
    "perturbation_drivers": "campaign.drivers", "DriversResult": "campaign.drivers",
    "sweep": "campaign.sweep", "SweepResult": "campaign.sweep", "FlightLog": "io.flightlog",
    "read_ulog": "io.ulog", "import_ulog": "io.ulog", "read_mapped": "io.column_map",
    "build_airframe": "analysis.builds", "build_propeller": "analysis.builds", "AirframeBuild": "analysis.builds",
    "PropellerBuild": "analysis.builds", "load_geometry": "model.geometry",
}

_LAZY_MODULES = {"attitude": "model.attitude", "effects": "model.effects"}

__all__ = ["attitude", "effects", *_LAZY]


def __getattr__(name):
    if name in _LAZY_MODULES:
        return importlib.import_module(f"{__name__}.{_LAZY_MODULES[name]}")
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'tailsitter_opt' has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)


def __dir__():
    return sorted(set(globals()) | set(__all__))
