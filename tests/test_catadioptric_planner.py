"""The catadioptric planner against ground truth: projections along the pose path, line images, FD.

Scenes come from ``vs_env.planning.catadioptric_scenes`` (scipy poses, the sphere projection
written out in numpy: independent of vs_env's camera and planner code).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vs_env.cameras import PinholeCamera, UnifiedCamera, intrinsics
from vs_env.planning import PlanningError, plan_image_path
from vs_env.planning.catadioptric import CatadioptricImagePath, catadioptric_homography, plan_catadioptric_path
from vs_env.planning.catadioptric_scenes import project, q_of, random_scene

XIS = (0.4, 0.8, 1.0)
TIMINGS = ("min_acceleration", "min_energy")


def _plan(sc, cam, timing="min_acceleration", conics=False, **kw):
    extra = dict(initial_conics=sc.conics(0.0, cam), desired_conics=sc.conics(1.0, cam)) if conics else {}
    return plan_image_path(sc.pixels(0.0), sc.pixels(1.0), cam, on_plane=sc.on_plane, timing=timing, **extra, **kw)


# -- ground truth ---------------------------------------------------------------------------


@settings(max_examples=16, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), xi=st.sampled_from(XIS), timing=st.sampled_from(TIMINGS))
def test_points_match_ground_truth_along_the_pose_path(seed, xi, timing):
    rng = np.random.default_rng(seed)
    sc = random_scene(rng, xi)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = _plan(sc, cam, timing)
    assert isinstance(path, CatadioptricImagePath)
    t = np.linspace(0, 1, 41)
    q = q_of(t, timing)
    X = np.array([sc.X(qi) for qi in q])
    assert (X[..., 2] < 0).any()  # the oracle covers points behind the camera plane
    np.testing.assert_allclose(path.points(t), project(sc.K, xi, X), rtol=0, atol=2**14 * np.finfo(float).eps * np.abs(project(sc.K, xi, X)).max())  # ~7e-9 px at 2000 px; hypothesis' worst scene: 560 eps
    np.testing.assert_allclose(path.depth_ratios(t), X[..., 2] / sc.d_star, rtol=0, atol=2**18 * np.finfo(float).eps * np.abs(X[..., 2] / sc.d_star).max())  # worst scene: 6300 eps
    np.testing.assert_allclose(path.distance_ratios(t), np.linalg.norm(X, axis=-1) / sc.d_star, rtol=1e-9)
    np.testing.assert_allclose(path.alphas(t), np.linalg.norm(X, axis=-1) / np.linalg.norm(sc.Xs, axis=1), rtol=2**16 * np.finfo(float).eps)  # worst scene: 1400 eps
    np.testing.assert_allclose(path.points(0.0), sc.pixels(0.0), rtol=0, atol=2**13 * np.finfo(float).eps * np.abs(sc.pixels(0.0)).max())


@pytest.mark.parametrize("xi", XIS)
def test_170_degree_rotation_with_points_behind_the_camera_plane(xi):
    rng = np.random.default_rng(int(1000 * xi))
    sc = random_scene(rng, xi, angle=(170.0, 170.0), n_lines=4)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = _plan(sc, cam, conics=True)
    t = np.linspace(0, 1, 101)
    X = np.array([sc.X(qi) for qi in q_of(t, "min_acceleration")])
    assert (X[..., 2] < 0).any()
    np.testing.assert_allclose(path.points(t), project(sc.K, xi, X), rtol=0, atol=2**11 * np.finfo(float).eps * np.abs(project(sc.K, xi, X)).max())
    R, b = path.camera_path(t)
    R_true, b_true = zip(*[sc.pose(qi) for qi in q_of(t, "min_acceleration")])
    np.testing.assert_allclose(R, np.array(R_true), rtol=0, atol=2**11 * np.finfo(float).eps)  # rotation entries are O(1)
    np.testing.assert_allclose(b, np.array(b_true) / sc.d_star, rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(np.array(b_true) / sc.d_star).max())


@pytest.mark.parametrize("xi", XIS)
def test_collineation_is_K_H_K_inv_at_exact_scale(xi):
    sc = random_scene(np.random.default_rng(7), xi)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = _plan(sc, cam)
    t = np.linspace(0, 1, 11)
    H = np.array([sc.H(qi) for qi in q_of(t, "min_acceleration")])
    np.testing.assert_allclose(path.homography(t), H, rtol=0, atol=2**9 * np.finfo(float).eps * np.abs(H).max())
    Kinv = np.linalg.inv(sc.K)
    np.testing.assert_allclose(path.collineation(t), sc.K @ H @ Kinv, rtol=0, atol=2**9 * np.finfo(float).eps * (np.abs(sc.K) @ np.abs(H) @ np.abs(Kinv)).max())
    np.testing.assert_allclose(path.collineation(1.0), np.eye(3), rtol=0, atol=2**7 * np.finfo(float).eps * (np.abs(sc.K) @ np.abs(Kinv)).max())  # K I K^-1 sums terms of size |K||K^-1| ~ 1000 px: 4.4 eps of it seen


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), xi=st.sampled_from(XIS))
def test_true_line_images_lie_on_the_planned_conics(seed, xi):
    """Sampson distance of the projections of the true 3D lines' points to the planned conics."""
    rng = np.random.default_rng(seed)
    sc = random_scene(rng, xi, n_lines=5)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = _plan(sc, cam, conics=True)
    t = np.linspace(0, 1, 21)
    C = path.conics(t)
    assert C.shape == (21, 5, 3, 3)
    s = np.linspace(-0.5, 1.5, 40)
    worst, checked = 0.0, 0
    for k, qk in enumerate(q_of(t, "min_acceleration")):
        L = sc.X(qk, sc.lines.reshape(-1, 3)).reshape(-1, 2, 3)
        for j in range(len(L)):
            Q = L[j, 0] + s[:, None] * (L[j, 1] - L[j, 0])
            Q = Q[Q[:, 2] / np.linalg.norm(Q, axis=1) > -xi + 0.05]
            if len(Q) == 0:  # this stretch of the line is outside the mirror's field of view now
                continue
            checked += len(Q)
            x = np.c_[project(sc.K, xi, Q), np.ones(len(Q))]
            Cx = x @ C[k, j]
            worst = max(worst, np.max(np.abs(np.einsum("ni,ni->n", x, Cx)) / (2 * np.linalg.norm(Cx[:, :2], axis=1))))
    assert checked > 0 and worst <= 1e-6
    np.testing.assert_allclose(path.conics(0.3), C[6])  # scalar t: (M, 3, 3)


