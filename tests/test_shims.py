"""The module paths of version 0.1 keep working for one release, with a DeprecationWarning."""
from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

OLD_TO_NEW = {
    "attitude": "model.attitude", "vehicle": "model.vehicle", "dynamics": "model.dynamics",
    "propulsion": "model.propulsion", "aero": "model.aero", "effects": "model.effects",
    "effects_library": "model.effects_library", "trimming": "analysis.trim", "linear": "analysis.linear",
    "commands": "sim.setpoints", "controller": "sim.controller", "turbulence": "sim.turbulence",
    "simulation": "sim.simulator", "flightlog": "io.flightlog", "report": "diagnosis.report",
    "selftest": "diagnosis.validation", "plots_trim": "plots.trim", "plots_sim": "plots.sim",
    "plots_transition": "plots.transition",
}


@pytest.mark.parametrize("old", sorted(OLD_TO_NEW))
def test_old_module_path_warns_and_is_the_new_module(old):
    code = (f"import warnings, importlib\nwarnings.simplefilter('error', DeprecationWarning)\n"
            f"try:\n    importlib.import_module('tailsitter_opt.{old}')\nexcept DeprecationWarning as e:\n"
            f"    print('warned:', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "warned:" in out and f"tailsitter_opt.{OLD_TO_NEW[old]}" in out
    with pytest.warns(DeprecationWarning):
        sys.modules.pop(f"tailsitter_opt.{old}", None)
        mod = importlib.import_module(f"tailsitter_opt.{old}")
    assert mod is importlib.import_module(f"tailsitter_opt.{OLD_TO_NEW[old]}")


def test_old_importers_path_keeps_its_names():
    with pytest.warns(DeprecationWarning):
        sys.modules.pop("tailsitter_opt.importers", None)
        imp = importlib.import_module("tailsitter_opt.importers")
    from tailsitter_opt.diagnosis.bench import diagnose_bench
    from tailsitter_opt.io.bench_log import read_bench_log
    from tailsitter_opt.io.ulog import read_ulog
    assert imp.diagnose_bench is diagnose_bench and imp.read_bench_log is read_bench_log
    assert imp.read_ulog is read_ulog


def test_public_api_names_of_version_0_1_resolve():
    import tailsitter_opt as tso
    names_01 = ["Model", "Vehicle", "load_vehicle", "attitude", "effects", "Effect", "EffectTerms", "HForce",
                "Parameter", "trim", "trim_curve", "TrimPoint", "TrimCurve", "linearize", "as_iosystem",
                "modal_analysis", "simulate", "simulate_batch", "Scenario", "SimResult", "SimulationError",
                "Reference", "optimize_transition", "Trajectory", "TransitionError", "step_command_transition",
                "diagnose", "DiagnosisResult", "DiagnosisSettings", "read_log", "write_log"]
    missing = [n for n in names_01 if getattr(tso, n, None) is None]
    assert not missing
