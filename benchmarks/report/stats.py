"""Uncertainty of benchmark figures and paired comparisons of two agents, on scipy.stats.

* Success rates get the Wilson score 95% interval (Wilson 1927),
  ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``, from
  ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``. Unlike the
  normal ("Wald") interval it stays inside [0, 1] and is not empty at 0% or 100%.
* Medians get a percentile bootstrap 95% interval (``scipy.stats.bootstrap``,
  ``method="percentile"``, :data:`N_RESAMPLES` resamples) with a fixed seed, so a
  report is bit-identical when it is regenerated from the same episodes.
  Percentile rather than BCa: BCa's jackknife acceleration is undefined (NaN) on the
  ties a median of capped or repeated values often has.
* Learning runs are summarised over their seeds as rliable recommends (Agarwal et al. 2021,
  "Deep RL at the edge of the statistical precipice"): the interquartile mean (IQM,
  ``scipy.stats.trim_mean(x, 0.25)`` of the pooled per-run, per-suite scores) with a
  percentile-bootstrap 95% interval that resamples runs (seeds) within each suite (rliable's
  stratified bootstrap).
* Two agents run the same episodes, so they are compared pairwise:
  success with McNemar's exact test (the discordant pairs b = "A succeeded, B
  failed" and c = "A failed, B succeeded" are Binomial(b + c, 1/2) under H0, tested
  with ``binomtest``), errors with the Wilcoxon signed-rank test on the paired
  differences over the episodes both agents completed.

A verdict is "A better", "B better" or "no detectable difference" at the 5% level
(two-sided). The headline verdict is McNemar's on success; when that detects no
difference, the final-error test decides (lower is better), and ``decided_by``
says which one did: a detectable difference is not necessarily a large one (the
median paired difference is reported next to it). Tracking error is reported on
its own and does not enter the headline.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

__all__ = ["wilson_interval", "median_interval", "iqm", "iqm_interval", "paired_difference_interval", "mcnemar_exact", "paired_error_test", "compare_paired",
           "ALPHA", "N_RESAMPLES", "BOOTSTRAP_SEED", "A_BETTER", "B_BETTER", "NO_DIFFERENCE"]

#: Two-sided significance level of every test and 1 - the confidence level of every interval.
ALPHA = 0.05
#: Bootstrap resamples per interval: the interval's end points move by < 1% of its width between seeds.
N_RESAMPLES = 2000
#: Fixed bootstrap seed: regenerating a report from the same episodes gives the same intervals.
BOOTSTRAP_SEED = 0

A_BETTER, B_BETTER, NO_DIFFERENCE = "A better", "B better", "no detectable difference"


def _count(name: str, v) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 0:
        raise ValueError(f"{name} must be a non-negative integer count, got {v!r}")
    return int(v)


def wilson_interval(k: int, n: int, confidence: float = 1 - ALPHA) -> tuple[float, float]:
    """Wilson score interval of a success rate k/n; (nan, nan) when n = 0 (no episodes)."""
    k, n = _count("k", k), _count("n", n)
    if k > n:
        raise ValueError(f"k = {k} successes out of n = {n} episodes: need k <= n")
    if n == 0:
        return (math.nan, math.nan)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def median_interval(values, confidence: float = 1 - ALPHA, seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median of the finite ``values``.

    NaN (never-measured) values are left out. Fewer than 2 values give (nan, nan):
    one episode says nothing about the spread. All-equal values give (v, v).
    """
    a = np.asarray(values, float).reshape(-1)
    a = a[np.isfinite(a)]
    if a.size < 2:
        return (math.nan, math.nan)
    if np.all(a == a[0]):
        return (float(a[0]), float(a[0]))
    res = stats.bootstrap((a,), np.median, confidence_level=confidence, n_resamples=N_RESAMPLES,
                          method="percentile", vectorized=True, rng=np.random.default_rng(seed))
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def iqm(scores) -> float:
    """The interquartile mean of all entries: the mean of the middle half (``trim_mean(x, 0.25)``)."""
    a = np.asarray(scores, float).reshape(-1)
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError("the IQM needs at least one score, all finite")
    return float(stats.trim_mean(a, 0.25))


