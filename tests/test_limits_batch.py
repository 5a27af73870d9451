"""plan_within_limits over a batch axis (vs_env/planning/limits_batch.py).

Oracles: the scalar ``plan_within_limits`` on each row alone (its planner is ``plan_image_path``,
the batch's is ``plan_image_paths_batch``, held to agree within 1e-9 px here); the image bounds
and the speed limits themselves, checked on the ground-truth points of the scenes
(vs_env/planning/scenes.py) moved by the returned camera paths and by central finite
differences of those paths, on grids other than the planner's.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vs_env.cameras import PinholeCamera, UnifiedCamera
from vs_env.planning.constraints import PlanConstraints, RigidImagePath, plan_within_limits, start_speed_timing
from vs_env.planning.limits_batch import plan_within_limits_batch, rigid_plans_batch
from vs_env.planning.scenes import random_scene

W, H = 640, 480
SEEDS = (29, 54, 95, 153, 195, 1, 2, 3)  # the first five leave the image unconstrained (tests/test_constraints.py)
T_GRID = np.linspace(0.0, 1.0, 733)  # not the planner's grid


def _batch(seeds=SEEDS):
    scs = [random_scene(np.random.default_rng(s), angle_range=(90, 170), n_plane=5, n_off=0, translation=0.3)
           for s in seeds]
    cams = [PinholeCamera(sc.K, W, H) for sc in scs]
    # Mixed constraints: margin only, margin and v_max, margin and w_max, both speeds.
    cs = [PlanConstraints(image_margin_px=20.0, v_max=(0.05 if i % 2 else None), w_max=(0.2 if i % 3 else None))
          for i in range(len(scs))]
    x0, xs = np.stack([sc.initial for sc in scs]), np.stack([sc.desired for sc in scs])
    return scs, cams, cs, x0, xs, np.array([sc.d_star for sc in scs])


def test_batched_rows_equal_the_scalar_function_on_each_row():
    scs, cams, cs, x0, xs, d = _batch()
    plans, before, after = plan_within_limits_batch(x0, xs, cams, constraints=cs, d_star_hat=d, agreement_px=1e-9)
    assert plans.ok.all()
    pts = plans.rows.pixels(T_GRID)[0]
    for b in range(len(scs)):
        ref = plan_within_limits(x0[b], xs[b], cams[b], constraints=cs[b], d_star_hat=d[b])
        assert plans.rows.retreat[b] == ref.retreat  # the same value of the same grid
        assert plans.rows.duration[b] == pytest.approx(ref.duration, rel=1e-9, abs=0)
        # The planners agree within 1e-9 px; the limits add rounding only.
        np.testing.assert_allclose(pts[b], ref.points(T_GRID), rtol=0, atol=1e-9 * W)
        assert bool(after.ok[b]) == ref.feasible and bool(before.in_image[b]) == ref.check_before.in_image
        for got, want in ((before, ref.check_before), (after, ref.check_after)):
            assert got.margin_px[b] == pytest.approx(want.margin_px, abs=1e-9 * W)
            assert got.peak_v[b] == pytest.approx(want.peak_v, rel=1e-9)
            assert got.peak_w[b] == pytest.approx(want.peak_w, rel=1e-9)
    assert (plans.rows.retreat[:5] > 0).all() and not before.in_image[:5].any()  # the premise: they had to retreat


def _fd_twists(path, t, d_star, T, h=1e-6):
    """(v, w) in m/s and rad/s by central differences of the camera path (X = R X* + b): w = -a, v = a x b - db/dt."""
    Rp, bp = path.camera_path(t + h)
    Rm, bm = path.camera_path(t - h)
    R, b = path.camera_path(t)
    a = Rotation.from_matrix(Rp @ np.swapaxes(Rm, -1, -2)).as_rotvec() / (2 * h)
    return d_star * (np.cross(a, b) - (bp - bm) / (2 * h)) / T, -a / T


def test_every_row_keeps_its_constraints_on_the_projected_poses():
    """True K: the ground-truth points moved by each row's camera path stay inside; its finite-difference twists obey the limits."""
    scs, cams, cs, x0, xs, d = _batch()
    plans, _, after = plan_within_limits_batch(x0, xs, cams, constraints=cs, d_star_hat=d)
    assert after.ok.all()
    t = np.linspace(1e-3, 1 - 1e-3, 1201)
    for b, sc in enumerate(scs):
        path = RigidImagePath.of_row(plans.rows, b)
        R, bb = path.camera_path(T_GRID)
        X = np.einsum("tij,nj->tni", R, sc.Xs / sc.d_star) + bb[:, None, :]
        u = (X / X[..., 2:3]) @ sc.K.T
        ends = min(_margin(u[0]), _margin(u[-1]))
        assert _margin(u) >= min(cs[b].image_margin_px, ends) - 1e-2 - 1e-6 * W
        v, w = _fd_twists(path, t, sc.d_star, path.duration)
        if cs[b].v_max is not None:
            assert np.abs(v).max() <= cs[b].v_max * (1 + 1e-4)
        if cs[b].w_max is not None:
            assert np.abs(w).max() <= cs[b].w_max * (1 + 1e-4)


