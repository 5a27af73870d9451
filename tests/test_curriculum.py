"""The success-tolerance curriculum of the vector training env, and the error scale of its action.

Oracles: the env's own success rule. A VectorPolicyEnv whose curriculum holds the tolerance at
T px must end, reward and report every episode exactly as a VectorPolicyEnv on the env built with
``success_tol_px=T`` (the env's rule at T), driven by the same outputs; the shrinking schedule is
checked against its arithmetic; the error-scaled gain against its formula at another scale.
"""

from __future__ import annotations

import numpy as np
import pytest

import vs_env  # noqa: F401
from controllers.learning.actions import error_gain, scale_action
from controllers.learning.curriculum import ToleranceCurriculum
from controllers.learning.policy_input import LATEST, goal_rms_px
from controllers.learning.vector_training_env import VectorPolicyEnv

V1 = "vs_env/FreeCamera-v1"
# No pixel noise: a sub-env the curriculum ends is stepped on, unseen, to the decision's end (the vector
# env has no pause), which advances its noise generator, so its next episode's noise would differ.
KW = dict(decision_every=10, preprocessing=LATEST, action="error-scaled",
          randomize={"max_rotation_deg": 60.0, "p_noise": 0.0}, expert=True, shaping="log")


def test_curriculum_success_is_the_envs_own_rule_at_its_tolerance():
    B, seed, T = 4, 3, 20.0
    # The window is never filled: the tolerance stays at T for the whole test.
    cur = VectorPolicyEnv(V1, B, {"time_limit": 6.0}, curriculum={"start_px": T, "window": 10_000}, **KW)
    ref = VectorPolicyEnv(V1, B, {"time_limit": 6.0, "success_tol_px": T}, **KW)
    for v in (cur, ref):
        v.seed(seed)
    X, Xr = cur.reset(), ref.reset()
    np.testing.assert_array_equal(X, Xr)
    ended = successes = 0
    for _ in range(120):
        out = ref.expert_outputs()  # planned-ibvs: it converges, so episodes end by success
        np.testing.assert_allclose(cur.expert_outputs(), out, rtol=0, atol=0)
        for v in (cur, ref):
            v.step_async(out)
        X, rew, done, infos = cur.step_wait()
        Xr, rew_r, done_r, infos_r = ref.step_wait()
        np.testing.assert_array_equal(done, done_r)
        np.testing.assert_array_equal(X, Xr)
        np.testing.assert_allclose(rew, rew_r, rtol=1e-6, atol=1e-5)  # float32 sums of the same terms
        for i, ir in zip(infos, infos_r):
            assert i["env_steps"] == ir["env_steps"]
            if "termination" in ir:
                assert (i["termination"], bool(i["is_success"]), i["TimeLimit.truncated"]) == \
                       (ir["termination"], bool(ir["is_success"]), ir["TimeLimit.truncated"])
                np.testing.assert_array_equal(i["terminal_observation"], ir["terminal_observation"])
                ended += 1
                successes += ir["termination"] == "success"
    assert successes >= B  # the comparison covered successes, with the restarts after them
    assert cur.curriculum.tolerance == T and cur.curriculum.episodes == ended
    cur.close()
    ref.close()


def test_tolerance_shrinks_by_its_factor_when_the_window_succeeds_and_stops_at_the_envs():
    c = ToleranceCurriculum(10.0, 1.0, num_envs=2, settle_steps=3, target_rate=0.5, factor=0.5, window=4)
    c.record([True, False, False, False])  # 25% < 50%: kept
    assert c.tolerance == 10.0
    c.record([True, True, False, False])  # 50%: shrunk
    assert c.tolerance == 5.0
    c.record([True] * 3)  # the window is not full yet
    assert c.tolerance == 5.0
    c.record([True])
    assert c.tolerance == 2.5
    c.record([True] * 8)
    assert c.tolerance == 1.0 and not c.active
    assert c.history == [(0, 10.0), (8, 5.0), (12, 2.5), (16, 1.25), (20, 1.0)]
    # The settle rule: consecutive steps within the tolerance, counted only while a sub-env is stepped.
    c = ToleranceCurriculum(10.0, 1.0, num_envs=2, settle_steps=3)
    live, none = np.array([True, False]), np.zeros(2, bool)
    hits = [c.successes(np.array([5.0, 5.0]), live, none)[0] for _ in range(3)]
    assert hits == [False, False, True]
    c.restart([0])
    assert not c.successes(np.array([5.0, 5.0]), live, none)[0]
    assert not c.successes(np.array([50.0, 5.0]), live, none)[0]  # out of tolerance: the count restarts


def test_curriculum_refuses_a_start_below_the_envs_tolerance():
    with pytest.raises(ValueError, match="curriculum start tolerance"):
        ToleranceCurriculum(0.5, 1.0, num_envs=1, settle_steps=1)


def test_error_scale_sets_the_gain():
    rng = np.random.default_rng(1)
    des = rng.uniform(100, 500, (5, 8))
    s = des + rng.normal(0, 30, (5, 8))
    r = rng.uniform(-1, 1, (5, 6))
    rms = np.sqrt(np.mean((s - des) ** 2, axis=1) * 2)  # the RMS point error, from its definition
    np.testing.assert_allclose(goal_rms_px(s, des), rms, rtol=1e-14)
    for E in (50.0, 200.0):
        np.testing.assert_allclose(error_gain(s, des, E), np.minimum(1.0, rms / E), rtol=1e-14)
        np.testing.assert_allclose(scale_action(r, s, des, E), (np.minimum(1.0, rms / E)[:, None] * r).astype(np.float32),
                                   rtol=1e-6)
