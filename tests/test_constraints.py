"""plan_within_limits: plans kept inside the image (retreat along the optical axis) and under v_max/w_max.

Oracles: ground-truth scenes (vs_env/planning/scenes.py: scipy rotations, plain numpy
projection), central finite differences of the returned camera path and points,
and the image bounds themselves.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vs_env.planning.scenes import q_of, random_scene
from vs_env.cameras import PinholeCamera, UnifiedCamera
from vs_env.planning import plan_image_path
from vs_env.planning.constraints import (
    PlanConstraints,
    RetimedPath,
    RigidImagePath,
    image_margin_px,
    plan_within_limits,
    start_speed_timing,
)
from vs_env.planning.timing import timing_law

W, H = 640, 480
T_GRID = np.linspace(0.0, 1.0, 401)

#: Seeds of random_scene(angle 90-170°, 5 plane points, translation 0.3) whose plain plan leaves the
#: 640x480 image although both ends are >= 30 px inside: found by a seeded search over seeds 0-399
#: (the plain plan's worst margin, px: 29: -38, 54: -102, 95: -182, 153: -249, 195: -303).
LEAVING_SEEDS = (29, 54, 95, 153, 195)


def _scene(seed, n_off=0):
    rng = np.random.default_rng(seed)
    sc = random_scene(rng, angle_range=(90, 170), n_plane=5, n_off=n_off, translation=0.3)
    return sc, PinholeCamera(sc.K, W, H)


def _fd_twists(path, t, d_star, T, h=1e-6):
    """Body twist (v, w) in m/s and rad/s by central differences of ``camera_path`` (X = R X* + b).

    A point fixed in F* moves as dX/dt = -v - w x X: with R(t+h) R(t-h)^T = exp(2h [a]),
    w = -a and v = a x b - db/dt.
    """
    Rp, bp = path.camera_path(t + h)
    Rm, bm = path.camera_path(t - h)
    R, b = path.camera_path(t)
    a = Rotation.from_matrix(Rp @ np.swapaxes(Rm, -1, -2)).as_rotvec() / (2 * h)
    db = (bp - bm) / (2 * h)
    w = -a / T
    v = d_star * (np.cross(a, b) - db) / T
    return v, w


@pytest.mark.parametrize("seed", LEAVING_SEEDS)
def test_plain_plan_leaves_the_image_and_the_constrained_one_stays_inside(seed):
    sc, cam = _scene(seed)
    s0, sd = sc.initial, sc.desired
    plain = plan_image_path(s0, sd, cam)
    assert image_margin_px(plain.points(T_GRID), cam).min() < 0  # the scene's premise
    margin = 20.0
    path = plan_within_limits(s0, sd, cam, constraints=PlanConstraints(image_margin_px=margin))
    pts = path.points(T_GRID)
    # Oracle: the image bounds themselves, checked on a grid other than the planner's.
    u, v = pts[..., 0], pts[..., 1]
    assert u.min() >= -0.5 + margin and u.max() <= W - 0.5 - margin
    assert v.min() >= -0.5 + margin and v.max() <= H - 0.5 - margin
    assert path.retreat > 0 and path.feasible and not path.check_before.in_image
    # The ends are untouched: the measured and the desired image.
    scale = np.finfo(float).eps * 1e4 * max(W, H)
    np.testing.assert_allclose(path.points(0.0), s0, atol=scale)
    np.testing.assert_allclose(path.points(1.0), sd, atol=scale)


@pytest.mark.parametrize("seed", LEAVING_SEEDS[:3])
def test_constrained_path_is_the_image_of_its_rigid_camera_path(seed):
    """With the true K the plan's points are the projections of the true points moved by its camera path."""
    sc, cam = _scene(seed)
    path = plan_within_limits(sc.initial, sc.desired, cam, constraints=PlanConstraints(image_margin_px=20.0))
    R, b = path.camera_path(T_GRID)
    X = np.einsum("tij,nj->tni", R, sc.Xs / sc.d_star) + b[:, None, :]  # ground-truth points, units of d*
    expected = (X / X[..., 2:3]) @ sc.K.T
    np.testing.assert_allclose(path.points(T_GRID), expected[..., :2], atol=1e-7 * max(W, H))
    np.testing.assert_allclose(path.depth_ratios(T_GRID), X[..., 2], atol=1e-9)


