"""The public names of ``tailsitter_opt.__all__`` resolve; the module paths of version 0.1 are gone."""
from __future__ import annotations

import importlib
from pathlib import Path

import pytest

#: the package-root modules of version 0.1 (each was a deprecation alias of the module on the right)
OLD_TO_NEW = {
    "attitude": "model.attitude", "vehicle": "model.vehicle", "dynamics": "model.dynamics",
    "propulsion": "model.propulsion", "aero": "model.aero", "effects": "model.effects",
    "effects_library": "model.effects_library", "trimming": "analysis.trim", "linear": "analysis.linear",
    "commands": "sim.setpoints", "controller": "sim.controller", "turbulence": "sim.turbulence",
    "simulation": "sim.simulator", "flightlog": "io.flightlog", "report": "diagnosis.report",
    "selftest": "diagnosis.validation", "plots_trim": "plots.trim", "plots_sim": "plots.sim",
    "plots_transition": "plots.transition", "importers": "io.ulog", "_shim": "",
}


@pytest.mark.parametrize("old", sorted(OLD_TO_NEW))
def test_old_module_path_is_gone(old):
    # a file check: an editable install of another checkout may still serve the old path from there
    import tailsitter_opt as tso
    pkg = Path(tso.__file__).parent
    assert not (pkg / f"{old}.py").exists() and not (pkg / old).is_dir()


@pytest.mark.parametrize("new", sorted({v for v in OLD_TO_NEW.values() if v}))
def test_new_module_path_imports(new):
    assert importlib.import_module(f"tailsitter_opt.{new}").__name__ == f"tailsitter_opt.{new}"


def test_every_public_name_resolves():
    import tailsitter_opt as tso
    missing = [n for n in tso.__all__ if getattr(tso, n, None) is None]
    assert not missing
    assert tso.attitude is importlib.import_module("tailsitter_opt.model.attitude")
    assert tso.effects is importlib.import_module("tailsitter_opt.model.effects")
    ns: dict = {}
    exec("from tailsitter_opt import *", ns)
    assert set(tso.__all__) <= set(ns)


def test_public_api_names_of_version_0_1_resolve():
    import tailsitter_opt as tso
    names_01 = ["Model", "Vehicle", "load_vehicle", "attitude", "effects", "Effect", "EffectTerms", "HForce",
                "Parameter", "trim", "trim_curve", "TrimPoint", "TrimCurve", "linearize", "as_iosystem",
                "modal_analysis", "simulate", "simulate_batch", "Scenario", "SimResult", "SimulationError",
                "Reference", "optimize_transition", "Trajectory", "TransitionError", "step_command_transition",
                "diagnose", "DiagnosisResult", "DiagnosisSettings", "read_log", "write_log"]
    missing = [n for n in names_01 if getattr(tso, n, None) is None]
    assert not missing
    assert set(names_01) <= set(tso.__all__)
