"""UnifiedCamera against independent formulations, its own inverse, and finite differences."""

import pickle

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vs_env.cameras import PinholeCamera, UnifiedCamera, intrinsics
from vs_env.planning.scenes import finite_difference_interaction_matrix

K = intrinsics(310.0, 287.0, 512.3, 384.9, skew=1.5)
XIS = (0.4, 0.8, 1.0)


def _visible_points(rng, xi, n, margin=0.05, min_abs_z=0.0):
    """Random points whose sphere point has z_s > -xi + margin (inside the mirror's field of view)."""
    out = []
    while len(out) < n:
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        if u[2] > -xi + margin and abs(u[2]) >= min_abs_z:
            out.append(u * rng.uniform(0.3, 4.0))
    return np.array(out)


def _eta_projection(K, xi, X):
    """The paper's form after eq. (1): x = (X/Z)/(1 + xi eta), eta = sign(Z) sqrt(1 + (X^2 + Y^2)/Z^2)."""
    X, Y, Z = X.T
    eta = np.sign(Z) * np.sqrt(1.0 + (X**2 + Y**2) / Z**2)
    m = np.stack([X / Z, Y / Z], axis=1) / (1.0 + xi * eta)[:, None]
    return m @ K[:2, :2].T + K[:2, 2]


# -- construction ---------------------------------------------------------------------------


@pytest.mark.parametrize("xi", [-0.1, 1.0001, np.nan, np.inf, "x", None])
def test_xi_outside_unit_interval_is_refused(xi):
    with pytest.raises(ValueError, match="xi"):
        UnifiedCamera(K, xi)


@pytest.mark.parametrize("fx, fy", [(-300.0, 300.0), (300.0, -250.0)])
def test_non_positive_focal_lengths_are_refused(fx, fy):
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        UnifiedCamera(intrinsics(fx, fy, 512.0, 384.0), 0.8)


def test_xi_end_points_accepted_and_kept_by_with_intrinsics():
    for xi in (0.0, 1.0):
        cam = UnifiedCamera(K, xi, 800, 600)
        assert cam.xi == xi
        other = cam.with_intrinsics(2 * K - np.diag([0, 0, 1.0]))
        assert isinstance(other, UnifiedCamera) and other.xi == xi and (other.width, other.height) == (800, 600)
        assert pickle.loads(pickle.dumps(cam)) == cam
    assert UnifiedCamera(K, 0.4) != UnifiedCamera(K, 0.8)


# -- projection -----------------------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), xi=st.floats(0.0, 1.0))
def test_projection_matches_the_eta_formulation(seed, xi):
    """Points on both sides of the Z = 0 plane; the eta form needs Z != 0."""
    rng = np.random.default_rng(seed)
    P = _visible_points(rng, xi, 30, min_abs_z=0.05)
    cam = UnifiedCamera(K, xi)
    np.testing.assert_allclose(cam.project(P), _eta_projection(K, xi, P), rtol=0, atol=2**10 * np.finfo(float).eps * np.abs(_eta_projection(K, xi, P)).max())


def test_xi_zero_matches_opencv_pinhole():
    rng = np.random.default_rng(4)
    P = np.c_[rng.uniform(-0.6, 0.6, (40, 2)), rng.uniform(0.5, 3.0, 40)]
    K0 = intrinsics(812.0, 744.0, 330.2, 251.7)
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K0, None)
    np.testing.assert_allclose(UnifiedCamera(K0, 0.0).project(P), ref.reshape(-1, 2), rtol=0, atol=2**5 * np.finfo(float).eps * np.abs(ref).max())


@pytest.mark.parametrize("xi", XIS)
def test_points_behind_the_camera_plane_are_visible(xi):
    cam = UnifiedCamera(K, xi)
    cos_edge = -xi + 0.02  # just inside the field of view
    P = np.array([[np.sqrt(1 - cos_edge**2), 0.0, cos_edge], [0.3, -0.2, -0.1]])
    assert np.all(np.isfinite(cam.project(P)))
    assert cam.in_fov(P).all()


@pytest.mark.parametrize("xi", XIS)
def test_points_outside_the_field_of_view_raise_and_are_masked(xi):
    cam = UnifiedCamera(K, xi)
    cos_out = -xi - 0.02 if xi < 1 else -1.0
    P_out = np.array([[np.sqrt(max(1 - cos_out**2, 0.0)), 0.0, cos_out], [0.0, 0.0, 0.0]])
    P_in = np.array([[0.1, 0.2, 1.0]])
    with pytest.raises(ValueError, match="field of view"):
        cam.project(P_out[:1])
    with pytest.raises(ValueError, match="field of view"):
        cam.project(P_out[1:])
    uv, vis = cam.project_masked(np.vstack([P_in, P_out]))
    assert np.all(np.isfinite(uv))
    assert vis.tolist() == [True, False, False]