@pytest.mark.parametrize("xi", XIS)
def test_homography_from_lines_alone_equals_the_one_from_points(xi):
    sc = random_scene(np.random.default_rng(int(20 * xi)), xi, n_lines=5)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    P = sc.on_plane
    C0, Cs = sc.conics(0.0, cam), sc.conics(1.0, cam)
    scale = np.random.default_rng(0).uniform(-5, 5, (5, 1, 1))  # any scale and sign
    G_pts, _ = catadioptric_homography(cam, sc.pixels(1.0)[P], sc.pixels(0.0)[P])
    G_lines, _ = catadioptric_homography(cam, conics_star=Cs * scale, conics=C0)
    G_both, _ = catadioptric_homography(cam, sc.pixels(1.0)[P], sc.pixels(0.0)[P], Cs, C0 * scale)
    G_true = sc.K @ sc.H(0.0) @ np.linalg.inv(sc.K)

    def unit(G):
        G = G / np.linalg.norm(G)
        return G * np.sign(np.sum(G * G_true))

    for G in (G_lines, G_both, G_true):
        np.testing.assert_allclose(unit(G_pts), unit(G), rtol=0, atol=2**11 * np.finfo(float).eps)  # unit-norm matrices


@pytest.mark.parametrize("xi", XIS)
def test_lines_only_plan_matches_ground_truth(xi):
    sc = random_scene(np.random.default_rng(int(30 * xi)), xi, n_plane=4, n_off=0, n_lines=5)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = plan_image_path(np.zeros((0, 2)), np.zeros((0, 2)), cam, initial_conics=sc.conics(0.0, cam),
                           desired_conics=sc.conics(1.0, cam), normal_hint=sc.n_star)
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(path.homography(t), np.array([sc.H(q) for q in q_of(t, "min_acceleration")]), rtol=0, atol=2**13 * np.finfo(float).eps)  # |H| <= 2 in these scenes
    with pytest.raises(ValueError, match="conics"):
        _plan(sc, cam).conics(0.5)  # planned without conics