def iqm_interval(scores, confidence: float = 1 - ALPHA, seed: int = BOOTSTRAP_SEED,
                 n_resamples: int = N_RESAMPLES) -> tuple[float, float]:
    """Stratified percentile-bootstrap interval of :func:`iqm` over a (runs, suites) score matrix.

    Each resample draws, independently for every suite (column), as many runs (rows) with
    replacement as there are, and takes the IQM of the pooled draws (rliable's
    ``StratifiedBootstrap``). One run gives (nan, nan): a single seed says nothing about the spread
    over seeds.
    """
    a = np.asarray(scores, float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"scores must be a finite (runs, suites) matrix, got shape {np.shape(scores)}")
    n, m = a.shape
    if n < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(int(n_resamples), n, m))  # run drawn for each (resample, slot, suite)
    draws = np.take_along_axis(np.broadcast_to(a, (int(n_resamples), n, m)), idx, axis=1)
    boot = stats.trim_mean(draws.reshape(int(n_resamples), -1), 0.25, axis=1)
    lo, hi = np.quantile(boot, [(1 - confidence) / 2, (1 + confidence) / 2])
    return (float(lo), float(hi))


def paired_difference_interval(success_a, success_b, confidence: float = 1 - ALPHA,
                               seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile-bootstrap interval of ``p_A - p_B`` on paired successes (episodes resampled as pairs).

    ``scipy.stats.bootstrap(..., paired=True)``: each resample draws episodes with replacement and
    keeps both agents' outcomes of each drawn episode together, so the interval reflects the
    pairing (it is much narrower than two independent intervals when the agents agree on most
    episodes). No discordant pair gives (d, d) with d the observed difference.
    """
    a, b = _paired_bools(success_a, success_b)
    if a.size < 2:
        return (math.nan, math.nan)
    d = float(a.mean() - b.mean())
    if np.array_equal(a, b):
        return (d, d)
    res = stats.bootstrap((a.astype(float), b.astype(float)), lambda x, y, axis=-1: x.mean(axis=axis) - y.mean(axis=axis),
                          paired=True, confidence_level=confidence, n_resamples=N_RESAMPLES, method="percentile",
                          vectorized=True, rng=np.random.default_rng(seed))
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def mcnemar_exact(success_a, success_b) -> dict:
    """McNemar's exact test on paired successes: {"b", "c", "p_value", "verdict"}.

    b = episodes A succeeded and B failed, c = the reverse; p = the two-sided
    binomial test of b out of b + c at 1/2 (p = 1 with no discordant pair).
    """
    a, b_ = _paired_bools(success_a, success_b)
    b = int(np.sum(a & ~b_))
    c = int(np.sum(~a & b_))
    p = 1.0 if b + c == 0 else float(stats.binomtest(b, b + c, 0.5).pvalue)
    verdict = NO_DIFFERENCE if p >= ALPHA else (A_BETTER if b > c else B_BETTER)
    return {"n": int(a.size), "b": b, "c": c, "p_value": p, "verdict": verdict}


def paired_error_test(err_a, err_b) -> dict:
    """Wilcoxon signed-rank test of paired errors (lower is better) over the pairs both measured.

    Pairs with a NaN on either side (an episode an agent never completed) are
    left out. Returns {"n", "median_difference" (A - B), "p_value", "verdict"};
    p = 1 when there is no pair or every difference is 0. The direction is the
    sign of the signed-rank sum W+ - W- (negative: A's errors are smaller).
    """
    x, y = np.asarray(err_a, float).reshape(-1), np.asarray(err_b, float).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"paired errors need equal lengths, got {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = x[keep] - y[keep]
    n = int(d.size)
    med = float(np.median(d)) if n else math.nan
    nz = d[d != 0]
    if nz.size == 0:
        return {"n": n, "median_difference": med, "p_value": 1.0, "verdict": NO_DIFFERENCE}
    p = float(stats.wilcoxon(d, zero_method="wilcox").pvalue)
    signed_rank_sum = float(np.sum(np.sign(nz) * stats.rankdata(np.abs(nz))))
    verdict = NO_DIFFERENCE if p >= ALPHA else (A_BETTER if signed_rank_sum < 0 else B_BETTER)
    return {"n": n, "median_difference": med, "p_value": p, "verdict": verdict}


def compare_paired(success_a, success_b, final_a, final_b, tracking_a, tracking_b) -> dict:
    """The three paired tests and the headline verdict (success first, then final error)."""
    s = mcnemar_exact(success_a, success_b)
    f = paired_error_test(final_a, final_b)
    t = paired_error_test(tracking_a, tracking_b)
    if s["verdict"] != NO_DIFFERENCE:
        verdict, by = s["verdict"], "success"
    else:
        verdict, by = f["verdict"], (None if f["verdict"] == NO_DIFFERENCE else "final error")
    return {"success": s, "final_error_px": f, "max_tracking_error_px": t, "verdict": verdict, "decided_by": by}


def _paired_bools(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired successes need two equal-length 1-D sequences, got shapes {a.shape} and {b.shape}")
    for name, v in (("A", a), ("B", b)):
        if v.dtype != bool:
            raise ValueError(f"successes of {name} must be booleans, got dtype {v.dtype}")
    return a, b