def _margin(p):
    return float(np.min([p[..., 0] + 0.5, W - 0.5 - p[..., 0], p[..., 1] + 0.5, H - 0.5 - p[..., 1]]))


def test_a_row_does_not_depend_on_the_rest_of_its_batch():
    scs, cams, cs, x0, xs, d = _batch()
    full, _, after = plan_within_limits_batch(x0, xs, cams, constraints=cs, d_star_hat=d)
    for b in (0, 3, 6):
        one, _, a1 = plan_within_limits_batch(x0[b:b + 1], xs[b:b + 1], cams[b], constraints=cs[b], d_star_hat=d[b])
        for f in ("R0", "r0", "t0", "X_star", "retreat", "duration"):
            np.testing.assert_array_equal(getattr(one.rows, f)[0], getattr(full.rows, f)[b], err_msg=f)
        assert a1.margin_px[0] == after.margin_px[b]


def test_refused_rows_and_unrigid_rows_are_reported_per_row():
    scs, cams, cs, x0, xs, d = _batch(SEEDS[:3])
    x0, xs = x0.copy(), xs.copy()
    x0[1] = x0[1, 0]  # every initial point at one pixel: the planner refuses the row
    plans, _, after = plan_within_limits_batch(x0, xs, cams, constraints=cs, d_star_hat=d)
    assert plans.ok.tolist() == [True, False, True] and not plans.planned[1]
    assert isinstance(plans.errors[1], ValueError) and "coincide" in str(plans.errors[1])
    with pytest.raises(ValueError, match="coincide"):
        plan_within_limits(x0[1], xs[1], cams[1], constraints=cs[1])
    assert np.isnan(after.margin_px[1]) and not after.ok[1] and after.ok[[0, 2]].all()
    # Off-plane points declared on the plane: the plan is refused or not the image of a rigid motion.
    sc = random_scene(np.random.default_rng(54), angle_range=(90, 170), n_plane=5, n_off=3, translation=0.3)
    on = np.ones(8, bool)
    got = rigid_plans_batch(sc.initial[None], sc.desired[None], PinholeCamera(sc.K, W, H), on, timing="min_energy")
    assert not got.ok[0] and isinstance(got.errors[0], ValueError)


@pytest.mark.parametrize("kw,match", [
    ({"camera": UnifiedCamera(np.diag([500.0, 500.0, 1.0]), 0.8)}, "PinholeCamera"),
    ({"d_star_hat": -1.0}, "d_star_hat"),
    ({"constraints": [PlanConstraints()]}, "constraints"),
    ({"timing": 3.0}, "timing"),
])
def test_bad_input_raises(kw, match):
    scs, cams, cs, x0, xs, d = _batch(SEEDS[:2])
    args = {"camera": cams, "constraints": cs, "d_star_hat": d, "timing": start_speed_timing(0.0)}
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        plan_within_limits_batch(x0, xs, args.pop("camera"), **args)
