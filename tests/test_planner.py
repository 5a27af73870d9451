"""The perspective planner against ground truth: projections of 3D points along the pose path.

Oracle (docs/math.md §Test oracles): R(t) = R0 exp(q log R0^T), b(t) = (1 - q) b0,
X = R X* + b, projected with the true K (vs_env/planning/scenes.py, plain numpy + scipy).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vs_env.cameras import PinholeCamera, homogeneous, normalise_lines
from vs_env.geometry import normalise_collineation, skew
from vs_env.planning import PlanningError, TranslationPath, plan_image_path
from vs_env.planning.scenes import Scene, q_of, random_K, random_rotation, random_scene

TIMINGS = ["min_acceleration", "min_energy"]
T_GRID = np.linspace(0.0, 1.0, 21)


def gt_pixels(sc, t, timing, K=None):
    return np.stack([sc.pixels(q_of(ti, timing), K) for ti in np.atleast_1d(t)])


def plan(sc, K_hat=None, **kw):
    cam = PinholeCamera(sc.K if K_hat is None else K_hat)
    return plan_image_path(sc.initial, sc.desired, cam, on_plane=sc.on_plane, **kw)


def miscalibrated(K, rng, rel):
    """K-hat with every parameter off by +-rel (random signs), skew kept."""
    Kh = K.copy()
    for (i, j) in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        Kh[i, j] *= 1.0 + rel * rng.choice([-1.0, 1.0])
    return Kh


# -- ground truth ------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), timing=st.sampled_from(TIMINGS))
def test_general_motion_matches_ground_truth(seed, timing):
    """Random K (skew, non-square pixels), 60-175° rotations, points on and off the plane."""
    sc = random_scene(np.random.default_rng(seed))
    path = plan(sc, timing=timing)
    pts = path.points(T_GRID)
    assert pts.shape == (len(T_GRID), len(sc.Xs), 2)
    np.testing.assert_allclose(pts, gt_pixels(sc, T_GRID, timing), rtol=0, atol=2**17 * np.finfo(float).eps * np.abs(gt_pixels(sc, T_GRID, timing)).max())  # worst scene: 4000 eps
    # Depth ratios rho_i = Z_i / d* (corrected eq. 3 / Section 8.1), on and off the plane.
    rho = path.depth_ratios(T_GRID)
    rho_gt = np.stack([sc.points_3d(q_of(t, timing))[:, 2] / sc.d_star for t in T_GRID])
    np.testing.assert_allclose(rho, rho_gt, rtol=1e-9)
    # Exact-scale collineation G(t) = K H(t) K^-1, identity at t = 1.
    G = path.collineation(T_GRID)
    G_gt = np.stack([sc.K @ sc.H(q_of(t, timing)) @ np.linalg.inv(sc.K) for t in T_GRID])
    np.testing.assert_allclose(G, G_gt, rtol=0, atol=2**15 * np.finfo(float).eps * np.abs(G_gt).max())
    np.testing.assert_allclose(path.collineation(1.0), np.eye(3), rtol=0, atol=2**14 * np.finfo(float).eps * (np.abs(sc.K) @ np.abs(np.linalg.inv(sc.K))).max())  # entries are sums of |K||K^-1|-sized terms
    # The estimated camera path, for plotting.
    R, b = path.camera_path(T_GRID)
    for k, t in enumerate(T_GRID):
        Rg, bg = sc.pose(q_of(t, timing))
        np.testing.assert_allclose(R[k], Rg, rtol=0, atol=2**15 * np.finfo(float).eps)  # O(1) entries
        np.testing.assert_allclose(b[k], bg / sc.d_star, rtol=0, atol=2**15 * np.finfo(float).eps)  # b/d* is O(1)


def test_scalar_and_array_instants_agree():
    sc = random_scene(np.random.default_rng(5))
    path = plan(sc)
    np.testing.assert_array_equal(path.points(0.3), path.points(np.array([0.3]))[0])
    assert path.point_velocities(0.3).shape == (len(sc.Xs), 2)
    assert path.depth_ratios(np.array([0.1, 0.2])).shape == (2, len(sc.Xs))
    assert path.collineation(np.linspace(0, 1, 7)).shape == (7, 3, 3)


def test_end_points_are_the_images():
    sc = random_scene(np.random.default_rng(6))
    path = plan(sc)
    np.testing.assert_allclose(path.points(0.0), sc.initial, rtol=0, atol=2**10 * np.finfo(float).eps * np.abs(sc.initial).max())
    np.testing.assert_allclose(path.points(1.0), sc.desired, rtol=0, atol=2**10 * np.finfo(float).eps * np.abs(sc.desired).max())


# -- derivatives -------------------------------------------------------------------------


@pytest.mark.parametrize("timing", TIMINGS)
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_velocities_match_central_differences(seed, timing):
    sc = random_scene(np.random.default_rng(seed))
    path = plan(sc, timing=timing)
    h = 1e-6
    for t in [0.1, 0.37, 0.5, 0.83]:
        fd = (path.points(t + h) - path.points(t - h)) / (2 * h)
        np.testing.assert_allclose(path.point_velocities(t), fd, rtol=0, atol=2**8 * np.finfo(float).eps / h * np.abs(path.points(t)).max())  # rounding eps |x| / h dominates h^2 |x'''|
        fdG = (path.collineation(t + h) - path.collineation(t - h)) / (2 * h)
        np.testing.assert_allclose(path.collineation_velocity(t), fdG, rtol=0, atol=2**10 * np.finfo(float).eps / h * np.abs(path.collineation(t)).max())


def test_velocities_equal_image_motion_of_the_planned_twist():
    """x_dot = K_2x2 L(m, Z) T_plan, T_plan the camera twist along the pose path (eq. 31)."""
    sc = random_scene(np.random.default_rng(21))
    timing = "min_acceleration"
    path = plan(sc, timing=timing)
    cam = PinholeCamera(sc.K)
    W = skew(Rotation.from_matrix(sc.R0.T).as_rotvec())
    for t in [0.2, 0.5, 0.7]:
        q, dq = q_of(t, timing), 6 * t - 6 * t**2
        R, b = sc.pose(q)
        RdRt = dq * R @ W @ R.T  # R_dot R^T
        w = -np.array([RdRt[2, 1], RdRt[0, 2], RdRt[1, 0]])  # fixed point: X_dot = -v - w x X
        v = RdRt @ b + dq * sc.b0
        X = sc.points_3d(q)
        L = cam.interaction_matrix(cam.project(X), X[:, 2])
        np.testing.assert_allclose(path.point_velocities(t).reshape(-1), L @ np.r_[v, w], rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(L @ np.r_[v, w]).max())


# -- scale normalisation ------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), log_scale=st.floats(-6, 6), negative=st.booleans())
def test_normalisation_recovers_exact_scale_and_sign(seed, log_scale, negative):
    sc = random_scene(np.random.default_rng(seed))
    G_true = sc.K @ sc.H(0.0) @ np.linalg.inv(sc.K)
    c = 10.0**log_scale * (-1 if negative else 1)
    P = sc.on_plane
    G0, H0 = normalise_collineation(c * G_true, sc.K, sc.desired[P], sc.initial[P])
    np.testing.assert_allclose(G0, G_true, rtol=0, atol=2**8 * np.finfo(float).eps * np.abs(G_true).max())
    Phi0 = sc.K @ np.outer(sc.b0 / sc.d_star, sc.n_star) @ np.linalg.inv(sc.K)
    assert np.linalg.det(G0 - Phi0) == pytest.approx(1.0, rel=1e-9)


# -- Props 1 and 2, and calibration -------------------------------------------------------


def rotation_scene(rng, angle_deg, axis=None):
    """A pure rotation about an axis near the optical axis (so the points stay in view)."""
    K = random_K(rng)
    if axis is None:
        axis = np.r_[0.15 * rng.normal(size=2), 1.0]
    m = np.c_[rng.uniform(-0.3, 0.3, (8, 2)), np.ones(8)]
    Xs = m * rng.uniform(0.5, 2.0, 8)[:, None]  # any depths: a rotation sees no parallax
    return Scene(K, Xs, np.ones(8, bool), random_rotation(rng, angle_deg, axis), np.zeros(3), [0, 0, 1.0], 1.0)


def translation_scene(rng, b0=None):
    K = random_K(rng)
    n_star = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    m = np.c_[rng.uniform(-0.3, 0.3, (6, 2)), np.ones(6)]
    Xp = m * (1.0 / (m @ n_star))[:, None]
    Xo = np.c_[rng.uniform(-0.3, 0.3, (3, 2)), rng.uniform(0.6, 1.5, 3)]
    b0 = rng.uniform(-0.3, 0.3, 3) if b0 is None else b0
    return Scene(K, np.vstack([Xp, Xo]), np.r_[np.ones(6, bool), np.zeros(3, bool)], np.eye(3), b0, n_star, 1.0)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 30.0, 90.0, 150.0, 178.9])
@pytest.mark.parametrize("timing", TIMINGS)
def test_prop1_rotation_exact_and_calibration_free(angle, timing):
    rng = np.random.default_rng(int(angle * 10) + 3)
    sc = rotation_scene(rng, angle)
    path = plan(sc, motion="rotation", timing=timing)
    gt = gt_pixels(sc, T_GRID, timing)
    np.testing.assert_allclose(path.points(T_GRID), gt, rtol=0, atol=2**14 * np.finfo(float).eps * np.abs(gt).max())
    # Exactly independent of K-hat: a 50% wrong K-hat gives the same points.
    wrong = plan(sc, K_hat=miscalibrated(sc.K, rng, 0.5), motion="rotation", timing=timing)
    np.testing.assert_allclose(wrong.points(T_GRID), gt, rtol=0, atol=2**14 * np.finfo(float).eps * np.abs(gt).max())
    h = 1e-6
    fd = (path.points(0.4 + h) - path.points(0.4 - h)) / (2 * h)
    np.testing.assert_allclose(path.point_velocities(0.4), fd, rtol=0, atol=2**8 * np.finfo(float).eps / h * np.abs(path.points(0.4)).max())


@pytest.mark.parametrize("t", [0.0, 1e-3])
def test_general_motion_plans_pure_and_nearly_pure_rolls(t):
    """Prop. 3 on a (nearly) pure roll, where OpenCV's decomposition returns R = H, t = n = 0."""
    rng = np.random.default_rng(2)
    K = random_K(rng)
    m = np.c_[rng.uniform(-0.3, 0.3, (5, 2)), np.ones(5)]  # fronto-parallel plane z* = 1
    sc = Scene(K, m, np.ones(5, bool), random_rotation(rng, 170.0, [0, 0, 1]), np.array([t, 0.0, 0.0]), [0, 0, 1.0], 1.0)
    path = plan(sc)
    np.testing.assert_allclose(path.points(T_GRID), gt_pixels(sc, T_GRID, "min_acceleration"), rtol=0, atol=2**10 * np.finfo(float).eps * np.abs(gt_pixels(sc, T_GRID, "min_acceleration")).max())
    rho_gt = np.stack([sc.points_3d(q_of(ti, "min_acceleration"))[:, 2] for ti in T_GRID])
    np.testing.assert_allclose(path.depth_ratios(T_GRID), rho_gt, rtol=2**16 * np.finfo(float).eps)


