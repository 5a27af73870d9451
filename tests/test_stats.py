"""Intervals and paired tests of benchmarks.report.stats against closed forms and hand-built data."""

import math

import numpy as np
import pytest
from scipy.special import comb
from scipy.stats import binom, norm

from benchmarks.report.stats import (A_BETTER, B_BETTER, NO_DIFFERENCE, compare_paired, mcnemar_exact, median_interval,
                              paired_error_test, wilson_interval)


def _wilson_closed_form(k, n, conf=0.95):
    z = norm.ppf(0.5 + conf / 2)
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


@pytest.mark.parametrize("k, n", [(0, 20), (1, 20), (7, 24), (5, 24), (19, 20), (20, 20), (100, 200), (3, 4)])
def test_wilson_interval_is_the_closed_form(k, n):
    lo, hi = wilson_interval(k, n)
    elo, ehi = _wilson_closed_form(k, n)
    assert lo == pytest.approx(elo, abs=1e-12) and hi == pytest.approx(ehi, abs=1e-12)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    if k == 0:
        assert lo == pytest.approx(0.0, abs=1e-15) and hi > 0.1  # a 0% rate still has an upper bound


def test_the_calibration_claim_of_issue_11_is_not_separated():
    # "residual-ppo 29% vs planned-ibvs 21%" was 7 against 5 successes of 24: the intervals overlap widely.
    a, b = wilson_interval(7, 24), wilson_interval(5, 24)
    assert a[0] < b[1] and b[0] < a[1]


@pytest.mark.parametrize("k, n", [(-1, 4), (5, 4), (1.5, 4), (True, 4)])
def test_wilson_interval_rejects_bad_counts(k, n):
    with pytest.raises(ValueError):
        wilson_interval(k, n)


def _mcnemar_by_hand(b, c):
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(comb(n, i, exact=True) for i in range(min(b, c) + 1)) / 2 ** n
    return min(1.0, 2 * tail)


