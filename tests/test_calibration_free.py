"""Calibration-free agents: planned-ibvs-selfcal (K and d* from commanded motions) and ibvs-broyden.

Oracles: ground-truth projection of known 3D points through known rotations
(the self-calibration must give back the K that made the images); the
first-order covariance of the maximum-likelihood estimate, checked by
Monte-Carlo; the true pixel interaction matrix ``L(K, Z)`` from the env's
ground truth (the Broyden/RLS estimate must converge to it); the env's own
success flag against planned-ibvs on the same episodes.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import vs_env  # noqa: F401  (registers the env ids)
from controllers import CONTROLLERS, make_controller
from controllers.broyden import broyden_update, damped_pinv, rls_update
from controllers.self_calibration import (
    depths_from_translation,
    desired_plane_distance,
    frame_homographies,
    intrinsics_from_images,
    intrinsics_from_rotations,
    plane_from_points,
    plane_normal_candidates,
    refine_intrinsics,
    translation_along_plane,
)
from benchmarks.run.suites import get_suite
from vs_env.cameras import fov_intrinsics

ENV = "vs_env/FreeCamera-v1"
K_ENV = fov_intrinsics(60.0, 640, 480)


def _scene(rng, K, angle_deg=6.0, steps=18):
    """The env's square target (12 cm) about 0.5 m ahead, and the frames the agent's schedule sees.

    Two legs of ``steps`` rotations of ``angle_deg`` in all, about x then y (the agent's defaults).
    """
    side = 0.06
    P = np.array([[-side, -side, 0.0], [side, -side, 0.0], [side, side, 0.0], [-side, side, 0.0]])
    R0 = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    X0 = P @ R0.T + np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.45, 0.6)])

    def proj(X):
        p = X @ K.T
        return p[:, :2] / p[:, 2:]

    step = np.radians(angle_deg) / steps
    R = np.eye(3)
    frames, Ms = [], []
    for axis in ((1.0, 0, 0), (0, 1.0, 0)):
        for _ in range(steps):
            R = R @ Rotation.from_rotvec(np.array(axis) * step).as_matrix()
            Ms.append(R.T)  # X_k = R_0k^T X_0
            frames.append(proj(X0 @ R))
    return X0, proj(X0), np.array(frames), np.array(Ms)


def _random_K(rng):
    f = rng.uniform(300, 900)
    return np.array([[f, 0.0, rng.uniform(250, 400)], [0, f * rng.uniform(0.8, 1.2), rng.uniform(180, 300)], [0, 0, 1]])


@pytest.mark.parametrize("seed", range(5))
def test_exact_features_recover_K_from_the_commanded_rotations(seed):
    """Exact (float64) projections through the commanded rotations give K back to 1e-6 relative."""
    rng = np.random.default_rng(seed)
    K = _random_K(rng)
    _, x0, frames, Ms = _scene(rng, K)
    K_lin = intrinsics_from_images(x0, frames, Ms)
    K_ml, _ = refine_intrinsics(K_lin, x0, frames, Ms)
    scale = np.abs(K).max()
    # OpenCV fits the homographies in float32 (about 1e-7 relative), hence the linear estimate's 1e-5;
    # the refinement is float64 throughout.
    assert np.abs(K_lin - K).max() < 1e-5 * scale
    assert np.abs(K_ml - K).max() < 1e-6 * scale
    # The homographies themselves are K M K^-1 up to scale.
    H = frame_homographies(x0, frames)
    Ht = K @ Ms @ np.linalg.inv(K)
    Hn = H / H[:, 2:, 2:]
    np.testing.assert_allclose(Hn, Ht / Ht[:, 2:, 2:], atol=1e-5 * np.abs(Ht / Ht[:, 2:, 2:]).max())


def test_noise_accuracy_matches_the_first_order_covariance():
    """At 0.25 px noise the ML estimate's spread is sigma^2 (J^T J)^-1 (first order), by Monte-Carlo."""
    rng = np.random.default_rng(11)
    K = K_ENV
    _, x0, frames, Ms = _scene(rng, K)
    sigma = 0.25
    _, C = refine_intrinsics(K, x0, frames, Ms)
    predicted = sigma * np.sqrt(np.diag(C))
    # The derived accuracy (docs/math.md): 0.6-0.9 px on fx, fy and 2.4-2.6 px on cx, cy for this 100 px target.
    assert np.all(predicted < 4.0) and np.all(predicted > 0.1)
    n = 400
    est = np.empty((n, 4))
    for i in range(n):
        a0 = x0 + rng.normal(0, sigma, x0.shape)
        fr = frames + rng.normal(0, sigma, frames.shape)
        Ke, _ = refine_intrinsics(intrinsics_from_images(a0, fr, Ms), a0, fr, Ms)
        est[i] = Ke[0, 0], Ke[1, 1], Ke[0, 2], Ke[1, 2]
    truth = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    sd = est.std(axis=0, ddof=1)
    # A sample sd over 400 draws has a relative sd of 1/sqrt(2 n) = 3.5%: 15% is over 4 of them.
    np.testing.assert_allclose(sd / predicted, 1.0, atol=0.15)
    # Unbiased to first order: the mean within 4 standard errors (plus the O(sigma^2) bias, far smaller).
    assert np.all(np.abs(est.mean(axis=0) - truth) < 4 * predicted / np.sqrt(n) + 0.02 * predicted)
    # And the whole covariance: the Mahalanobis distances of the draws average 4 (chi-square, 4 dof).
    Cn = sigma**2 * C
    d2 = np.einsum("ni,ij,nj->n", est - truth, np.linalg.inv(Cn), est - truth)
    assert abs(d2.mean() - 4.0) < 4 * np.sqrt(8.0 / n) + 0.4


def test_depths_plane_and_desired_distance_from_a_commanded_translation():
    rng = np.random.default_rng(2)
    K = _random_K(rng)
    X0, x0, _, _ = _scene(rng, K)
    b = np.array([0.03, -0.01, 0.005])
    X1 = X0 - b
    x1 = (X1 @ K.T)[:, :2] / X1[:, 2:]
    Z = depths_from_translation(K, x0, x1, b)
    np.testing.assert_allclose(Z, X0[:, 2], rtol=1e-9)
    n, d = plane_from_points(X1)
    assert d > 0 and abs(np.linalg.norm(n) - 1) < 1e-12
    # A desired view of the same plane, 0.4 m away along its normal, seen by a rotated camera.
    Rd = Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix()
    c = X1.mean(axis=0) - 0.4 * n  # the desired camera centre, in camera-1 coordinates
    Xd = (X1 - c) @ Rd  # camera-1 points seen from the desired camera with orientation Rd
    xd = (Xd @ K.T)[:, :2] / Xd[:, 2:]
    nd = Rd.T @ n
    d_star_true = float(nd @ Xd[0])
    assert desired_plane_distance(K, d, xd, x1) == pytest.approx(d_star_true, rel=1e-6)


def test_rls_and_broyden_jacobians_converge_to_the_true_interaction_matrix():
    """On a static target under persistent excitation, B/(scale dt) -> L(K, Z) from the ground truth."""
    env = gym.make(ENV, time_limit=10.0)
    opts = {"rotation_deg": 60.0, "translation": 0.05, "calibration_error": 0.5, "depth_error": 2.0}
    for update in ("rls", "broyden"):
        obs, info = env.reset(seed=5, options=opts)
        agent = make_controller("ibvs-broyden", update=update)
        agent.reset(obs, info)
        ctx = agent._contexts[0]
        cam = env.unwrapped.camera  # the true K
        gt = info["ground_truth"]
        rng = np.random.default_rng(0)
        errors = []
        for k in range(400):
            s = np.asarray(obs["features"], float).reshape(-1, 2)
            agent.observe(ctx, s, np.ones(4, bool), np.full(4, ctx.d_star_hat))
            L = cam.interaction_matrix(s, gt["depths"])
            errors.append(np.linalg.norm(agent.jacobian() - L) / np.linalg.norm(L))
            # Random signs, alternating so that the camera stays near its pose (L barely changes).
            u = (rng.choice([-1.0, 1.0], 6) * 0.02 * (-1) ** k).astype(np.float32).astype(float)
            ctx.memory["u"] = u
            obs, _, term, _, step_info = env.step(u)
            assert not term
            gt = step_info["ground_truth"]
        assert errors[0] > 0.3, "the assumed model must start far from the truth"
        # The secant floor: a step turns the camera by |T dt| ~ 3e-4 rad, so dS = L u + O(3e-4 |L u|);
        # float32 features add 3e-5 px on 0.1 px of motion. 5e-3 leaves room for the RLS transient.
        assert errors[-1] < 5e-3, (update, errors[::50])


def test_update_rules_are_the_published_formulas():
    """One step of each rule against its closed form (Broyden: the secant condition; RLS: the batch LS)."""
    rng = np.random.default_rng(1)
    B = rng.normal(size=(8, 6))
    u, ds = rng.normal(size=6), rng.normal(size=8)
    np.testing.assert_allclose(broyden_update(B, u, ds, 1.0) @ u, ds, atol=1e-12 * np.abs(ds).max())
    # RLS without forgetting from P0 = p I is ridge regression on the samples so far.
    p, Bk, P = 10.0, B.copy(), 10.0 * np.eye(6)
    U, S = rng.normal(size=(20, 6)), rng.normal(size=(20, 8))
    for uk, sk in zip(U, S):
        Bk, P = rls_update(Bk, P, uk, sk, 1.0)
    ridge = np.linalg.solve(U.T @ U + np.eye(6) / p, U.T @ S + B.T / p).T
    np.testing.assert_allclose(Bk, ridge, atol=1e-10 * np.abs(ridge).max())
    Jp = damped_pinv(B, 1e12)
    np.testing.assert_allclose(Jp, np.linalg.pinv(B), atol=1e-9 * np.abs(Jp).max())


def _episode(opts, seed):
    env = gym.make(ENV, time_limit=10.0)
    obs, info = env.reset(seed=seed, options=opts)
    return env, obs, info


def _run(agent, env, obs, info):
    agent.reset(obs, info)
    actions = []
    while True:
        a = agent.act(obs)
        actions.append(a)
        obs, _, term, trunc, step_info = env.step(a)
        if term or trunc:
            return bool(step_info["is_success"]), np.array(actions)


#: calibration@v2's first 24 episodes are one of each scenario; planned-ibvs fails all of these (measured).
SELFCAL_EPISODES = (13, 18, 19, 23)  # K-hat 50% 140°, 90% 90° and 140°, 90% 140° with d-hat* x2
BROYDEN_EPISODES = (8, 9, 20)  # K-hat 30% with d-hat* x0.5 (90° and 140°), K-hat 90% with d-hat* x0.5 (90°)


def _suite_episode(index):
    suite = get_suite("calibration@v2")
    ep = suite.episodes(24)[index]
    env = gym.make(suite.env_id, **suite.env_kwargs)
    obs, info = env.reset(seed=ep.seed, options=ep.options)
    return env, obs, info


def test_selfcal_succeeds_where_planned_ibvs_fails_and_recovers_K_in_the_env():
    """Success counts on four wrong-K-hat episodes; the agent's K to 2e-6 relative (float32 features)."""
    wins = {"planned-ibvs": 0, "planned-ibvs-selfcal": 0}
    for index in SELFCAL_EPISODES:
        for name in wins:
            env, obs, info = _suite_episode(index)
            agent = make_controller(name)
            ok, _ = _run(agent, env, obs, info)
            wins[name] += ok
            if name == "planned-ibvs-selfcal":
                rep = agent.selfcal_report()
                assert rep["status"] == "ok"
                K = info["ground_truth"]["K"]
                # float32 features: rounding of rms 6e-5 / sqrt(12) = 1.8e-5 px at 640 px, which the first-order
                # covariance (0.6-0.9 px on f, 2.6 px on c per 0.25 px: test above) turns into 1.9e-4 px on cx,
                # 4.5e-7 relative: 2e-6 is over 4 of those standard deviations.
                assert np.abs(rep["K"] - K).max() < 2e-6 * np.abs(K).max()
                # d* goes through K, the depths and a homography: measured within 2.4e-5 over 48 suite episodes.
                assert rep["d_star"] == pytest.approx(info["ground_truth"]["d_star"], rel=1e-4)
    assert wins == {"planned-ibvs": 0, "planned-ibvs-selfcal": len(SELFCAL_EPISODES)}


def _true_plane(K, s, depths):
    """(n, d) of the plane through the ground-truth points depth * K^-1 [s; 1] (current camera), d >= 0."""
    P = depths[:, None] * (np.column_stack([s, np.ones(len(s))]) @ np.linalg.inv(K).T)
    c = P.mean(axis=0)
    n = np.linalg.svd(P - c)[2][2]
    return (n, float(n @ c)) if n @ c > 0 else (-n, float(-n @ c))


@pytest.mark.parametrize("seed", range(4))
def test_plane_normal_from_the_desired_homography_and_a_translation_along_it(seed):
    """Oracle: a known plane seen from two known poses; its normal in the current camera must be a candidate.

    The pixels are exact projections (float64); OpenCV's homography fit stops its refinement at its own
    criteria, which left the normal 5.7e-7 off (largest of these seeds, measured): 1e-5 is the bound.
    """
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    n = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0.2, 0.8)).apply([0, 0, 1.0])  # tilted
    d = rng.uniform(0.3, 0.6)
    e1 = np.cross(n, [1.0, 0, 0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c = n * d  # the foot of the perpendicular, then points around it that project inside the image
    P = c + 0.05 * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [0.3, -0.2]]) @ np.array([e1, e2])
    if n @ c < 0:
        n = -n
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()  # desired camera: X* = R X + t
    t = rng.normal(size=3) * 0.05

    def proj(X):
        p = X @ K_ENV.T
        return p[:, :2] / p[:, 2:]

    assert np.all(P[:, 2] > 0) and np.all((P @ R.T + t)[:, 2] > 0)
    N = plane_normal_candidates(K_ENV, proj(P), proj(P @ R.T + t))
    n_true = n if np.all(P @ n > 0) else -n
    assert np.min(np.linalg.norm(N - n_true, axis=1)) < 1e-5
    b = translation_along_plane(n_true[None])
    assert abs(b @ n_true) < 1e-12 and b[2] == pytest.approx(0.0, abs=1e-12)  # along the plane, lateral
    b2 = translation_along_plane(N)
    assert np.linalg.norm(b2) == pytest.approx(1.0, rel=1e-12)
    if len(N) == 1:
        assert abs(b2 @ n_true) < 1e-5
    np.testing.assert_array_equal(translation_along_plane(np.array([[0, 0, 1.0]])), [1.0, 0, 0])


