"""The controllers in the real envs: free camera, xArm6, and the omnidirectional camera.

Oracles: the env's own ground truth (``info["ground_truth"]``, read by the
tests only), the independent free-camera harness of test_controllers_harness
(exact SE(3) integration, analytic projection) for the retreat of IBVS, and
stable-baselines3's ``evaluate_policy`` for the agent protocol.

Rolls are exact pure rotations about the optical axis of a fronto-parallel,
centred desired camera, as in the roll table of docs/math.md §Interaction matrix and control.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from test_controllers_harness import FreeCameraHarness, max_retreat

import vs_env  # noqa: F401  (registers the ids)
from controllers import make_controller
from vs_env.geometry import exp_so3, inverse_pose, make_pose

#: Distance of the desired camera to the board (m), fronto-parallel and centred as in the roll table of docs/math.md §Interaction matrix and control.
D = 0.5
CDMO = inverse_pose(make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, D]))
ROBOTS = {"free": "vs_env/FreeCamera-v0", "arm": "vs_env/EyeInHand-v0"}


def roll_cMo(angle_deg, cdMo=CDMO):
    cdMc = make_pose(exp_so3([0.0, 0.0, np.radians(angle_deg)]), np.zeros(3))
    return inverse_pose(cdMc) @ cdMo


_ENVS: dict = {}


def env_for(env_id, **kw):
    """One env per configuration for the whole module (building the arm costs ~0.1 s)."""
    key = (env_id, tuple(sorted(kw.items())))
    if key not in _ENVS:
        _ENVS[key] = gymnasium.make(env_id, **kw)
    return _ENVS[key]


def run(env, agent, options=None, seed=0, obs_info=None):
    """One episode; returns the metrics (ground truth read here, by the test, never by the agent)."""
    obs, info = obs_info if obs_info is not None else env.reset(seed=seed, options=options)
    agent.reset(obs, info)
    gt = info["ground_truth"]
    z0 = float(gt["depths"].mean())
    out = {"retreat": 0.0, "min_depth": float(gt["depths"].min()), "max_tracking": 0.0, "steps": 0}
    while True:
        obs, _, terminated, truncated, inf = env.step(agent.act(obs))
        g = inf["ground_truth"]
        out["retreat"] = max(out["retreat"], float(g["depths"].mean()) - z0)
        out["min_depth"] = min(out["min_depth"], float(g["depths"].min()))
        out["max_tracking"] = max(out["max_tracking"], inf["tracking_error_px"])
        out["steps"] += 1
        if terminated or truncated:
            out.update(final_error=inf["error_px"], termination=inf["termination"], info=info)
            return out


# -- rolls about the optical axis (square4) -----------------------------------------------------


@pytest.mark.parametrize("robot", ["free", "arm"])
@pytest.mark.parametrize("angle", [160.0, 175.0, 180.0])
def test_planned_ibvs_converges_on_rolls_up_to_180(robot, angle):
    env = env_for(ROBOTS[robot], success_tol_px=0.5)
    r = run(env, make_controller("planned-ibvs"), {"cdMo": CDMO, "cMo": roll_cMo(angle)})
    assert r["termination"] == "success"
    assert r["final_error"] < 0.5
    assert r["max_tracking"] < 1.0
    assert r["retreat"] < 1e-6


def _harness_retreat(env, angle, steps=200):
    """Retreat of the same ``ibvs`` law on the independent harness, same K, target and poses."""
    u = env.unwrapped
    h = FreeCameraHarness(u.target.points, roll_cMo(angle), CDMO, K=u.camera.K, dt=u.dt,
                          plan_duration=u.plan_duration, action_scale=u.action_scale)
    return max_retreat(make_controller("ibvs"), h, steps)


@pytest.mark.parametrize("angle, retreat_m", [(160.0, 1.01), (170.0, 1.43), (175.0, 1.84)])
def test_ibvs_retreats_then_converges_on_the_free_camera(angle, retreat_m):
    """The known retreat of IBVS at the current features, with Z-hat = d-hat*.

    Unsaturated actions (v_max = 5 m/s) so the law itself shows. The size,
    about 2 d* at 160°, 2.9 d* at 170° and 3.7 d* at 175°, matches the harness
    to 1%. (With the true current depths in L instead of d-hat*, the harness
    reproduces docs/math.md's (§Interaction matrix and control) 4.9 / 11 / 24 m at 1 m: test_controllers_laws.)
    """
    env = env_for(ROBOTS["free"], v_max=5.0, w_max=10.0, plan_duration=10.0)
    r = run(env, make_controller("ibvs"), {"cdMo": CDMO, "cMo": roll_cMo(angle)})
    assert r["termination"] == "success"
    assert r["retreat"] == pytest.approx(retreat_m, abs=0.02)
    assert r["retreat"] == pytest.approx(_harness_retreat(env, angle), rel=0.01)


@pytest.mark.parametrize("name", ["ibvs", "ibvs-mean"])
def test_ibvs_and_mean_ibvs_never_converge_at_180_on_the_free_camera(name):
    """docs/math.md §Interaction matrix and control: at exactly 180° neither L at the current features nor the mean matrix converges.

    ``ibvs`` commands a pure retreat along the optical axis (the image only
    shrinks: measured 71 m in the 15 s episode); the mean matrix has a zero
    roll column, so ``ibvs-mean`` cannot turn the image at all.
    """
    env = env_for(ROBOTS["free"], v_max=5.0, w_max=10.0, plan_duration=10.0)
    r = run(env, make_controller(name), {"cdMo": CDMO, "cMo": roll_cMo(180.0)})
    assert r["termination"] is None  # truncated
    assert r["final_error"] > 50.0
    if name == "ibvs":
        assert r["retreat"] > 50.0
    else:
        assert r["retreat"] < 1e-6


@pytest.mark.parametrize("angle", [160.0, 180.0])
def test_ibvs_retreat_drives_the_arm_to_its_reach_limit(angle):
    """On the xArm6 the retreat (at the default 0.25 m/s) ends in a singularity, before convergence."""
    env = env_for(ROBOTS["arm"])
    r = run(env, make_controller("ibvs"), {"cdMo": CDMO, "cMo": roll_cMo(angle)})
    assert r["termination"] == "singularity"
    assert r["final_error"] > 100.0
    assert 0.15 < r["retreat"] < 0.25  # measured 0.18-0.20 m: about 80 steps at v_max


@pytest.mark.parametrize("robot", ["free", "arm"])
def test_ibvs_desired_crashes_into_the_target(robot):
    """docs/math.md §Interaction matrix and control: with L at the desired features the camera moves toward the target until Z -> 0."""
    env = env_for(ROBOTS[robot], allow_feature_loss=True)
    r = run(env, make_controller("ibvs-desired"), {"cdMo": CDMO, "cMo": roll_cMo(175.0)})
    assert r["termination"] == "too_close"
    assert r["min_depth"] < env.unwrapped.config.min_depth
    # With the default env, the same run ends earlier, as features leave the image.
    r2 = run(env_for(ROBOTS[robot]), make_controller("ibvs-desired"), {"cdMo": CDMO, "cMo": roll_cMo(175.0)})
    assert r2["termination"] == "feature_lost"


# -- large general motions, miscalibration, non-planar targets -----------------------------------


def _plan_stays_in_image(env) -> bool:
    u = env.unwrapped
    pts = u.path.points(np.linspace(0.0, 1.0, 201))
    return bool(u.camera.in_image(pts.reshape(-1, 2)).all())


def test_planned_ibvs_converges_on_large_general_motions():
    """60-170° about random axes plus 10 cm, free camera and arm (8 s plans so v_max is not exceeded).

    Scenarios whose plan leaves the image are skipped: the env's sampler checks
    visibility at both ends only, and no tracker can keep such features. On the
    arm, a run that hits a joint limit is replayed on the free camera from the
    same poses: it must converge there, so the failure is the arm's reach.
    """
    opts = {"rotation_deg": (60.0, 170.0), "translation": 0.1}
    free = env_for(ROBOTS["free"], plan_duration=8.0, success_tol_px=0.5)
    arm = env_for(ROBOTS["arm"], plan_duration=8.0, success_tol_px=0.5)
    done = {"free": 0, "arm": 0}
    for seed in range(6):
        for name, env in (("free", free), ("arm", arm)):
            obs, info = env.reset(seed=seed, options=opts)
            if not _plan_stays_in_image(env):
                continue
            r = run(env, make_controller("planned-ibvs"), obs_info=(obs, info))
            if name == "arm" and r["termination"] == "joint_limit":
                gt = info["ground_truth"]
                r = run(free, make_controller("planned-ibvs"), {"cMo": gt["cMo"], "cdMo": gt["cdMo"]})
            assert r["termination"] == "success", (name, seed, r["termination"])
            assert r["final_error"] < 0.5
            assert r["max_tracking"] < 5.0
            done[name] += 1
    assert done["free"] >= 4 and done["arm"] >= 4


@pytest.mark.parametrize("robot", ["free", "arm"])
@pytest.mark.parametrize("gain, plan_s", [(4.0, 4.0), (2.0, 8.0)])
def test_planned_ibvs_converges_with_bad_calibration(robot, gain, plan_s):
    """K-hat 30% off (fx, fy, cx, cy) and d-hat* = 2 d*, on a 170° roll.

    The plan computed with K-hat is not the image of any rigid motion (docs/math.md §Proposition 3,
    the paper's calibration independence is false), so the tracking
    error is large; it scales like 1/(lambda T): measured 36 px on both robots
    for lambda T = 16 s (and 18 px for lambda = 4, T = 8 s). The goal image is
    still reached, because the plan's end points are exact. With lambda = 1
    the arm ends in a singularity and the free camera needs T = 8 s.
    """
    env = env_for(ROBOTS[robot], success_tol_px=0.5, plan_duration=plan_s)
    r = run(env, make_controller("planned-ibvs", gain=gain),
            {"cdMo": CDMO, "cMo": roll_cMo(170.0), "calibration_error": 0.3, "depth_error": 2.0})
    assert r["info"]["d_star_hat"] == pytest.approx(2.0 * r["info"]["ground_truth"]["d_star"])
    assert r["termination"] == "success" and r["final_error"] < 0.5
    assert 10.0 < r["max_tracking"] < 50.0


@pytest.mark.parametrize("robot", ["free", "arm"])
def test_planned_ibvs_converges_on_a_non_planar_target(robot):
    """nonplanar9: 3 board marks as the virtual plane (seed Section 8.3), 6 raised marks."""
    env = env_for(ROBOTS[robot], target="nonplanar9", plan_duration=8.0, success_tol_px=0.5)
    for seed in (1, 2):
        obs, info = env.reset(seed=seed, options={"rotation_deg": (60.0, 170.0), "translation": 0.1})
        assert info["on_plane"].sum() == 3
        r = run(env, make_controller("planned-ibvs"), obs_info=(obs, info))
        assert r["termination"] == "success" and r["final_error"] < 0.5
        assert r["max_tracking"] < 5.0


@pytest.mark.parametrize("options", [
    {"rotation_deg": 150.0, "axis": (0.0, 0.0, 1.0)},
    {"rotation_deg": 150.0, "axis": (0.3, 0.2, 1.0), "translation": 0.05},
])
def test_planned_ibvs_converges_on_the_omnidirectional_camera(options):
    env = env_for("vs_env/OmniEyeInHand-v0", success_tol_px=0.5, max_tries=20)  # fail fast if planning breaks
    r = run(env, make_controller("planned-ibvs"), options, seed=0)
    assert getattr(r["info"]["assumed_camera"], "xi", 0.0) > 0.0
    assert r["termination"] == "success" and r["final_error"] < 0.5
    assert r["max_tracking"] < 5.0


@pytest.mark.parametrize("name", ["ibvs-mean", "pbvs"])
def test_mean_ibvs_and_pbvs_converge_on_a_large_roll(name):
    env = env_for(ROBOTS["free"], v_max=5.0, w_max=10.0, plan_duration=10.0)
    r = run(env, make_controller(name), {"cdMo": CDMO, "cMo": roll_cMo(170.0)})
    assert r["termination"] == "success"
    assert r["retreat"] < 1e-6


# -- the agent protocol with vector envs ----------------------------------------------------------


def test_evaluate_policy_runs_every_agent_on_a_vec_env():
    """SB3's evaluate_policy with two sub-envs; the agent reads each reset info through attach()."""
    def make():
        return Monitor(gymnasium.make(ROBOTS["free"]))  # Monitor: evaluate_policy reads true episode ends

    vec = DummyVecEnv([make, make])
    for name in ("planned-ibvs", "pbvs"):
        vec.seed(3)
        agent = make_controller(name).attach(vec)
        successes = []

        def callback(locals_, globals_):
            if locals_["done"]:
                successes.append(bool(locals_["info"].get("is_success")))

        rewards, lengths = evaluate_policy(agent, vec, n_eval_episodes=4, return_episode_rewards=True, callback=callback)
        assert len(rewards) == 4 and all(np.isfinite(rewards))
        assert all(successes) and len(successes) >= 4
    vec.close()


def test_gymnasium_vector_env_batches_match_single_envs():
    """A SyncVectorEnv in lockstep with single envs: same actions, bit for bit, across autoresets."""
    kw = dict(plan_duration=0.5, max_episode_steps=30)
    vec = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(ROBOTS["free"], **kw)] * 2)
    singles = [gymnasium.make(ROBOTS["free"], **kw) for _ in range(2)]
    obs, infos = vec.reset(seed=[5, 6])
    pairs = [s.reset(seed=sd) for s, sd in zip(singles, (5, 6))]
    agent = make_controller("planned-ibvs")
    agent.reset(obs, infos)
    solo = [make_controller("planned-ibvs") for _ in range(2)]
    for a, (o, i) in zip(solo, pairs):
        a.reset(o, i)
    single_obs = [p[0] for p in pairs]
    restarted = 0
    for _ in range(70):
        actions = agent.act(obs)
        for j in range(2):
            assert np.array_equal(actions[j], solo[j].act(single_obs[j]))
        obs, _, term, trunc, infos = vec.step(actions)
        if "assumed_camera" in infos:  # sub-envs that autoreset in this step report their reset info
            agent.reset(obs, infos)
        for j in range(2):
            o, _, t1, t2, _ = singles[j].step(actions[j])
            if "_assumed_camera" in infos and infos["_assumed_camera"][j]:
                o, i = singles[j].reset()
                solo[j].reset(o, i)
                restarted += 1
            single_obs[j] = o
            assert np.array_equal(o["features"], obs["features"][j])
    assert restarted >= 2
    vec.close()


