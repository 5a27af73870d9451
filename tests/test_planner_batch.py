"""The batched planner against its oracle, the scalar ``plan_image_path``, row by row.

Every row of ``plan_image_paths_batch`` must equal ``plan_image_path`` on that episode:
points and velocities to 1e-9 px, depth ratios to 1e-9 relative, lines to 1e-9; a row the
scalar planner refuses must be refused (same error class, same message) and come out NaN,
without spoiling the other rows.
"""

import numpy as np
import pytest

from vs_env.planning.scenes import Scene, batch_images, random_K, random_rotation, random_scene

from vs_env.cameras import PinholeCamera
from vs_env.planning import PlanningError, plan_image_path
from vs_env.planning.batch import BatchImagePath, plan_image_paths_batch

TIMINGS = ["min_acceleration", "min_energy"]
T_GRID = np.linspace(0.0, 1.0, 41)
PX_TOL = 1e-9
REL_TOL = 1e-9


def miscalibrated(K, rng, rel):
    Kh = K.copy()
    for (i, j) in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        Kh[i, j] *= 1.0 + rel * rng.uniform(-1.0, 1.0)
    return Kh


def rotation_scene(rng, angle_deg):
    """A pure rotation about an axis near the optical axis; points at any depth."""
    K = random_K(rng)
    axis = np.r_[0.15 * rng.normal(size=2), 1.0]
    m = np.c_[rng.uniform(-0.3, 0.3, (6, 2)), np.ones(6)]
    Xs = m * rng.uniform(0.5, 2.0, 6)[:, None]
    return Scene(K, Xs, np.ones(6, bool), random_rotation(rng, angle_deg, axis), np.zeros(3), [0, 0, 1.0], 1.0)


def translation_scene(rng, n_plane=6, n_off=3):
    K = random_K(rng)
    n_star = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    m = np.c_[rng.uniform(-0.3, 0.3, (n_plane, 2)), np.ones(n_plane)]
    Xp = m * (1.0 / (m @ n_star))[:, None]
    Xo = np.c_[rng.uniform(-0.3, 0.3, (n_off, 2)), rng.uniform(0.6, 1.5, n_off)]
    on = np.r_[np.ones(n_plane, bool), np.zeros(n_off, bool)]
    return Scene(K, np.vstack([Xp, Xo]), on, np.eye(3), rng.uniform(-0.3, 0.3, 3), n_star, 1.0)