@pytest.mark.parametrize("seed,n_off", [(29, 0), (54, 3), (195, 0)])
def test_rigid_rebuild_reproduces_the_ground_truth_path(seed, n_off):
    """Without a retreat the rebuilt path is the ground-truth image path (true K), off-plane points included."""
    sc, cam = _scene(seed, n_off)
    on = sc.on_plane
    for timing in ("min_acceleration", "min_energy"):
        plain = plan_image_path(sc.initial, sc.desired, cam, on_plane=on, timing=timing)
        rigid = RigidImagePath.from_plan(plain, sc.desired)
        truth = np.stack([sc.pixels(q) for q in q_of(T_GRID, timing)])
        np.testing.assert_allclose(rigid.points(T_GRID), truth, atol=1e-6 * max(W, H))


@pytest.mark.parametrize("seed", (29, 95))
@pytest.mark.parametrize("retreat", (0.0, 0.6))
def test_velocities_and_twists_match_finite_differences(seed, retreat):
    sc, cam = _scene(seed)
    plain = plan_image_path(sc.initial, sc.desired, cam)
    path = RigidImagePath.from_plan(plain, sc.desired).with_changes(retreat=retreat, timing=start_speed_timing(0.7))
    t = np.linspace(0.05, 0.95, 19)
    h = 1e-6
    fd = (path.points(t + h) - path.points(t - h)) / (2 * h)
    np.testing.assert_allclose(path.point_velocities(t), fd, atol=1e-5 * max(W, H))
    v, w = path.twists(t, d_star_hat=sc.d_star)
    v_fd, w_fd = _fd_twists(path, t, sc.d_star, 1.0)
    np.testing.assert_allclose(w, w_fd, atol=1e-6)
    np.testing.assert_allclose(v, v_fd, atol=1e-6 * sc.d_star)


@pytest.mark.parametrize("seed", LEAVING_SEEDS)
def test_time_scaled_plans_respect_v_max_and_w_max(seed):
    sc, cam = _scene(seed)
    d_star = sc.d_star
    plain = RigidImagePath.from_plan(plan_image_path(sc.initial, sc.desired, cam), sc.desired)
    v1, w1 = plain.twists(T_GRID, d_star)
    # Limits at 60% of the plain plan's peaks at T = 4 s: the nominal duration violates both.
    T0 = 4.0
    v_max, w_max = 0.6 * np.abs(v1).max() / T0, 0.6 * np.abs(w1).max() / T0
    c = PlanConstraints(image_margin_px=None, v_max=v_max, w_max=w_max, duration=T0)
    path = plan_within_limits(sc.initial, sc.desired, cam, constraints=c, d_star_hat=d_star)
    assert path.duration > T0 and not path.check_before.speed_ok and path.check_after.speed_ok
    t = np.linspace(1e-3, 1 - 1e-3, 3001)
    v, w = _fd_twists(path, t, d_star, path.duration)
    # Finite differences with h = 1e-6 are exact to ~1e-9 relative; the plan meets its limit with equality.
    assert np.abs(v).max() <= v_max * (1 + 1e-6)
    assert np.abs(w).max() <= w_max * (1 + 1e-6)
    # ... and is no longer than needed: one of the two limits is reached.
    assert max(np.abs(v).max() / v_max, np.abs(w).max() / w_max) >= 1 - 1e-4


