"""The batched catadioptric planner against its oracle, the scalar ``plan_image_path`` with a ``UnifiedCamera``.

Row b of ``plan_catadioptric_paths_batch`` (and of ``plan_image_paths_batch(..., xi=...)``) must equal
the scalar plan of episode b: a refusal with the same class and message, or the same points,
velocities, depth and distance ratios and conics. The tolerance follows from the one step
where the two compute differently: the batch decomposes H0 by the SVD method, the scalar
planner by OpenCV, whose result the batch only accepts when its measured error is below
``OPENCV_ERROR_GUARD`` (1e-11 relative); through pixels of up to ~1e3 px that is 1e-8 px
(velocities: per 1000 px/unit time), and 1e-9 relative for depth ratios (the rays are not
multiplied by the image scale). Every other step is the same code at B = 1 and B.
"""

import numpy as np
import pytest

from vs_env.cameras import UnifiedCamera
from vs_env.geometry.decomposition import OPENCV_ERROR_GUARD
from vs_env.planning import PlanningError, plan_image_path, plan_image_paths_batch
from vs_env.planning.catadioptric_batch import BatchCatadioptricPath, plan_catadioptric_paths_batch
from vs_env.planning.catadioptric_scenes import random_K, random_scene

T_GRID = np.linspace(0.0, 1.0, 41)
PX_TOL = OPENCV_ERROR_GUARD * 1e3
REL_TOL = OPENCV_ERROR_GUARD * 1e2


def _episodes(rng, xi, B, n_off=4, n_lines=0, noise=0.0, wrong_K=0.0, **scene_kw):
    K = random_K(rng)
    scenes = [random_scene(rng, xi, K=K, n_plane=6, n_off=n_off, n_lines=n_lines, **scene_kw) for _ in range(B)]
    N = 6 + n_off
    x0 = np.stack([s.pixels(0.0) for s in scenes]) + noise * rng.normal(size=(B, N, 2))
    xs = np.stack([s.pixels(1.0) for s in scenes]) + noise * rng.normal(size=(B, N, 2))
    cam = UnifiedCamera(K, xi)
    conics = {}
    if n_lines:
        conics = {"initial_conics": np.stack([s.conics(0.0, cam) for s in scenes]),
                  "desired_conics": np.stack([s.conics(1.0, cam) for s in scenes])}
    K_hat = np.stack([K.copy() for _ in range(B)])
    for b in range(0, B, 2):
        K_hat[b][[0, 1, 0, 1], [0, 1, 2, 2]] *= 1.0 + wrong_K * rng.uniform(-1.0, 1.0, 4)
    return x0, xs, K_hat, scenes[0].on_plane, conics