def test_prop1_refuses_rotations_near_pi():
    sc = rotation_scene(np.random.default_rng(1), 179.5)
    with pytest.raises(ValueError, match="180"):
        plan(sc, motion="rotation")
    # Prop. 3 still plans it, with K: points on the plane z = 1, and a translation.
    sc.Xs = sc.Xs / sc.Xs[:, 2:3]
    sc.b0 = np.array([0.05, -0.02, 0.3])
    path = plan(sc, motion="general")
    np.testing.assert_allclose(path.points(0.5), gt_pixels(sc, 0.5, "min_acceleration")[0], rtol=0, atol=2**11 * np.finfo(float).eps * np.abs(gt_pixels(sc, 0.5, "min_acceleration")).max())


def test_motion_model_mismatch_is_reported():
    """Prop. 1 on images of a general motion, or Prop. 2 on a rotation, raises instead of planning garbage."""
    sc = random_scene(np.random.default_rng(4), angle_range=(60, 90))
    with pytest.raises(ValueError, match="not related by a pure rotation"):
        plan(sc, motion="rotation")
    with pytest.raises(ValueError, match="not related by a pure translation"):
        plan(sc, motion="translation")
    # Noisy images of a true pure rotation and translation are still accepted.
    rng = np.random.default_rng(5)
    rot, tr = rotation_scene(rng, 120.0), translation_scene(rng)
    for sc, motion in ((rot, "rotation"), (tr, "translation")):
        x0 = sc.initial + rng.normal(0, 0.5, sc.initial.shape)
        plan_image_path(x0, sc.desired, PinholeCamera(sc.K), on_plane=sc.on_plane, motion=motion)