def test_time_scaling_keeps_the_nominal_duration_when_the_limits_hold():
    sc, cam = _scene(29)
    c = PlanConstraints(image_margin_px=None, v_max=1e3, w_max=1e3, duration=3.0)
    path = plan_within_limits(sc.initial, sc.desired, cam, constraints=c, d_star_hat=sc.d_star)
    assert path.duration == 3.0 and path.retreat == 0.0 and path.feasible


def test_both_constraints_together():
    sc, cam = _scene(153)
    c = PlanConstraints(image_margin_px=20.0, v_max=0.25, w_max=0.5, duration=4.0)
    path = plan_within_limits(sc.initial, sc.desired, cam, constraints=c, d_star_hat=sc.d_star)
    assert image_margin_px(path.points(T_GRID), cam).min() >= 20.0
    v, w = _fd_twists(path, np.linspace(1e-3, 1 - 1e-3, 2001), sc.d_star, path.duration)
    assert np.abs(v).max() <= 0.25 * (1 + 1e-6) and np.abs(w).max() <= 0.5 * (1 + 1e-6)


@pytest.mark.parametrize("v0", (0.0, 0.4, 1.5, 3.0))
def test_start_speed_timing(v0):
    law = start_speed_timing(v0)
    t = np.linspace(0, 1, 1001)
    q, dq = law(t)
    assert q[0] == 0 and abs(q[-1] - 1) < 1e-15
    assert abs(dq[0] - v0) < 1e-15 and abs(dq[-1]) < 1e-15
    assert np.all(np.diff(q) >= 0)  # monotone on [0, 3]
    h = 1e-6
    tt = t[1:-1]
    np.testing.assert_allclose(dq[1:-1], (law(tt + h)[0] - law(tt - h)[0]) / (2 * h), atol=1e-8)
    if v0 == 0.0:
        q_ma, dq_ma = timing_law("min_acceleration")(t)
        np.testing.assert_allclose(q, q_ma, atol=1e-15)


@pytest.mark.parametrize("bad", (-0.1, 3.5, np.nan, "fast"))
def test_start_speed_timing_rejects_bad_speeds(bad):
    with pytest.raises(ValueError, match="v0"):
        start_speed_timing(bad)


def test_retimed_path_follows_the_base_path():
    sc, cam = _scene(29)
    base = plan_image_path(sc.initial, sc.desired, cam, timing="min_energy")
    law = start_speed_timing(1.2)
    path = RetimedPath(base, law, duration=2.0)
    t = np.linspace(0.01, 0.99, 50)
    q, _ = law(t)
    np.testing.assert_allclose(path.points(t), base.points(q), atol=0)
    h = 1e-6
    fd = (path.points(t + h) - path.points(t - h)) / (2 * h)
    np.testing.assert_allclose(path.point_velocities(t), fd, atol=1e-5 * max(W, H))
    with pytest.raises(ValueError, match="min_energy"):
        RetimedPath(plan_image_path(sc.initial, sc.desired, cam), law)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"image_margin_px": -1.0}, "image_margin_px"),
        ({"v_max": 0.0}, "v_max"),
        ({"w_max": np.inf}, "w_max"),
        ({"duration": 0.0}, "duration"),
        ({"max_retreat": -1.0}, "max_retreat"),
        ({"retreat_steps": 0}, "retreat_steps"),
    ],
)
def test_bad_constraints_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlanConstraints(**kwargs)


def test_bad_planner_input_raises():
    sc, cam = _scene(29)
    with pytest.raises(ValueError, match="PlanConstraints"):
        plan_within_limits(sc.initial, sc.desired, cam, constraints={"v_max": 1})
    with pytest.raises(ValueError, match="d_star_hat"):
        plan_within_limits(sc.initial, sc.desired, cam, d_star_hat=-1.0)
    with pytest.raises(ValueError, match="PinholeCamera"):
        plan_within_limits(sc.initial, sc.desired, UnifiedCamera(sc.K, 0.8, W, H))
