"""The Gymnasium environment against its contract and against ground truth.

Oracles: Gymnasium's and SB3's env checkers (warnings are errors), two
instances stepped in lockstep, separate processes, a pickle round trip, and
the ground-truth camera moved exactly along the planned camera path (the
features it sees must be the planned reference).
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import vs_env
from vs_env import ENV_IDS
from vs_env.envs import VisualServoEnv
from vs_env.geometry.se3 import inverse_pose, make_pose, skew

try:
    from vs_env.cameras import UnifiedCamera  # noqa: F401

    HAVE_UNIFIED = True
except ImportError:  # pragma: no cover
    HAVE_UNIFIED = False


def _ids():
    out = []
    for env_id in ENV_IDS:
        marks = []
        if "Omni" in env_id and not HAVE_UNIFIED:
            marks.append(pytest.mark.skip(reason="vs_env.cameras.UnifiedCamera is not available yet"))
        out.append(pytest.param(env_id, marks=marks))
    return out


def se3_log(M: np.ndarray) -> np.ndarray:
    """Body twist xi (6,) with exp(xi^) = M (independent of vs_env: scipy + the closed-form V^-1)."""
    w = Rotation.from_matrix(M[:3, :3]).as_rotvec()
    th = np.linalg.norm(w)
    W = skew(w)
    if th < 1e-10:
        Vinv = np.eye(3) - 0.5 * W
    else:
        Vinv = np.eye(3) - 0.5 * W + (1 - th * np.sin(th) / (2 * (1 - np.cos(th)))) / th**2 * (W @ W)
    return np.concatenate([Vinv @ M[:3, 3], w])


def planned_wMc(env, info, t):
    """The ground-truth camera pose on the plan's camera path at normalised time t.

    The plan gives (R(t), b(t)/d*) with X = R X* + b (docs/math.md §Conventions): cMo(t) = [R, d* b/d*] cdMo.
    """
    gt = info["ground_truth"]
    R, b = env.unwrapped.path.camera_path(t)
    cMo = make_pose(R, b * gt["d_star"]) @ gt["cdMo"]
    wMo = gt["wMc"] @ gt["cMo"]
    return wMo @ inverse_pose(cMo)


def follow_plan(env, info, n_extra=0):
    """Step the env with the exact constant twists that reach the next planned pose; yield each step."""
    u = env.unwrapped
    T, dt = info["plan_duration"], info["dt"]
    n = int(np.ceil(T / dt)) + n_extra
    for k in range(n):
        target = planned_wMc(env, info, min((k + 1) * dt / T, 1.0))
        twist = se3_log(inverse_pose(u.robot.wMc) @ target) / dt
        action = twist / info["action_scale"]
        assert np.abs(action).max() <= 1.0, "the plan must stay within the action bounds for this oracle"
        out = env.step(action)
        yield out
        if out[2] or out[3]:
            return


def _checked(env_id, kwargs, checker):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Gymnasium's own notice that a -v0 id has a newer version is not a defect of the env.
        warnings.filterwarnings("ignore", message=".*is out of date", category=DeprecationWarning)
        env = gym.make(env_id, **kwargs)
        try:
            checker(env.unwrapped)
        finally:
            env.close()


_OTHER_CONFIGURATIONS = [
    ("vs_env/FreeCamera-v0", {"features": "rendered", "width": 160, "height": 120}),
    ("vs_env/FreeCamera-v0", {"target": "lines4", "noise_px": 0.5}),
    ("vs_env/EyeInHand-v0", {"control": "dynamic", "target": "nonplanar9"}),
    ("vs_env/EyeInHand-v0", {"robot": "panda", "reward": "goal"}),
    ("vs_env/FreeCamera-v1", {"target": "lines4", "noise_px": 0.5}),
    pytest.param("vs_env/OmniEyeInHand-v0", {"target": "lines4"},
                 marks=pytest.mark.skipif(not HAVE_UNIFIED, reason="no UnifiedCamera")),
]


@pytest.mark.parametrize("env_id, kwargs", [pytest.param(p.values[0], {}, marks=p.marks) for p in _ids()]
                         + _OTHER_CONFIGURATIONS)
def test_gymnasium_check_env_without_warnings(env_id, kwargs):
    _checked(env_id, kwargs, lambda env: check_env(env, skip_render_check=True))


@pytest.mark.parametrize("env_id", _ids())
def test_sb3_check_env_without_warnings(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    _checked(env_id, {}, lambda env: sb3_check_env(env, warn=True))


def _rollout(env, seed, n=40):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    trace = [obs]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample() * 0.3)
        trace.append((obs, r, term, trunc, info["termination"], info["ground_truth"]["wMc"]))
        if term or trunc:
            break
    return trace


@pytest.mark.parametrize("env_id", _ids())
def test_two_instances_in_lockstep_are_equal(env_id):
    a, b = gym.make(env_id), gym.make(env_id)
    try:
        assert data_equivalence(_rollout(a, 7), _rollout(b, 7), exact=True)
        # A different seed gives a different episode.
        assert not data_equivalence(_rollout(a, 8, 2)[0], _rollout(b, 7, 2)[0])
    finally:
        a.close(), b.close()


_SCRIPT = """
import hashlib, numpy as np, gymnasium as gym, vs_env
env = gym.make({env_id!r}, noise_px=0.3, **{kwargs!r})
obs, info = env.reset(seed=123)
h = hashlib.sha256()
rng = np.random.default_rng(5)
for k in range(30):
    for key in sorted(obs):
        h.update(obs[key].tobytes())
    obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 6))
    h.update(np.float64(r).tobytes())