def assert_rows_equal_scalar(x0, xs, K_hat, on_plane, motion, timing, t=T_GRID, lines=None, **kw):
    """Plan the batch, then every row with the scalar planner: equal plans, equal refusals."""
    line_kw = {} if lines is None else {"initial_lines": lines[0], "desired_lines": lines[1]}
    bp = plan_image_paths_batch(x0, xs, K_hat, on_plane, motion=motion, timing=timing, **line_kw, **kw)
    assert isinstance(bp, BatchImagePath) and bp.ok.shape == (len(x0),)
    pts, vel, rho = bp.evaluate(t)
    assert pts.shape == (len(x0), len(t), x0.shape[1], 2) and rho.shape == (len(x0), len(t), x0.shape[1])
    np.testing.assert_array_equal(bp.points(t), pts)
    np.testing.assert_array_equal(bp.point_velocities(t), vel)
    np.testing.assert_array_equal(bp.depth_ratios(t), rho)
    bl = bp.lines(t) if lines is not None else None
    Ks = np.broadcast_to(K_hat, (len(x0), 3, 3))
    n_refused = 0
    for b in range(len(x0)):
        row_kw = {} if lines is None else {"initial_lines": lines[0][b], "desired_lines": lines[1][b]}
        try:
            p = plan_image_path(x0[b], xs[b], PinholeCamera(Ks[b]), on_plane=on_plane, motion=motion, timing=timing,
                                **row_kw, **kw)
        except (PlanningError, ValueError) as exc:
            n_refused += 1
            assert not bp.ok[b], f"row {b}: the scalar planner refuses ({exc}), the batch planned it"
            assert type(bp.errors[b]) is type(exc) and bp.reasons[b] == str(exc), (b, bp.reasons[b], str(exc))
            assert np.isnan(pts[b]).all() and np.isnan(vel[b]).all() and np.isnan(rho[b]).all()
            continue
        assert bp.ok[b], f"row {b}: the batch refused ({bp.reasons[b]}), the scalar planner planned it"
        np.testing.assert_allclose(pts[b], p.points(t), rtol=0, atol=PX_TOL, err_msg=f"points, row {b}")
        v = p.point_velocities(t)
        np.testing.assert_allclose(vel[b], v, rtol=0, atol=PX_TOL * max(1.0, np.abs(v).max() / 1e3),
                                   err_msg=f"velocities, row {b}")
        np.testing.assert_allclose(rho[b], p.depth_ratios(t), rtol=REL_TOL, atol=0, err_msg=f"depth ratios, row {b}")
        np.testing.assert_allclose(bp.tau[b], p.tau, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(bp.depth_fallback[b], p.depth_fallback)
        np.testing.assert_allclose(bp.collineation(t)[b], p.collineation(t), rtol=0, atol=1e-9 * np.abs(p.collineation(t)).max())
        if lines is not None:
            np.testing.assert_allclose(bl[b], p.lines(t), rtol=0, atol=1e-9, err_msg=f"lines, row {b}")
    return bp, n_refused


# -- equality with the scalar planner ------------------------------------------------------------


@pytest.mark.parametrize("timing", TIMINGS)
@pytest.mark.parametrize("layout", [(6, 4), (4, 0), (4, 3), (5, 1)])
def test_general_motion_equals_scalar(timing, layout):
    """Prop. 3, points on and off the plane, exact and miscalibrated K-hat per row."""
    n_plane, n_off = layout
    rng = np.random.default_rng(100 + 10 * n_plane + n_off)
    scenes = [random_scene(rng, n_plane=n_plane, n_off=n_off, K=random_K(rng)) for _ in range(24)]
    x0, xs = batch_images(scenes)
    K_hat = np.stack([s.K if b % 3 else miscalibrated(s.K, rng, 0.3) for b, s in enumerate(scenes)])
    bp, _ = assert_rows_equal_scalar(x0, xs, K_hat, scenes[0].on_plane, "general", timing)
    assert bp.ok.sum() >= 16


@pytest.mark.parametrize("timing", TIMINGS)
def test_general_motion_on_noisy_images_equals_scalar(timing):
    """0.5 px noise: the least-squares fit, the sign test and the parallax choice on inexact data."""
    rng = np.random.default_rng(7)
    K = random_K(rng)
    scenes = [random_scene(rng, K=K) for _ in range(24)]
    x0, xs = batch_images(scenes, 0.5, rng)
    assert_rows_equal_scalar(x0, xs, K, scenes[0].on_plane, "general", timing)


@pytest.mark.parametrize("timing", TIMINGS)
def test_rotation_equals_scalar(timing):
    """Prop. 1, with rows near 180° and rows of a general motion: both refused as the scalar planner does."""
    rng = np.random.default_rng(11)
    angles = [0.0, 1e-7, 20.0, 90.0, 150.0, 178.5, 179.5, 45.0]
    scenes = [rotation_scene(rng, a) for a in angles]
    x0, xs = batch_images(scenes)
    gen = random_scene(rng, n_plane=6, n_off=0, angle_range=(40, 60))
    x0[-1], xs[-1] = gen.initial, gen.desired  # a translation: not a pure rotation
    K_hat = np.stack([miscalibrated(s.K, rng, 0.3) for s in scenes])
    bp, n_refused = assert_rows_equal_scalar(x0, xs, K_hat, None, "rotation", timing)
    assert n_refused == 2 and not bp.ok[6] and not bp.ok[7]


@pytest.mark.parametrize("timing", TIMINGS)
@pytest.mark.parametrize("layout", [(6, 3), (4, 0), (4, 2)])
def test_translation_equals_scalar(timing, layout):
    """Prop. 2, with off-plane points; a rotated row is refused as the scalar planner does."""
    rng = np.random.default_rng(21 + layout[0] + layout[1])
    scenes = [translation_scene(rng, *layout) for _ in range(12)]
    x0, xs = batch_images(scenes)
    rot = random_scene(rng, n_plane=layout[0], n_off=layout[1], angle_range=(30, 40))
    x0[0], xs[0] = rot.initial, rot.desired
    K_hat = np.stack([miscalibrated(s.K, rng, 0.5) for s in scenes])
    bp, n_refused = assert_rows_equal_scalar(x0, xs, K_hat, scenes[0].on_plane, "translation", timing)
    assert not bp.ok[0] and bp.ok[1:].all()


def _plane_lines(sc, q, i, j):
    X = sc.points_3d(q)
    return PinholeCamera(sc.K).project_line(X[i], X[j])


@pytest.mark.parametrize("motion", ["general", "translation"])
def test_lines_equal_scalar(motion):
    """Plane lines help estimate G0 and come out as l(t) ∝ G(t)^-T l*."""
    rng = np.random.default_rng(31)
    make = (lambda: random_scene(rng, n_plane=4, n_off=2)) if motion == "general" else (lambda: translation_scene(rng, 4, 2))
    scenes = [make() for _ in range(10)]
    i, j = np.array([0, 1, 2, 3]), np.array([1, 2, 3, 0])
    l0 = np.stack([3.0 * _plane_lines(s, 0.0, i, j) for s in scenes])
    ls = np.stack([-_plane_lines(s, 1.0, i, j) for s in scenes])
    x0, xs = batch_images(scenes)
    K = np.stack([s.K for s in scenes])
    assert_rows_equal_scalar(x0, xs, K, scenes[0].on_plane, motion, "min_acceleration", lines=(l0, ls))


def test_lines_only_equal_scalar():
    """No plane point: G0 from 4 lines, the decomposition chosen by the normal hint alone."""
    rng = np.random.default_rng(41)
    scenes = [random_scene(rng, n_plane=4, n_off=2) for _ in range(8)]
    i, j = np.array([0, 1, 2, 3]), np.array([1, 2, 3, 0])
    l0 = np.stack([_plane_lines(s, 0.0, i, j) for s in scenes])
    ls = np.stack([_plane_lines(s, 1.0, i, j) for s in scenes])
    x0, xs = batch_images(scenes)
    on = np.zeros(6, bool)
    assert_rows_equal_scalar(x0, xs, np.stack([s.K for s in scenes]), on, "general", "min_energy", lines=(l0, ls))


def test_per_row_instants():
    """Instants (B, T), one grid per row, equal the scalar path on each row's grid."""
    rng = np.random.default_rng(51)
    scenes = [random_scene(rng) for _ in range(5)]
    x0, xs = batch_images(scenes)
    K = np.stack([s.K for s in scenes])
    t = np.sort(rng.uniform(0, 1, (5, 17)), axis=1)
    bp = plan_image_paths_batch(x0, xs, K, scenes[0].on_plane)
    pts, vel, rho = bp.evaluate(t)
    for b, s in enumerate(scenes):
        p = plan_image_path(s.initial, s.desired, PinholeCamera(s.K), on_plane=s.on_plane)
        np.testing.assert_allclose(pts[b], p.points(t[b]), rtol=0, atol=PX_TOL)
        np.testing.assert_allclose(rho[b], p.depth_ratios(t[b]), rtol=REL_TOL)


# -- refusals: per row, in the scalar planner's words ------------------------------------------


def test_refused_rows_match_the_scalar_refusals():
    rng = np.random.default_rng(61)
    scenes = [random_scene(rng, n_off=3, K=random_K(rng)) for _ in range(10)]
    x0, xs = batch_images(scenes)
    x0[1, 2, 0] = np.nan  # not measured
    xs[2, 4] = xs[2, 0]  # two plane points coincide
    x0[3, :6] = np.c_[np.linspace(100, 500, 6), np.linspace(100, 300, 6)]  # collinear plane points
    x0[4, [6, 7]] = x0[4, [7, 6]]  # swapped off-plane correspondences: a point behind the camera
    x0[7] *= 1e300  # absurd pixels: whatever the scalar planner makes of them, row 7 only
    # A see-through board seen from behind its plane (det H0 <= 0).
    Kb = random_K(rng)
    m = np.c_[rng.uniform(-0.3, 0.3, (9, 2)), np.ones(9)]
    R0 = random_rotation(rng, 160.0, [1.0, 0.0, 0.0])
    behind = Scene(Kb, m, np.r_[np.ones(6, bool), np.zeros(3, bool)], R0, -R0 @ m.mean(0) + [0, 0, 1.0], [0, 0, 1.0], 1.0)
    x0[5], xs[5] = behind.initial, behind.desired
    K = np.stack([s.K for s in scenes])
    K[5] = Kb
    bp, n_refused = assert_rows_equal_scalar(x0, xs, K, scenes[0].on_plane, "general", "min_acceleration")
    assert n_refused >= 6 and bp.ok[[0, 6, 8, 9]].all() and not bp.ok[7]
    assert isinstance(bp.errors[4], PlanningError) and "behind the camera" in bp.reasons[4]
    assert "NaN" in bp.reasons[1] and "coincide" in bp.reasons[2] and "collinear" in bp.reasons[3]


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_virtual_plane_rows_equal_scalar(noise):
    """3 plane points of >= 8 (nonplanar9's virtual plane, Section 8.3): every row through the scalar planner, no raise."""
    rng = np.random.default_rng(61)
    scenes = [random_scene(rng, n_plane=3, n_off=6, K=random_K(rng)) for _ in range(8)]
    x0, xs = batch_images(scenes, noise, rng)
    K = np.stack([s.K for s in scenes])
    bp, _ = assert_rows_equal_scalar(x0, xs, K, scenes[0].on_plane, "general", "min_acceleration")
    np.testing.assert_array_equal(bp.fallback_rows, np.arange(8))
    assert bp.ok.sum() >= 6


def test_degenerate_four_points_are_left_to_the_scalar_planner():
    """Three of four plane points collinear: near the DLT's rank threshold the scalar planner decides."""
    rng = np.random.default_rng(71)
    scenes = [random_scene(rng, n_plane=4, n_off=0) for _ in range(4)]
    x0, xs = batch_images(scenes)
    three = np.array([[100.0, 100], [200, 150], [300, 200], [150, 400]])
    xs[0], x0[0] = three, three + [[5, 0], [0, 3], [2, 2], [1, 1]]
    bp, n_refused = assert_rows_equal_scalar(x0, xs, np.stack([s.K for s in scenes]), None, "general", "min_energy")
    assert not bp.ok[0] and "degenerate" in bp.reasons[0] and 0 in bp.fallback_rows


# -- bad input --------------------------------------------------------------------------------


def test_bad_input_raises_value_error():
    rng = np.random.default_rng(81)
    scenes = [random_scene(rng) for _ in range(3)]
    x0, xs = batch_images(scenes)
    K = scenes[0].K
    on = scenes[0].on_plane
    cases = [
        (dict(initial=x0[0], desired=xs[0]), r"\(B, N, 2\)"),
        (dict(initial=x0, desired=xs[:, :-1]), "differ in shape"),
        (dict(initial=x0[:0], desired=xs[:0]), "empty"),
        (dict(initial=x0, desired=xs, K_hat=np.eye(2)), "K_hat"),
        (dict(initial=x0, desired=xs, K_hat=np.stack([K, K])), "K_hat"),
        (dict(initial=x0, desired=xs, K_hat=np.diag([500.0, 0.0, 1.0])), "singular"),
        (dict(initial=x0, desired=xs, K_hat=K * 2.0), r"last row"),
        (dict(initial=x0, desired=xs, on_plane=on[:-1]), "on_plane"),
        (dict(initial=x0[:, :5], desired=xs[:, :5], on_plane=np.r_[np.ones(3, bool), np.zeros(2, bool)]), "at least 4"),
        (dict(initial=x0, desired=xs, motion="spiral"), "valid choices"),
        (dict(initial=x0, desired=xs, timing="fast"), "valid choices"),
        (dict(initial=x0, desired=xs, normal_hint=(0, 0, 0)), "normal_hint"),
        (dict(initial=x0, desired=xs, initial_lines=np.zeros((3, 2, 3))), "both"),
        (dict(initial="abc", desired=xs), "numeric"),
    ]
    for kw, msg in cases:
        kw = {"K_hat": K, "on_plane": on, **kw}
        with pytest.raises(ValueError, match=msg):
            plan_image_paths_batch(**kw)
    bp = plan_image_paths_batch(x0, xs, K, on)
    for t, msg in [(np.array([0.5, 1.5]), r"\[0, 1\]"), (np.array([np.nan]), "NaN"), (0.5, "1-D"),
                   (np.zeros((2, 4)), r"\(B, T\)")]:
        with pytest.raises(ValueError, match=msg):
            bp.points(t)
    with pytest.raises(ValueError, match="without lines"):
        bp.lines(T_GRID)


def test_deterministic():
    rng = np.random.default_rng(91)
    scenes = [random_scene(rng) for _ in range(6)]
    x0, xs = batch_images(scenes, 0.3, rng)
    K = np.stack([s.K for s in scenes])
    a = plan_image_paths_batch(x0, xs, K, scenes[0].on_plane).evaluate(T_GRID)
    b = plan_image_paths_batch(x0, xs, K, scenes[0].on_plane).evaluate(T_GRID)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)


