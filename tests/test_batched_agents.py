"""The slow agents act on a whole batch: the same actions as row by row, and as OpenCV's per-row pipeline.

Oracles: ``cv2.decomposeHomographyMat`` + ``cv2.filterHomographyDecompByVisibleRefpoints`` and the
normal hint (the batched decomposition with one hint per row); the ground-truth pose (the known-normal
decomposition); PBVS's per-row pipeline with OpenCV's decomposition (``decompose_collineation``) as it
was before the law was stacked; each agent run in single envs, one episode at a time, against the same
agent on the vector env; and the serial backend's rows (the exact columns).
"""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import vs_env  # noqa: F401  (registers the ids)
from benchmarks.run.agents import resolve_controllers
from benchmarks.run.results_file import EXACT_COLUMNS
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import get_suite, pinned_version
from controllers import make_controller
from controllers.base import row_of, saturate
from controllers.pbvs import homography_poses
from vs_env.geometry import decompose_collineation, log_so3, normalise_collineation
from vs_env.geometry.decomposition import choose_decompositions, decompose_with_normals

EPS = np.finfo(float).eps
K = np.array([[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])


def _random_planes(B, rng, n_points=6):
    """B random poses ``X = R X* + t`` of a plane ``n^T X* = 1`` seen by both cameras, and its points."""
    R = Rotation.from_rotvec(rng.normal(size=(B, 3)) * 0.4).as_matrix()
    n = rng.normal(size=(B, 3)) * 0.3
    n[:, 2] = 1.0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t = rng.normal(size=(B, 3)) * 0.3
    m = np.concatenate([rng.uniform(-0.3, 0.3, (B, n_points, 2)), np.ones((B, n_points, 1))], axis=2)
    X_star = m / np.einsum("bnj,bj->bn", m, n)[..., None]
    X = np.einsum("bij,bnj->bni", R, X_star) + t[:, None, :]
    keep = (X_star[..., 2] > 0).all(axis=1) & (X[..., 2] > 0).all(axis=1)
    return R[keep], t[keep], n[keep], X_star[keep], X[keep]


def test_batched_decomposition_is_opencvs_solution_chosen_by_each_rows_hint():
    rng = np.random.default_rng(0)
    R, t, n, X_star, X = _random_planes(300, rng)
    B = len(R)
    H = R + t[:, :, None] * n[:, None, :]  # at exact scale: sigma_2 = 1
    G0 = K @ H @ np.linalg.inv(K)
    m_star, m = X_star / X_star[..., 2:3], X / X[..., 2:3]
    hints = rng.normal(size=(B, 3))
    hints[:, 2] = np.abs(hints[:, 2]) + 1.0
    hints /= np.linalg.norm(hints, axis=1, keepdims=True)
    none = np.zeros((B, 0, 2))
    Rb, tb, nb, defer, _ = choose_decompositions(H, G0, np.broadcast_to(K, (B, 3, 3)), m_star, m, none, none, hints)
    assert defer.sum() <= B // 20  # only choices within rounding of a tie are left to OpenCV
    sv = np.linalg.svd(H, compute_uv=False)
    for b in np.flatnonzero(~defer):
        _, Rs, ts, ns = cv2.decomposeHomographyMat(G0[b], K)
        f32 = lambda a: a[:, :2].reshape(-1, 1, 2).astype(np.float32)  # noqa: E731
        keep = np.asarray(cv2.filterHomographyDecompByVisibleRefpoints(Rs, ns, f32(m_star[b]), f32(m[b]))).ravel()
        k = keep[np.argmax([ns[i].ravel() @ hints[b] for i in keep])]
        # The normal's conditioning is the gap sigma_1 - sigma_3 (eigenvectors of H^T H): tolerances scale with it.
        tol = 1e3 * EPS / (sv[b, 0] - sv[b, 2])
        np.testing.assert_allclose(Rb[b], Rs[k], rtol=0, atol=tol)
        np.testing.assert_allclose(nb[b], ns[k].ravel(), rtol=0, atol=tol)
        np.testing.assert_allclose(tb[b], ts[k].ravel(), rtol=0, atol=tol * np.linalg.norm(ts[k]))


def test_known_normal_decomposition_recovers_the_true_pose_row_by_row():
    rng = np.random.default_rng(1)
    R, t, n, _, _ = _random_planes(50, rng)
    H = R + t[:, :, None] * n[:, None, :]
    Rh, th, nh = decompose_with_normals(H, n * rng.uniform(0.5, 2.0, (len(n), 1)))  # any length of n
    np.testing.assert_allclose(Rh, R, rtol=0, atol=64 * EPS)
    np.testing.assert_allclose(th, t, rtol=0, atol=64 * EPS * np.abs(t).max())
    np.testing.assert_allclose(nh, n, rtol=0, atol=8 * EPS)


def _opencv_pose(camera, x_star, x, hint):
    """PBVS's per-row pipeline before the law was stacked: OpenCV's fit and decomposition, one image pair."""
    G, _ = cv2.findHomography(x_star, x, 0)
    G0, H0 = normalise_collineation(G, camera.K, x_star, x)
    sv = np.linalg.svd(H0, compute_uv=False)
    if sv[0] - sv[2] < 1e-2:
        R, tt, nn = decompose_with_normals(H0[None], np.asarray(hint, float)[None])
        return R[0], tt[0], nn[0]
    dec, _ = decompose_collineation(G0, camera.K, x_star, x, None, None, hint)
    return dec.R, dec.t, dec.n


def _default_vector_env(n):
    suite = get_suite("default")
    eps = suite.episodes(n)
    with pinned_version():
        venv = gym.make_vec(suite.env_id, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="disabled",
                            **suite.env_kwargs)
    obs, info = venv.reset(seed=[e.seed for e in eps], options={"episodes": [dict(e.options) for e in eps]})
    return suite, eps, venv, obs, info


def _step(venv, actions, obs, ended):
    """One vector step; as the vector backend, an ended sub-env keeps the observation it was last acted on."""
    new, _, term, trunc, _ = venv.step(actions.astype(np.float32))
    ended = ended | term | trunc
    return {k: np.where(ended.reshape((-1,) + (1,) * (np.ndim(v) - 1)), obs[k], v) for k, v in new.items()}, ended


def test_pbvs_batched_act_equals_opencvs_per_row_pipeline_on_the_default_suite():
    suite, eps, venv, obs, info = _default_vector_env(8)
    agent = make_controller("pbvs")
    agent.reset(obs, info)
    hints = np.tile([0.0, 0.0, 1.0], (8, 1))
    ended = np.zeros(8, bool)
    compared = 0
    for _ in range(150):
        live = np.flatnonzero(~ended)
        o = {k: np.asarray(v, float) for k, v in obs.items()}
        expected = np.empty((8, 6))
        for i in live:
            ctx = agent._contexts[i]
            s, s_star = o["features"][i].reshape(-1, 2), o["desired"][i].reshape(-1, 2)
            R, tt, hints[i] = _opencv_pose(ctx.camera, s_star, s, hints[i])
            e = np.concatenate([ctx.d_star_hat * tt, log_so3(R)])
            expected[i] = saturate(agent.lam(float(np.abs(e).max())) * e / ctx.action_scale)
        actions = agent._act_batch(o)  # float64, before act's cast to float32
        scale = np.abs(expected[live]).max()
        np.testing.assert_allclose(actions[live], expected[live], rtol=0, atol=1e-9 * scale)
        compared += len(live)
        obs, ended = _step(venv, actions, obs, ended)
        if ended.all():
            break
    venv.close()
    assert compared > 500


def test_homography_poses_refuses_too_few_plane_points():
    x = np.random.default_rng(2).uniform(0, 600, (2, 3, 2))
    with pytest.raises(ValueError, match="at least 4 visible reference-plane points"):
        homography_poses(K, x, x)


@pytest.mark.parametrize("name", ["planned-ibvs-replan", "planned-ibvs-replan-limits", "planned-ibvs-selfcal",
                                  "ibvs-broyden", "pbvs"])
def test_batched_actions_equal_the_same_agent_acting_on_each_row_alone(name):
    """Sub-env i of the batch gets the action the agent gives row i's observations alone (a batch of one), to 1e-9."""
    n, steps = 4, 150
    suite, eps, venv, obs, info = _default_vector_env(n)
    agent = make_controller(name)
    agent.reset(obs, info)
    singles = [make_controller(name) for _ in range(n)]
    for i, single in enumerate(singles):
        single.reset(row_of(obs, i), row_of(info, i))
    ended = np.zeros(n, bool)
    for k in range(steps):
        a = agent._act_batch({key: np.asarray(v, float) for key, v in obs.items()})
        for i in np.flatnonzero(~ended):
            one = singles[i]._act_batch({key: np.asarray(v, float)[None] for key, v in row_of(obs, i).items()})[0]
            np.testing.assert_allclose(a[i], one, rtol=0, atol=1e-9 * max(np.abs(one).max(), 1e-3),
                                       err_msg=f"{name} #{i} step {k}")
        obs, ended = _step(venv, a, obs, ended)
        if ended.all():
            break
    venv.close()


def test_the_batched_agents_rows_match_the_serial_backend_in_the_exact_columns(tmp_path):
    suite = get_suite("default")
    specs = resolve_controllers(["pbvs", "planned-ibvs-replan", "planned-ibvs-replan-limits", "planned-ibvs-selfcal",
                                 "ibvs-broyden"])
    a = run_benchmark(suite, specs, str(tmp_path / "serial"), episodes=3, seed=0, backend="serial", progress=False)
    b = run_benchmark(suite, specs, str(tmp_path / "vector"), episodes=3, seed=0, backend="vector", progress=False)
    assert len(a) == len(b) == 15
    key = lambda r: (r["controller"], int(r["episode"]))  # noqa: E731
    for ra, rb in zip(sorted(a, key=key), sorted(b, key=key)):
        assert {c: ra[c] for c in EXACT_COLUMNS} == {c: rb[c] for c in EXACT_COLUMNS}
        if ra["success"] == "true":  # a converged episode's floats agree to rounding (a failing one may wander apart)
            assert float(rb["final_error_px"]) == pytest.approx(float(ra["final_error_px"]), rel=1e-6, abs=1e-9)