def test_project_masked_marks_points_outside_the_image():
    cam = UnifiedCamera(K, 0.8, 1024, 768)
    P = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, -0.75]])  # the second is in the field of view, right of the image
    uv, vis = cam.project_masked(P)
    assert vis.tolist() == [True, False]
    np.testing.assert_allclose(uv[0], cam.project(P[:1])[0])


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), xi=st.floats(0.0, 1.0))
def test_lift_of_projection_is_the_unit_sphere_point(seed, xi):
    rng = np.random.default_rng(seed)
    P = _visible_points(rng, xi, 30)
    cam = UnifiedCamera(K, xi)
    Xs = cam.lift(cam.project(P))
    np.testing.assert_allclose(Xs, P / np.linalg.norm(P, axis=1, keepdims=True), rtol=0, atol=2**7 * np.finfo(float).eps)  # unit vectors


@pytest.mark.parametrize("xi", XIS)
def test_lift_is_stable_on_the_horizon_circle(xi):
    """r = 1/xi (Z = 0) is where the paper's eta form is 0/0; the closed form is exact there."""
    cam = UnifiedCamera(K, xi)
    ang = np.linspace(0, 2 * np.pi, 13)
    P = np.c_[np.cos(ang), np.sin(ang), np.zeros_like(ang)]
    np.testing.assert_allclose(cam.lift(cam.project(P)), P, rtol=0, atol=2**7 * np.finfo(float).eps)


def test_printed_lifting_quadratic_fails_the_oracle():
    """The seed's quadratic eta^2 - (x + y)^2 (1 + xi eta)^2 - 1 = 0 (docs/math.md §Central catadioptric cameras: a typo for x^2 + y^2)."""
    xi = 0.8
    cam = UnifiedCamera(K, xi)
    P = _visible_points(np.random.default_rng(9), xi, 20, min_abs_z=0.1)
    m = cam.normalised(cam.project(P))
    x, y = m[:, 0], m[:, 1]

    def lift_with(s):  # s stands for x^2 + y^2 in the quadratic; eta has the sign of Z
        a, b, c = 1 - s * xi**2, -2 * s * xi, -(1 + s)
        roots = np.stack([(-b + np.sqrt(b * b - 4 * a * c)) / (2 * a), (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)], 1)
        eta = np.where(np.sign(roots[:, 0]) == np.sign(P[:, 2]), roots[:, 0], roots[:, 1])
        Xs = (1 / eta + xi)[:, None] * np.c_[x, y, 1 / (1 + xi * eta)]
        return Xs

    truth = P / np.linalg.norm(P, axis=1, keepdims=True)
    np.testing.assert_allclose(lift_with(x**2 + y**2), truth, rtol=0, atol=2**7 * np.finfo(float).eps)  # the corrected quadratic
    assert np.abs(lift_with((x + y) ** 2) - truth).max() > 1e-2


# -- interaction matrix ---------------------------------------------------------------------


@pytest.mark.parametrize("xi", XIS)
def test_interaction_matrix_matches_finite_differences_of_a_moving_camera(xi):
    rng = np.random.default_rng(int(10 * xi))
    cam = UnifiedCamera(K, xi)
    P = _visible_points(rng, xi, 8, margin=0.1, min_abs_z=0.05)
    assert (P[:, 2] < 0).any()
    uv = cam.project(P)
    L = cam.interaction_matrix(uv, P[:, 2])
    assert L.shape == (16, 6)
    np.testing.assert_allclose(cam.interaction_matrix(uv, distance=np.linalg.norm(P, axis=1)), L, rtol=0, atol=2**8 * np.finfo(float).eps * np.abs(L).max())
    fd = finite_difference_interaction_matrix(cam, P)
    for k in range(6):
        np.testing.assert_allclose(L[:, k], fd[:, k], rtol=0, atol=2**8 * np.finfo(float).eps / 1e-6 * np.abs(uv).max())  # the oracle's step h = 1e-6: rounding eps |uv| / h


def test_interaction_matrix_with_xi_zero_is_the_pinhole_one():
    rng = np.random.default_rng(12)
    P = np.c_[rng.uniform(-0.6, 0.6, (5, 2)), rng.uniform(0.5, 3.0, 5)]
    pin, uni = PinholeCamera(K), UnifiedCamera(K, 0.0)
    uv = pin.project(P)
    np.testing.assert_allclose(uni.interaction_matrix(uv, P[:, 2]), pin.interaction_matrix(uv, P[:, 2]), rtol=0, atol=2**7 * np.finfo(float).eps * np.abs(pin.interaction_matrix(uv, P[:, 2])).max())