@pytest.mark.parametrize("motion", ["rotation", "translation"])
@pytest.mark.parametrize("xi", XIS)
def test_pure_rotation_and_pure_translation_match_ground_truth(motion, xi):
    rng = np.random.default_rng(int(35 * xi) + len(motion))
    if motion == "rotation":
        sc = random_scene(rng, xi, translation=0.0, angle=(100.0, 160.0))
    else:
        sc = random_scene(rng, xi, angle=(0.0, 0.0), translation=0.4)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = plan_image_path(sc.pixels(0.0), sc.pixels(1.0), cam, on_plane=sc.on_plane, motion=motion)
    assert path.motion == motion
    t = np.linspace(0, 1, 21)
    X = np.array([sc.X(q) for q in q_of(t, "min_acceleration")])
    np.testing.assert_allclose(path.points(t), project(sc.K, xi, X), rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(project(sc.K, xi, X)).max())


# -- derivatives ----------------------------------------------------------------------------


@pytest.mark.parametrize("xi", XIS)
@pytest.mark.parametrize("timing", TIMINGS)
def test_velocities_match_central_differences_and_the_planned_twist(xi, timing):
    sc = random_scene(np.random.default_rng(int(40 * xi)), xi)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = _plan(sc, cam, timing)
    t = np.array([0.13, 0.5, 0.81])
    h = 1e-6
    fd = (path.points(t + h) - path.points(t - h)) / (2 * h)
    v = path.point_velocities(t)
    np.testing.assert_allclose(v, fd, rtol=0, atol=2**8 * np.finfo(float).eps / h * np.abs(path.points(t)).max())  # central differences: rounding eps |x| / h dominates h^2 |x'''|
    dG = (path.collineation(t + h) - path.collineation(t - h)) / (2 * h)
    np.testing.assert_allclose(path.collineation_velocity(t), dG, rtol=0, atol=2**8 * np.finfo(float).eps / h * np.abs(path.collineation(t)).max())
    # x' = L(x, Z) T_plan: the planned camera twist from R(t), b(t) (d* = 1 units, as depth_ratios).
    for k, tk in enumerate(t):
        R, b = path.camera_path(tk)
        (Rp, bp), (Rm, bm) = path.camera_path(tk + h), path.camera_path(tk - h)
        W = -((Rp - Rm) / (2 * h)) @ R.T  # X' = -v - w x X  =>  [w]x = -R' R^T
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        vel = -(bp - bm) / (2 * h) - np.cross(w, b)
        L = cam.interaction_matrix(path.points(tk), path.depth_ratios(tk))
        np.testing.assert_allclose((L @ np.r_[vel, w]).reshape(-1, 2), v[k], rtol=0, atol=2**8 * np.finfo(float).eps / h * np.abs(L).max())  # L times the twist's eps/h error


# -- the pinhole limit ----------------------------------------------------------------------


