"""Homography, decomposition, epipole and fundamental-matrix tools against ground truth and OpenCV."""

import cv2
import numpy as np
import pytest

from vs_env.cameras import homogeneous
from vs_env.geometry import (
    decompose_collineation,
    epipole_current,
    epipole_from_parallax,
    estimate_collineation,
    fundamental_matrix,
    log_so3,
    normalise_collineation,
    parallax_coefficients,
    skew,
    twist_exp,
    virtual_plane_collineation,
)
from vs_env.planning.scenes import random_scene


def _true_G(sc):
    return sc.K @ sc.H(0.0) @ np.linalg.inv(sc.K)


def _same_up_to_scale(A, B, tol):
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.abs(A - B).max(), np.abs(A + B).max()) < tol


@pytest.mark.parametrize("seed", range(5))
def test_float64_dlt_is_exact_where_opencv_is_float32(seed):
    sc = random_scene(np.random.default_rng(seed), n_plane=8, n_off=0)
    G, inl = estimate_collineation(sc.desired, sc.initial)
    assert inl.all()
    assert _same_up_to_scale(G, _true_G(sc), 2**9 * np.finfo(float).eps)
    Gcv, _ = cv2.findHomography(sc.desired, sc.initial, 0)
    assert _same_up_to_scale(Gcv, _true_G(sc), 1e-5)  # peer library agrees to its own precision


def test_ransac_rejects_outliers_and_is_seeded():
    rng = np.random.default_rng(3)
    sc = random_scene(rng, n_plane=20, n_off=0)
    x0 = sc.initial.copy()
    x0[[2, 7, 11]] += [[40.0, -25.0], [-60.0, 10.0], [15.0, 80.0]]
    G_plain, _ = estimate_collineation(sc.desired, x0)
    assert not _same_up_to_scale(G_plain, _true_G(sc), 1e-4)
    G, inl = estimate_collineation(sc.desired, x0, ransac=True)
    assert inl.tolist() == [i not in (2, 7, 11) for i in range(20)]
    assert _same_up_to_scale(G, _true_G(sc), 2**6 * np.finfo(float).eps)
    G2, inl2 = estimate_collineation(sc.desired, x0, ransac=True)
    np.testing.assert_array_equal(G, G2)
    np.testing.assert_array_equal(inl, inl2)


@pytest.mark.parametrize("seed", range(8))
def test_decomposition_picks_the_truth_with_off_plane_points(seed):
    sc = random_scene(np.random.default_rng(seed + 100), n_plane=5, n_off=4)
    P, O = sc.on_plane, ~sc.on_plane
    G, _ = estimate_collineation(sc.desired[P], sc.initial[P])
    G0, _ = normalise_collineation(G * -7.0, sc.K, sc.desired[P], sc.initial[P])
    dec, cands = decompose_collineation(G0, sc.K, sc.desired[P], sc.initial[P], sc.desired[O], sc.initial[O])
    assert 1 <= len(cands) <= 2
    np.testing.assert_allclose(dec.R, sc.R0, rtol=0, atol=2**12 * np.finfo(float).eps)  # R, t/d*, n have O(1) entries
    np.testing.assert_allclose(dec.t, sc.b0 / sc.d_star, rtol=0, atol=2**12 * np.finfo(float).eps)
    np.testing.assert_allclose(dec.n, sc.n_star, rtol=0, atol=2**12 * np.finfo(float).eps)
    # The true solution is always among those the visibility filter keeps.
    assert any(np.allclose(c.R, sc.R0, rtol=0, atol=2**12 * np.finfo(float).eps) for c in cands)


def test_epipole_and_tau_from_parallax():
    sc = random_scene(np.random.default_rng(7), n_plane=5, n_off=5)
    P, O = sc.on_plane, ~sc.on_plane
    G0 = _true_G(sc)
    e = epipole_from_parallax(G0, sc.desired[O], sc.initial[O])
    e_true = sc.K @ sc.b0 / sc.d_star
    assert _same_up_to_scale(e, e_true, 2**10 * np.finfo(float).eps)
    tau = parallax_coefficients(G0, e_true, sc.desired, sc.initial)
    tau_true = (sc.d_star - sc.Xs @ sc.n_star) / sc.Xs[:, 2]
    np.testing.assert_allclose(tau, tau_true, rtol=0, atol=2**7 * np.finfo(float).eps)  # tau is O(1)
    assert np.abs(tau[P]).max() < 2**7 * np.finfo(float).eps
    # No parallax, no epipole.
    assert epipole_from_parallax(G0, sc.desired[P], sc.initial[P]) is None