def test_prop1_printed_eq14_is_wrong():
    """Printed eq. (14), phi = arccos(D^-1/3 T / 2 - 1), misplaces the parenthesis."""
    sc = rotation_scene(np.random.default_rng(2), 100.0)
    G0 = sc.K @ sc.R0 @ np.linalg.inv(sc.K) * -3.7  # any scale and sign
    D0, T0 = np.linalg.det(G0), np.trace(G0)
    phi_true = np.radians(100.0)
    phi_corrected = np.arccos((np.cbrt(D0) ** -1 * T0 - 1) / 2)
    assert phi_corrected == pytest.approx(phi_true, abs=1e-9)
    with np.errstate(invalid="ignore"):
        phi_printed = np.arccos(0.5 * np.cbrt(D0) ** -1 * T0 - 1)
    assert not np.isclose(phi_printed, phi_true, atol=1e-2)
    # np.power's cube root of a negative determinant is nan, the pitfall docs/math.md §Proposition 1 names.
    with np.errstate(invalid="ignore"):
        assert np.isnan(np.power(D0, 1 / 3))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("timing", TIMINGS)
def test_prop2_translation_exact_and_calibration_free(seed, timing):
    rng = np.random.default_rng(seed + 40)
    sc = translation_scene(rng)
    gt = gt_pixels(sc, T_GRID, timing)
    for K_hat in [sc.K, miscalibrated(sc.K, rng, 0.5), miscalibrated(sc.K, rng, 0.9)]:
        path = plan(sc, K_hat=K_hat, motion="translation", timing=timing)
        np.testing.assert_allclose(path.points(T_GRID), gt, rtol=0, atol=2**13 * np.finfo(float).eps * np.abs(gt).max())


def test_prop1_path_ends_at_the_desired_image_on_noisy_images():
    """Noisy images are never exactly a rotation: the Prop. 1 path still ends at s* (to rounding).

    Before, it ended at A Gamma(1), off the desired image by the model error (1e-4 px here).
    """
    for seed in range(5):
        rng = np.random.default_rng(seed)
        sc = rotation_scene(rng, 60.0)
        x0 = sc.initial + rng.normal(0.0, 0.5, sc.initial.shape)
        path = plan_image_path(x0, sc.desired, PinholeCamera(sc.K), motion="rotation")
        np.testing.assert_allclose(path.points(1.0), sc.desired, rtol=0, atol=1e-12 * np.abs(sc.desired).max())
        assert np.abs(path.points(0.0) - x0).max() < 5.0  # MOTION_MODEL_PX