@pytest.mark.parametrize("suite, index", [("default@v2", 44), ("calibration@v2", 101)])
def test_selfcal_translation_keeps_off_a_plane_seen_edge_on(suite, index):
    """Episodes whose target is seen edge-on: the old x-axis leg reached the plane; the new one runs along it.

    Oracle: the env's ground-truth depths and K at every step give the camera's distance to the target's
    plane; the identification must leave it unchanged (pure rotations, then a translation along the plane),
    succeed, and recover K and d*. Both episodes failed before the leg followed the plane (measured at
    commit 744d6b2: default@v2 #44 was a controller error, calibration@v2 #101 lost a feature).
    """
    sui = get_suite(suite)
    ep = sui.episodes()[index]
    env = gym.make(sui.env_id, **sui.env_kwargs)
    obs, info = env.reset(seed=ep.seed, options=ep.options)
    gt = info["ground_truth"]
    n0, d0 = _true_plane(gt["K"], obs["features"].reshape(-1, 2).astype(float), gt["depths"])
    leg = 0.08 * info["d_star_hat"]
    assert abs(n0[0]) * leg > d0  # the x-axis leg of the old agent would have crossed the plane
    agent = make_controller("planned-ibvs-selfcal")
    agent.reset(obs, info)
    distances = []
    while True:
        obs, _, term, trunc, step_info = env.step(agent.act(obs))
        gt = step_info["ground_truth"]
        if agent.selfcal_report() is None:
            distances.append(_true_plane(gt["K"], obs["features"].reshape(-1, 2).astype(float), gt["depths"])[1])
        if term or trunc:
            break
    rep = agent.selfcal_report()
    assert rep["status"] == "ok" and step_info["is_success"]
    b = np.linalg.norm(rep["translation"])
    assert b == pytest.approx(leg, rel=1e-6)  # the commanded length: float32 actions
    # The plane distance moves by n^T b: K and the plane normal are estimated to ~1e-6 (float32 features),
    # so |n^T b| is about 1e-6 |b|; 1e-4 |b| (4 um) is far below the 1 cm the camera had to the plane.
    np.testing.assert_allclose(distances, d0, atol=1e-4 * b)
    K = info["ground_truth"]["K"]
    assert np.abs(rep["K"] - K).max() < 2e-6 * np.abs(K).max()
    assert rep["d_star"] == pytest.approx(info["ground_truth"]["d_star"], rel=1e-4)


