"""PinholeCamera against OpenCV's projection and finite differences of a moving camera."""

import cv2
import numpy as np
import pytest

from vs_env.cameras import PinholeCamera, fov_intrinsics, intrinsics
from vs_env.planning.scenes import finite_difference_interaction_matrix

K = intrinsics(812.0, 744.0, 330.2, 251.7, skew=2.5)


def _points(rng, n=10):
    return np.c_[rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(0.5, 3.0, n)]


def test_project_matches_opencv():
    rng = np.random.default_rng(1)
    P = _points(rng, 50)
    cam = PinholeCamera(K)
    # cv2.projectPoints has no skew term: check the skewed K against the written-out model,
    # and the zero-skew K against OpenCV.
    uv = cam.project(P)
    m = P[:, :2] / P[:, 2:3]
    by_hand = np.c_[K[0, 0] * m[:, 0] + K[0, 1] * m[:, 1] + K[0, 2], K[1, 1] * m[:, 1] + K[1, 2]]
    np.testing.assert_allclose(uv, by_hand, rtol=0, atol=2**5 * np.finfo(float).eps * np.abs(by_hand).max())
    cam0 = PinholeCamera(intrinsics(812.0, 744.0, 330.2, 251.7))
    ref0, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam0.K, None)
    np.testing.assert_allclose(cam0.project(P), ref0.reshape(-1, 2), rtol=0, atol=2**6 * np.finfo(float).eps * np.abs(ref0).max())


def test_lift_inverts_project():
    rng = np.random.default_rng(2)
    P = _points(rng)
    cam = PinholeCamera(K)
    np.testing.assert_allclose(cam.lift(cam.project(P)), P / P[:, 2:3], rtol=0, atol=2**5 * np.finfo(float).eps * np.abs(P / P[:, 2:3]).max())


def test_interaction_matrix_matches_finite_differences_of_a_moving_camera():
    """L_px s_dot: move the camera by exp(dt [v; w]) and re-project the fixed points."""
    rng = np.random.default_rng(3)
    cam = PinholeCamera(K)
    P = _points(rng, 6)
    L = cam.interaction_matrix(cam.project(P), P[:, 2])
    assert L.shape == (12, 6)
    fd = finite_difference_interaction_matrix(cam, P)
    for k in range(6):
        np.testing.assert_allclose(L[:, k], fd[:, k], rtol=0, atol=2**8 * np.finfo(float).eps / 1e-6 * np.abs(cam.project(P)).max())  # the oracle's step h = 1e-6: rounding eps |uv| / h


def test_interaction_matrix_row_order():
    cam = PinholeCamera(intrinsics(500, 500, 320, 240))
    uv = np.array([[320.0, 240.0], [420.0, 240.0]])
    L = cam.interaction_matrix(uv, 2.0)
    # Point 0 at the principal point: its u-row is [-f/Z, 0, 0, 0, -f, 0].
    np.testing.assert_allclose(L[0], [-250, 0, 0, 0, -500, 0])
    # Point 1 (x = 0.2): the v-row's last entry is -f x = -100.
    assert L[3, 5] == pytest.approx(-100.0)


def test_fov_intrinsics_centre():
    K0 = fov_intrinsics(60.0, 320, 240)
    assert K0[0, 2] == 159.5 and K0[1, 2] == 119.5
    assert K0[1, 1] == pytest.approx(120.0 / np.tan(np.radians(30.0)))


@pytest.mark.parametrize(
    "K_bad, msg",
    [
        (np.eye(2), "shape"),
        (np.array([[500, 0, 320], [0, 500, 240], [0, 0, 2.0]]), "last row"),
        (np.array([[0, 0, 320], [0, 500, 240], [0, 0, 1.0]]), "singular"),
        (np.array([[np.nan, 0, 320], [0, 500, 240], [0, 0, 1.0]]), "finite"),
    ],
)
def test_bad_K(K_bad, msg):
    with pytest.raises(ValueError, match=msg):
        PinholeCamera(K_bad)


@pytest.mark.parametrize("fx, fy", [(-500.0, 500.0), (500.0, -400.0), (-500.0, -500.0)])
def test_non_positive_focal_lengths_are_refused(fx, fy):
    """A negative focal length mirrors the image: refused, with both focal lengths named."""
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        PinholeCamera(intrinsics(fx, fy, 320.0, 240.0))


def test_pixels_at_an_absurd_scale_are_refused():
    """1e12 x the pixels: a ValueError naming the scale, never a LinAlgError or a RuntimeWarning."""
    cam = PinholeCamera(K)
    cam.check_pixels([[320.0, 240.0], [1e5, -1e5]])  # far outside the image, still a ray
    with pytest.raises(ValueError, match="focal lengths from the principal point"):
        cam.check_pixels([[320.0, 240.0], [3.2e14, 2.4e14]])


