"""The campaigns' confidence intervals: Wilson's for a success rate, the percentile bootstrap for a p95."""
import math
from statistics import NormalDist

import numpy as np
import pytest

from tailsitter_opt.campaign.stats import bootstrap_percentile_interval, campaign_ci95, wilson_interval


def _wilson_closed_form(k, n, z):
    # Wilson (1927) written in the proportion form: (p + z^2/2n +- z sqrt(p q / n + z^2 / 4n^2)) / (1 + z^2/n)
    p = k / n
    d = 1 + z * z / n
    c = p + z * z / (2 * n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (c - h) / d, (c + h) / d


def test_wilson_interval_of_198_of_200_is_the_closed_form():
    z = NormalDist().inv_cdf(0.975)
    lo, hi = wilson_interval(198, 200)
    want = _wilson_closed_form(198, 200, z)
    assert lo == pytest.approx(want[0], rel=1e-12) and hi == pytest.approx(want[1], rel=1e-12)
    assert lo == pytest.approx(0.96428, abs=1e-5) and hi == pytest.approx(0.99725, abs=1e-5)
    # 200 runs cannot show 99 %: 198 of 200 reaches down to 96.4 %
    assert lo < 0.99
    # another level: the 99 % interval is wider
    lo99, hi99 = wilson_interval(198, 200, level=0.99)
    assert lo99 < lo and hi99 > hi


def test_wilson_interval_edge_counts():
    z = NormalDist().inv_cdf(0.975)
    for n in (1, 10, 200, 1000):
        lo, hi = wilson_interval(0, n)
        assert lo == 0.0 and hi == pytest.approx(_wilson_closed_form(0, n, z)[1], rel=1e-12) and hi > 0
        lo, hi = wilson_interval(n, n)
        assert hi == 1.0 and lo == pytest.approx(_wilson_closed_form(n, n, z)[0], rel=1e-12) and lo < 1
    assert wilson_interval(200, 200)[0] == pytest.approx(0.981155, abs=1e-6)   # 100 % of 200 shows >= 98.1 %
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    for bad in ((3, 2), (-1, 5), (1.5, 4), (True, 4)):
        with pytest.raises(ValueError, match="wilson_interval"):
            wilson_interval(*bad)
    with pytest.raises(ValueError, match="confidence level"):
        wilson_interval(1, 2, level=1.5)


def test_wilson_interval_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    if not hasattr(stats, "binomtest"):
        pytest.skip("scipy without binomtest")
    for k, n in ((198, 200), (0, 50), (50, 50), (7, 13), (990, 1000)):
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(ci.low, rel=1e-9, abs=1e-12) and hi == pytest.approx(ci.high, rel=1e-9, abs=1e-12)


def test_bootstrap_interval_of_a_large_sample_covers_the_true_p95():
    # exponential(1): p95 = ln 20
    true = math.log(20.0)
    x = np.random.default_rng(5).exponential(size=5000)
    lo, hi = bootstrap_percentile_interval(x, 95)
    assert lo < float(np.percentile(x, 95)) < hi
    assert lo <= true <= hi and hi - lo < 0.3
    # a larger sample: a narrower interval, still covering
    x = np.random.default_rng(6).exponential(size=20000)
    lo2, hi2 = bootstrap_percentile_interval(x, 95)
    assert lo2 <= true <= hi2 and hi2 - lo2 < 0.7 * (hi - lo)


def test_bootstrap_interval_covers_at_about_its_level():
    # 200 samples of 200 runs each: the interval holds the true p95 in most of them (the percentile
    # bootstrap of a tail percentile covers a little under 95 % at this size), not in all
    rng = np.random.default_rng(123)
    true = math.log(20.0)
    hits = sum(lo <= true <= hi for lo, hi in (bootstrap_percentile_interval(rng.exponential(size=200))
                                               for _ in range(200)))
    assert 0.85 <= hits / 200 <= 0.99, hits


def test_bootstrap_interval_is_reproducible_and_seeded_apart_from_the_sample():
    x = np.random.default_rng(0).normal(size=300)
    a = bootstrap_percentile_interval(x)
    assert a == bootstrap_percentile_interval(x.copy())                 # the same figure, bit for bit
    assert a != bootstrap_percentile_interval(x, seed=1)                 # its own generator, seeded
    # the percentile of each resample is numpy's (linear interpolation) of that resample
    from tailsitter_opt.campaign.stats import _resampled_percentiles
    xs = np.sort(x[:37])
    got = _resampled_percentiles(xs, 95.0, 50, 3)
    idx = np.random.default_rng(np.random.SeedSequence(3)).integers(0, 37, size=(50, 37), dtype=np.int16)
    assert np.allclose(got, np.percentile(xs[idx], 95, axis=1), rtol=0, atol=1e-12)
    assert bootstrap_percentile_interval([2.5]) == (2.5, 2.5)
    assert all(math.isnan(v) for v in bootstrap_percentile_interval([]))
    assert all(math.isnan(v) for v in bootstrap_percentile_interval([1.0, float("nan")]))
    with pytest.raises(ValueError, match="q must lie"):
        bootstrap_percentile_interval(x, q=120)
    with pytest.raises(ValueError, match="resamples"):
        bootstrap_percentile_interval(x, resamples=0)


def test_campaign_ci95_reports_both_intervals_and_the_methods():
    ok = np.r_[np.ones(198, bool), np.zeros(2, bool)]
    alt = np.random.default_rng(1).gamma(4.0, 0.15, size=200)
    d = campaign_ci95(ok, {"altitude_error_p95_m": alt})
    assert d["success_rate"] == list(wilson_interval(198, 200))
    assert d["altitude_error_p95_m"] == list(bootstrap_percentile_interval(alt, 95))
    assert "Wilson" in d["methods"]["success"] and "2000 resamples" in d["methods"]["percentiles"]