def test_selfcal_refines_from_K_hat_when_the_linear_estimate_under_noise_is_not_a_camera():
    """noise@v2 #18 (2 px Gaussian noise): the linear K from four-point homographies has a negative focal
    length (measured at commit 04b7372, where the agent then kept K-hat and the episode failed). Refined
    from K-hat, each intrinsic must lie within 5 of its derived standard deviations, sigma sqrt(C_kk)
    with the first-order covariance of refine_intrinsics (checked by Monte-Carlo above), and the episode
    must succeed."""
    sui = get_suite("noise@v2")
    ep = sui.episodes()[18]
    env = gym.make(sui.env_id, **sui.env_kwargs)
    obs, info = env.reset(seed=ep.seed, options=ep.options)
    agent = make_controller("planned-ibvs-selfcal")
    ok, _ = _run(agent, env, obs, info)
    rep = agent.selfcal_report()
    assert rep["status"] == "ok" and ok
    K = info["ground_truth"]["K"]
    err = np.array([rep["K"][0, 0] - K[0, 0], rep["K"][1, 1] - K[1, 1], rep["K"][0, 2] - K[0, 2], rep["K"][1, 2] - K[1, 2]])
    sd = ep.options["noise_px"] * np.sqrt(np.diag(rep["K_covariance_unit"]))
    assert np.all(np.abs(err) < 5 * sd)


