"""Confidence intervals for the campaigns' figures: a success rate and a percentile.

Success rate: the Wilson score interval
---------------------------------------
For ``k`` successes in ``n`` independent runs and the standard normal quantile ``z`` of the
confidence level (1.959964 for 95 %), the Wilson score interval is

    centre = (k + z^2 / 2) / (n + z^2),
    half   = z / (n + z^2) * sqrt(k (n - k) / n + z^2 / 4),

the set of success probabilities ``p`` that a score test of ``p`` at that level does not reject
(E. B. Wilson, "Probable inference, the law of succession, and statistical inference", Journal of
the American Statistical Association 22 (158), 209-212, 1927).  Unlike the normal-approximation
interval ``k/n +- z sqrt(p (1 - p) / n)`` it stays inside [0, 1] and does not collapse to a point at
0 of n or n of n (200 successes of 200 give [98.1 %, 100 %]), which is the case a campaign meeting
its target is in.  It is what ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``
returns.

A percentile: the percentile bootstrap
--------------------------------------
The interval of the ``q``-th percentile of a sample (the altitude error's p95 over the runs) is the
percentile bootstrap (B. Efron and R. J. Tibshirani, "An Introduction to the Bootstrap", Chapman &
Hall, 1993, ch. 13): draw :data:`BOOTSTRAP_RESAMPLES` resamples of the runs with replacement, take
the ``q``-th percentile of each (``numpy.percentile``, linear interpolation, as the point figure
is computed), and report the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of those.  The
resamples come from their own generator seeded by :data:`BOOTSTRAP_SEED` (not the campaign's), so
the same table always gives the same interval, and they are drawn and reduced as one numpy array
(``(B, n)`` indices, one partial sort per row): measured 5 ms for 200 runs and 34 ms for 1000
on a loaded 2-core machine.  The percentile bootstrap of a tail percentile covers a little less
than its nominal level in samples of this size: of 200 samples from an exponential distribution,
the 95 % interval of the p95 held the true p95 (ln 20) in 91.5 % of them for 200 runs per sample
and 93.5 % for 1000.
"""
from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

__all__ = ["wilson_interval", "bootstrap_percentile_interval", "BOOTSTRAP_RESAMPLES", "BOOTSTRAP_SEED",
           "CONFIDENCE", "describe_methods", "campaign_ci95", "format_interval"]

#: confidence level of every reported interval
CONFIDENCE = 0.95
#: bootstrap resamples per interval (Efron & Tibshirani recommend >= 1000 for percentile intervals)
BOOTSTRAP_RESAMPLES = 2000
#: seed of the bootstrap's own generator (independent of the campaign seed)
BOOTSTRAP_SEED = 0


def _z(level: float) -> float:
    if not (isinstance(level, (int, float)) and 0.0 < level < 1.0):
        raise ValueError(f"confidence level must lie in (0, 1), got {level!r}")
    return NormalDist().inv_cdf(0.5 + level / 2.0)