@pytest.mark.parametrize("motion", ["general", "rotation", "translation"])
def test_xi_zero_equals_the_pinhole_planner(motion):
    rng = np.random.default_rng(50)
    K = intrinsics(520.0, 490.0, 512.0, 384.0, 1.0)
    kw = dict(angle=(60.0, 120.0), tilt=0.3)
    if motion == "rotation":
        kw.update(translation=0.0)
    sc = random_scene(rng, 0.0, K=K, n_lines=4, **kw)
    if motion == "translation":
        sc.R0 = np.eye(3)
    x0, xs = sc.pixels(0.0), sc.pixels(1.0)
    pin = plan_image_path(x0, xs, PinholeCamera(K, 1024, 768), on_plane=sc.on_plane, motion=motion)
    cat = plan_catadioptric_path(x0, xs, UnifiedCamera(K, 0.0, 1024, 768), sc.on_plane, motion, "min_acceleration")
    t = np.linspace(0, 1, 21)
    np.testing.assert_allclose(cat.points(t), pin.points(t), rtol=0, atol=2**11 * np.finfo(float).eps * np.abs(pin.points(t)).max())
    np.testing.assert_allclose(cat.point_velocities(t), pin.point_velocities(t), rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(pin.point_velocities(t)).max())
    np.testing.assert_allclose(cat.collineation(t), pin.collineation(t), rtol=0, atol=2**12 * np.finfo(float).eps * np.abs(pin.collineation(t)).max())
    if motion == "general":
        np.testing.assert_allclose(cat.depth_ratios(t), pin.depth_ratios(t), rtol=0, atol=2**11 * np.finfo(float).eps * np.abs(pin.depth_ratios(t)).max())
        # Conics at xi = 0 are double lines: their polar lines are the pinhole planner's lines.
        cam0 = UnifiedCamera(K, 0.0, 1024, 768)
        pl = PinholeCamera(K, 1024, 768)
        L0 = sc.X(0.0, sc.lines.reshape(-1, 3)).reshape(-1, 2, 3)
        Ls = sc.lines
        pin_l = plan_image_path(x0, xs, pl, on_plane=sc.on_plane, initial_lines=pl.project_line(L0[:, 0], L0[:, 1]),
                                desired_lines=pl.project_line(Ls[:, 0], Ls[:, 1]))
        cat_c = plan_image_path(x0, xs, cam0, on_plane=sc.on_plane, initial_conics=sc.conics(0.0, cam0),
                                desired_conics=sc.conics(1.0, cam0))
        np.testing.assert_allclose(cat_c.points(t), pin_l.points(t), rtol=0, atol=2**9 * np.finfo(float).eps * np.abs(pin_l.points(t)).max())
        lines = cat_c.polar_lines(t)
        ref = pin_l.lines(t)
        np.testing.assert_allclose(np.abs(np.einsum("tmi,tmi->tm", lines, ref / np.linalg.norm(ref, axis=-1, keepdims=True))), 1.0, rtol=0, atol=2**6 * np.finfo(float).eps)


def test_xi_zero_points_equal_the_pinhole_planner_under_a_wrong_K_hat():
    rng = np.random.default_rng(51)
    K = intrinsics(520.0, 490.0, 512.0, 384.0)
    K_hat = intrinsics(600.0, 450.0, 530.0, 370.0)
    for _ in range(20):
        sc = random_scene(rng, 0.0, K=K, angle=(30.0, 60.0), tilt=0.3)
        try:
            pin = plan_image_path(sc.pixels(0.0), sc.pixels(1.0), PinholeCamera(K_hat, 1024, 768), on_plane=sc.on_plane)
        except ValueError:
            continue  # K-hat too far for this scene's decomposition
        cat = plan_catadioptric_path(sc.pixels(0.0), sc.pixels(1.0), UnifiedCamera(K_hat, 0.0, 1024, 768), sc.on_plane,
                                     "general", "min_acceleration")
        t = np.linspace(0, 1, 11)
        np.testing.assert_allclose(cat.points(t), pin.points(t), rtol=0, atol=2**9 * np.finfo(float).eps * np.abs(pin.points(t)).max())
        return
    pytest.fail("no scene that the pinhole planner accepts under this K-hat")


