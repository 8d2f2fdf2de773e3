"""Named hand-offs (issue 22): the trim parameter vector through its layout, the diagnosis stages
through small frozen dataclasses, the result's dicts built once."""
import dataclasses

import numpy as np
import pytest

import tailsitter_opt as tso
from tailsitter_opt.analysis.trim import get_solver
from tailsitter_opt.analysis.trim_system import ParamLayout, build_system


def test_the_trim_parameter_vector_goes_through_its_layout(veh):
    m = tso.Model(veh, [tso.HForce()])
    s = get_solver(m)
    lay = s.param_layout
    assert lay == ParamLayout(m.np) and lay.size == build_system(m, "pitch").P.numel()
    P = s.params(20.0, flight_path_deg=3.0, turn_rate_dps=10.0, sideslip_deg=-2.0, wind=[1.0, -2.0, 0.5],
                 p=[0.3])
    d = lay.unpack(P)
    assert (d["condition"], d["flight_path_deg"], d["turn_rate_dps"], d["sideslip_deg"]) == (20.0, 3.0, 10.0, -2.0)
    assert d["wind"].tolist() == [1.0, -2.0, 0.5] and d["effect"].tolist() == [0.3]
    Q = lay.replace(P, condition=30.0)
    assert lay.unpack(Q)["condition"] == 30.0 and np.array_equal(np.delete(Q, lay.condition),
                                                                  np.delete(P, lay.condition))
    with pytest.raises(ValueError, match="effect parameters: expected 1, got 2"):
        lay.pack(20.0, effect=[0.3, 0.4])
    # the point reports what the layout holds
    tp = tso.trim(m, 20.0, turn_rate_dps=10.0, wind=[1.0, -2.0, 0.5], p=[0.3])
    assert tp.feasible and tp.turn_rate_dps == 10.0 and tp.wind_ned.tolist() == [1.0, -2.0, 0.5]
    assert tp.params.tolist() == [0.3]


def test_the_diagnosis_stages_hand_over_frozen_records_and_leave_them_unchanged(veh, monkeypatch):
    """The gap search's record is not mutated by the pipeline (it used to get ``log_import`` and
    ``rollout`` written into its dicts); the result carries both."""
    from tailsitter_opt.diagnosis import pipeline, stages
    from tailsitter_opt.diagnosis import validation as selftest
    from tailsitter_opt.io.flightlog import FlightLog

    t, cols = selftest.fly(veh, (), None, seed=3, rate=50.0)
    cols = {k: v for k, v in selftest.add_sensor_noise(t, cols, np.random.default_rng(3)).items() if "." not in k}
    seen = {}

    def spy(*args, **kw):
        seen["gap"] = g = find_gap(*args, **kw)
        seen["keys"] = (set(g.gap), set(g.where))
        return g

    find_gap = pipeline.find_gap
    monkeypatch.setattr(pipeline, "find_gap", spy)
    res = pipeline.diagnose(FlightLog(t, cols, {}), veh, ["cg_offset"])
    g = seen["gap"]
    assert (set(g.gap), set(g.where)) == seen["keys"]
    assert "log_import" in res.gap and "log_import" not in g.gap
    assert "rollout" in res.where and "rollout" not in g.where
    for rec in (stages.Evidence(*[None] * 9), stages.Ambiguity(), stages.GapAfter({})):
        with pytest.raises(dataclasses.FrozenInstanceError):
            rec.report = {}