def assert_rows_equal_scalar(x0, xs, K_hat, xi, on_plane, motion, timing, conics, via_common_entry=False):
    if via_common_entry:
        bp = plan_image_paths_batch(x0, xs, K_hat, on_plane, motion, timing, xi=xi, **conics)
    else:
        bp = plan_catadioptric_paths_batch(x0, xs, K_hat, xi, on_plane, motion, timing, **conics)
    assert isinstance(bp, BatchCatadioptricPath) and bp.ok.shape == (len(x0),)
    pts, vel, rho = bp.evaluate(T_GRID)
    dist = bp.distance_ratios(T_GRID)
    C = bp.conics(T_GRID) if conics else None
    n_planned = 0
    for b in range(len(x0)):
        row = {k: v[b] for k, v in conics.items()}
        try:
            p = plan_image_path(x0[b], xs[b], UnifiedCamera(K_hat[b], xi), on_plane=on_plane, motion=motion,
                                timing=timing, **row)
        except ValueError as exc:  # PlanningError included
            assert not bp.ok[b], f"row {b}: the scalar planner refuses ({exc}), the batch planned it"
            assert type(bp.errors[b]) is type(exc) and bp.reasons[b] == str(exc), (b, bp.reasons[b], str(exc))
            assert np.isnan(pts[b]).all() and np.isnan(rho[b]).all()
            continue
        assert bp.ok[b], f"row {b}: the batch refused ({bp.reasons[b]}), the scalar planner planned it"
        n_planned += 1
        np.testing.assert_allclose(pts[b], p.points(T_GRID), rtol=0, atol=PX_TOL, err_msg=f"points, row {b}")
        v = p.point_velocities(T_GRID)
        np.testing.assert_allclose(vel[b], v, rtol=0, atol=PX_TOL * max(1.0, np.abs(v).max() / 1e3), err_msg=f"velocities, row {b}")
        np.testing.assert_allclose(rho[b], p.depth_ratios(T_GRID), rtol=REL_TOL, atol=REL_TOL * np.abs(rho[b]).max())
        np.testing.assert_allclose(dist[b], p.distance_ratios(T_GRID), rtol=REL_TOL)
        np.testing.assert_array_equal(bp.depth_fallback[b], p.depth_fallback)
        if conics:
            Cs = p.conics(T_GRID)
            # Conics are defined up to scale: compare the unit-Frobenius forms with a common sign.
            a = C[b] / np.linalg.norm(C[b], axis=(-2, -1), keepdims=True)
            c = Cs / np.linalg.norm(Cs, axis=(-2, -1), keepdims=True)
            a = a * np.sign(np.sum(a * c, axis=(-2, -1)))[..., None, None]
            np.testing.assert_allclose(a, c, rtol=0, atol=REL_TOL)
    return bp, n_planned


@pytest.mark.parametrize("timing", ["min_acceleration", "min_energy"])
@pytest.mark.parametrize("xi", [0.5, 0.8, 1.0])
@pytest.mark.parametrize("layout", [(4, 0, 0.0), (0, 2, 0.0), (4, 2, 0.5), (3, 0, 0.3)])
def test_general_motion_equals_scalar(xi, layout, timing):
    """Prop. 3 on the sphere: points on and off the plane, conics, noise, a wrong K-hat in every other row."""
    n_off, n_lines, noise = layout
    rng = np.random.default_rng(int(1000 * xi) + 10 * n_off + n_lines)
    x0, xs, K_hat, on, conics = _episodes(rng, xi, 12, n_off, n_lines, noise, wrong_K=0.05)
    _, n_planned = assert_rows_equal_scalar(x0, xs, K_hat, xi, on, "general", timing, conics)
    assert n_planned >= 6


def test_conics_with_xi_zero_equal_scalar():
    """xi = 0 with conics is the catadioptric planner's too (as plan_image_path dispatches it)."""
    rng = np.random.default_rng(5)
    x0, xs, K_hat, on, conics = _episodes(rng, 0.0, 12, 2, 2)
    _, n_planned = assert_rows_equal_scalar(x0, xs, K_hat, 0.0, on, "general", "min_acceleration", conics, True)
    assert n_planned >= 10


@pytest.mark.parametrize("xi", [0.5, 1.0])
def test_rotation_and_translation_equal_scalar(xi):
    rng = np.random.default_rng(17)
    x0, xs, K_hat, on, conics = _episodes(rng, xi, 10, 0, 0, translation=0.0)
    _, n_rot = assert_rows_equal_scalar(x0, xs, K_hat, xi, on, "rotation", "min_acceleration", conics)
    x0, xs, K_hat, on, conics = _episodes(rng, xi, 10, 3, 0, angle=(0.0, 0.0))
    _, n_tr = assert_rows_equal_scalar(x0, xs, K_hat, xi, on, "translation", "min_energy", conics)
    # The rows with the true K-hat are exact rotations/translations: planned.
    assert n_rot >= 5 and n_tr >= 5
    # A general motion under motion="rotation": refused in the scalar planner's words.
    x0, xs, K_hat, on, conics = _episodes(rng, xi, 4, 0, 0)
    bp, _ = assert_rows_equal_scalar(x0, xs, K_hat, xi, on, "rotation", "min_acceleration", conics)
    assert not bp.ok.any()