# -- negative tests: what the oracles must catch --------------------------------------------


@pytest.mark.parametrize("xi", XIS)
def test_sign_flipped_homography_fails_the_oracle(xi):
    """-H sends sphere points to their antipodes; x ∝ G x* does not hold on raw catadioptric pixels."""
    sc = random_scene(np.random.default_rng(int(60 * xi)), xi)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    path = _plan(sc, cam)
    P = sc.on_plane
    Xs_star = cam.lift(sc.pixels(1.0)[P])
    H0 = path.homography(0.0)
    np.testing.assert_allclose(cam.project(Xs_star @ H0.T), sc.pixels(0.0)[P], rtol=0, atol=2**7 * np.finfo(float).eps * np.abs(sc.pixels(0.0)[P]).max())
    uv, vis = cam.project_masked(-Xs_star @ H0.T)
    err = np.where(vis, np.linalg.norm(uv - sc.pixels(0.0)[P], axis=1), np.inf)
    assert err.min() > 10.0
    G0 = path.collineation(0.0)
    h = np.c_[sc.pixels(1.0)[P], np.ones(P.sum())] @ G0.T
    assert np.abs(h[:, :2] / h[:, 2:3] - sc.pixels(0.0)[P]).max() > 10.0


# -- planning errors and bad input ----------------------------------------------------------


def test_points_leaving_the_field_of_view_raise_planning_error():
    """A 160° roll about x sweeps points seen at 100° off-axis through the blind cone behind the mirror."""
    xi = 0.4  # field of view: up to 113.6° off the optical axis
    K = intrinsics(250.0, 250.0, 512.0, 384.0)
    phi = np.radians([96.0, 100.0, 104.0, 100.0, 98.0])
    off = np.array([-0.3, 0.2, 0.1, -0.1, 0.25])
    u = np.c_[off, np.sin(phi), np.cos(phi)]
    n = np.array([0.0, np.sin(np.radians(100.0)), np.cos(np.radians(100.0))])
    X_star = u / (u @ n)[:, None]
    R0 = Rotation.from_rotvec(np.radians(-160.0) * np.array([1.0, 0.0, 0.0])).as_matrix()
    X0 = X_star @ R0.T
    assert np.all(X0[:, 2] / np.linalg.norm(X0, axis=1) > -xi)  # visible at both ends
    cam = UnifiedCamera(K, xi, 1024, 768)
    with pytest.raises(PlanningError, match="field of view"):
        plan_image_path(project(K, xi, X0), project(K, xi, X_star), cam)