def test_broyden_succeeds_where_planned_ibvs_fails():
    wins = {"planned-ibvs": 0, "ibvs-broyden": 0}
    for index in BROYDEN_EPISODES:
        for name in wins:
            wins[name] += _run(make_controller(name), *_suite_episode(index))[0]
    assert wins == {"planned-ibvs": 0, "ibvs-broyden": len(BROYDEN_EPISODES)}


@pytest.mark.parametrize("name", ["planned-ibvs-selfcal", "ibvs-broyden"])
def test_deterministic_and_batched(name):
    """Same seed, same actions; a batch of two sub-envs gives each one's single-env actions."""
    opts = {"rotation_deg": 120.0, "translation": 0.05, "calibration_error": 0.3}
    runs = [_run(make_controller(name), *_episode(opts, 3))[1][:150] for _ in range(2)]
    np.testing.assert_array_equal(runs[0], runs[1])
    envs = [_episode(opts, s) for s in (3, 4)]
    agent = make_controller(name)
    obs_b = {k: np.stack([e[1][k] for e in envs]) for k in envs[0][1]}
    agent.reset(obs_b, [e[2] for e in envs])
    singles = [make_controller(name) for _ in envs]
    for s, (env, obs, info) in zip(singles, envs):
        s.reset(obs, info)
    for _ in range(120):
        a_b = agent.act(obs_b)
        outs = []
        for i, (s, (env, obs, info)) in enumerate(zip(singles, envs)):
            a = s.act(obs)
            np.testing.assert_array_equal(a_b[i], a)
            outs.append(env.step(a)[0])
        envs = [(e[0], o, e[2]) for e, o in zip(envs, outs)]
        obs_b = {k: np.stack([o[k] for o in outs]) for k in outs[0]}


