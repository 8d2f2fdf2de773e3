"""Effects a vehicle file carries (``[[effect]]`` tables): loading, errors, the model they build,
their round trip through the writer, and ``tailsitter-opt info``."""
import copy
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomllib

import tailsitter_opt as tso
from tailsitter_opt.diagnosis.write_fitted import _load_doc, dump_vehicle_toml
from tailsitter_opt.model.effects_file import CarriedEffect, effect_entry, make_effect
from tailsitter_opt.model.effects_library import AeroScale, MotorLag
from tailsitter_opt.model.effects_residual import ResidualTerms
from tailsitter_opt.model.vehicle import default_vehicle_path, vehicle_from_dict

VEHICLES = sorted((Path(__file__).resolve().parents[1] / "data" / "vehicles").glob("*.toml"))


@pytest.fixture(scope="module")
def veh():
    return tso.load_vehicle()


def _doc():
    return tomllib.loads(default_vehicle_path().read_text())


def _with(doc, *entries):
    d = copy.deepcopy(doc)
    d["effect"] = list(entries)
    return d


def _lag(tau=0.06, **extra):
    return {"kind": "motor_lag", "time_constant": {"value": tau, "unit": "s", "source": "test"}, **extra}


def _random_points(model, rng, n=5):
    for _ in range(n):
        x = model.make_state(velocity=rng.uniform(-8, 12, 3), euler_zxy_deg=rng.uniform(-30, 100, 3),
                             omega=rng.uniform(-2, 2, 3), rotor_speed=rng.uniform(300, 900, model.nu),
                             position=(0.0, 0.0, -rng.uniform(0.2, 5)))
        lay = model.layout
        k0 = lay.rotor_speed.stop
        x[k0:] = rng.uniform(0.2, 0.8, model.nx - k0)
        yield x, rng.uniform(0.2, 0.8, model.nu), rng.uniform(-2, 2, 3)


def _same(a, b):
    """Equal to round-off: a parameter as a constant of the expression graph instead of an input
    changes CasADi's evaluation order, not the model (measured differences ~1e-16 relative)."""
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-12)


# ----------------------------------------------------------------------------- loading
def test_carried_effect_is_part_of_the_model_with_its_source(veh, tmp_path):
    v = vehicle_from_dict(_with(_doc(), _lag(0.0598)))
    assert [e.name for e in v.effects] == ["motor_lag"] and isinstance(v.effects[0], CarriedEffect)
    assert v.sources["effect[0].time_constant"] == "test"
    m = tso.Model(v)
    assert m.np == 0 and m.effects[0].name == "motor_lag"          # fixed, not a free parameter
    assert m.state_names[-4:] == [f"motor_lag.duty_{i}" for i in range(1, 5)]
    ref = tso.Model(veh, [MotorLag(0.0598)])
    rng = np.random.default_rng(0)
    for x, u, w in _random_points(m, rng):
        _same(m.xdot(x, u, w), ref.xdot(x, u, w))
    # the effects flow into the content key: nominal, tau and the same tau loaded twice
    m2 = tso.Model(vehicle_from_dict(_with(_doc(), _lag(0.0599))))
    m3 = tso.Model(vehicle_from_dict(_with(_doc(), _lag(0.0598))))
    assert len({tso.Model(veh).cache_key, m.cache_key, m2.cache_key}) == 3 and m3.cache_key == m.cache_key
    other_source = _lag(0.0598) | {"time_constant": {"value": 0.0598, "unit": "s", "source": "another"}}
    assert tso.Model(vehicle_from_dict(_with(_doc(), other_source))).cache_key == m.cache_key   # sources: no physics
    # explicit effects come after the carried ones; the same name twice is an error
    both = tso.Model(v, [AeroScale()])
    assert [e.name for e in both.effects] == ["motor_lag", "aero_scale"]
    assert both.param_names[0] == "aero_scale.lift_scale"
    with pytest.raises(ValueError, match="'motor_lag' is given twice.*vehicle file carries it"):
        tso.Model(v, [MotorLag(0.05)])


