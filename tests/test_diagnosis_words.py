"""Words that say no more than the numbers: no "best" candidate that is not identifiable, a share
below NO_CHANGE does not "explain part", a parameter on (or within AT_BOUND_TOL of) its bound is
"at the bound", and a separating condition lies inside the trimmable envelope and predicts a
difference of at least one floor, or the answer says that no flight condition separates them."""
from types import SimpleNamespace

import numpy as np
import pytest

from tailsitter_opt.diagnosis.ambiguity import SEPARATION_MIN_MS, separating_condition
from tailsitter_opt.diagnosis.bench import _bench_verdict
from tailsitter_opt.diagnosis.fit import AT_BOUND_TOL, NO_CHANGE, _parameter_rows
from tailsitter_opt.diagnosis.settings import DiagnosisSettings
from tailsitter_opt.diagnosis.verdict import decide
from tailsitter_opt.model.effects import Parameter

HEAD = {"channel": "M_y", "channels": ["M_y", "F_x"], "regime": "cruise"}


def _ev():
    return SimpleNamespace(settings=DiagnosisSettings(), hold=None,
                           gap=SimpleNamespace(significant=True, where={"headline": HEAD}))


def _row(effects, identifiable=True, share=0.2, assessment="explains part"):
    return SimpleNamespace(effects=effects, assessment=assessment, identifiable=identifiable, share=share,
                           gap_region_ms_without=5.0, implausible_parameters=[], parameters=[])


def _decide(entries, selection=None):
    rk = SimpleNamespace(selection=selection, entries=entries)
    return decide(_ev(), rk, SimpleNamespace(rivals=[], separation=None))


# ----------------------------------------------------------------------------- "best"
def test_a_candidate_that_is_not_identifiable_is_never_called_best():
    vd = _decide([_row(["aero_scale"], identifiable=False), _row(["h_force"], share=0.05)])
    assert vd.kind == "unexplained"
    assert "best" not in vd.text.replace("no candidate is best", ""), vd.text
    assert "aero_scale" in vd.text and "not identifiable" in vd.text and "no candidate is best" in vd.text
    # identifiable: it is the best, and the verdict says so
    vd = _decide([_row(["aero_scale"]), _row(["h_force"], share=0.05)])
    assert "(best: aero_scale, explains part)" in vd.text


def test_bench_verdict_does_not_call_a_non_identifiable_candidate_best():
    bm = SimpleNamespace(channels=["current"])
    sig = np.array([True])
    row = SimpleNamespace(effects=["thrust_scale"], assessment="no improvement",
                          parameters=[{"name": "thrust_scale.k_T", "identifiable": False}])
    kind, text = _bench_verdict(bm, sig, sig, [], None, [row])
    assert kind == "unexplained" and "best" not in text.replace("no candidate is best", "")
    assert "not identifiable" in text
    row.parameters[0]["identifiable"] = True
    assert "(best: thrust_scale" in _bench_verdict(bm, sig, sig, [], None, [row])[1]


# ----------------------------------------------------------------------------- "explains part"
def test_a_share_below_the_threshold_does_not_explain_part():
    cell = {"channel": "M_y", "regime": "cruise", "ratio_to_floor": 4.0}
    entries = [_row(["h_force"], share=1e-4)]

    def sel(share):
        return SimpleNamespace(effects=["h_force"], entry=SimpleNamespace(remaining=[cell], channel_score=0.15,
                                                                          share=share))
    vd = _decide(entries, sel(1e-4))
    assert vd.kind == "unexplained" and "explains part" not in vd.text, vd.text
    assert "does not explain" in vd.text and f"below {NO_CHANGE:g}" in vd.text
    vd = _decide(entries, sel(0.05))
    assert vd.kind == "partly_explained" and "h_force explains part" in vd.text


# ----------------------------------------------------------------------------- "at the bound"
def _fit_rows(p, p_corrected):
    q = Parameter("time_constant", 0.03, 0.01, 0.3, "s", "lag")
    n = 1
    fit = SimpleNamespace(model=SimpleNamespace(param_names=["motor_lag.time_constant"], params=[q]),
                          p=np.array([p]), p_corrected=np.array([p_corrected]), bias=np.zeros(n), sd=np.full(n, 1e-3),
                          ci_low=np.array([p_corrected - 2e-3]), ci_high=np.array([p_corrected + 2e-3]),
                          identifiable=np.ones(n, bool), at_bound=np.zeros(n, bool))
    return _parameter_rows(fit)[0]