@pytest.mark.parametrize("scale", [1e-4, 1e-6, 1e-8])
def test_prop2_small_translations_are_exact(scale):
    """Where the cubic's roots merge (|b0| -> 0) np.roots gives alpha0 to sqrt(eps) only.

    Before the sigma_2 polish the path missed the initial image by ~1e-8 of the pixel scale.
    """
    sc = translation_scene(np.random.default_rng(5), b0=scale * np.array([0.3, -0.2, 0.1]))
    path = plan(sc, motion="translation")
    gt = gt_pixels(sc, T_GRID, "min_acceleration")
    np.testing.assert_allclose(path.points(T_GRID), gt, rtol=0, atol=1e-12 * np.abs(gt).max())


@pytest.mark.parametrize("case", ["random", "parallel_to_plane"])
def test_prop2_root_is_the_rank_one_root(case):
    rng = np.random.default_rng(7)
    b0 = None
    if case == "parallel_to_plane":
        n = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
        b0 = np.cross(n, [1.0, 0.0, 0.0]) * 0.3  # n*^T b0 = 0: two roots merge
    sc = translation_scene(rng, b0)
    G0 = -2.3 * sc.K @ sc.H(0.0) @ np.linalg.inv(sc.K)
    a = TranslationPath.root(G0)
    assert np.linalg.svd(G0 - a * np.eye(3), compute_uv=False)[1] / np.linalg.norm(G0) < 1e-10
    if case == "random":
        # The "largest root" rule keeps the end points but moves the middle of the path.
        roots = np.real(np.roots([2.0, -np.trace(G0), 0.0, np.linalg.det(G0)]))
        wrong = [r for r in roots if abs(r - a) > 1e-6 * abs(a)]
        x_star = homogeneous(sc.desired)
        for r in wrong:
            G_mid = 0.5 * np.eye(3) + 0.5 * G0 / r
            h = x_star @ G_mid.T
            x_mid = h[:, :2] / h[:, 2:3]
            gt_plane = gt_pixels(sc, 0.5, "min_energy")[0][sc.on_plane]
            assert np.abs(x_mid[sc.on_plane] - gt_plane).max() > 1.0


# -- Prop. 3 under a wrong K-hat -----------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rel=st.sampled_from([0.1, 0.3, 0.5]))
def test_prop3_end_points_exact_under_wrong_K(seed, rel):
    rng = np.random.default_rng(seed)
    sc = random_scene(rng, angle_range=(60, 120))
    try:
        path = plan(sc, K_hat=miscalibrated(sc.K, rng, rel))
    except PlanningError:
        return  # the wrong K-hat can take a planned point behind the camera; that is reported, not hidden
    np.testing.assert_allclose(path.points(0.0), sc.initial, rtol=0, atol=2**19 * np.finfo(float).eps * np.abs(sc.initial).max())
    np.testing.assert_allclose(path.points(1.0), sc.desired, rtol=0, atol=2**19 * np.finfo(float).eps * np.abs(sc.desired).max())


def test_prop3_middle_depends_on_K_hat():
    """The paper's claim that Prop. 3 is independent of K-hat does not hold (docs/math.md §Proposition 3)."""
    rng = np.random.default_rng(3)
    sc = random_scene(rng, angle_range=(80, 100))
    true = plan(sc).points(0.5)
    Kh = sc.K.copy()
    Kh[0, 0] *= 1.5
    Kh[1, 1] *= 0.5
    wrong = plan(sc, K_hat=Kh).points(0.5)
    assert np.median(np.linalg.norm(wrong - true, axis=1)) > 5.0


def test_prop3_printed_eq22_is_wrong():
    """(G0 + Phi0) in eq. (22) as printed misses the ground truth in the middle of the path."""
    sc = random_scene(np.random.default_rng(8))
    path = plan(sc)
    p = path._path
    K, Kinv = sc.K, np.linalg.inv(sc.K)
    G0 = path.collineation(0.0)
    Phi0 = K @ np.outer(p.t0, p.n_star) @ Kinv
    q = 0.5
    Gamma = K @ Rotation.from_rotvec(q * p.r0).as_matrix() @ Kinv
    G_correct = (1 - q) * Phi0 + (G0 - Phi0) @ Gamma
    G_printed = (1 - q) * Phi0 + (G0 + Phi0) @ Gamma
    gt = sc.pixels(q)[sc.on_plane]
    xs = homogeneous(sc.desired[sc.on_plane])

    def px(G):
        h = xs @ G.T
        return h[:, :2] / h[:, 2:3]

    np.testing.assert_allclose(px(G_correct), gt, rtol=0, atol=2**11 * np.finfo(float).eps * np.abs(gt).max())
    assert np.abs(px(G_printed) - gt).max() > 1.0


