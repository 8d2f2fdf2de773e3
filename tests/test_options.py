"""One way to set options (issue 22): ``settings=`` (a frozen dataclass) plus keyword overrides that are
fields of it, checked by name; a keyword given with ``settings`` wins over the field."""
import dataclasses

import pytest

import tailsitter_opt as tso
from tailsitter_opt.analysis.trim import TrimSettings
from tailsitter_opt.sim.simulator import SimSettings
from tailsitter_opt.transition import TransitionSettings, optimize_transition


@pytest.mark.parametrize("call, cls", [
    (lambda veh, m: tso.trim(m, 30.0, residual_tolerance=1e-6), TrimSettings),
    (lambda veh, m: tso.trim_curve(m, [30.0], newtn=False), TrimSettings),
    (lambda veh, m: tso.simulate(veh, "hover", duration=0.1, physics_hz=500.0), SimSettings),
    (lambda veh, m: optimize_transition(veh, "hover", 12.0, model=m, n_intervals=20), TransitionSettings),
])
def test_an_unknown_option_is_named_with_the_valid_ones(veh, model, call, cls):
    with pytest.raises(TypeError) as e:
        call(veh, model)
    msg = str(e.value)
    bad = msg.split("'")[1]
    assert "unexpected keyword argument" in msg and bad in ("residual_tolerance", "newtn", "physics_hz",
                                                             "n_intervals")
    assert all(f.name in msg for f in dataclasses.fields(cls))


def test_settings_of_another_type_are_refused(veh, model):
    with pytest.raises(TypeError, match="settings must be a TrimSettings"):
        tso.trim(model, 30.0, settings=SimSettings())
    with pytest.raises(TypeError, match="settings must be a TransitionSettings"):
        optimize_transition(veh, model=model, settings={"N": 20})


def test_a_trim_keyword_overrides_the_settings_field(model):
    loose = TrimSettings(saturation_tol=0.52)              # hover duty 0.48 counts as saturated
    assert not tso.trim(model, 90.0, settings=loose).feasible
    tp = tso.trim(model, 90.0, settings=loose, saturation_tol=1e-3)
    assert tp.feasible, tp.reason
    with pytest.raises(ValueError, match="saturation_tol"):
        TrimSettings(saturation_tol=1.5)
    assert TrimSettings(ipopt_options={"print_level": 0}).ipopt_options == (("print_level", 0),)


def test_a_simulate_keyword_overrides_the_settings_field(veh):
    """The settings used to replace every keyword silently: a 125 Hz control rate given with
    settings of 250 Hz flew at 250 Hz."""
    res = tso.simulate(veh, "hover", duration=0.2, settings=SimSettings(control_rate=250.0, jit=False),
                       control_rate=125.0)
    assert len(res.t) == 25                        # 0.2 s at 125 Hz
    assert tso.simulate(veh, "hover", duration=0.2, settings=SimSettings(jit=False)).t.size == 50


def test_a_transition_keyword_overrides_the_settings_field(veh, model):
    """Refused at once (before anything is built): the keyword's N, not the settings'."""
    with pytest.raises(ValueError, match="N: 100000 intervals"):
        optimize_transition(veh, model=model, settings=TransitionSettings(N=20), N=100_000)
