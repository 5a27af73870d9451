"""The ``-v1`` ids: a reward that quitting cannot beat, scenarios independent of the agent's model,
the fallback reference, plan feasibility as data, and bounded reset options.

Oracles: real episodes of the ``default`` suite driven by the analytic agents and by quitters
(full speed along one axis until a feature leaves the image); the v0 sampler as the
counter-example; the interaction matrix ``pinv(L(s*, Z)) ds*/dt`` (:mod:`vs_env.cameras`) for
the plan's camera speeds, an independent route from the planner's camera path.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401
from benchmarks.run.suites import get_suite
from controllers import make_controller

QUITTERS = [np.eye(6, dtype=np.float32)[i] * s for i in range(6) for s in (1.0, -1.0)]
#: Reset options and a calibration error under which the -v0 sampler redraws (found by search, seeded).
HARD = {"rotation_deg": (150.0, 175.0), "translation": 0.1}
HARD_K_ERROR = [-0.6, 0.9, -0.9, 0.9]


def episode_return(env, seed, options, agent=None, action=None):
    obs, info = env.reset(seed=seed, options=options)
    if agent is not None:
        agent.reset(obs, info)
    total, done = 0.0, False
    while not done:
        a = agent.act(obs) if agent is not None else action
        obs, r, terminated, truncated, info = env.step(a)
        total += r
        done = terminated or truncated
    return total, info["termination"]


@pytest.fixture(scope="module")
def default_suite():
    return get_suite("default")


def vector_returns(venv, obs, info, agent=None, action=None):
    """Each sub-env's return and termination reason, every episode stepped to its end.

    ``venv`` is a reset vector env with ``autoreset_mode="disabled"`` (an ended sub-env waits, reward 0), so
    sub-env i is the single env's episode of its seed and options (lockstep-equal: tests/test_env_lockstep.py);
    the rewards are summed in step order, as :func:`episode_return` sums them.
    """
    B = venv.num_envs
    if agent is not None:
        agent.reset(obs, info)
    total, ended, term = np.zeros(B), np.zeros(B, bool), np.full(B, None, dtype=object)
    while not ended.all():
        a = agent.act(obs) if agent is not None else np.tile(np.asarray(action, np.float32), (B, 1))
        obs, r, terminated, truncated, info = venv.step(a)
        live = ~ended
        total[live] += r[live]
        done = live & (terminated | truncated)
        term[done] = info["termination"][done]
        ended |= done
    return total, term


def reset_suite_venv(env_id, suite, episodes):
    """A vector env with one sub-env per suite episode (its seed, its options), reset: (venv, obs, info)."""
    venv = gym.make_vec(env_id, num_envs=len(episodes), vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", **suite.env_kwargs)
    obs, info = venv.reset(seed=[ep.seed for ep in episodes], options={"episodes": [dict(ep.options) for ep in episodes]})
    return venv, obs, info


def policy_returns(env_id, suite, episodes, policies):
    """``{name: (returns, terminations)}`` of each policy (a constant action or an agent name) on every episode.

    The suite's episodes are drawn and planned once; each policy runs on a deep copy of that reset vector env
    (its arrays and per-sub-env generators copied bit for bit), the same episodes a fresh reset would give.
    """
    venv, obs, info = reset_suite_venv(env_id, suite, episodes)
    out = {}
    for name, policy in policies.items():
        copy_ = copy.deepcopy(venv)
        if isinstance(policy, str):
            out[name] = vector_returns(copy_, obs, info, agent=make_controller(policy))
        else:
            out[name] = vector_returns(copy_, obs, info, action=policy)
    return out


def test_progress_reward_success_beats_every_quitter_on_every_default_episode(default_suite):
    """Where an agent succeeds, its return beats every quitter's; a camera at rest earns exactly 0.

    Quitting from any state returns ``failure_penalty`` less than staying still there until the time
    limit (the shaping terms telescope: test_progress_reward_telescopes_to_the_goal_error_and_bonus).
    All 200 episodes of every policy run at once on the vector env, whose sub-env i is the single env's
    episode (tests/test_env_lockstep.py; re-checked here on one episode of each of the suite's scenarios).
    """
    episodes = default_suite.episodes()
    policies = {f"quit{i}": q for i, q in enumerate(QUITTERS)}
    policies.update(idle=np.zeros(6, np.float32), **{"planned-ibvs": "planned-ibvs", "ibvs": "ibvs"})
    res = policy_returns("vs_env/FreeCamera-v1", default_suite, episodes, policies)
    # The single env on the first cycle of scenarios: the same reasons, and the same returns: to 1e-9 relative
    # under a constant action; to 1e-6 under the agent (its batched act rounds its pinv differently from its
    # single act, and the closed loop carries that: the tolerance of the vector backend's test, test_benchmark.py).
    env = gym.make("vs_env/FreeCamera-v1", **default_suite.env_kwargs)
    for j, ep in enumerate(episodes[:len(default_suite.scenarios)]):
        for name, policy, rel in (("quit4", QUITTERS[4], 1e-9), ("planned-ibvs", "planned-ibvs", 1e-6)):
            agent = make_controller(policy) if isinstance(policy, str) else None
            ret, term = episode_return(env, ep.seed, ep.options, agent=agent, action=None if agent else policy)
            assert res[name][1][j] == term and res[name][0][j] == pytest.approx(ret, rel=rel, abs=1e-9), (name, ep.label)
    successes = {"planned-ibvs": 0, "ibvs": 0}
    for j, ep in enumerate(episodes):
        # A roll about the optical axis keeps the features in view: only the runs that do end in a failure quit.
        quitters = [res[q][0][j] for q in policies if q.startswith("quit") and res[q][1][j] not in (None, "success")]
        assert len(quitters) >= 8, ep.label
        quit_best = max(quitters)
        if ep.options.get("noise_px", 0.0) == 0.0:
            assert (res["idle"][0][j], res["idle"][1][j]) == (0.0, None), ep.label
        for name in successes:
            ret, term = res[name][0][j], res[name][1][j]
            if term == "success":
                successes[name] += 1
                assert ret > quit_best, (name, ep.label)
    # The agents do succeed on many of the 200 episodes (182 and 92 measured), so the property is tested where it matters.
    assert len(episodes) >= 200
    assert successes["planned-ibvs"] >= 170 and successes["ibvs"] >= 80, successes


def test_v0_tracking_reward_pays_for_quitting(default_suite):
    """The defect -v1 fixes: under -v0's reward the best quitter beats a camera that stays, on every episode."""
    env = gym.make("vs_env/FreeCamera-v0", **default_suite.env_kwargs)
    for ep in default_suite.episodes()[:8]:
        quit_best = max(r for r, term in (episode_return(env, ep.seed, ep.options, action=q) for q in QUITTERS)
                        if term not in (None, "success"))
        idle, _ = episode_return(env, ep.seed, ep.options, action=np.zeros(6, np.float32))
        assert quit_best > idle, ep.label


def test_progress_reward_telescopes_to_the_goal_error_and_bonus():
    env = gym.make("vs_env/FreeCamera-v1")
    obs, _ = env.reset(seed=3)
    u = env.unwrapped
    e0 = u.task.goal_error(obs)
    total, done, rng = 0.0, False, np.random.default_rng(0)
    while not done:
        obs, r, terminated, truncated, info = env.step(rng.uniform(-0.05, 0.05, 6).astype(np.float32))
        total += r
        done = terminated or truncated
    # Sum of k (e_prev - e) is k (e_0 - e_end), plus the bonus of the end; float32 observations, float64 sums.
    expected = 0.1 * (e0 - u.task.goal_error(obs)) + u.task.bonus(info["termination"])
    assert total == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_progress_reward_refuses_bonuses_that_let_quitting_win():
    with pytest.raises(ValueError, match="quitting"):
        gym.make("vs_env/FreeCamera-v1", success_bonus=0.0, failure_penalty=0.0)


@pytest.mark.parametrize("seed", range(8))
def test_v1_scenarios_do_not_depend_on_the_assumed_camera_or_depth(seed):
    env = gym.make("vs_env/FreeCamera-v1").unwrapped
    poses = []
    for err, depth in ((0.0, 1.0), (HARD_K_ERROR, 1.0), (0.9, 0.5), ([0.5, -0.5, 0.3, -0.3], 2.0)):
        _, info = env.reset(seed=seed, options={**HARD, "calibration_error": err, "depth_error": depth})
        gt = info["ground_truth"]
        poses.append((gt["cMo"], gt["cdMo"]))
    for cMo, cdMo in poses[1:]:
        assert np.array_equal(cMo, poses[0][0]) and np.array_equal(cdMo, poses[0][1])


def test_v0_sampler_selects_scenarios_the_planner_can_plan_and_v1_keeps_them():
    opts = {**HARD, "calibration_error": HARD_K_ERROR}
    v0 = gym.make("vs_env/FreeCamera-v0").unwrapped
    _, info_bad = v0.reset(seed=6, options=opts)
    _, info_true = v0.reset(seed=6, options=HARD)
    assert not np.array_equal(info_bad["ground_truth"]["cMo"], info_true["ground_truth"]["cMo"])
    v1 = gym.make("vs_env/FreeCamera-v1").unwrapped
    obs, info = v1.reset(seed=6, options=opts)
    assert np.array_equal(info["ground_truth"]["cMo"], info_true["ground_truth"]["cMo"])
    assert info["plan_ok"] is False and "behind the camera" in info["plan_error"]


def test_fallback_reference_holds_the_desired_image_and_agents_are_scored_on_it():
    env = gym.make("vs_env/FreeCamera-v1")
    obs, info = env.reset(seed=6, options={**HARD, "calibration_error": HARD_K_ERROR})
    assert not info["plan_ok"] and env.unwrapped.path is None
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    done, steps = False, 0
    while not done:
        np.testing.assert_array_equal(obs["reference"], obs["desired"])
        assert not obs["reference_velocity"].any()
        np.testing.assert_allclose(obs["reference_depth"], info.get("d_star_hat", obs["reference_depth"][0]), rtol=1e-6)
        obs, _, terminated, truncated, step_info = env.step(agent.act(obs))
        done, steps = terminated or truncated, steps + 1
    assert step_info["termination"] in (None, "success", "feature_lost", "too_close", "collision") and steps > 0


def test_plan_feasibility_speeds_agree_with_the_interaction_matrix_route():
    """max |v|/v_max and |w|/w_max of the plan, against pinv(L(s*, Z)) ds*/dt along the true-K plan."""
    env = gym.make("vs_env/FreeCamera-v1")
    _, info = env.reset(seed=2, options={"rotation_deg": 120.0, "translation": 0.1})
    u = env.unwrapped
    ref, feas = u.reference, info["plan_feasibility"]
    v, w = [], []
    for k in range(ref.n_steps):
        L = u.camera.interaction_matrix(ref.points[k], ref.depths[k])
        T = np.linalg.lstsq(L, ref.velocities[k].reshape(-1), rcond=None)[0]
        v.append(np.abs(T[:3]).max())
        w.append(np.abs(T[3:]).max())
    # Forward differences over dt against the instantaneous twist: a few parts in 1e3 at the speed peak.
    assert feas["max_v_ratio"] == pytest.approx(max(v) / 0.25, rel=1e-2)
    assert feas["max_w_ratio"] == pytest.approx(max(w) / 1.5, rel=1e-2)
    P = ref.points
    inside = np.all((P >= 20) & (P[..., 0:1] <= 640 - 21) & (P[..., 1:2] <= 480 - 21))
    assert feas["in_image"] == bool(inside) and feas["joints_ok"] is None


def test_plan_feasibility_flags_a_plan_that_leaves_the_image():
    env = gym.make("vs_env/FreeCamera-v1").unwrapped
    flags = [env.reset(seed=s, options={"rotation_deg": 170.0, "translation": 0.1})[1]["plan_feasibility"]["in_image"]
             for s in range(12)]
    assert not all(flags) and any(flags)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"translation": 100.0}, "MAX_TRANSLATION"),
        ({"translation": [0.0, 0.0, 5.0]}, "MAX_TRANSLATION"),
        ({"rotation_deg": 720.0}, r"within \[0, 180\]"),
        ({"rotation_deg": (170.0, 10.0)}, r"within \[0, 180\]"),
        ({"noise_px": 1e4}, "noise_px"),
        ({"cdMo": np.eye(4)}, "the given cdMo fails in every draw"),
    ],
)
def test_reset_options_out_of_range_raise_naming_the_cause(options, message):
    env = gym.make("vs_env/FreeCamera-v1", max_tries=20)
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"scenario": {"rotation_range_deg": (170, 10)}}, "rotation_range_deg"),
        ({"scenario": {"translation_range": (0.0, 50.0)}}, "translation_range"),
        ({"scenario": {"rotaton_range_deg": (0, 10)}}, "unknown scenario fields"),
        ({"bogus": 1}, "unknown env kwargs"),
        ({"reward": "sparse"}, "reward"),
        ({"plan_failure": "ignore"}, "plan_failure"),
    ],
)
def test_bad_env_settings_raise_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("vs_env/FreeCamera-v1", **kwargs)