def test_printed_eq3_depth_is_wrong_on_the_plane():
    """r = 1 + n*^T R b / d* (printed) vs r = det H = 1 + n*^T R^T b / d* (docs/math.md §Image trajectories of points)."""
    sc = random_scene(np.random.default_rng(9))
    R, b = sc.pose(0.3)
    X = sc.points_3d(0.3)[sc.on_plane]
    m = X / X[:, 2:3]
    n = R @ sc.n_star
    r_correct = np.linalg.det(sc.H(0.3))
    r_printed = 1 + sc.n_star @ R @ b / sc.d_star
    np.testing.assert_allclose(r_correct / (m @ n), X[:, 2] / sc.d_star, rtol=2**7 * np.finfo(float).eps)
    assert np.abs(r_printed / (m @ n) - X[:, 2] / sc.d_star).max() > 1e-3


# -- lines, virtual planes -----------------------------------------------------------------


def _plane_lines(sc, q, i, j):
    X = sc.points_3d(q)
    return PinholeCamera(sc.K).project_line(X[i], X[j])


def test_lines_follow_the_plane_lines():
    sc = random_scene(np.random.default_rng(10), n_plane=6)
    i, j = np.array([0, 1, 2, 3]), np.array([4, 5, 0, 1])
    cam = PinholeCamera(sc.K)
    path = plan_image_path(
        sc.initial, sc.desired, cam, on_plane=sc.on_plane,
        initial_lines=_plane_lines(sc, 0.0, i, j) * 3.0, desired_lines=-_plane_lines(sc, 1.0, i, j),
    )
    for t in [0.0, 0.25, 0.5, 1.0]:
        gt = _plane_lines(sc, q_of(t, "min_acceleration"), i, j)
        np.testing.assert_allclose(path.lines(t), normalise_lines(gt), rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(normalise_lines(gt)).max())


def test_collineation_from_lines_equals_collineation_from_points():
    from vs_env.geometry import estimate_collineation

    sc = random_scene(np.random.default_rng(12), n_plane=6, n_off=0)
    i, j = np.array([0, 1, 2, 3, 4]), np.array([2, 3, 4, 5, 0])
    Gp, _ = estimate_collineation(sc.desired, sc.initial)
    Gl, _ = estimate_collineation(lines_star=_plane_lines(sc, 1.0, i, j), lines=_plane_lines(sc, 0.0, i, j))
    np.testing.assert_allclose(Gl * np.sign(Gl[2, 2] * Gp[2, 2]), Gp, rtol=0, atol=2**9 * np.finfo(float).eps * np.abs(Gp).max())


def test_nonplanar_target_with_a_three_point_virtual_plane():
    """Section 8.3: F from 9 points, G0 of the plane through 3 of them, the rest off it."""
    rng = np.random.default_rng(13)
    K = random_K(rng)
    for _ in range(200):
        m = np.c_[rng.uniform(-0.35, 0.35, (9, 2)), np.ones(9)]
        Xs = m * rng.uniform(0.7, 1.4, 9)[:, None]
        n = np.cross(Xs[1] - Xs[0], Xs[2] - Xs[0])
        n /= np.linalg.norm(n)
        d = n @ Xs[0]
        if d < 0:
            n, d = -n, -d
        R0 = random_rotation(rng, rng.uniform(60, 120))
        b0 = -R0 @ Xs.mean(0) + [0, 0, 1.2] + 0.2 * rng.normal(size=3)
        sc = Scene(K, Xs, np.r_[np.ones(3, bool), np.zeros(6, bool)], R0, b0, n, d)
        if d + n @ R0.T @ b0 > 0.1 and min(sc.points_3d(q)[:, 2].min() for q in np.linspace(0, 1, 51)) > 0.2:
            break
    path = plan(sc)
    np.testing.assert_allclose(path.points(T_GRID), gt_pixels(sc, T_GRID, "min_acceleration"), rtol=0, atol=2**9 * np.finfo(float).eps * np.abs(gt_pixels(sc, T_GRID, "min_acceleration")).max())
    rho_gt = sc.points_3d(q_of(0.5, "min_acceleration"))[:, 2] / sc.d_star
    np.testing.assert_allclose(path.depth_ratios(0.5), rho_gt, rtol=2**9 * np.finfo(float).eps)