def test_unbounded_agreement_keeps_the_rows_in_the_batch():
    """agreement_px=inf: no probe, the scalar planner only where the batch cannot decide.

    Its contract is the scalar planner's own accuracy against ground truth (1e-6 px,
    tests/test_planner.py): the rows the default defers are ill-conditioned ones, where the two
    planners' roundings part by more than 1e-9 px, not by more than that.
    """
    rng = np.random.default_rng(101)
    scenes = [random_scene(rng, K=random_K(rng)) for _ in range(40)]
    x0, xs = batch_images(scenes, 0.5, rng)
    K_hat = np.stack([miscalibrated(s.K, rng, 0.3) for s in scenes])
    strict = plan_image_paths_batch(x0, xs, K_hat, scenes[0].on_plane)
    loose = plan_image_paths_batch(x0, xs, K_hat, scenes[0].on_plane, agreement_px=np.inf)
    assert set(loose.fallback_rows) <= set(strict.fallback_rows)
    np.testing.assert_array_equal(loose.ok, strict.ok)
    # The rows both planners kept in the batch are the same arithmetic: bit-identical.
    kept = np.setdiff1d(np.flatnonzero(strict.ok), strict.fallback_rows)
    np.testing.assert_array_equal(loose.points(T_GRID)[kept], strict.points(T_GRID)[kept])
    assert np.all(np.isfinite(strict.estimated_disagreement[kept]))
    assert np.all(strict.estimated_disagreement[kept] <= 1e-9)
    pts = loose.points(T_GRID)
    for b in np.flatnonzero(loose.ok):
        p = plan_image_path(x0[b], xs[b], PinholeCamera(K_hat[b]), on_plane=scenes[0].on_plane)
        np.testing.assert_allclose(pts[b], p.points(T_GRID), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="agreement_px"):
        plan_image_paths_batch(x0, xs, K_hat, scenes[0].on_plane, agreement_px=0.0)


def test_a_row_does_not_depend_on_its_batch():
    """Row b planned among others, alone, or after a refused row: bit-identical."""
    rng = np.random.default_rng(111)
    scenes = [random_scene(rng, K=random_K(rng)) for _ in range(6)]
    x0, xs = batch_images(scenes, 0.3, rng)
    K = np.stack([s.K for s in scenes])
    on = scenes[0].on_plane
    full = plan_image_paths_batch(x0, xs, K, on).evaluate(T_GRID)
    x0_bad = x0.copy()
    x0_bad[0, 0, 0] = np.nan
    shifted = plan_image_paths_batch(x0_bad, xs, K, on).evaluate(T_GRID)
    for b in range(1, 6):
        alone = plan_image_paths_batch(x0[b:b + 1], xs[b:b + 1], K[b:b + 1], on).evaluate(T_GRID)
        for u, v, w in zip(full, alone, shifted):
            np.testing.assert_array_equal(u[b], v[0])
            np.testing.assert_array_equal(u[b], w[b])