print(h.hexdigest())
"""


@pytest.mark.parametrize("env_id, kwargs", [("vs_env/FreeCamera-v0", {}), ("vs_env/EyeInHand-v0", {}),
                                            ("vs_env/FreeCamera-v0", {"features": "rendered", "width": 160, "height": 120})])
def test_same_seed_bit_identical_in_separate_processes(env_id, kwargs):
    # The two processes run at once (each its own interpreter, as one after the other would be).
    procs = [subprocess.Popen([sys.executable, "-c", _SCRIPT.format(env_id=env_id, kwargs=kwargs)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    digests = [out.split()[-1] for out, _ in outs]  # the last line: PyBullet prints its argv on connecting
    assert digests[0] == digests[1] and len(digests[0]) == 64


@pytest.mark.parametrize("env_id", _ids())
def test_pickle_round_trip_continues_identically(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.full(6, 0.1))
    clone = pickle.loads(pickle.dumps(env))
    try:
        action = np.array([0.2, -0.1, 0.05, 0.0, 0.1, -0.2])
        assert data_equivalence(env.step(action)[:4], clone.step(action)[:4], exact=True)
        assert data_equivalence(env.reset(seed=11), clone.reset(seed=11), exact=True)
    finally:
        env.close(), clone.close()


@pytest.mark.parametrize("camera", ["pinhole", pytest.param("unified", marks=pytest.mark.skipif(not HAVE_UNIFIED, reason="no UnifiedCamera"))])
def test_reference_equals_features_at_reset_and_along_the_plan(camera):
    """The key oracle: a camera moved exactly along the plan sees features == reference (1e-6 px)."""
    # A tight success tolerance: the episode runs to the plan's end.
    env = gym.make("vs_env/FreeCamera-v0", camera=camera, target="plane8", success_tol_px=1e-4, settle_time=0.0)
    try:
        for seed in (0, 1, 2):
            obs, info = env.reset(seed=seed)
            u = env.unwrapped
            np.testing.assert_allclose(u.current_features, u.current_reference, rtol=0, atol=2**8 * np.finfo(float).eps * np.abs(u.current_reference).max())
            assert np.array_equal(obs["features"], obs["reference"])
            worst, steps = 0.0, 0
            for obs, _, term, trunc, step_info in follow_plan(env, info):
                worst = max(worst, np.abs(u.current_features - u.current_reference).max())
                # The observation is the float32 rounding of the same numbers.
                assert np.array_equal(obs["features"], u.current_features.reshape(-1).astype(np.float32))
                steps += 1
            assert worst < 1e-6, worst
            assert steps > 300
            # At the end of the plan the camera is at the desired pose.
            assert step_info["termination"] == "success"
            np.testing.assert_allclose(step_info["ground_truth"]["cMo"], step_info["ground_truth"]["cdMo"], atol=1e-9)
    finally:
        env.close()


@pytest.mark.parametrize("camera", ["pinhole", pytest.param("unified", marks=pytest.mark.skipif(not HAVE_UNIFIED, reason="no UnifiedCamera"))])
def test_lines_and_conics_follow_the_plan(camera):
    """Along the planned camera path, the measured lines (pinhole) or conics (unified) are the planned ones."""
    env = gym.make("vs_env/FreeCamera-v0", camera=camera, target="lines4")
    key = "conics" if camera == "unified" else "lines"
    try:
        obs, info = env.reset(seed=5)
        u = env.unwrapped
        assert obs[key].shape == ((24,) if key == "conics" else (12,))
        T, dt = info["plan_duration"], info["dt"]
        worst = 0.0
        for k, (obs, *_rest) in enumerate(follow_plan(env, info)):
            t = min((k + 1) * dt / T, 1.0)
            if camera == "unified":
                C = u.path.conics(t)
                planned = C / np.linalg.norm(C, axis=(1, 2), keepdims=True)
            else:
                planned = u.path.lines(t)
            worst = max(worst, np.abs(u.current_lines - planned).max())
            np.testing.assert_allclose(obs["reference_" + key], obs[key], atol=1e-4)
        assert worst < 1e-9, worst
    finally:
        env.close()


def test_reference_velocity_is_the_derivative_of_the_reference():
    env = gym.make("vs_env/FreeCamera-v0", target="nonplanar9")
    try:
        obs, info = env.reset(seed=4)
        T, dt = info["plan_duration"], info["dt"]
        p = env.unwrapped.path
        k = 150
        t, h = k * dt / T, 1e-6
        fd = (p.points(t + h) - p.points(t - h)) / (2 * h) / T
        for _ in range(k):
            obs, *_ = env.step(np.zeros(6))
        np.testing.assert_allclose(obs["reference_velocity"], fd.reshape(-1).astype(np.float32), rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(obs["phase"], [k * dt / T], rtol=2**3 * np.finfo(np.float32).eps)  # float32 observation
        np.testing.assert_allclose(obs["reference_depth"], info["d_star_hat"] * p.depth_ratios(t), rtol=2**3 * np.finfo(np.float32).eps)
        assert info["on_plane"].sum() == 3  # the virtual plane of Section 8.3
    finally:
        env.close()


def test_info_contract_and_ground_truth_depths():
    env = gym.make("vs_env/FreeCamera-v0", calibration_error=0.1)
    try:
        obs, info = env.reset(seed=0, options={"depth_error": 2.0})
        gt = info["ground_truth"]
        assert info["assumed_camera"].K[0, 0] == pytest.approx(1.1 * gt["K"][0, 0])
        assert info["d_star_hat"] == pytest.approx(2.0 * gt["d_star"])
        assert info["action_scale"].shape == (6,) and info["n_points"] == 4
        np.testing.assert_allclose(gt["wMc"] @ gt["cMo"], np.eye(4), rtol=0, atol=2**5 * np.finfo(float).eps)  # free camera: world = object
        X_c = env.unwrapped.target.points @ gt["cMo"][:3, :3].T + gt["cMo"][:3, 3]
        np.testing.assert_allclose(gt["depths"], X_c[:, 2], rtol=2**5 * np.finfo(float).eps)
        uv = X_c[:, :2] / X_c[:, 2:] @ gt["K"][:2, :2].T + gt["K"][:2, 2]
        np.testing.assert_allclose(obs["features"], uv.reshape(-1).astype(np.float32), atol=1e-4)
        _, _, _, _, step_info = env.step(np.zeros(6))
        assert set(step_info) >= {"termination", "tracking_error_px", "error_px", "is_success", "ground_truth"}
        assert set(step_info["ground_truth"]) >= {"wMc", "cMo", "K", "depths", "cdMo"}
    finally:
        env.close()


def test_actions_are_clipped_and_non_finite_actions_raise():
    a, b = gym.make("vs_env/FreeCamera-v0").unwrapped, gym.make("vs_env/FreeCamera-v0").unwrapped
    a.reset(seed=1), b.reset(seed=1)
    big = np.array([5.0, -3.0, 0.5, 2.0, -9.0, 0.1])
    assert data_equivalence(a.step(big)[:4], b.step(np.clip(big, -1, 1))[:4], exact=True)
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="NaN or inf"):
            a.step(np.array([0, 0, bad, 0, 0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        a.step(np.zeros(5))


def test_bad_kwargs_and_options_raise_value_error():
    with pytest.raises(ValueError, match="robot"):
        gym.make("vs_env/FreeCamera-v0", robot="ur5")
    with pytest.raises(ValueError, match="dt"):
        gym.make("vs_env/FreeCamera-v0", dt=float("nan"))
    with pytest.raises(ValueError, match="virtual plane"):
        gym.make("vs_env/FreeCamera-v0", camera="unified", target="nonplanar9")
    env = gym.make("vs_env/FreeCamera-v0")
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"rotation": 3})
    with pytest.raises(ValueError, match="calibration_error"):
        env.reset(seed=0, options={"calibration_error": [0.1, 0.2]})
    with pytest.raises(ValueError, match="axis"):
        env.reset(seed=0, options={"axis": [0, 0, 0]})
    with pytest.raises(ValueError, match="rotation_deg"):
        env.reset(seed=0, options={"rotation_deg": float("nan")})
    with pytest.raises(ValueError, match="pure rotation"):
        env.reset(seed=0, options={"motion": "rotation", "translation": 0.1})
    with pytest.raises(ValueError, match="rigid"):
        env.reset(seed=0, options={"cMo": np.ones((4, 4)), "cdMo": np.eye(4)})


def test_pure_roll_about_the_optical_axis_reaches_success_along_the_plan():
    env = gym.make("vs_env/FreeCamera-v0")
    try:
        obs, info = env.reset(seed=0, options={"rotation_deg": 170.0, "axis": [0, 0, 1], "translation": 0.0})
        gt = info["ground_truth"]
        rel = gt["cMo"] @ inverse_pose(gt["cdMo"])
        assert np.degrees(np.linalg.norm(Rotation.from_matrix(rel[:3, :3]).as_rotvec())) == pytest.approx(170.0)
        *_, (obs, _, term, _, step_info) = follow_plan(env, info)
        assert step_info["termination"] == "success"
    finally:
        env.close()


#: A small displacement (the planner needs two different images).
SMALL = {"rotation_deg": 3.0, "axis": [0, 0, 1], "translation": 0.01}


def _constant_twist_until_end(env, action, n=2000):
    for _ in range(n):
        _, r, term, trunc, info = env.step(np.asarray(action, float))
        if term or trunc:
            return info, r
    return info, r


def test_free_camera_failure_terminations():
    """feature_lost, too_close and collision, each in a constructed case."""
    env = gym.make("vs_env/FreeCamera-v0")
    try:
        env.reset(seed=0, options=SMALL)
        info, r = _constant_twist_until_end(env, [1, 0, 0, 0, 0, 0])  # sideways: the target leaves the image
        assert info["termination"] == "feature_lost" and r < -5
    finally:
        env.close()
    # Straight at the target, with a field of view wide enough to keep it in the image.
    env = gym.make("vs_env/FreeCamera-v0", fov_deg=110.0)
    try:
        env.reset(seed=0, options=SMALL)
        info, _ = _constant_twist_until_end(env, [0, 0, 1, 0, 0, 0])
        assert info["termination"] == "too_close"
        assert info["ground_truth"]["depths"].min() < 0.1
    finally:
        env.close()
    env = gym.make("vs_env/FreeCamera-v0", min_depth=0.005, fov_deg=160.0)
    try:
        env.reset(seed=0, options=SMALL)
        info, _ = _constant_twist_until_end(env, [0, 0, 1, 0, 0, 0])
        assert info["termination"] == "collision"
    finally:
        env.close()


def test_truncation_at_max_episode_steps():
    env = gym.make("vs_env/FreeCamera-v0", max_episode_steps=7)
    env.reset(seed=0)
    flags = [env.step(np.zeros(6))[3] for _ in range(7)]
    assert flags == [False] * 6 + [True]
    # Longer than the default 600 (1.5 T/dt): the constructor kwarg (make() would consume the name).
    for env in (VisualServoEnv(robot="free", max_episode_steps=650), gym.make("vs_env/FreeCamera-v0", time_limit=6.5)):
        env.reset(seed=0, options=SMALL)
        flags = [env.step(np.zeros(6))[3] for _ in range(650)]
        assert not any(flags[:-1]) and flags[-1]


def test_compute_reward_is_vectorised_and_matches_step():
    for reward in ("tracking", "goal"):
        env = gym.make("vs_env/FreeCamera-v0", reward=reward)
        env.reset(seed=2)
        ach, tgt, rewards, infos = [], [], [], []
        for action in (np.full(6, 0.2), np.zeros(6), np.array([1.0, 0, 0, 0, 0, 0])):
            obs, r, _, _, info = env.step(action)
            np.testing.assert_array_equal(obs["achieved_goal"], obs["features"])
            np.testing.assert_array_equal(obs["desired_goal"], obs["reference" if reward == "tracking" else "desired"])
            # Independent recomputation: -0.01 * mean feature distance in pixels.
            d = (obs["features"].astype(float) - obs["desired_goal"].astype(float)).reshape(-1, 2)
            assert r == pytest.approx(-0.01 * np.linalg.norm(d, axis=1).mean(), rel=1e-12)
            ach.append(obs["achieved_goal"]), tgt.append(obs["desired_goal"]), rewards.append(r), infos.append(info)
        batch = env.unwrapped.compute_reward(np.array(ach), np.array(tgt), infos)
        np.testing.assert_array_equal(batch, rewards)
        assert env.unwrapped.compute_reward(np.array(ach), np.array(tgt)).shape == (3,)
        env.close()


def test_make_vec_async():
    envs = gym.make_vec("vs_env/FreeCamera-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, info = envs.reset(seed=[0, 1])
        assert obs["features"].shape == (2, 8)
        assert not np.array_equal(obs["features"][0], obs["features"][1])
        obs, r, term, trunc, info = envs.step(np.zeros((2, 6), np.float32))
        assert r.shape == (2,) and "ground_truth" in info
    finally:
        envs.close()


def test_close_twice_and_many_cycles_do_not_leak():
    import resource

    import pybullet

    env = gym.make("vs_env/EyeInHand-v0")
    cid = env.unwrapped.sim.client._client
    env.close()
    env.close()
    assert not pybullet.getConnectionInfo(cid)["isConnected"]
    with pytest.raises(RuntimeError, match="closed"):
        env.reset(seed=0)

    def cycles(n):
        for _ in range(n):
            e = VisualServoEnv(robot="free", features="rendered")  # one PyBullet client
            e.close()

    # Each cycle connects a PyBullet client (about 10 ms); benchmarks/perf/env.py runs 1000.
    cycles(40)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    cycles(160)
    grown_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kb < 3_000, f"RSS grew by {grown_kb} kB over 160 create/close cycles"


@pytest.mark.parametrize("env_id", _ids())
def test_rgb_array_render_and_instance_metadata(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=160, height=120, dt=0.02)
    try:
        env.reset(seed=0)
        env.step(np.zeros(6))
        img = env.render()
        assert img.shape == (120, 320, 3) and img.dtype == np.uint8
        # The camera half shows the annotated target (not a blank frame) and differs from the external view.
        assert img[:, :160].std() > 5 and not np.array_equal(img[:, :160], img[:, 160:])
        assert env.unwrapped.metadata["render_fps"] == 50
        assert VisualServoEnv.metadata["render_fps"] == 100  # the class-level dict is untouched
    finally:
        env.close()


def test_lost_features_keep_their_last_seen_value():
    env = gym.make("vs_env/FreeCamera-v0", allow_feature_loss=True, max_episode_steps=400)
    try:
        obs, _ = env.reset(seed=0, options=SMALL)
        prev = obs
        for _ in range(400):
            obs, _, term, trunc, info = env.step(np.array([1.0, 0, 0, 0, 0, 0]))
            lost = obs["visible"].reshape(-1) == 0
            if lost.any():
                break
            prev = obs
        assert lost.any() and not term, "a feature must leave the image without ending the episode"
        f, p = obs["features"].reshape(-1, 2), prev["features"].reshape(-1, 2)
        np.testing.assert_array_equal(f[lost], p[lost])
        assert not np.array_equal(f[~lost], p[~lost])
        assert info["termination"] is None
    finally:
        env.close()


def test_pixel_noise_has_the_requested_spread_and_calibration_error_per_parameter():
    env = gym.make("vs_env/FreeCamera-v0", noise_px=0.5)
    try:
        obs, info = env.reset(seed=0, options={"calibration_error": [0.1, -0.2, 0.05, 0.0]})
        K, K_hat = info["ground_truth"]["K"], info["assumed_camera"].K
        np.testing.assert_allclose(np.diag(K_hat)[:2], np.diag(K)[:2] * [1.1, 0.8])
        np.testing.assert_allclose(K_hat[:2, 2], K[:2, 2] * [1.05, 1.0])
        res = []
        for _ in range(200):
            obs, _, _, _, info = env.step(np.zeros(6))
            res.append(obs["features"].reshape(-1, 2) - _true_pixels(env, info))
        res = np.concatenate(res)
        assert abs(res.mean()) < 0.05 and abs(res.std() - 0.5) < 0.05
    finally:
        env.close()


def _true_pixels(env, info):
    gt = info["ground_truth"]
    X = env.unwrapped.target.points @ gt["cMo"][:3, :3].T + gt["cMo"][:3, 3]
    return X[:, :2] / X[:, 2:] @ gt["K"][:2, :2].T + gt["K"][:2, 2]


def test_after_the_plan_the_reference_is_the_desired_image_at_rest():
    env = gym.make("vs_env/FreeCamera-v0", timing="min_energy", plan_duration=0.5)
    try:
        obs, info = env.reset(seed=0)
        for k in range(60):
            obs, *_ = env.step(np.zeros(6))
            if k == 10:
                assert np.abs(obs["reference_velocity"]).max() > 1.0  # min-energy: never at rest on the plan
        np.testing.assert_array_equal(obs["reference"], obs["desired"])
        assert not obs["reference_velocity"].any() and obs["phase"][0] == 1.0
    finally:
        env.close()


def test_motion_options_sample_pure_rotations_and_translations():
    env = gym.make("vs_env/FreeCamera-v0")
    try:
        _, info = env.reset(seed=0, options={"motion": "rotation", "rotation_deg": 40.0})
        gt = info["ground_truth"]
        centre = lambda cMo: -cMo[:3, :3].T @ cMo[:3, 3]  # noqa: E731
        np.testing.assert_allclose(centre(gt["cMo"]), centre(gt["cdMo"]), rtol=0, atol=2**5 * np.finfo(float).eps)  # metres, |centre| < 1 m
        assert info["motion"] == "rotation"
        _, info = env.reset(seed=0, options={"motion": "translation", "translation": 0.08})
        gt = info["ground_truth"]
        np.testing.assert_allclose(gt["cMo"][:3, :3], gt["cdMo"][:3, :3], rtol=0, atol=2**5 * np.finfo(float).eps)
        assert np.linalg.norm(centre(gt["cMo"]) - centre(gt["cdMo"])) == pytest.approx(0.08)
    finally:
        env.close()


@pytest.mark.parametrize("robot", ["xarm6", "panda"])
def test_arm_follows_the_plan(robot):
    env = gym.make("vs_env/EyeInHand-v0", robot=robot)
    try:
        _, info = env.reset(seed=1)
        u = env.unwrapped
        worst = max(np.abs(u.current_features - u.current_reference).max() for _ in follow_plan(env, info))
        # Kinematic control (Euler + one Newton step per step) leaves a second-order drift:
        # measured 5e-5 px over the 400 steps (the free camera is exact to 1e-9).
        assert worst < 1e-3
    finally:
        env.close()


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["square4", "plane8", "nonplanar9", "lines4"]),
       st.floats(0.0, 2.0), st.floats(-3.0, 3.0))
def test_observations_stay_in_their_space_under_random_driving(seed, target, noise, gain):
    """Whatever the actions (clipped), every observation is finite and inside its Box."""
    env = gym.make("vs_env/FreeCamera-v0", target=target, noise_px=noise, allow_feature_loss=True,
                   max_episode_steps=120)
    try:
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(120):
            obs, r, term, trunc, info = env.step(gain * rng.normal(size=6))
            assert env.observation_space.contains(obs)
            assert np.isfinite(r) and np.isfinite(info["tracking_error_px"])
            if term or trunc:
                break
    finally:
        env.close()


@pytest.mark.parametrize("target", ["square4", "nonplanar9"])
def test_compute_reward_batch_rows_equal_single_rows_bit_for_bit(target):
    env = VisualServoEnv(robot="free", target=target)
    rng = np.random.default_rng(0)
    A = rng.uniform(0, 640, (64, 2 * env.N)).astype(np.float32)
    G = rng.uniform(0, 640, (64, 2 * env.N)).astype(np.float32)
    batch = env.compute_reward(A, G)
    single = np.array([env.compute_reward(a, g) for a, g in zip(A, G)])
    assert np.array_equal(batch, single)
    d = (A.astype(float) - G.astype(float)).reshape(64, -1, 2)
    np.testing.assert_allclose(batch, -0.01 * np.linalg.norm(d, axis=2).mean(axis=1), rtol=2**5 * np.finfo(float).eps)
    np.testing.assert_allclose(env.compute_reward(A.reshape(8, 8, -1), G.reshape(8, 8, -1)), batch.reshape(8, 8))