@pytest.mark.parametrize("entry, match", [
    ({"kind": "motor_lagg", "time_constant": {"value": 0.06, "unit": "s"}},
     r"effect\[0\]\.kind.*unknown effect kind 'motor_lagg'"),
    ({"time_constant": {"value": 0.06, "unit": "s"}}, r"effect\[0\]\.kind.*missing"),
    (_lag() | {"tau": {"value": 0.06, "unit": "s"}}, r"effect\[0\]\.tau.*unknown parameter of motor_lag"),
    (_lag(0.5), r"effect\[0\]\.time_constant.*value 0\.5 lies outside the hard bounds \[0\.01, 0\.3\] s"),
    ({"kind": "motor_lag", "time_constant": {"value": 60, "unit": "ms"}},
     r"effect\[0\]\.time_constant.*unit must be 's'"),
    ({"kind": "motor_lag", "time_constant": {"value": "fast", "unit": "s"}},
     r"effect\[0\]\.time_constant.*finite number"),
    ({"kind": "motor_lag", "time_constant": 0.06}, r"effect\[0\]\.time_constant.*must be a table"),
    ({"kind": "residual", "qbar": {"value": 1.0, "unit": "N m / Pa"}}, r"effect\[0\]\.channel.*missing"),
    ({"kind": "residual", "channel": "M_w", "qbar": {"value": 1.0, "unit": "N m / Pa"}},
     r"effect\[0\]\.channel.*'M_w'"),
    ({"kind": "residual", "channel": "M_y", "sigma2": {"value": 1.0, "unit": "N m / rad^2/s^2"}},
     r"effect\[0\]\.sigma2.*unknown term for channel M_y"),
    ({"kind": "residual", "channel": "M_y", "qbar": {"value": 1.0, "unit": "N m / Pa", "bound": 0.5}},
     r"effect\[0\]\.qbar.*value 1 lies outside the hard bounds \[-0\.5, 0\.5\]"),
    ({"kind": "cg_offset", "channel": "M_y"}, r"effect\[0\]\.channel.*only a 'residual' effect"),
])
def test_bad_effect_table_is_a_one_line_error_naming_index_field_and_value(entry, match):
    with pytest.raises(ValueError, match=match) as ei:
        vehicle_from_dict(_with(_doc(), entry))
    assert "\n" not in str(ei.value)


def test_second_table_of_the_same_effect_is_an_error():
    with pytest.raises(ValueError, match=r"effect\[1\].*second effect named 'motor_lag'.*effect\[0\]"):
        vehicle_from_dict(_with(_doc(), _lag(0.05), _lag(0.06)))


def test_library_parameters_not_given_keep_their_defaults_and_say_so():
    v = vehicle_from_dict(_with(_doc(), {"kind": "aero_scale", "drag_scale": {"value": 1.2, "unit": "-"}}))
    assert v.effects[0].values == {"lift_scale": 1.0, "drag_scale": 1.2, "pitch_moment_scale": 1.0}
    assert "library default" in v.sources["effect[0].lift_scale"]


# ----------------------------------------------------------------------------- round trips
def test_characterised_residual_round_trips_with_identical_outputs(veh, tmp_path):
    """The in-memory characterised effect (channel, terms, coefficients, bounds) and the one the
    loader rebuilds from the written file give the same model, bit for bit."""
    rt = ResidualTerms("M_y", ["qbar", "V_omega_y", "const"], [1.537e-3, -0.01234567891234, 2e-4], [0.03, 0.3, 0.1])
    rq = ResidualTerms("Q_2", ["sigma2", "vax_sigma"], [3.3e-9, -1.1e-6], [1e-6, 1e-4])
    doc, _ = _load_doc(None)
    doc["effect"] = [effect_entry(rt, {"qbar": "fitted"}), effect_entry(rq)]
    f = tmp_path / "v.toml"
    f.write_text(dump_vehicle_toml(doc))
    v2 = tso.load_vehicle(f)
    assert [e.name for e in v2.effects] == ["residual_M_y", "residual_Q_2"]
    e0 = v2.effects[0].effect
    assert (e0.channel, e0.terms_) == ("M_y", ("qbar", "V_omega_y", "const"))
    assert [q.unit for q in e0.parameters] == ["N m / Pa", "N m / m rad/s^2", "N m / 1"]
    assert [q.upper for q in e0.parameters] == [0.03, 0.3, 0.1] and v2.sources["effect[0].qbar"] == "fitted"
    mem = tso.Model(veh, [rt, rq])
    back = tso.Model(v2)
    assert back.np == 0
    rng = np.random.default_rng(1)
    for x, u, w in _random_points(mem, rng):
        _same(mem.xdot(x, u, w), back.xdot(x, u, w))
        om, ob = mem.eval_breakdown(x, u, w), back.eval_breakdown(x, u, w)
        _same(om["moment_residual_M_y"], ob["moment_residual_M_y"])
        assert om["moment_residual_M_y"][1] != 0


@pytest.mark.parametrize("kind", ["h_force", "slipstream", "rotor_drag", "motor_lag", "battery_sag", "cg_offset",
                                  "rotor_scale", "aero_scale", "ground_effect", "input_delay"])
def test_every_library_kind_round_trips(veh, kind, tmp_path):
    e = make_effect(kind, veh.n_rotors)
    rng = np.random.default_rng(2)
    e.parameters = tuple(dataclasses.replace(q, value=float(rng.uniform(*q.plausible_range))) for q in e.parameters)
    v = veh.with_effects([e], {kind: {q.name: f"test {q.name}" for q in e.parameters}})
    doc, _ = _load_doc(None)
    doc["effect"] = [effect_entry(c) for c in v.effects]
    f = tmp_path / "v.toml"
    f.write_text(dump_vehicle_toml(doc))
    v2 = tso.load_vehicle(f)
    assert v2.effects == v.effects and v2.effects[0].sources == v.effects[0].sources
    ref, back = tso.Model(veh, [e]), tso.Model(v2)
    for x, u, w in _random_points(ref, rng, 3):
        _same(ref.xdot(x, u, w), back.xdot(x, u, w))