@pytest.mark.parametrize("b, c, concordant", [(0, 0, 10), (6, 0, 4), (0, 6, 4), (5, 1, 20), (9, 1, 0), (10, 10, 3), (17, 3, 180)])
def test_mcnemar_exact_matches_the_binomial_tail(b, c, concordant):
    # Hand-made pairs: b (A yes, B no), c (A no, B yes), and concordant pairs split yes/yes, no/no.
    a = [True] * b + [False] * c + [True] * (concordant // 2) + [False] * (concordant - concordant // 2)
    bb = [False] * b + [True] * c + [True] * (concordant // 2) + [False] * (concordant - concordant // 2)
    r = mcnemar_exact(np.array(a), np.array(bb))
    assert (r["b"], r["c"], r["n"]) == (b, c, b + c + concordant)
    assert r["p_value"] == pytest.approx(_mcnemar_by_hand(b, c), rel=1e-12)
    expected = NO_DIFFERENCE if r["p_value"] >= 0.05 else (A_BETTER if b > c else B_BETTER)
    assert r["verdict"] == expected


def test_mcnemar_verdicts_on_known_cases():
    # 6 discordant pairs all one way: p = 2/64 = 0.03125 < 0.05.
    assert mcnemar_exact(np.array([True] * 6), np.array([False] * 6))["verdict"] == A_BETTER
    # 5 all one way: p = 2/32 = 0.0625, not detectable.
    assert mcnemar_exact(np.array([True] * 5), np.array([False] * 5))["verdict"] == NO_DIFFERENCE
    assert mcnemar_exact(np.array([False] * 6), np.array([True] * 6))["verdict"] == B_BETTER


def test_mcnemar_rejects_non_boolean_successes():
    with pytest.raises(ValueError, match="booleans"):
        mcnemar_exact(np.array([1, 0]), np.array([True, False]))
    with pytest.raises(ValueError, match="equal-length"):
        mcnemar_exact(np.array([True]), np.array([True, False]))


def test_paired_error_test_direction_and_nan_pairs():
    rng = np.random.default_rng(1)
    b = rng.uniform(1.0, 5.0, 60)
    a = b - rng.uniform(0.1, 0.5, 60)  # A's errors are always smaller
    a[:5] = np.nan  # episodes A never completed are left out, not counted as zeros
    r = paired_error_test(a, b)
    assert r["n"] == 55 and r["verdict"] == A_BETTER and r["median_difference"] < 0
    assert paired_error_test(b, a)["verdict"] == B_BETTER
    # Differences symmetric about 0: nothing to detect.
    d = np.concatenate([np.linspace(0.1, 1.0, 30), -np.linspace(0.1, 1.0, 30)])
    assert paired_error_test(b + d, b)["verdict"] == NO_DIFFERENCE
    # Identical errors, or no common episode: p = 1, never a crash.
    assert paired_error_test(b, b) == {"n": 60, "median_difference": 0.0, "p_value": 1.0, "verdict": NO_DIFFERENCE}
    assert paired_error_test([np.nan], [1.0])["n"] == 0


def test_headline_verdict_is_success_first_then_final_error():
    n = 40
    ok = np.ones(n, bool)
    fa, fb = np.full(n, 0.3), np.full(n, 0.3)
    fa = fa - np.linspace(0.01, 0.2, n)  # A's final errors smaller on every episode
    same = compare_paired(ok, ok, fa, fb, fb, fb)
    assert same["success"]["verdict"] == NO_DIFFERENCE and same["verdict"] == A_BETTER
    assert same["decided_by"] == "final error"
    # B succeeds on 8 episodes A fails: the success test decides, whatever the final errors say.
    sa = ok.copy()
    sa[:8] = False
    r = compare_paired(sa, ok, fa, fb, fb, fb)
    assert r["success"]["verdict"] == B_BETTER and r["final_error_px"]["verdict"] == A_BETTER
    assert r["verdict"] == B_BETTER and r["decided_by"] == "success"
    none = compare_paired(ok, ok, fb, fb, fb, fb)
    assert none["verdict"] == NO_DIFFERENCE and none["decided_by"] is None


def test_median_interval_is_deterministic_and_matches_the_order_statistic_interval():
    rng = np.random.default_rng(7)
    x = rng.normal(10.0, 2.0, 400)
    lo, hi = median_interval(x)
    assert (lo, hi) == median_interval(x)  # fixed seed: same report every time
    # The bootstrap median lands on order statistic x_(j) with the Binomial(n, 1/2) weights, so the
    # percentile interval is the distribution-free one, [x_(j), x_(k)] at the binomial 2.5% / 97.5%
    # quantiles, up to the bootstrap's Monte-Carlo error (a couple of ranks at 2000 resamples).
    s = np.sort(x)
    j, k = binom.ppf(0.025, x.size, 0.5), binom.isf(0.025, x.size, 0.5)
    assert abs(np.searchsorted(s, lo) - j) <= 3 and abs(np.searchsorted(s, hi) - k) <= 3
    # NaNs are never-measured episodes: left out. Degenerate inputs give defined answers.
    assert median_interval(np.append(x, np.nan)) == median_interval(x)
    assert all(math.isnan(v) for v in median_interval([1.0]))
    assert median_interval([2.0, 2.0, 2.0]) == (2.0, 2.0)


def test_iqm_is_the_mean_of_the_middle_half():
    from benchmarks.report.stats import iqm

    # Oracle: rliable's definition written out, the mean of the 2nd and 3rd quarters of the sorted scores.
    x = np.array([0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.4])
    assert iqm(x) == pytest.approx(np.mean(np.sort(x)[2:6]), rel=1e-15)
    assert iqm(np.array([[0.2, 0.4], [0.6, 0.8]])) == pytest.approx(0.5, rel=1e-15)
    with pytest.raises(ValueError, match="finite"):
        iqm([0.1, np.nan])


def test_iqm_interval_matches_the_exact_bootstrap_distribution():
    """Oracle: all 3^3 equally likely resamples of 3 runs (one suite), enumerated."""
    import itertools

    from scipy import stats as st

    from benchmarks.report.stats import iqm_interval

    runs = np.array([0.1, 0.5, 0.9])
    exact = np.array([st.trim_mean(runs[list(i)], 0.25) for i in itertools.product(range(3), repeat=3)])
    lo, hi = iqm_interval(runs[:, None], n_resamples=20000)
    # The exact distribution is discrete (27 atoms): its quantiles are the inverse of its CDF.
    assert lo == pytest.approx(np.quantile(exact, 0.025, method="inverted_cdf"), abs=1e-12)
    assert hi == pytest.approx(np.quantile(exact, 0.975, method="inverted_cdf"), abs=1e-12)
    # A finer check on 5 runs (3125 atoms): the Monte-Carlo quantiles within a fraction of the atom spacing.
    runs5 = np.array([0.0, 0.2, 0.3, 0.6, 1.0])
    exact5 = np.array([st.trim_mean(runs5[list(i)], 0.25) for i in itertools.product(range(5), repeat=5)])
    lo5, hi5 = iqm_interval(runs5[:, None], n_resamples=20000)
    assert lo5 == pytest.approx(np.quantile(exact5, 0.025, method="inverted_cdf"), abs=0.04)
    assert hi5 == pytest.approx(np.quantile(exact5, 0.975, method="inverted_cdf"), abs=0.04)
    assert all(np.isnan(iqm_interval([[0.3, 0.4]])))  # one seed: no interval
    with pytest.raises(ValueError, match="finite"):
        iqm_interval([[0.1], [np.inf]])


def test_paired_difference_interval_agrees_with_the_wald_interval_on_many_episodes():
    from benchmarks.report.stats import paired_difference_interval

    # Oracle: the Wald interval of a paired difference, d +- z sqrt(b + c - (b - c)^2 / n) / n, close to the
    # bootstrap's when n is large; and the pairing: a shared outcome narrows the interval.
    rng = np.random.default_rng(0)
    n = 400
    a = rng.uniform(size=n) < 0.55
    b = a.copy()
    flip = rng.uniform(size=n) < 0.2
    b[flip] = ~b[flip]
    lo, hi = paired_difference_interval(a, b)
    nb, nc = np.sum(a & ~b), np.sum(~a & b)
    d, se = (nb - nc) / n, np.sqrt(nb + nc - (nb - nc) ** 2 / n) / n
    assert lo == pytest.approx(d - 1.96 * se, abs=0.25 * se) and hi == pytest.approx(d + 1.96 * se, abs=0.25 * se)
    assert paired_difference_interval(a, a) == (0.0, 0.0)
    with pytest.raises(ValueError, match="booleans"):
        paired_difference_interval(a.astype(int), b)