@pytest.mark.parametrize("p_corrected, expected", [
    (0.01, True),                                   # exactly on its lower bound
    (0.01 + 0.5 * AT_BOUND_TOL * 0.29, True),       # within the tolerance
    (0.3, True),                                    # exactly on its upper bound
    (0.01 + 10 * AT_BOUND_TOL * 0.29, False),       # well inside
])
def test_a_parameter_on_its_bound_is_reported_at_the_bound(p_corrected, expected):
    """The solver's value sits inside the bounds; the noise-bias correction puts the reported
    value on (or next to) a bound: the row says 'at the bound' exactly when the reported value is
    within AT_BOUND_TOL of the range from it."""
    row = _fit_rows(0.05, p_corrected)
    assert row["value"] == p_corrected and row["at_bound"] is expected


# ----------------------------------------------------------------------------- separating condition
def _two_fits(diff_fast, diff_slow, n=400):
    """Residuals of two fits: differing by ``diff_fast`` floors at 20-30 m/s, ``diff_slow`` at 5 m/s."""
    fast = np.arange(n) >= n // 2
    airspeed = np.where(fast, np.linspace(20, 30, n), 5.0)
    s = np.ones(7)
    r_a = np.zeros((n, 7))
    r_b = r_a.copy()
    r_b[:, 4] = np.where(fast, diff_fast, diff_slow)
    data = SimpleNamespace(centres=np.arange(n))
    cond = {"airspeed": airspeed, "pitch": np.radians(np.where(fast, 10.0, 60.0))}
    regimes = np.where(fast, "cruise", "transition")
    return r_a, r_b, s, data, cond, regimes


def test_no_separating_condition_below_one_floor():
    """Predictions that differ by half a floor everywhere: no condition separates them."""
    out = separating_condition(*_two_fits(0.5, 0.5))
    assert out["condition"] is None and out["separable"] is False
    assert "no flight condition" in out["advice"]
    assert SEPARATION_MIN_MS == 1.0
    # one floor and a half somewhere: that condition is named
    out = separating_condition(*_two_fits(1.5, 0.5))
    assert out["separable"] and out["prediction_difference_ms"] >= SEPARATION_MIN_MS


def test_the_separating_condition_lies_inside_the_trimmable_envelope():
    """The fits differ most at 20-30 m/s, but the vehicle trims only up to 18 m/s: the condition
    named is inside 0..18 m/s (if it predicts a difference of a floor there), else none."""
    env = {"airspeed_mps": (0.0, 18.0), "pitch_deg": (0.0, 90.0)}
    out = separating_condition(*_two_fits(3.0, 1.2), envelope=env)
    assert out["separable"] and out["condition"] is not None
    assert "cruise" not in out["condition"] and "100" not in out["condition"]
    for c in out["all"]:
        if c["condition"].startswith("airspeed"):
            lo, hi = (float(x) for x in c["condition"].split()[1].split(".."))
            assert 0.0 <= lo < hi <= 18.0, c
    out = separating_condition(*_two_fits(3.0, 0.5), envelope=env)
    assert out["condition"] is None and "inside the trimmable envelope" in out["advice"]
    # without the envelope the same fits are separated at 20-30 m/s (9 floors^2): the envelope decides
    out = separating_condition(*_two_fits(3.0, 0.5))
    assert out["separable"] and out["prediction_difference_ms"] == pytest.approx(9.0)


@pytest.mark.parametrize("identifiable", [True, False])
def test_report_calls_the_top_fit_closest_not_best(identifiable):
    """The report's "how far it shrinks" section for a fit that does not explain: the closest fit,
    and not identifiable when it is not; never "best"."""
    from tailsitter_opt.diagnosis.report import _md_after
    ga = {"effects": ["aero_scale"], "applied": False, "identifiable": identifiable, "heldout_rmse_before": 3.0,
          "heldout_rmse_after": 2.5, "significant_channels_after": ["M_y"],
          "by_channel": {"M_y": {"unit": "N m", "before_rms": 0.1, "after_rms": 0.08}}}
    head = _md_after(SimpleNamespace(gap_after=ga))[1]
    assert "best" not in head and "the closest fit, not explaining" in head
    assert ("not identifiable" in head) is (not identifiable)