def test_bad_points():
    cam = PinholeCamera(K)
    with pytest.raises(ValueError, match="behind"):
        cam.project([[0.0, 0.0, -1.0]])
    with pytest.raises(ValueError, match="NaN"):
        cam.project([[0.0, np.nan, 1.0]])
    with pytest.raises(ValueError, match="shape"):
        cam.project(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="one depth per point"):
        cam.interaction_matrix(np.zeros((3, 2)), [1.0, 2.0])
    with pytest.raises(ValueError, match="zero"):
        cam.interaction_matrix(np.zeros((1, 2)), 0.0)


def test_project_masked_never_raises_and_flags():
    cam = PinholeCamera(K, 640, 480)
    P = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [5.0, 0.0, 1.0]])
    uv, vis = cam.project_masked(P)
    assert vis.tolist() == [True, False, False]
    assert np.all(np.isfinite(uv))


def test_project_line_contains_projected_points():
    rng = np.random.default_rng(4)
    cam = PinholeCamera(K)
    P1, P2 = _points(rng, 5), _points(rng, 5)
    lines = cam.project_line(P1, P2)
    for s in np.linspace(0, 1, 5):  # points of the segments, all in front of the camera
        X = P1 + s * (P2 - P1)
        uv = cam.project(X)
        d = np.einsum("ij,ij->i", lines, np.c_[uv, np.ones(len(uv))])
        np.testing.assert_allclose(d, 0.0, atol=2**7 * np.finfo(float).eps * np.abs(uv).max())  # l . [u, v, 1] sums pixel-sized terms


def _batch_of_cameras(rng, b, n, distortion=None):
    cams = [PinholeCamera(intrinsics(*rng.uniform(300, 900, 2), *rng.uniform(200, 400, 2), skew=rng.uniform(-2, 2)),
                          640, 480, distortion) for _ in range(b)]
    P = np.stack([_points(rng, n) for _ in range(b)])
    uv = np.stack([c.project(p) for c, p in zip(cams, P)])
    return cams, P, uv, np.stack([c.K for c in cams]), np.stack([c.K_inv for c in cams])


@pytest.mark.parametrize("distortion", [None, (-0.12, 0.03, 1e-3, -2e-3, 0.004)])
def test_batched_interaction_matrices_match_finite_differences_row_by_row(distortion):
    """Oracle: central differences of each row's own projection (per-row K, with and without distortion)."""
    from vs_env.cameras.pinhole import pinhole_interaction_matrices

    rng = np.random.default_rng(31)
    cams, P, uv, K_, K_inv = _batch_of_cameras(rng, 12, 6, distortion)
    L = pinhole_interaction_matrices(K_, K_inv, uv, P[..., 2], cams[0].distortion)
    assert L.shape == (12, 12, 6)
    for b, cam in enumerate(cams):
        fd = finite_difference_interaction_matrix(cam, P[b])
        # the oracle's step h = 1e-6: its rounding is eps |uv| / h; its truncation h^2 |d3 uv| is far below
        np.testing.assert_allclose(L[b], fd, rtol=0, atol=2**8 * np.finfo(float).eps / 1e-6 * np.abs(uv[b]).max(),
                                   err_msg=f"camera {b}")


@pytest.mark.parametrize("distortion", [None, (-0.12, 0.03, 1e-3, -2e-3, 0.004)])
def test_batched_interaction_matrices_equal_the_single_camera_call_bit_for_bit(distortion):
    """Row b of a batch is the camera's own interaction_matrix (the function at B = 1), whatever B and the row's place."""
    from vs_env.cameras.pinhole import pinhole_interaction_matrices

    rng = np.random.default_rng(32)
    cams, P, uv, K_, K_inv = _batch_of_cameras(rng, 33, 5, distortion)
    L = pinhole_interaction_matrices(K_, K_inv, uv, P[..., 2], cams[0].distortion)
    for b, cam in enumerate(cams):
        ref = cam.interaction_matrix(uv[b], P[b, :, 2])
        assert np.array_equal(L[b], ref) and np.array_equal(np.signbit(L[b]), np.signbit(ref)), f"camera {b}"
    sub = [7, 3, 30]
    assert np.array_equal(pinhole_interaction_matrices(K_[sub], K_inv[sub], uv[sub], P[sub, :, 2], cams[0].distortion), L[sub])


def test_batched_interaction_matrices_refuse_missing_or_zero_depths():
    from vs_env.cameras.pinhole import pinhole_interaction_matrices

    rng = np.random.default_rng(33)
    cams, P, uv, K_, K_inv = _batch_of_cameras(rng, 3, 4)
    Z = P[..., 2].copy()
    Z[1, 2] = 0.0
    with pytest.raises(ValueError, match="zero"):
        pinhole_interaction_matrices(K_, K_inv, uv, Z)
    with pytest.raises(ValueError, match="needs the points' depths"):
        pinhole_interaction_matrices(K_, K_inv, uv, None)