def test_bad_input_is_refused():
    xi = 0.8
    sc = random_scene(np.random.default_rng(70), xi, n_lines=4)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    x0, xs = sc.pixels(0.0), sc.pixels(1.0)
    C0, Cs = sc.conics(0.0, cam), sc.conics(1.0, cam)
    P = sc.on_plane
    with pytest.raises(ValueError, match="at least 4"):
        plan_image_path(x0[:3], xs[:3], cam)
    with pytest.raises(ValueError, match="at least 4"):
        plan_image_path(x0[:0], xs[:0], cam, initial_conics=C0[:3], desired_conics=Cs[:3])
    with pytest.raises(ValueError, match="at least 4"):
        catadioptric_homography(cam, xs[:2], x0[:2], Cs[:1], C0[:1])
    with pytest.raises(ValueError, match="NaN"):
        plan_image_path(np.where(np.arange(len(x0))[:, None] == 2, np.nan, x0), xs, cam, on_plane=P)
    bad = C0.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        plan_image_path(x0, xs, cam, on_plane=P, initial_conics=bad, desired_conics=Cs)
    l = cam.polar_line(C0[0])
    with pytest.raises(ValueError, match="degenerate"):
        plan_image_path(x0, xs, cam, on_plane=P, initial_conics=np.r_[C0[:3], np.outer(l, l)[None]], desired_conics=Cs)
    radial = cam.line_conic([0.3, 0.95, 0.0])  # interpretation plane through the optical axis
    with pytest.raises(ValueError, match="h_z = 0"):
        plan_image_path(x0, xs, cam, on_plane=P, initial_conics=C0, desired_conics=np.r_[Cs[:3], radial[None]])
    with pytest.raises(ValueError, match="differ in number"):
        plan_image_path(x0, xs, cam, on_plane=P, initial_conics=C0, desired_conics=Cs[:3])
    with pytest.raises(ValueError, match="both"):
        plan_image_path(x0, xs, cam, on_plane=P, initial_conics=C0)
    with pytest.raises(ValueError, match="shape"):
        plan_image_path(x0, xs, cam, on_plane=P, initial_conics=C0[:, :2], desired_conics=Cs[:, :2])
    # Three plane points on one great circle (a plane through the mirror centre) do not fix H.
    Xc = np.array([[1.0, 0.2, 0.3], [0.1, 0.5, 0.4], [0.5, 0.8, 0.8], [-0.3, 0.2, 1.0]])
    Xc[2] = 0.4 * Xc[0] + 0.7 * Xc[1]
    with pytest.raises(ValueError, match="degenerate"):
        catadioptric_homography(cam, project(sc.K, xi, Xc), project(sc.K, xi, Xc + [0.1, 0.0, 0.0]))


