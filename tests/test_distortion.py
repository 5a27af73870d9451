"""OpenCV's radial-tangential distortion on PinholeCamera: cv2.projectPoints is the oracle."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vs_env.cameras import PinholeCamera, fov_intrinsics
from vs_env.geometry.distortion import UNDISTORT_TOL, distort, distortion_jacobian, undistort, undistort_masked

EPS = np.finfo(float).eps
K = fov_intrinsics(60.0, 640, 480)


def _coefficients(rng, n):
    """Realistic lenses: |k1| <= 0.3, |k2| <= 0.1, |p| <= 0.002, |k3| <= 0.02."""
    return rng.uniform([-0.3, -0.1, -0.002, -0.002, -0.02], [0.3, 0.1, 0.002, 0.002, 0.02], (n, 5))


def _points(rng, n=64):
    return rng.uniform([-0.35, -0.25, 0.6], [0.35, 0.25, 1.2], (n, 3))


def test_projection_equals_cv2_project_points():
    rng = np.random.default_rng(0)
    for d in _coefficients(rng, 20):
        cam = PinholeCamera(K, 640, 480, distortion=d)
        P = _points(rng)
        ref = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, d)[0][:, 0]
        np.testing.assert_allclose(cam.project(P), ref, rtol=0, atol=64 * EPS * np.abs(ref).max())
        uv, vis = cam.project_masked(P)
        np.testing.assert_allclose(uv, ref, rtol=0, atol=64 * EPS * np.abs(ref).max())


def test_undistort_inverts_distort_over_realistic_lenses():
    """undistort(distort(x)) == x to UNDISTORT_TOL / sigma_min(J) over |k1| <= 0.3, inside the
    field of a 60-degree lens (normalised radius <= 0.8, where these lenses do not fold)."""
    rng = np.random.default_rng(1)
    for d in _coefficients(rng, 50):
        r = 0.8 * np.sqrt(rng.uniform(0, 1, 200))
        a = rng.uniform(0, 2 * np.pi, 200)
        x = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        back = undistort(distort(x, d), d)
        smin = np.linalg.svd(distortion_jacobian(x, d), compute_uv=False)[:, 1]
        assert np.all(np.linalg.norm(back - x, axis=1) <= UNDISTORT_TOL / smin + 16 * EPS)


def test_undistort_agrees_with_cv2_undistort_points():
    rng = np.random.default_rng(2)
    d = np.array([-0.28, 0.07, 0.001, -0.0015, 0.01])
    cam = PinholeCamera(K, 640, 480, distortion=d)
    uv = rng.uniform([0, 0], [640, 480], (100, 2))
    ours = cam.lift(uv)[:, :2]
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, d, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15))[:, 0]
    # OpenCV's fixed-point iteration stops short of Newton's accuracy: compare at 1e-8 (4e-6 px).
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cam.project(cam.lift(uv)), uv, rtol=0, atol=1e-9 * 640)


def test_no_distortion_and_zeros_give_bit_identical_results():
    rng = np.random.default_rng(3)
    P = _points(rng)
    base = PinholeCamera(K, 640, 480)
    for d in (None, (0, 0, 0, 0, 0), np.zeros(5)):
        cam = PinholeCamera(K, 640, 480, distortion=d)
        assert cam.distortion is None and cam == base
        uv = base.project(P)
        np.testing.assert_array_equal(cam.project(P), uv)
        np.testing.assert_array_equal(cam.lift(uv), base.lift(uv))
        np.testing.assert_array_equal(cam.interaction_matrix(uv, P[:, 2]), base.interaction_matrix(uv, P[:, 2]))


def test_interaction_matrix_matches_finite_differences_with_distortion():
    """d(pixels)/dt of a static point under camera twist v: central differences of project."""
    from vs_env.geometry.se3 import twist_exp

    cam = PinholeCamera(K, 640, 480, distortion=(-0.25, 0.05, 0.001, -0.001, 0.0))
    P = np.array([[0.2, -0.1, 0.8], [-0.15, 0.12, 0.7]])
    uv = cam.project(P)
    L = cam.interaction_matrix(uv, P[:, 2])
    h = 1e-6
    for k in range(6):
        v = np.zeros(6)
        v[k] = h
        cols = []
        for sgn in (1.0, -1.0):
            cMc2 = twist_exp(sgn * v, 1.0)  # the camera moves by the twist: X_c2 = c2Mc X_c
            Pc = (P - cMc2[:3, 3]) @ cMc2[:3, :3]
            cols.append(cam.project(Pc).reshape(-1))
        fd = (cols[0] - cols[1]) / (2 * h)
        np.testing.assert_allclose(L[:, k], fd, rtol=1e-5, atol=1e-4)


def test_points_beyond_the_fold_are_refused():
    d = (-0.3, 0.0, 0.0, 0.0, 0.0)  # r (1 - 0.3 r^2) peaks at 0.703
    x, ok = undistort_masked(np.array([[0.5, 0.0], [0.9, 0.0], [0.0, -0.75]]), d)
    assert ok.tolist() == [True, False, False]
    cam = PinholeCamera(K, 640, 480, distortion=d)
    with pytest.raises(ValueError, match="fold"):
        cam.lift(np.array([[0.0, 0.0]]))  # the corner: 0.96 focal lengths out


def test_distortion_copies_and_errors():
    d = (-0.1, 0.01, 0.0, 0.0, 0.0)
    cam = PinholeCamera(K, 640, 480, distortion=d)
    assert np.array_equal(cam.with_intrinsics(K * [[1.01], [1.01], [1]]).distortion, d)
    assert cam.with_distortion(None).distortion is None and cam != cam.with_distortion(None)
    assert cam == PinholeCamera(K, 640, 480, distortion=list(d))
    with pytest.raises(ValueError, match="5 coefficients"):
        PinholeCamera(K, 640, 480, distortion=(0.1, 0.0))
    with pytest.raises(ValueError, match="NaN"):
        PinholeCamera(K, 640, 480, distortion=(np.nan, 0, 0, 0, 0))
    with pytest.raises(ValueError, match="distortion"):
        PinholeCamera(K, 640, 480, distortion="barrel")
    with pytest.raises(ValueError, match="curves"):
        cam.project_line(np.array([[0.0, 0.0, 1.0]]), np.array([[0.1, 0.0, 1.0]]))


def test_a_lens_per_row_equals_one_call_per_row():
    """A batch of cameras (B, 3, 3) with a lens per row (B, 5) gives each row's own result, bit for bit."""
    from vs_env.geometry.distortion import distorted_pixel_velocities, distorted_pixels, ideal_pixel_velocities, ideal_pixels

    rng = np.random.default_rng(3)
    d = _coefficients(rng, 6)
    Ks = np.stack([fov_intrinsics(a, 640, 480) for a in (50.0, 55.0, 60.0, 65.0, 70.0, 60.0)])
    Ks[:, 0, 1] = rng.uniform(-2.0, 2.0, 6)  # a skew, which the triangular K^-1 must handle
    uv = rng.uniform([0, 0], [640, 480], (6, 9, 2))
    vel = rng.normal(0.0, 30.0, (6, 9, 2))
    ideal, ok = ideal_pixels(uv, Ks, d)
    back = distorted_pixels(ideal, Ks, d)
    iv = ideal_pixel_velocities(uv, vel, Ks, d)
    for b in range(6):
        i_b, ok_b = ideal_pixels(uv[b], Ks[b], d[b])
        np.testing.assert_array_equal(ideal[b], i_b)
        np.testing.assert_array_equal(ok[b], ok_b)
        np.testing.assert_array_equal(iv[b], ideal_pixel_velocities(uv[b], vel[b], Ks[b], d[b]))
        np.testing.assert_array_equal(back[b], distorted_pixels(i_b, Ks[b], d[b]))
    # The oracle: cv2.undistortPoints (which ignores a skew, hence K without one) maps to the same ideal pixels.
    K0 = Ks.copy()
    K0[:, 0, 1] = 0.0
    ideal0, ok0 = ideal_pixels(uv, K0, d)
    for b in range(6):
        ref = cv2.undistortPoints(uv[b].reshape(-1, 1, 2), K0[b], d[b], P=K0[b],
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))[:, 0]
        np.testing.assert_allclose(ideal0[b][ok0[b]], ref[ok0[b]], rtol=0, atol=1e-6)
    # The velocities are the inverse of distorted_pixel_velocities at the ideal points.
    np.testing.assert_allclose(distorted_pixel_velocities(ideal, iv, Ks, d)[ok], vel[ok], rtol=0, atol=1e3 * EPS * 30.0 * 10)
    with pytest.raises(ValueError, match="distortion"):
        ideal_pixels(uv, Ks, d[:, :4])