def _batch_of_cameras(rng, B, n):
    """B unified cameras, each with its own skewed K and xi in (0, 1], and n visible points each
    (some behind the camera plane), their pixels, depths and distances."""
    cams, P = [], []
    for _ in range(B):
        xi = float(rng.uniform(0.05, 1.0))
        Kb = intrinsics(*rng.uniform(250.0, 900.0, 2), *rng.uniform(300.0, 500.0, 2), skew=rng.uniform(-2.0, 2.0))
        cams.append(UnifiedCamera(Kb, xi))
        P.append(_visible_points(rng, xi, n, margin=0.1, min_abs_z=0.05))
    P = np.stack(P)
    uv = np.stack([c.project(p) for c, p in zip(cams, P)])
    return cams, P, uv


def _stacked(cams):
    return (np.stack([c.K for c in cams]), np.stack([c.K_inv for c in cams]), np.array([c.xi for c in cams]))


def test_batched_interaction_matrices_match_finite_differences_row_by_row():
    """Oracle: central differences of each row's own unified projection as its camera moves (per-row K and xi)."""
    from vs_env.cameras.unified import unified_interaction_matrices

    rng = np.random.default_rng(21)
    cams, P, uv = _batch_of_cameras(rng, 12, 6)
    K_, K_inv, xi = _stacked(cams)
    for L in (unified_interaction_matrices(K_, K_inv, xi, uv, P[..., 2]),
              unified_interaction_matrices(K_, K_inv, xi, uv, distance=np.linalg.norm(P, axis=-1))):
        assert L.shape == (12, 12, 6)
        for b, cam in enumerate(cams):
            fd = finite_difference_interaction_matrix(cam, P[b])
            # the oracle's step h = 1e-6: its rounding is eps |uv| / h; its truncation h^2 |d3 uv| is far below
            np.testing.assert_allclose(L[b], fd, rtol=0, atol=2**8 * np.finfo(float).eps / 1e-6 * np.abs(uv[b]).max(),
                                       err_msg=f"camera {b}")


def test_batched_interaction_matrices_equal_the_single_camera_call_bit_for_bit():
    """Row b of a batch is the camera's own interaction_matrix (the function at B = 1), whatever B and the row's place."""
    from vs_env.cameras.unified import unified_interaction_matrices

    rng = np.random.default_rng(22)
    cams, P, uv = _batch_of_cameras(rng, 33, 5)
    K_, K_inv, xi = _stacked(cams)
    dist = np.linalg.norm(P, axis=-1)
    L_Z = unified_interaction_matrices(K_, K_inv, xi, uv, P[..., 2])
    L_d = unified_interaction_matrices(K_, K_inv, xi, uv, distance=dist)
    for b, cam in enumerate(cams):
        assert np.array_equal(L_Z[b], cam.interaction_matrix(uv[b], P[b, :, 2]))
        assert np.array_equal(L_d[b], cam.interaction_matrix(uv[b], distance=dist[b]))
    sub = [7, 3, 30]
    assert np.array_equal(unified_interaction_matrices(K_[sub], K_inv[sub], xi[sub], uv[sub], P[sub, :, 2]), L_Z[sub])


def test_batched_interaction_matrices_name_the_sub_env_and_point_at_fault():
    from vs_env.cameras.unified import unified_interaction_matrices

    rng = np.random.default_rng(23)
    cams, P, uv = _batch_of_cameras(rng, 4, 3)
    K_, K_inv, xi = _stacked(cams)
    Z = P[..., 2].copy()
    Z[2, 1] = -Z[2, 1]
    with pytest.raises(ValueError, match=r"\(sub-env, point\) \[\[2, 1\]\]: the sign of Z"):
        unified_interaction_matrices(K_, K_inv, xi, uv, Z)
    with pytest.raises(ValueError, match="zero"):
        unified_interaction_matrices(K_, K_inv, xi, uv, np.zeros_like(Z))
    with pytest.raises(ValueError, match="positive"):
        unified_interaction_matrices(K_, K_inv, xi, uv, distance=-np.ones_like(Z))
    with pytest.raises(ValueError, match="exactly one"):
        unified_interaction_matrices(K_, K_inv, xi, uv)


def test_interaction_matrix_bad_depths():
    cam = UnifiedCamera(K, 0.8)
    horizon = cam.project(np.array([[1.0, 0.5, 0.0]]))
    with pytest.raises(ValueError, match="distance"):
        cam.interaction_matrix(horizon, 1e-3)  # on the Z = 0 plane the depth does not fix the point
    assert np.all(np.isfinite(cam.interaction_matrix(horizon, distance=2.0)))
    behind = cam.project(np.array([[0.6, 0.3, -0.3]]))
    with pytest.raises(ValueError, match="sign"):
        cam.interaction_matrix(behind, 0.5)  # Z > 0 for a ray with z_s < 0
    with pytest.raises(ValueError, match="zero"):
        cam.interaction_matrix(behind, 0.0)
    with pytest.raises(ValueError, match="finite"):
        cam.interaction_matrix(behind, np.nan)
    with pytest.raises(ValueError, match="exactly one"):
        cam.interaction_matrix(behind)
    with pytest.raises(ValueError, match="NaN"):
        cam.interaction_matrix([[np.nan, 1.0]], 1.0)