def test_tau_sign_for_points_on_the_epipole_row():
    """The paper's sign(-a1/c1)|a|/|c| flips for points on the epipole's image row; ours does not."""
    sc = random_scene(np.random.default_rng(8), n_plane=5, n_off=3)
    G0 = _true_G(sc)
    e = sc.K @ sc.b0 / sc.d_star
    # Move an off-plane point so its initial image lies on the epipole's row (v = e_v).
    e_px = e[:2] / e[2]
    X = sc.points_3d(0.0)[5].copy()
    X[1] = (e_px[1] - sc.K[1, 2]) / sc.K[1, 1] * X[2]  # y so that v equals e_v (no skew term in v)
    Xs = np.linalg.solve(sc.R0, X - sc.b0)
    x_star = (Xs / Xs[2] @ sc.K.T)[:2]
    x0 = (X / X[2] @ sc.K.T)[:2]
    tau = parallax_coefficients(G0, e, x_star[None], x0[None])[0]
    tau_true = (sc.d_star - Xs @ sc.n_star) / Xs[2]
    assert tau == pytest.approx(tau_true, abs=2**7 * np.finfo(float).eps)


def test_fundamental_matrix_against_ground_truth_and_opencv():
    sc = random_scene(np.random.default_rng(9), n_plane=4, n_off=8)
    F, _ = fundamental_matrix(sc.desired, sc.initial)
    t = sc.b0
    F_true = np.linalg.inv(sc.K).T @ skew(t) @ sc.R0 @ np.linalg.inv(sc.K)  # x^T F x* = 0
    assert _same_up_to_scale(F, F_true, 2**14 * np.finfo(float).eps)
    assert _same_up_to_scale(epipole_current(F), sc.K @ t, 2**14 * np.finfo(float).eps)
    Fcv, _ = cv2.findFundamentalMat(sc.desired, sc.initial, cv2.FM_8POINT)
    assert _same_up_to_scale(Fcv, F_true, 1e-5)


def test_fundamental_matrix_from_exactly_eight_points():
    """The minimum of the 8-point algorithm: the unique F, not the 8th singular vector of A."""
    sc = random_scene(np.random.default_rng(9), n_plane=3, n_off=5)
    F, _ = fundamental_matrix(sc.desired, sc.initial)
    F_true = np.linalg.inv(sc.K).T @ skew(sc.b0) @ sc.R0 @ np.linalg.inv(sc.K)
    assert _same_up_to_scale(F, F_true, 1e-8)


def test_virtual_plane_collineation_is_the_plane_homography():
    rng = np.random.default_rng(10)
    sc = random_scene(rng, n_plane=0 + 4, n_off=8)
    idx = [4, 6, 9]  # three off-plane points define another plane
    X3 = sc.Xs[idx]
    n = np.cross(X3[1] - X3[0], X3[2] - X3[0])
    n /= np.linalg.norm(n)
    d = n @ X3[0]
    F, _ = fundamental_matrix(sc.desired, sc.initial)
    G, e = virtual_plane_collineation(F, sc.desired[idx], sc.initial[idx])
    G_true = sc.K @ (sc.R0 + np.outer(sc.b0 / d, n)) @ np.linalg.inv(sc.K)
    assert _same_up_to_scale(G, G_true, 2**14 * np.finfo(float).eps)
    assert _same_up_to_scale(e, sc.K @ sc.b0, 2**14 * np.finfo(float).eps)