def test_registered():
    assert CONTROLLERS["ibvs-broyden"].name == "ibvs-broyden"
    assert CONTROLLERS["planned-ibvs-selfcal"].name == "planned-ibvs-selfcal"


@pytest.mark.parametrize(
    "name, kwargs, match",
    [
        ("ibvs-broyden", {"forgetting": 1.5}, "forgetting"),
        ("ibvs-broyden", {"forgetting": 0.0}, "forgetting"),
        ("ibvs-broyden", {"alpha": 2.0}, "alpha"),
        ("ibvs-broyden", {"update": "newton"}, "update"),
        ("ibvs-broyden", {"reference": "goal"}, "reference"),
        ("ibvs-broyden", {"cond_max": 1.0}, "cond_max"),
        ("planned-ibvs-selfcal", {"id_angle_deg": 0.0}, "id_angle_deg"),
        ("planned-ibvs-selfcal", {"id_angle_deg": 45.0}, "id_angle_deg"),
        ("planned-ibvs-selfcal", {"id_speed": 0.0}, "id_speed"),
        ("planned-ibvs-selfcal", {"id_translation": -1.0}, "id_translation"),
        ("planned-ibvs-selfcal", {"smooth_start": 2.0}, "smooth_start"),
    ],
)
def test_bad_parameters_raise(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_controller(name, **kwargs)


def test_bad_estimator_input_raises():
    rng = np.random.default_rng(0)
    _, x0, frames, Ms = _scene(rng, K_ENV)
    H = frame_homographies(x0, frames)
    with pytest.raises(ValueError, match="rotations"):
        intrinsics_from_rotations(H, Ms[:3])
    with pytest.raises(ValueError, match="rotation matrices"):
        intrinsics_from_rotations(H, 2.0 * Ms)
    with pytest.raises(ValueError, match="two different axes"):
        intrinsics_from_rotations(H[:18], Ms[:18])  # the x leg alone
    with pytest.raises(ValueError, match="finite"):
        intrinsics_from_rotations(np.full_like(H, np.nan), Ms)
    with pytest.raises(ValueError, match="singular"):
        intrinsics_from_rotations(np.zeros_like(H), Ms)
    with pytest.raises(ValueError, match="frames"):
        frame_homographies(x0, frames[:, :3])
    with pytest.raises(ValueError, match="x0"):
        frame_homographies(x0[:3], frames[:, :3])
    with pytest.raises(ValueError, match="NaN"):
        frame_homographies(x0, np.where(frames > 300, np.nan, frames))
    with pytest.raises(ValueError, match="non-zero translation"):
        depths_from_translation(K_ENV, x0, x0, np.zeros(3))
    with pytest.raises(ValueError, match="parallax"):
        depths_from_translation(K_ENV, x0, x0, np.array([1e-3, 0.0, 0.0]))  # the images did not move
    with pytest.raises(ValueError, match="collinear"):
        plane_from_points(np.array([[0, 0, 1.0], [1, 1, 1], [2, 2, 1]]))
    with pytest.raises(ValueError, match="d_current"):
        desired_plane_distance(K_ENV, -1.0, x0, x0)
    with pytest.raises(ValueError, match="rotations"):
        refine_intrinsics(K_ENV, x0, frames, Ms[:2])
    with pytest.raises(ValueError, match="x_star"):
        plane_normal_candidates(K_ENV, x0, x0[:3])
    with pytest.raises(ValueError, match="homography"):
        plane_normal_candidates(K_ENV, np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="normals"):
        translation_along_plane(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="normals"):
        translation_along_plane([[np.nan, 0, 1]])
    with pytest.raises(ValueError, match="lateral_weight"):
        translation_along_plane([[0, 0, 1.0]], lateral_weight=0.0)


def test_selfcal_needs_a_pinhole_assumed_camera():
    env = gym.make("vs_env/OmniEyeInHand-v1")
    obs, info = env.reset(seed=0)
    agent = make_controller("planned-ibvs-selfcal")
    agent.reset(obs, info)
    with pytest.raises(ValueError, match="pinhole"):
        agent.act(obs)