# -- lines ----------------------------------------------------------------------------------


def _sampson(C, uv):
    x = np.c_[uv, np.ones(len(uv))]
    return np.einsum("ni,ij,nj->n", x, C, x) / (2 * np.linalg.norm((x @ C)[:, :2], axis=1))


@pytest.mark.parametrize("xi", XIS)
def test_line_conic_holds_the_images_of_the_line(xi):
    rng = np.random.default_rng(int(100 * xi))
    cam = UnifiedCamera(K, xi)
    for _ in range(5):
        A, B = rng.normal(size=(2, 3))
        C = cam.project_line(A[None], B[None])[0]
        np.testing.assert_allclose(C, cam.line_conic(-3.0 * np.cross(A, B)), rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(C).max())  # any scale/sign of h
        Q = A + np.linspace(-4, 4, 200)[:, None] * (B - A)
        Q = Q[cam.in_fov(Q)]
        assert np.abs(_sampson(C, cam.project(Q))).max() < 2**8 * np.finfo(float).eps * np.abs(cam.project(Q)).max()


def test_line_conic_with_xi_zero_is_the_double_pinhole_line():
    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(2, 1, 3)) + np.array([0, 0, 3.0])
    l = PinholeCamera(K).project_line(A, B)[0]
    C = UnifiedCamera(K, 0.0).project_line(A, B)[0]
    np.testing.assert_allclose(C / np.linalg.norm(C), np.outer(l, l) / np.linalg.norm(np.outer(l, l)), rtol=0, atol=2**5 * np.finfo(float).eps)


@pytest.mark.parametrize("xi", (0.0,) + XIS)
def test_polar_line_is_K_inv_T_h(xi):
    """Eq. (7): l ∝ Omega_i O_i ∝ K^-T h, whatever the conic's scale and sign."""
    rng = np.random.default_rng(5)
    cam = UnifiedCamera(K, xi)
    h = rng.normal(size=(6, 3))
    l = cam.polar_line(-7.0 * cam.line_conic(h))
    ref = h @ np.linalg.inv(K)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", l, ref)), 1.0, rtol=0, atol=2**5 * np.finfo(float).eps)
    hz = cam.line_conic([0.0, 0.0, 1.0])  # the horizon: polar is the line at infinity
    np.testing.assert_allclose(cam.polar_line(hz), [0.0, 0.0, 1.0], rtol=0, atol=2**5 * np.finfo(float).eps)


def test_polar_line_undefined_when_h_z_is_zero():
    cam = UnifiedCamera(K, 0.8)
    with pytest.raises(ValueError, match="h_z = 0"):
        cam.polar_line(cam.line_conic([0.6, -0.8, 0.0]))
    with pytest.raises(ValueError, match="h_z = 0"):
        cam.check_line_conics(cam.line_conic([[0.6, -0.8, 0.0], [0.1, 0.2, 0.9]]))


def test_bad_conics_are_refused():
    cam = UnifiedCamera(K, 0.8)
    good = cam.line_conic([0.1, 0.3, 0.9])
    l = cam.polar_line(good)
    l2 = np.array([0.3, -1.0, 200.0])
    with pytest.raises(ValueError, match="degenerate"):
        cam.check_line_conics(np.outer(l, l))  # a double line: the xi = 0 image, not this camera's
    with pytest.raises(ValueError, match="degenerate"):
        cam.check_line_conics(np.outer(l, l2) + np.outer(l2, l))  # a line pair
    with pytest.raises(ValueError, match="zero"):
        cam.check_line_conics(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        cam.check_line_conics(np.where(np.eye(3) > 0, np.nan, good))
    with pytest.raises(ValueError, match="symmetric"):
        cam.check_line_conics(good + np.triu(np.ones((3, 3)), 1) * 1e-3)
    with pytest.raises(ValueError, match="shape"):
        cam.check_line_conics(np.ones((2, 3)))
    with pytest.raises(ValueError, match="zero"):
        cam.line_conic([0.0, 0.0, 0.0])
    out = cam.check_line_conics(np.stack([-5 * good, good]))
    np.testing.assert_allclose(np.abs(out[0]), np.abs(out[1]), rtol=0, atol=2**5 * np.finfo(float).eps)