@pytest.mark.parametrize("path", VEHICLES, ids=[p.stem for p in VEHICLES])
def test_dump_vehicle_toml_round_trips_every_shipped_vehicle(path, tmp_path):
    doc, _ = _load_doc(path)
    f = tmp_path / "sub" / path.name
    f.parent.mkdir()
    f.write_text(dump_vehicle_toml(doc, ["a header"]))
    a, b = tso.load_vehicle(path), tso.load_vehicle(f)
    for fl in dataclasses.fields(a):
        if fl.name in ("path",):
            continue
        va, vb = getattr(a, fl.name), getattr(b, fl.name)
        if fl.name == "rotors":
            assert all(np.array_equal(ra.position, rb.position) and ra.spin == rb.spin and ra.tilt_deg == rb.tilt_deg
                       for ra, rb in zip(va, vb))
        elif isinstance(va, np.ndarray):
            assert np.array_equal(va, vb)
        else:
            assert va == vb, fl.name
    # and with effects added
    doc["effect"] = [_lag(0.07), effect_entry(ResidualTerms("F_z", ["qbar"], [-0.01], [1.0]))]
    f.write_text(dump_vehicle_toml(doc))
    assert [e.name for e in tso.load_vehicle(f).effects] == ["motor_lag", "residual_F_z"]


def test_with_effects_refuses_an_effect_no_file_can_hold(veh):
    from tailsitter_opt.model.effects import Effect

    class Mine(Effect):
        name = "mine"

    with pytest.raises(ValueError, match="'mine'.*not a kind a vehicle file can hold"):
        veh.with_effects([Mine()])


# ----------------------------------------------------------------------------- trim, linearisation
def test_trim_and_linearisation_use_the_carried_effects(veh):
    lag = veh.with_effects([MotorLag(0.05)])
    drag = veh.with_effects([AeroScale(drag_scale=1.3)])
    t0, tl, td = (tso.trim(v, airspeed_mps=12.0) for v in (veh, lag, drag))
    # a lag changes no steady state: same duties, and its states equal them
    assert np.allclose(tl.pwm, t0.pwm, atol=1e-9)
    assert np.allclose(tl.state[-4:], tl.pwm, atol=1e-9)
    # ... but adds four poles at -1/tau
    A = tso.linearize(lag, tl, statespace=False).A
    ev = np.sort(np.linalg.eigvals(A).real)
    assert np.sum(np.abs(ev + 20.0) < 1e-6) == 4
    # as a python-control system (no '.' allowed there: the effect states are named effect:state)
    ss = tso.linearize(lag, tl)
    assert ss.state_labels[-4:] == [f"motor_lag:duty_{i}" for i in range(1, 5)] and "." not in ss.name
    # 30 % more drag: more thrust for the same airspeed
    assert td.thrust_total_N > t0.thrust_total_N * 1.02 and np.all(td.pwm > t0.pwm)


# ----------------------------------------------------------------------------- info
def test_info_lists_the_carried_effects_with_their_sources(tmp_path):
    doc, _ = _load_doc(None)
    doc["effect"] = [_lag(0.0598) | {"time_constant": {"value": 0.0598, "unit": "s", "source": "fitted by X"}}]
    f = tmp_path / "v.toml"
    f.write_text(dump_vehicle_toml(doc))
    run = [sys.executable, "-m", "tailsitter_opt", "info", "--vehicle", str(f)]
    r = subprocess.run(run + ["--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["effects"][0]["name"] == "motor_lag" and d["effects"][0]["parameters"][0]["source"] == "fitted by X"
    assert len(d["states"]) == 21
    r = subprocess.run(run, capture_output=True, text=True)
    assert "time_constant = 0.0598 s  (fitted by X)" in r.stdout
    doc["effect"][0]["time_constant"]["value"] = 3.0
    f.write_text(dump_vehicle_toml(doc))
    r = subprocess.run(run, capture_output=True, text=True)
    assert r.returncode == 2 and "effect[0].time_constant" in r.stderr and r.stderr.strip().count("\n") == 0


def test_montecarlo_starts_a_carried_lag_steady(veh):
    """A campaign on a vehicle carrying a motor lag starts the lag's states at the first commanded
    duty: a still-air hover stays where the nominal one does (from zero lag states it dropped 0.23 m)."""
    from tailsitter_opt.campaign.montecarlo import montecarlo
    kw = dict(runs=1, turbulence="none", wind_max=0.0, perturb="none", controller="paper", duration=1.5, jit=False,
              chunk_s=0.5, batch=1)
    nominal = montecarlo(veh, "hover", **kw).rows[0]["altitude_error_max_m"]
    lag = montecarlo(veh.with_effects([MotorLag(0.06)]), "hover", **kw).rows[0]["altitude_error_max_m"]
    assert nominal < 1e-6 and lag < 1e-6
