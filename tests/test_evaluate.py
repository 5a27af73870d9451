"""benchmarks.evaluate: an agent object or name -> success with its Wilson interval, medians, rows, paired verdict.

Oracles: scipy.stats (binomtest's Wilson interval and its exact binomial test on the discordant
pairs, wilcoxon on the paired errors) and numpy's median, on the rows the run wrote.
"""

import math

import numpy as np
import pytest
from scipy import stats

from benchmarks import evaluate, evaluate_all
from benchmarks.run.suites import Suite
from controllers import PlannedIBVS

SUITE = Suite("test-evaluate", 1, "vs_env/FreeCamera-v1", "test",
              (("general 60°", {"rotation_deg": 60.0, "translation": 0.05}),
               ("roll 120°", {"rotation_deg": 120.0, "axis": (0, 0, 1), "translation": 0.0}),
               ("general 100°", {"rotation_deg": 100.0, "translation": 0.1})),
              env_kwargs={"time_limit": 4.0, "plan_duration": 2.0}, default_episodes=12)


@pytest.fixture(scope="module")
def run():
    return evaluate_all(["planned-ibvs", "ibvs"], SUITE, backend="vector")


def test_success_and_its_wilson_interval(run):
    e = run["ibvs"]
    k = sum(r["success"] == "true" for r in e.rows)
    assert (e.episodes, e.successes, e.success_rate) == (12, k, k / 12)
    ci = stats.binomtest(k, 12).proportion_ci(confidence_level=0.95, method="wilson")
    assert e.success_interval == pytest.approx((ci.low, ci.high), rel=1e-12, abs=1e-15)


def test_medians_are_the_rows_medians_with_an_interval_around_them(run):
    e = run["planned-ibvs"]
    fe = np.array([float(r["final_error_px"]) for r in e.rows])
    m, (lo, hi) = e.medians["final_error_px"]
    assert m == np.median(fe[np.isfinite(fe)]) and lo <= m <= hi
    assert [int(r["episode"]) for r in e.rows] == list(range(12))


def test_compare_is_the_paired_verdict(run):
    a, b = run["planned-ibvs"], run["ibvs"]
    c = a.compare(b)
    sa = np.array([r["success"] == "true" for r in a.rows])
    sb = np.array([r["success"] == "true" for r in b.rows])
    only_a, only_b = int((sa & ~sb).sum()), int((~sa & sb).sum())
    s = c.tests["success"]
    assert (s["b"], s["c"], c.episodes) == (only_a, only_b, 12)
    if only_a + only_b:
        assert s["p_value"] == pytest.approx(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue, rel=1e-12)
    d = np.array([float(x["final_error_px"]) - float(y["final_error_px"]) for x, y in zip(a.rows, b.rows)])
    d = d[np.isfinite(d)]
    assert c.tests["final_error_px"]["p_value"] == pytest.approx(stats.wilcoxon(d).pvalue, rel=1e-12)
    assert c.verdict in ("A better", "B better", "no detectable difference")
    assert (c.winner is None) == (c.verdict == "no detectable difference")
    assert "A = planned-ibvs, B = ibvs" in str(c)


def test_an_agent_object_with_a_label_beside_a_name(run):
    mine = evaluate(PlannedIBVS(gain=1.0), SUITE, label="mine", backend="vector")
    ref = run["planned-ibvs"]
    # The same law with the same parameters: the same episodes, row for row, under another label.
    assert [{k: v for k, v in r.items() if k not in ("controller", "wall_s")} for r in mine.rows] == \
           [{k: v for k, v in r.items() if k not in ("controller", "wall_s")} for r in ref.rows]
    assert mine.label == "mine" and mine.compare(ref).verdict == "no detectable difference"


def test_compare_refuses_other_episodes(run):
    other = evaluate("ibvs", SUITE, episodes=3, backend="vector", seed=1)
    with pytest.raises(ValueError, match="only the same episodes pair"):
        run["ibvs"].compare(other)
    with pytest.raises(ValueError, match="evaluate runs one agent"):
        evaluate("all", SUITE)
    assert not math.isnan(other.success_rate)