def test_catadioptric_on_plane_mask_and_pixel_scale_are_checked():
    """The shared input checks hold for the unified camera too: boolean mask, sane pixel scale."""
    import warnings

    sc = random_scene(np.random.default_rng(72), 0.8)
    cam = UnifiedCamera(sc.K, 0.8, 1024, 768)
    x0, xs = sc.pixels(0.0), sc.pixels(1.0)
    with pytest.raises(ValueError, match="boolean mask"):
        plan_image_path(x0, xs, cam, on_plane=np.arange(len(x0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="focal lengths from the principal point"):
            plan_image_path(x0 * 1e12, xs * 1e12, cam, on_plane=sc.on_plane)


@pytest.mark.parametrize("xi", XIS)
def test_catadioptric_points_off_the_plane_declared_on_it_are_refused(xi):
    """Off-plane points passed as plane points (on_plane=None): the sphere homography misses them.

    Oracle: their distance to the true H's transfer; above 3 PLANE_MODEL_PX the planner must refuse.
    """
    from vs_env.planning.common import PLANE_MODEL_PX

    refused = 0
    for seed in range(8):
        sc = random_scene(np.random.default_rng([seed, 5]), xi, n_plane=6, n_off=3)
        cam = UnifiedCamera(sc.K, xi, 1024, 768)
        x0, xs = sc.pixels(0.0), sc.pixels(1.0)
        Xs0 = cam.lift(xs) @ sc.H(0.0).T  # true plane transfer of the desired sphere points
        miss = np.linalg.norm(project(sc.K, xi, Xs0) - x0, axis=1)[6:]
        if miss.max() > 3 * PLANE_MODEL_PX:
            refused += 1
            with pytest.raises(ValueError, match="plane points"):  # the model's miss, or its sign
                plan_image_path(x0, xs, cam, on_plane=None)
    assert refused >= 6


@pytest.mark.parametrize("xi", XIS)
def test_catadioptric_rotation_model_on_translated_images_is_refused(xi):
    """motion="rotation" keeps the polar part of H0: with a translation it misses the initial image.

    Plane points only, so one homography explains every point and the plane-model check passes;
    before the start check the plan began tens of px from the initial image.
    """
    sc = random_scene(np.random.default_rng(31), xi, n_plane=8, n_off=0, translation=0.3)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    x0, xs = sc.pixels(0.0), sc.pixels(1.0)
    with pytest.raises(ValueError, match="not related by a pure rotation"):
        plan_image_path(x0, xs, cam, motion="rotation")


def test_sphere_decomposition_near_a_rotation_returns_a_rotation():
    """OpenCV's near-rotation branch returns R = H0, which noise makes non-orthonormal.

    Found by the API property test: a path built on it ended 0.5 px from the desired image.
    """
    from scipy.spatial.transform import Rotation as Rot

    from vs_env.planning.catadioptric import decompose_sphere_homography

    H0 = Rot.from_rotvec([0.3, -0.5, 0.8]).as_matrix() @ (np.eye(3) + 1e-4 * np.random.default_rng(0).normal(size=(3, 3)))
    H0 /= np.linalg.svd(H0, compute_uv=False)[1]
    dec = decompose_sphere_homography(H0)
    np.testing.assert_allclose(dec.R.T @ dec.R, np.eye(3), rtol=0, atol=1e-12)
    np.testing.assert_allclose(dec.R + np.outer(dec.t, dec.n), H0, rtol=0, atol=1e-12)  # the SVD method keeps the small t


def test_direct_calls_validate_their_arguments():
    sc = random_scene(np.random.default_rng(71), 0.8)
    cam = UnifiedCamera(sc.K, 0.8, 1024, 768)
    x0, xs = sc.pixels(0.0), sc.pixels(1.0)
    with pytest.raises(ValueError, match="on_plane"):
        plan_catadioptric_path(x0, xs, cam, sc.on_plane[:-1], "general", "min_energy")
    with pytest.raises(ValueError, match="motion"):
        plan_catadioptric_path(x0, xs, cam, sc.on_plane, "screw", "min_energy")
    with pytest.raises(ValueError, match="timing"):
        plan_catadioptric_path(x0, xs, cam, sc.on_plane, "general", "fast")
    with pytest.raises(ValueError, match="differ in shape"):
        plan_catadioptric_path(x0[:-1], xs, cam, sc.on_plane, "general", "min_energy")
    with pytest.raises(ValueError, match="normal_hint"):
        plan_catadioptric_path(x0, xs, cam, sc.on_plane, "general", "min_energy", normal_hint=(0.0, 0.0, np.nan))
    path = plan_catadioptric_path(x0, xs, cam, sc.on_plane, "general", "min_energy")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        path.points(1.5)


def test_planning_is_deterministic_and_ransac_rejects_outliers():
    xi = 0.8
    sc = random_scene(np.random.default_rng(80), xi, n_plane=12, n_off=3)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    x0 = sc.pixels(0.0)
    x0[[1, 4]] += [[25.0, -18.0], [-30.0, 22.0]]  # two mismatched plane points
    a = plan_image_path(x0, sc.pixels(1.0), cam, on_plane=sc.on_plane, ransac=True)
    b = plan_image_path(x0, sc.pixels(1.0), cam, on_plane=sc.on_plane, ransac=True)
    t = np.linspace(0, 1, 11)
    assert np.array_equal(a.points(t), b.points(t))
    assert np.array_equal(a.on_plane[:12], np.r_[True, False, True, True, False, np.ones(7, bool)])
    np.testing.assert_allclose(a.homography(t), np.array([sc.H(q) for q in q_of(t, "min_acceleration")]), rtol=0, atol=2**9 * np.finfo(float).eps)  # |H| <= 2 in these scenes
    good = np.setdiff1d(np.arange(len(x0)), [1, 4])
    truth = np.array([sc.pixels(q) for q in q_of(t, "min_acceleration")])
    np.testing.assert_allclose(a.points(t)[:, good], truth[:, good], rtol=0, atol=2**9 * np.finfo(float).eps * np.abs(truth[:, good]).max())