def test_plane_and_parallax_refinement_recovers_the_truth_from_a_perturbed_start():
    from vs_env.geometry import refine_plane_and_parallax

    sc = random_scene(np.random.default_rng(11), n_plane=3, n_off=6)
    G_true = _true_G(sc)
    e_true = sc.K @ sc.b0
    rng = np.random.default_rng(0)
    G_start = G_true * (1 + 1e-3 * rng.normal(size=(3, 3)))  # relative: G's entries span 1e-3..1e3
    e_start = e_true * (1 + 1e-2 * rng.normal(size=3))
    G, e = refine_plane_and_parallax(G_start, e_start, sc.desired, sc.initial, sc.on_plane)
    assert _same_up_to_scale(G, G_true, 2**10 * np.finfo(float).eps)
    assert _same_up_to_scale(e, e_true, 2**10 * np.finfo(float).eps)


def test_twist_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    xi = np.array([0.3, -0.2, 0.5, 0.7, -0.4, 1.1])
    A = np.zeros((4, 4))
    A[:3, :3] = skew(xi[3:])
    A[:3, 3] = xi[:3]
    np.testing.assert_allclose(twist_exp(xi, 0.37), expm(0.37 * A), rtol=0, atol=2**5 * np.finfo(float).eps * np.abs(expm(0.37 * A)).max())
    np.testing.assert_allclose(log_so3(twist_exp(xi, 0.1)[:3, :3]), 0.1 * xi[3:], rtol=0, atol=2**6 * np.finfo(float).eps)


def test_bad_inputs():
    pts = np.array([[0.0, 0], [100, 0], [0, 100], [100, 100]])
    with pytest.raises(ValueError, match="at least 4"):
        estimate_collineation(pts[:3], pts[:3])
    with pytest.raises(ValueError, match="differ in shape"):
        estimate_collineation(pts, pts[:3])
    with pytest.raises(ValueError, match="line at infinity"):
        estimate_collineation(lines_star=np.array([[0, 0, 1.0]] * 4), lines=np.array([[0, 0, 1.0]] * 4))
    with pytest.raises(ValueError, match="at least 8"):
        fundamental_matrix(pts, pts)
    with pytest.raises(ValueError, match="sign"):
        # Plane points whose images need opposite signs: some would be behind the camera.
        normalise_collineation(np.diag([1.0, 1.0, 1.0]) + np.array([[0, 0, 0], [0, 0, 0], [0.01, 0, 0]]),
                               np.eye(3), [[0.0, 0.0], [-200.0, 0.0]], [[0.0, 0.0], [1e4, 0.0]])


@pytest.mark.parametrize("t", [0.0, 1e-4, 1e-3])
def test_decomposition_near_a_pure_rotation(t):
    """OpenCV returns R = H, t = n = 0 there; the polar split keeps R orthonormal and t."""
    from vs_env.geometry import exp_so3

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    R = exp_so3(np.radians(160) * np.array([0.1, 0, 1.0]) / np.linalg.norm([0.1, 0, 1.0]))
    n = np.array([0, 0.1, 1.0]) / np.linalg.norm([0, 0.1, 1.0])
    tv = np.array([t, 0.0, 0.0])
    H = R + np.outer(tv, n)
    m_star = np.c_[np.random.default_rng(0).uniform(-0.3, 0.3, (5, 2)), np.ones(5)]
    m0 = m_star @ H.T
    px = lambda m: (m / m[:, 2:3]) @ K.T  # noqa: E731
    dec, cands = decompose_collineation(K @ H @ np.linalg.inv(K), K, px(m_star)[:, :2], px(m0)[:, :2])
    np.testing.assert_allclose(dec.R @ dec.R.T, np.eye(3), rtol=0, atol=2**9 * np.finfo(float).eps)
    np.testing.assert_allclose(dec.R + np.outer(dec.t, dec.n), H, rtol=0, atol=2**6 * np.finfo(float).eps * np.abs(H).max())
    np.testing.assert_allclose(dec.R, R, rtol=0, atol=2**7 * np.finfo(float).eps)
    np.testing.assert_allclose(np.linalg.norm(dec.n), 1.0, rtol=2**7 * np.finfo(float).eps)
    if t == 0.0:
        np.testing.assert_allclose(dec.n, [0, 0, 1.0])  # unobservable: the hint
        np.testing.assert_allclose(dec.R, R, rtol=0, atol=2**5 * np.finfo(float).eps)