def wilson_interval(k: int, n: int, level: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` of a success probability from ``k`` successes in ``n``
    runs (NaN, NaN for ``n = 0``).

    Raises
    ------
    ValueError
        ``k`` or ``n`` not whole numbers with ``0 <= k <= n``, or a level outside (0, 1).
    """
    for name, v in (("k", k), ("n", n)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"wilson_interval: {name} must be an integer count, got {v!r}")
    k, n = int(k), int(n)
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    z = _z(level)
    if n == 0:
        return float("nan"), float("nan")
    z2 = z * z
    centre = (k + z2 / 2.0) / (n + z2)
    half = z / (n + z2) * math.sqrt(k * (n - k) / n + z2 / 4.0)
    # at 0 of n and n of n the bound is exactly 0 or 1 (centre - half rounds to a few ulp otherwise)
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high


def bootstrap_percentile_interval(x, q: float = 95.0, level: float = CONFIDENCE,
                                  resamples: int = BOOTSTRAP_RESAMPLES,
                                  seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile-bootstrap interval ``(low, high)`` of the ``q``-th percentile of the sample ``x``.

    NaN, NaN for an empty sample or one with a non-finite value (its percentile is not a number
    either); a sample of one value gives that value twice.

    Raises
    ------
    ValueError
        ``q`` outside [0, 100], a level outside (0, 1), or fewer than 1 resample.
    """
    x = np.asarray(x, float).ravel()
    if not (math.isfinite(q) and 0.0 <= q <= 100.0):
        raise ValueError(f"bootstrap_percentile_interval: q must lie in [0, 100], got {q!r}")
    _z(level)
    if not (isinstance(resamples, (int, np.integer)) and resamples >= 1):
        raise ValueError(f"bootstrap_percentile_interval: resamples must be a positive integer, got {resamples!r}")
    if x.size == 0 or not np.all(np.isfinite(x)):
        return float("nan"), float("nan")
    stats = _resampled_percentiles(np.sort(x), q, int(resamples), int(seed))
    a = (1.0 - level) / 2.0
    low, high = np.percentile(stats, [100.0 * a, 100.0 * (1.0 - a)])
    return float(low), float(high)


def _resampled_percentiles(xs: np.ndarray, q: float, resamples: int, seed: int) -> np.ndarray:
    """The ``q``-th percentile of each of ``resamples`` resamples of the sorted sample ``xs``.

    A resample is a row of indices into ``xs`` drawn uniformly with replacement; since ``xs`` is
    sorted, the resample's ``r``-th order statistic is ``xs`` at the row's ``r``-th smallest index, so
    one partial sort of the (small-integer) index rows finds the two order statistics around the
    virtual index ``(n - 1) q / 100``, between which the percentile is interpolated linearly
    (``numpy.percentile``'s default method)."""
    n = xs.size
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    idx = rng.integers(0, n, size=(resamples, n), dtype=np.int16 if n <= np.iinfo(np.int16).max else np.int64)
    h = (n - 1) * q / 100.0
    lo = min(int(math.floor(h)), n - 1)
    hi = min(lo + 1, n - 1)
    part = np.partition(idx, sorted({lo, hi}), axis=1)
    a, b = xs[part[:, lo]], xs[part[:, hi]]
    return a + (h - lo) * (b - a)


def describe_methods() -> dict:
    """How the intervals are made (for a result's JSON): level, success method, percentile method."""
    return {"confidence": CONFIDENCE, "success": "Wilson score interval (Wilson 1927)",
            "percentiles": f"percentile bootstrap (Efron & Tibshirani 1993), {BOOTSTRAP_RESAMPLES} resamples, "
                           f"seed {BOOTSTRAP_SEED}"}


def campaign_ci95(success, percentile_samples: dict, q: float = 95.0) -> dict:
    """The intervals a campaign reports: ``{"success_rate": [low, high]`` (Wilson, from the boolean
    ``success`` column), ``name: [low, high]`` for each sample of ``percentile_samples`` (the
    bootstrap interval of its ``q``-th percentile), ``"methods"``: :func:`describe_methods`\\ ``}``."""
    ok = np.asarray(success, bool).ravel()
    out = {"success_rate": list(wilson_interval(int(ok.sum()), int(ok.size)))}
    for name, x in percentile_samples.items():
        out[name] = list(bootstrap_percentile_interval(x, q))
    out["methods"] = describe_methods()
    return out


def format_interval(lo: float, hi: float, scale: float = 1.0, fmt: str = ".1f") -> str:
    """``"95 % CI 96.4-99.7"`` (``scale`` multiplies both bounds; ``"95 % CI n/a"`` for NaN)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{100 * CONFIDENCE:g} % CI n/a"
    return f"{100 * CONFIDENCE:g} % CI {scale * lo:{fmt}}-{scale * hi:{fmt}}"