def test_reference_limits_keep_the_reference_in_the_image_and_within_the_speed_limits():
    """reference_limits=True: on scenes whose plain plan leaves the image or asks more than v_max, the env's
    reference stays 20 px inside (checked on the tables) and its camera speeds within the limits (the
    feasibility data, itself checked against the interaction-matrix route above); the ends are unchanged."""
    opts = {"rotation_deg": 170.0, "translation": 0.1}
    plain = gym.make("vs_env/FreeCamera-v1").unwrapped
    limited = gym.make("vs_env/FreeCamera-v1", reference_limits=True).unwrapped
    fixed = 0
    for seed in range(8):
        _, info0 = plain.reset(seed=seed, options=opts)
        obs, info = limited.reset(seed=seed, options=opts)
        f0, f = info0["plan_feasibility"], info["plan_feasibility"]
        P = limited.reference.points
        assert np.all(P >= 20) and np.all(P[..., 0] <= 640 - 21) and np.all(P[..., 1] <= 480 - 21)
        # The feasibility speeds are forward differences over dt, good to 1% of the instantaneous twist
        # (test_plan_feasibility_speeds_agree_with_the_interaction_matrix_route); the time-scaling is exact.
        assert f["in_image"] and f["max_v_ratio"] <= 1.01 and f["max_w_ratio"] <= 1.01
        np.testing.assert_allclose(P[0], plain.reference.points[0], rtol=0, atol=1e-6)
        np.testing.assert_allclose(P[-1], plain.reference.points[-1], rtol=0, atol=1e-6)
        assert info["plan_duration"] >= 4.0 and limited.max_episode_steps >= round(1.5 * info["plan_duration"] / 0.01)
        fixed += (not f0["in_image"]) or f0["max_v_ratio"] > 1
    assert fixed >= 4  # the property is tested on plans that needed it
    with pytest.raises(ValueError, match="reference_limits"):
        gym.make("vs_env/FreeCamera-v1", reference_limits=True, target="lines4")
