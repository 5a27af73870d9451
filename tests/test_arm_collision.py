"""The capsule collision model (vs_env.sim.arm_collision) against PyBullet's contact query and brute force.

Oracles: PyBullet's contacts (robots.Arm.collides, getClosestPoints) in the envs' scene (table, board at
ARM_TARGET_POSITION) on random configurations near contact; a dense sampling of the segment for the
segment-box distance; the collision mesh vertices for the capsule fit.
"""

from __future__ import annotations

import numpy as np
import pytest

from vs_env.envs.servo_env import ARM_TARGET_POSITION
from vs_env.geometry.se3 import make_pose
from vs_env.sim.arm_collision import CONTACT_DEPTH, fit_capsule, segment_box_distance
from vs_env.sim.arm_model import ArmModel
from vs_env.sim.pybullet_sim import PyBullet
from vs_env.sim.robots import Arm
from vs_env.sim.targets import BOARD_HALF, CAMERA_RADIUS, build_table, build_target_body, make_target

WMO = make_pose(np.eye(3), ARM_TARGET_POSITION)


def _point_box_distance(x, lo, hi):
    return np.linalg.norm(np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0), axis=-1)


def test_segment_box_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    lo, hi = np.array([-0.1, -0.2, -0.01]), np.array([0.1, 0.2, 0.0])
    a = rng.uniform(-0.5, 0.5, (400, 3))
    b = a + rng.normal(0.0, 0.3, (400, 3))
    b[:50, 2] = a[:50, 2]  # parallel to a face
    b[50:60] = a[50:60]  # a point
    a[60:80], b[60:80] = [-0.3, 0.0, -0.005], [0.3, 0.0, -0.005]  # through the box
    d = segment_box_distance(a, b, lo, hi)
    t = np.linspace(0.0, 1.0, 20001)
    x = a[:, None] + t[None, :, None] * (b - a)[:, None]
    brute = _point_box_distance(x, lo, hi).min(axis=1)
    # The sampled minimum is above the exact one by at most the sampling step times the segment length.
    step = np.linalg.norm(b - a, axis=1) / 20000
    assert np.all(d <= brute + 1e-15) and np.all(brute - d <= step + 1e-15)
    np.testing.assert_array_equal(d[60:80], 0.0)


@pytest.fixture(scope="module", params=["xarm6", "panda"])
def scene(request):
    sim = PyBullet()
    build_target_body(sim, make_target("square4"), WMO)
    build_table(sim)
    yield ArmModel(request.param, wMo=WMO), Arm(sim, request.param)
    sim.close()


def test_capsules_enclose_the_collision_mesh_vertices(scene):
    model, _ = scene
    col = model.collision
    for (name, pieces) in model.urdf.collisions.items():
        k, kMl = model.link_frames[name]
        if k < 1:
            continue
        for lMg, V in pieces:
            a, b, r = fit_capsule(V)
            d = b - a
            t = np.clip((V - a) @ d / max(d @ d, 1e-300), 0.0, 1.0)
            assert np.all(np.linalg.norm(V - (a + t[:, None] * d), axis=1) <= r * (1 + 1e-12))
            assert r <= 0.5 * np.linalg.norm(V.max(0) - V.min(0))
    assert len(col.radius) >= model.n - 1


def test_capsules_agree_with_pybullet_contacts_near_contact(scene):
    """No PyBullet contact is missed (the capsules enclose the hulls' vertices); the figures go to docs."""
    model, arm = scene
    col = model.collision
    rng = np.random.default_rng(1)
    Q = rng.uniform(model.q_lower, model.q_upper, (3000, model.n))
    mine = col.signed_distances(Q).min(axis=(1, 2))
    near = np.flatnonzero(np.abs(mine) < 0.03)
    pb_hit, pb_depth = np.empty(len(near), bool), np.zeros(len(near))
    c = arm.sim.client
    for i, j in enumerate(near):
        arm.set_joints(Q[j])
        pb_hit[i] = arm.collides()
        pts = [cp[8] for other in ("table", "target") for cp in c.getClosestPoints(arm.uid, arm.sim.bodies[other], 0.0)
               if cp[3] > 0]
        pb_depth[i] = -min(pts, default=0.0)
    my_hit = mine[near] < -CONTACT_DEPTH
    agree = float(np.mean(my_hit == pb_hit))
    print(f"{model.name}: {len(near)} configurations within 3 cm of contact, agreement {agree:.3f}, "
          f"PyBullet-only {np.sum(pb_hit & ~my_hit)}, capsule-only {np.sum(my_hit & ~pb_hit)}, "
          f"largest capsule penetration PyBullet misses {-mine[near][my_hit & ~pb_hit].min(initial=0):.4f} m")
    assert len(near) > 100 and pb_hit.sum() > 20
    assert not np.any(pb_hit & ~my_hit), pb_depth[pb_hit & ~my_hit].max()
    # Also the other way round: the model never calls a configuration free that PyBullet finds penetrating.
    assert np.all(mine[near][pb_depth > CONTACT_DEPTH] < -CONTACT_DEPTH)


def test_constructed_contacts(scene):
    model, arm = scene
    q = model.home[None]
    assert not model.collides(q)[0] and not arm.collides(q)[0]
    # The camera housing pushed onto the board's centre: a housing contact, no link contact.
    W = model.camera_pose(q)[0]
    down = model.collision
    target = W.copy()
    target[:3, 3] = WMO[:3, 3] + [0.0, 0.0, 0.5 * CAMERA_RADIUS]
    hit = down.housing_hits(target[None])
    assert hit[0]
    # Off the board's edge and high above the table: clear.
    target[:3, 3] = WMO[:3, 3] + [BOARD_HALF + 2 * CAMERA_RADIUS, 0.0, 0.3]
    assert not down.housing_hits(target[None])[0]
    # The shoulder lowered until the wrist sinks into the table: both models call it a collision.
    q = model.home.copy()
    for _ in range(100):
        q[1] = min(q[1] + 0.03, model.q_upper[1])
        if arm.collides(q[None])[0]:
            break
    assert arm.collides(q[None])[0] and model.collides(q[None])[0]


def test_reach_with_the_capsules_refuses_a_pose_in_contact(scene):
    """ArmModel.reach applies its collision model: a desired pose with the camera on the board is refused as a
    collision (IK alone reaches it), a pose high above the board is not."""
    model, _ = scene
    from vs_env.sim.arm_ik import REACH_WHY

    down = np.diag([1.0, -1.0, -1.0, 1.0])  # optical axis straight down
    above = WMO @ make_pose(down[:3, :3], (0.0, 0.0, 0.30))
    on = WMO @ make_pose(down[:3, :3], (0.0, 0.0, 0.5 * CAMERA_RADIUS))
    ws = np.array([above, on])
    q, ok = model.ik(ws, margin=0.05)
    assert ok.all()
    q_star, q0, why = model.reach(ws, ws, 0.05)
    assert REACH_WHY[why[0]] is None
    assert REACH_WHY[why[1]] == "the arm collides at the desired pose"
