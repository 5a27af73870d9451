"""The arm/omni results page (benchmarks.studies.arm_omni) on hand-built rows: every count is checked against
the rows as written here, and McNemar's p against scipy's binomial test."""

import pytest
from scipy import stats

from benchmarks.studies.arm_omni import joints_table, overview_table


def _row(agent, i, success, termination, joints_ok="true"):
    return {"controller": agent, "episode": str(i), "success": "true" if success else "false",
            "termination": termination, "final_error_px": "0.5" if success else "40", "max_tracking_error_px": "2",
            "plan_joints_ok": joints_ok, "error": ""}


def test_joints_table_pairs_the_two_runs_episode_by_episode():
    # 10 episodes; as planned: 0-5 succeed, 6-7 joint_limit, 8-9 singularity (plans 6-9 outside the joints);
    # joint-aware: 0-8 succeed, 9 singularity (plan 9 still outside). Episode 10 only in the joint-aware run.
    plain = [_row("planned-ibvs", i, i < 6, "success" if i < 6 else "joint_limit" if i < 8 else "singularity",
                  "true" if i < 6 else "false") for i in range(10)]
    aware = [_row("planned-ibvs", i, i < 9, "success" if i < 9 else "singularity", "true" if i < 9 else "false")
             for i in range(11)]
    line = [ln for ln in joints_table(plain, aware).splitlines() if ln.startswith("| `planned-ibvs`")]
    assert len(line) == 1
    cells = [c.strip() for c in line[0].strip("|").split("|")]
    p = stats.binomtest(3, 3, 0.5).pvalue  # 3 discordant episodes (6, 7, 8), all for the joint-aware plan
    assert cells[1:7] == ["10", "6 / 9", f"3 / 0, {p:.2g}", "2 / 0", "2 / 1", f"3 / 0, {p:.2g}"]
    assert cells[7] == "6 / 9"
    assert cells[8] == "no detectable difference"  # 3 of 3 discordant pairs: p = 0.25 is no evidence at 95%


def test_overview_table_counts_and_marks_agents_a_run_lacks():
    docs = {k: {"suite": s, "suite_version": v, "env_id": f"vs_env/{e}",
                "controllers": c} for k, s, v, e, c in (
        ("free", "default", 2, "FreeCamera-v1", {"a": {"success_rate": 0.5, "episodes": 200, "success_ci": [0.43, 0.57]}}),
        ("arm", "arm", 3, "EyeInHand-v2", {"a": {"success_rate": 0.25, "episodes": 200, "success_ci": [0.2, 0.31]},
                                          "b": {"success_rate": 1.0, "episodes": 200, "success_ci": [0.98, 1.0]}}))}
    t = overview_table(docs).splitlines()
    assert t[0] == "| agent | `default@v2` (FreeCamera-v1) | `arm@v3` (EyeInHand-v2) |"
    assert t[2] == "| `a` | 100/200 [43%, 57%] | 50/200 [20%, 31%] |"
    assert t[3] == "| `b` | not run | 200/200 [98%, 100%] |"
    with pytest.raises(KeyError):
        overview_table({"x": {"suite": "s", "env_id": "e", "controllers": {}}})