def test_common_entry_dispatches_as_plan_image_path():
    """plan_image_paths_batch(xi=...) plans the unified camera; xi = 0 without conics is the pinhole planner's."""
    rng = np.random.default_rng(23)
    x0, xs, K_hat, on, conics = _episodes(rng, 0.8, 8, 4, 2, 0.3)
    assert_rows_equal_scalar(x0, xs, K_hat, 0.8, on, "general", "min_acceleration", conics, via_common_entry=True)
    x0, xs, K_hat, on, _ = _episodes(rng, 0.0, 4, 4)
    bp = plan_image_paths_batch(x0, xs, K_hat, on, xi=0.0)
    assert not isinstance(bp, BatchCatadioptricPath) and bp.ok.any()


def test_refusals_do_not_spoil_other_rows():
    rng = np.random.default_rng(29)
    x0, xs, K_hat, on, conics = _episodes(rng, 0.6, 8, 4)
    x0[1, 0, 0] = np.nan
    x0[2, :6] = x0[2, :6][::-1]  # plane points mismatched: the planar model fails
    bp, _ = assert_rows_equal_scalar(x0, xs, K_hat, 0.6, on, "general", "min_acceleration", conics)
    assert not bp.ok[1] and "NaN" in bp.reasons[1] and not bp.ok[2]
    assert bp.ok[[0, 3, 4, 5, 6, 7]].sum() >= 5


def test_a_row_does_not_depend_on_its_batch():
    rng = np.random.default_rng(31)
    x0, xs, K_hat, on, conics = _episodes(rng, 0.7, 5, 4, 2, 0.2)
    full = plan_catadioptric_paths_batch(x0, xs, K_hat, 0.7, on, **conics)
    for b in range(5):
        alone = plan_catadioptric_paths_batch(x0[b:b + 1], xs[b:b + 1], K_hat[b:b + 1], 0.7, on,
                                              **{k: v[b:b + 1] for k, v in conics.items()})
        for u, v in zip(full.evaluate(T_GRID), alone.evaluate(T_GRID)):
            np.testing.assert_array_equal(u[b], v[0])


def test_bad_input_raises_value_error():
    rng = np.random.default_rng(37)
    x0, xs, K_hat, on, conics = _episodes(rng, 0.5, 3, 4, 2)
    cases = [
        (dict(xi=1.5), "xi"),
        (dict(xi=float("nan")), "xi"),
        (dict(initial_conics=conics["initial_conics"], desired_conics=None), "both"),
        (dict(initial_conics=conics["initial_conics"][:, :, :2], desired_conics=conics["desired_conics"][:, :, :2]), r"\(B, M, 3, 3\)"),
        (dict(initial=x0[:, :5], desired=xs[:, :5], on_plane=np.r_[np.ones(3, bool), np.zeros(2, bool)]), "at least 4"),
        (dict(motion="spiral"), "valid choices"),
        (dict(K_hat=np.eye(2)), "K_hat"),
    ]
    for kw, msg in cases:
        args = {"initial": x0, "desired": xs, "K_hat": K_hat, "xi": 0.5, "on_plane": on, **kw}
        with pytest.raises(ValueError, match=msg):
            plan_catadioptric_paths_batch(**args)
    with pytest.raises(ValueError, match="conics"):
        plan_image_paths_batch(x0, xs, K_hat, on, xi=0.5, initial_lines=np.zeros((3, 2, 3)), desired_lines=np.zeros((3, 2, 3)))
    with pytest.raises(ValueError, match="without conics"):
        plan_catadioptric_paths_batch(x0, xs, K_hat, 0.5, on).conics(T_GRID)
    assert isinstance(PlanningError("x"), ValueError)