@pytest.mark.parametrize("seed", range(20))
def test_virtual_plane_is_exact_at_eight_points(seed):
    """Section 8.3's minimum, 3 plane + 5 off-plane points: F from 8 points is unique.

    Before the fix the thin SVD of the (8, 9) system returned its 8th singular vector, not
    the null vector: 16 of these 20 scenes were refused and a planned one started 36 px off.
    """
    sc = random_scene(np.random.default_rng(seed), n_plane=3, n_off=5)
    path = plan(sc)
    scale = np.abs(sc.initial).max()
    np.testing.assert_allclose(path.points(0.0), sc.initial, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(path.points(1.0), sc.desired, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(path.points(T_GRID), gt_pixels(sc, T_GRID, "min_acceleration"), atol=1e-6)


@pytest.mark.parametrize("case", ["nan", "off_so3"])
def test_decomposition_where_opencv_is_inaccurate(case):
    """Found by the API property test: R0 = I, t0 parallel to the image plane, K = I, virtual plane.

    OpenCV's analytic decomposition returned NaN ("nan") or an R off SO(3) by 1e-8 ("off_so3",
    the path then ended 6e-9 px from the desired image at a pixel scale of 0.5).
    """
    if case == "nan":
        Xs = np.array([[0.0, 0.55901699, 1.11803399], [0.49084419, 0.51811331, 0.87261189], [0.5014213, 0.21683083, 0.86732334],
                       [0.375, 0.3125, 1.0], [0.4375, 0.125, 1.0], [0.1875, 0.15625, 1.0], [0.0625, 0.09375, 1.0], [0.03125, 0.046875, 1.0]])
        b0 = np.array([0.0, 0.5, 0.0])
    else:
        Xs = np.array([[0.0, 0.62889412, 1.11803399], [0.51187098, 0.49840069, 0.8620985], [0.248452, 0.372678, 0.99380799],
                       [0.3125, 0.4375, 1.0], [0.125, 0.1875, 1.0], [0.15625, 0.0625, 1.0], [0.09375, 0.03125, 1.0],
                       [0.015625, -0.5, 1.0], [0.40625, 0.5, 1.0]])
        b0 = np.array([0.0, 0.46875, 0.0])
    on = np.arange(len(Xs)) < 3
    n = np.cross(Xs[1] - Xs[0], Xs[2] - Xs[0])
    n = n / np.linalg.norm(n) * np.sign(n @ Xs[0])
    sc = Scene(np.eye(3), Xs, on, np.eye(3), b0, n, n @ Xs[0])
    path = plan(sc)
    np.testing.assert_allclose(path.points(T_GRID), gt_pixels(sc, T_GRID, "min_acceleration"), rtol=0, atol=1e-12)


def test_undecomposable_collineation_is_refused():
    """Found by the API property test: noise of the order of the focal length (f = 0.5 px).

    H has singular values 1.4e7, 1, 0.034: both decompositions lose R's orthonormality (3%),
    and the plan ended 0.009 px (1% of the pixel scale) away from the desired image.
    """
    x0 = np.array([[1.12573034, -0.13210486], [2.01542265, 0.22990012], [0.46433063, 0.79909505], [2.30400005, 1.44708096],
                   [0.85876476, -1.01542147]])
    xs = np.array([[1.00000012, 0.0], [1.375, 0.125], [1.0, 0.4375], [1.0, 0.5], [1.5625, 0.25]])
    K = np.array([[0.5, 0, 0.5], [0, 1, 0], [0, 0, 1.0]])
    with pytest.raises(ValueError, match="no accurate decomposition"):
        plan_image_path(x0, xs, PinholeCamera(K), on_plane=np.arange(5) < 4)


def test_virtual_plane_degenerate_configurations_are_named():
    """Eight points that do not fix F (no translation; every point on one plane) say so."""
    sc = random_scene(np.random.default_rng(3), n_plane=3, n_off=5)
    rot = Scene(sc.K, sc.Xs, sc.on_plane, sc.R0, np.zeros(3), sc.n_star, sc.d_star)
    flat = random_scene(np.random.default_rng(3), n_plane=8, n_off=0)
    three = np.r_[np.ones(3, bool), np.zeros(5, bool)]
    for x0, xs, K in ((rot.initial, rot.desired, rot.K), (flat.initial, flat.desired, flat.K)):
        with pytest.raises(ValueError, match="do not determine a fundamental matrix"):
            plan_image_path(x0, xs, PinholeCamera(K), on_plane=three)


def test_ransac_outliers_do_not_spoil_the_off_plane_points():
    """Plane points rejected by RANSAC are planned off the plane but never vote for the epipole."""
    sc = random_scene(np.random.default_rng(80), n_plane=12, n_off=3)
    x0 = sc.initial.copy()
    x0[[1, 4]] += [[25.0, -18.0], [-30.0, 22.0]]
    path = plan_image_path(x0, sc.desired, PinholeCamera(sc.K), on_plane=sc.on_plane, ransac=True)
    good = np.setdiff1d(np.arange(15), [1, 4])
    np.testing.assert_allclose(path.points(T_GRID)[:, good], gt_pixels(sc, T_GRID, "min_acceleration")[:, good], rtol=0, atol=2**13 * np.finfo(float).eps * np.abs(gt_pixels(sc, T_GRID, "min_acceleration")[:, good]).max())
    # The outliers fit no rigid motion: they end at their desired images, and start at the
    # point of their epipolar line that the least-squares tau gives (not at the bad measurement).
    np.testing.assert_allclose(path.points(1.0)[[1, 4]], sc.desired[[1, 4]], rtol=0, atol=2**13 * np.finfo(float).eps * np.abs(sc.desired[[1, 4]]).max())
    assert np.all(np.linalg.norm(path.points(0.0)[[1, 4]] - x0[[1, 4]], axis=1) < 40.0)


def _nearly_planar_scene(rng):
    """Like the env's nonplanar9: 3 board marks (the virtual plane) and 6 on short posts."""
    K = np.array([[415.7, 0, 319.5], [0, 415.7, 239.5], [0, 0, 1.0]])
    xy = rng.uniform(-0.08, 0.08, (9, 2))
    Xo = np.c_[xy, np.r_[np.zeros(3), rng.uniform(0.01, 0.06, 6)]]  # object frame, board z = 0
    # Desired camera 0.5 m above the board, looking down (-z): X* = R_d X_o + t_d.
    R_d = np.diag([1.0, -1.0, -1.0])
    Xs = Xo @ R_d.T + [0, 0, 0.5]
    R0 = random_rotation(rng, rng.uniform(40, 80))
    b0 = -R0 @ Xs.mean(0) + Xs.mean(0) + 0.05 * rng.normal(size=3)
    n = R_d @ [0, 0, 1.0]
    n = -n if n @ Xs[0] < 0 else n
    return Scene(K, Xs, np.r_[np.ones(3, bool), np.zeros(6, bool)], R0, b0, n, n @ Xs[0])


def test_virtual_plane_planning_is_robust_to_noise():
    """0.3 px noise on a nearly planar target: the decomposition keeps a sensible plane.

    Before the ML refinement and the decisive-parallax rule, such scenes gave depth
    errors of up to 20x (the parallax test picked the mirror solution).
    """
    worst = 0.0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        sc = _nearly_planar_scene(rng)
        if min(sc.points_3d(q)[:, 2].min() for q in np.linspace(0, 1, 21)) < 0.2:
            continue
        x0 = sc.initial + rng.normal(0, 0.3, sc.initial.shape)
        xs = sc.desired + rng.normal(0, 0.3, sc.desired.shape)
        path = plan_image_path(x0, xs, PinholeCamera(sc.K), on_plane=sc.on_plane)
        rho_gt = sc.points_3d(1.0)[:, 2] / sc.d_star
        worst = max(worst, float(np.abs(path.depth_ratios(1.0) / rho_gt - 1).max()))
        assert np.degrees(np.arccos(np.clip(path.n_star @ sc.n_star, -1, 1))) < 30.0
    assert worst < 0.5


# -- bad input -----------------------------------------------------------------------------


@pytest.fixture
def scene():
    return random_scene(np.random.default_rng(99))


def test_bad_input_messages(scene):
    cam = PinholeCamera(scene.K)
    x0, xs, on = scene.initial, scene.desired, scene.on_plane
    cases = [
        (dict(initial=x0[:3], desired=xs[:3], on_plane=None), "at least 4"),
        (dict(initial=x0, desired=xs[:-1], on_plane=on), "differ in shape"),
        (dict(initial=np.where(np.arange(len(x0))[:, None] == 2, np.nan, x0), desired=xs, on_plane=on), "NaN"),
        (dict(initial=x0, desired=np.where(np.arange(len(x0))[:, None] == 1, np.inf, xs), on_plane=on), "NaN or inf"),
        (dict(initial=x0, desired=xs, on_plane=on[:-1]), "on_plane"),
        (dict(initial=x0[:, :1], desired=xs, on_plane=on), "shape"),
        (dict(initial=x0, desired=xs, on_plane=on, motion="spiral"), "valid choices"),
        (dict(initial=x0, desired=xs, on_plane=on, timing="fast"), "valid choices"),
    ]
    for kw, msg in cases:
        with pytest.raises(ValueError, match=msg):
            plan_image_path(camera=cam, **kw)
    with pytest.raises(ValueError, match="PinholeCamera"):
        plan_image_path(x0, xs, scene.K, on_plane=on)
    path = plan_image_path(x0, xs, cam, on_plane=on)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        path.points(1.5)
    with pytest.raises(ValueError, match="NaN"):
        path.points(np.nan)
    with pytest.raises(ValueError, match="without lines"):
        path.lines(0.5)


def test_on_plane_must_be_a_boolean_mask(scene):
    """np.arange(N) is not a mask: read as truthy it planned every point on the plane (33 px off)."""
    cam = PinholeCamera(scene.K)
    for bad in (np.arange(len(scene.initial)), scene.on_plane.astype(int), scene.on_plane.astype(float)):
        with pytest.raises(ValueError, match="boolean mask"):
            plan_image_path(scene.initial, scene.desired, cam, on_plane=bad)
    plan_image_path(scene.initial, scene.desired, cam, on_plane=list(scene.on_plane))  # a list of bools is a mask


@pytest.mark.parametrize("scale", [1e9, 1e12])
def test_pixels_at_an_absurd_scale_give_a_value_error(scene, scale):
    """Before: LinAlgError (1e12) or a RuntimeWarning (1e9) from deep inside the decomposition."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="focal lengths from the principal point"):
            plan_image_path(scene.initial * scale, scene.desired * scale, PinholeCamera(scene.K), on_plane=scene.on_plane)


def _bumpy_plane_scene(rng, n_plane=6, n_bumped=2, bump=(0.04, 0.05)):
    """A planar scene where ``n_bumped`` of the "plane" points sit 4-5 cm off it (both sides)."""
    sc = random_scene(rng, n_plane=n_plane + n_bumped, n_off=0)
    Xs = sc.Xs.copy()
    Xs[n_plane:] += sc.n_star * (rng.uniform(*bump, (n_bumped, 1)) * rng.choice([-1.0, 1.0], (n_bumped, 1)))
    return Scene(sc.K, Xs, np.ones(n_plane + n_bumped, bool), sc.R0, sc.b0, sc.n_star, sc.d_star)


def test_points_off_the_plane_declared_on_it_are_refused():
    """on_plane=None with 2 of 8 points 4-5 cm off the plane: no silent plan.

    Before the check these plans started up to tens of px from the initial image. Oracle:
    the bumped points' distance to the TRUE plane homography, over both images; where it
    exceeds 3 PLANE_MODEL_PX no least-squares fit can absorb the bumps, so the planner
    must refuse. Declared off the plane, the same points plan exactly.
    """
    from vs_env.planning.common import PLANE_MODEL_PX

    refused = 0
    for seed in range(20):
        sc = _bumpy_plane_scene(np.random.default_rng(seed))
        G = sc.K @ sc.H(0.0) @ np.linalg.inv(sc.K)
        h0, hs = homogeneous(sc.desired) @ G.T, homogeneous(sc.initial) @ np.linalg.inv(G).T
        e0 = np.linalg.norm(h0[:, :2] / h0[:, 2:3] - sc.initial, axis=1)[6:]
        es = np.linalg.norm(hs[:, :2] / hs[:, 2:3] - sc.desired, axis=1)[6:]
        if min(np.max(e0), np.max(es)) > 3 * PLANE_MODEL_PX:
            refused += 1
            with pytest.raises(ValueError, match="does not explain the plane points"):
                plan_image_path(sc.initial, sc.desired, PinholeCamera(sc.K), on_plane=None)
        mask = np.r_[np.ones(6, bool), np.zeros(2, bool)]
        path = plan_image_path(sc.initial, sc.desired, PinholeCamera(sc.K), on_plane=mask)
        np.testing.assert_allclose(path.points(T_GRID), gt_pixels(sc, T_GRID, "min_acceleration"), atol=1e-6)
    assert refused >= 15


def test_plane_model_check_accepts_one_pixel_noise():
    """The threshold (5 px over both images) is far above 1 px of Gaussian noise: no refusal in 40 scenes.

    Seed 83 sees the plane almost edge-on (a 41 px wide initial image): the DLT's algebraic
    fit misses a point by 5.6 px there, and the geometric refinement brings it back.
    """
    from vs_env.planning.common import PLANE_MODEL_PX, plane_model_distances

    worst = 0.0
    for seed in range(60, 100):
        rng = np.random.default_rng(seed)
        sc = random_scene(rng, n_plane=8, n_off=0)
        x0 = sc.initial + rng.normal(0.0, 1.0, sc.initial.shape)
        xs = sc.desired + rng.normal(0.0, 1.0, sc.desired.shape)
        G0 = sc.K @ sc.H(0.0) @ np.linalg.inv(sc.K)  # the true model: d is the noise's own distance
        h = lambda u: (homogeneous(u) @ G0.T)[:, :2] / (homogeneous(u) @ G0.T)[:, 2:3]  # noqa: E731
        worst = max(worst, float(plane_model_distances(h, xs, x0).max()))
        try:
            plan_image_path(x0, xs, PinholeCamera(sc.K))
        except PlanningError:
            pass  # noise can still put a planned point behind the camera; that is another check
    assert worst < PLANE_MODEL_PX


def test_degenerate_plane_points(scene):
    cam = PinholeCamera(scene.K)
    line = np.c_[np.linspace(100, 500, 5), np.linspace(100, 300, 5)]
    with pytest.raises(ValueError, match="collinear"):
        plan_image_path(line + [3, 1], line, cam)
    dup = scene.desired[:5].copy()
    dup[4] = dup[0]
    with pytest.raises(ValueError, match="coincide"):
        plan_image_path(scene.initial[:5], dup, cam)
    # Three of four collinear: the DLT has no unique solution.
    three = np.array([[100.0, 100], [200, 150], [300, 200], [150, 400]])
    with pytest.raises(ValueError, match="degenerate"):
        plan_image_path(three + [[5, 0], [0, 3], [2, 2], [1, 1]], three, cam)


def test_plan_leaving_points_behind_the_camera_is_refused():
    """Swapped off-plane correspondences: their parallax puts a planned point at Z <= 0."""
    sc = random_scene(np.random.default_rng(0), n_off=3)
    x0 = sc.initial.copy()
    x0[[6, 7]] = x0[[7, 6]]
    with pytest.raises(PlanningError, match="behind the camera"):
        plan_image_path(x0, sc.desired, PinholeCamera(sc.K), on_plane=sc.on_plane)


def test_initial_camera_behind_the_plane_is_refused():
    """A see-through target seen from behind its plane (d < 0): Prop. 3 says so clearly."""
    rng = np.random.default_rng(1)
    K = random_K(rng)
    m = np.c_[rng.uniform(-0.3, 0.3, (5, 2)), np.ones(5)]
    R0 = random_rotation(rng, 160.0, [1.0, 0.0, 0.0])
    b0 = -R0 @ m.mean(0) + [0, 0, 1.0]
    sc = Scene(K, m, np.ones(5, bool), R0, b0, [0, 0, 1.0], 1.0)
    assert sc.points_3d(0.0)[:, 2].min() > 0 and 1 + sc.n_star @ R0.T @ b0 < 0
    with pytest.raises(ValueError, match="behind the reference plane"):
        plan(sc)