def test_episodes_are_bit_identical_for_the_same_seed():
    a, b = (gymnasium.make(ROBOTS["free"], plan_duration=1.0) for _ in range(2))
    runs = []
    for env in (a, b):
        obs, info = env.reset(seed=11, options={"rotation_deg": 120.0, "translation": 0.05})
        agent = make_controller("planned-ibvs")
        agent.reset(obs, info)
        acts = []
        for _ in range(60):
            act = agent.act(obs)
            acts.append(act)
            obs, *_ = env.step(act)
        runs.append((np.stack(acts), obs["features"]))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


def test_latency_benchmark_reports_every_controller():
    """benchmarks/perf/controllers.run (used by vs-perf): one entry per controller, 8 points; speed is not asserted."""
    from benchmarks.perf.controllers import run as perf

    res = perf(n_calls=20, batch=3, batch_calls=2)
    assert res["points"] == 8 and res["batch"] == 3 and res["numpy_pinv_us"] > 0.0 and res["numpy_pinv_stack_us_per_env"] > 0.0
    from controllers import CONTROLLERS

    assert sorted(res["controllers"]) == sorted(CONTROLLERS)  # every registered controller, the new ones included
    for r in res["controllers"].values():
        assert 0.0 < r["act_best_us"] <= r["act_median_us"] <= r["act_p99_us"]
        assert 0.0 < r["batch_act_best_us_per_env"] <= r["batch_act_median_us_per_env"]
