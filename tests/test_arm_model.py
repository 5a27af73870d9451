"""The numpy arm (vs_env.sim.arm_model) against PyBullet and against the scalar arm.

Oracles: PyBullet's getLinkState (double-precision centre-of-mass pose, as robots.Arm composes it) and
calculateJacobian on 10,000 random configurations; central differences of the numpy forward kinematics; a
reference kinematic step written here from the pre-batch scalar robots.Arm (PyBullet kinematics, per row),
stepped over random twists; robots.Arm's IK, reach and follows (PyBullet kinematics) row by row.
"""

from __future__ import annotations

import numpy as np
import pytest

from vs_env.geometry.se3 import twist_exp
from vs_env.sim.arm_dls import REASON_NAMES
from vs_env.sim.arm_model import ArmModel
from vs_env.sim.kinematics import se3_exp_batch, se3_exp_rows, twist_exp_fast
from vs_env.sim.pybullet_sim import PyBullet
from vs_env.sim.robots import Arm

EPS = np.finfo(float).eps
ARM_NAMES = ["xarm6", "panda"]
#: Elbow angles (rad) toward a singular arm, found by scanning sigma_min along the elbow from home.
STRETCHED = {"xarm6": -2.557, "panda": -0.515}  # sigma_min ~ 7e-3 there, between 1x and 2x the threshold


@pytest.fixture(scope="module", params=ARM_NAMES)
def pair(request):
    sim = PyBullet()
    arm = Arm(sim, request.param)
    yield ArmModel(request.param), arm
    sim.close()


def _random_q(model, rng, n):
    # Continuous-looking +-2 pi joints sampled over one turn: enough to cover every configuration.
    lo, hi = np.maximum(model.q_lower, -np.pi), np.minimum(model.q_upper, np.pi)
    return rng.uniform(lo, hi, (n, model.n))


# -- forward kinematics and Jacobian -------------------------------------------------------------


def test_limits_are_pybullets(pair):
    model, arm = pair
    for name in ("q_lower", "q_upper", "qd_max", "effort"):
        np.testing.assert_array_equal(getattr(model, name), getattr(arm, name))
    assert model.n == arm.n


def test_fk_and_jacobian_equal_pybullet_on_10000_configurations(pair):
    model, arm = pair
    Q = _random_q(model, np.random.default_rng(0), 10_000)
    W, J = model.kinematics(Q)
    Wp, Jp = np.empty_like(W), np.empty_like(J)
    for i, q in enumerate(Q):
        arm.set_joints(q)
        Wp[i], Jp[i] = arm.wMc, arm.jacobian(q)
    # Measured worst: 9e-16 m, 1.3e-15 (rotation entries), 1.3e-15 (Jacobian): the bound is the issue's.
    assert np.abs(W[:, :3, 3] - Wp[:, :3, 3]).max() <= 1e-12
    assert np.abs(W[:, :3, :3] - Wp[:, :3, :3]).max() <= 1e-12
    assert np.abs(J - Jp).max() <= 1e-12
    np.testing.assert_array_equal(W[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (len(W), 1)))
    np.testing.assert_array_equal(model.camera_pose(Q), W)
    np.testing.assert_array_equal(model.camera_jacobian(Q), J)


def test_jacobian_matches_central_differences_of_fk(pair):
    model, _ = pair
    Q = _random_q(model, np.random.default_rng(1), 20)
    J = model.camera_jacobian(Q)
    h = 1e-6
    for j in range(model.n):
        dq = np.zeros(model.n)
        dq[j] = h
        Wp, Wm = model.camera_pose(Q + dq), model.camera_pose(Q - dq)
        v = (Wp[:, :3, 3] - Wm[:, :3, 3]) / (2 * h)
        dR = (Wp[:, :3, :3] - Wm[:, :3, :3]) / (2 * h)
        S = dR @ np.swapaxes(model.camera_pose(Q)[:, :3, :3], 1, 2)  # [w]x
        w = np.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], 1)
        # Central-difference error h^2 |f'''| ~ 1e-12, rounding eps/h ~ 1e-10.
        np.testing.assert_allclose(v, J[:, :3, j], rtol=0, atol=1e-8)
        np.testing.assert_allclose(w, J[:, 3:, j], rtol=0, atol=1e-8)


def test_rows_are_independent(pair):
    """Row i of a batch is the B = 1 answer (to rounding): what lockstep vector envs rely on."""
    model, _ = pair
    Q = _random_q(model, np.random.default_rng(2), 64)
    W, J = model.kinematics(Q)
    for i in (0, 17, 63):
        W1, J1 = model.kinematics(Q[i:i + 1])
        np.testing.assert_allclose(W1[0], W[i], rtol=0, atol=16 * EPS)
        np.testing.assert_allclose(J1[0], J[i], rtol=0, atol=16 * EPS)


def test_bad_input_is_a_value_error(pair):
    model, _ = pair
    with pytest.raises(ValueError, match="q"):
        model.camera_pose(np.zeros(model.n))
    with pytest.raises(ValueError, match="q"):
        model.camera_pose(np.full((2, model.n), np.nan))
    q = model.home[None]
    with pytest.raises(ValueError, match="twist_c"):
        model.twist_step(q, model.camera_pose(q), np.full((1, 6), np.inf), 0.01)
    with pytest.raises(ValueError, match="wMc_target"):
        model.ik(np.eye(3)[None])
    with pytest.raises(ValueError, match="name"):
        ArmModel("ur5")


# -- the twist step against the pre-batch scalar arm ---------------------------------------------


def _reference_step(arm, twist, dt):
    """The kinematic mode of robots.Arm.apply_twist as it was before the batch (PyBullet kinematics): the oracle."""
    R = arm.wMc[:3, :3]
    T_w = np.concatenate([R @ twist[:3], R @ twist[3:]])
    U, S, Vt = np.linalg.svd(arm.jacobian(), full_matrices=False)
    gain = S / (S * S + arm.damping * arm.damping)
    qdot = Vt.T @ (gain * (U.T @ T_w))
    ratio = float(np.max(np.abs(qdot) / arm.qd_max))
    scale = 1.0 / ratio if ratio > 1.0 else 1.0
    qdot = qdot * scale
    if S[-1] < arm.singular_threshold:
        return "singularity"
    tw = twist * scale
    target = arm.wMc @ twist_exp_fast(tw[:3], tw[3:], dt)
    q = arm.q + qdot * dt
    if not (np.any(q < arm.q_lower) or np.any(q > arm.q_upper)):
        arm.set_joints(q)
        W = arm.wMc
        E = target[:3, :3] @ W[:3, :3].T
        e = np.array([*(target[:3, 3] - W[:3, 3]), 0.5 * (E[2, 1] - E[1, 2]), 0.5 * (E[0, 2] - E[2, 0]),
                      0.5 * (E[1, 0] - E[0, 1])])
        q = q + Vt.T @ (gain * (U.T @ e))
    if np.any(q < arm.q_lower) or np.any(q > arm.q_upper):
        arm.set_joints(np.clip(q, arm.q_lower, arm.q_upper))
        return "joint_limit"
    arm.set_joints(q)
    return None


def _twists(rng, n_steps, B):
    # Smooth random camera twists (m/s, rad/s), large enough that some rows reach a limit or a singularity.
    # Some rows slow enough to run the whole episode.
    size = rng.uniform(0.01, 1.0, (B, 1))
    base = rng.normal(0.0, [0.15, 0.15, 0.15, 0.6, 0.6, 0.6], (B, 6))
    wobble = rng.normal(0.0, 0.05, (n_steps, B, 6))
    return size * (base[None] + np.cumsum(wobble, axis=0))


def test_robots_arm_steps_bit_for_bit_like_the_pre_batch_arm(pair):
    """robots.Arm now runs the batched rule at B = 1: the same bits as the scalar code it replaced."""
    model, arm = pair
    sim = PyBullet()
    ref = Arm(sim, model.name)
    rng = np.random.default_rng(3)
    reasons = []
    for episode in range(6):
        q0 = model.home + rng.uniform(-0.3, 0.3, model.n)
        arm.set_joints(q0), ref.set_joints(q0)
        for tw in _twists(rng, 300, 1)[:, 0]:
            r_new, r_ref = arm.apply_twist(tw, 0.01), _reference_step(ref, tw, 0.01)
            assert r_new == r_ref
            np.testing.assert_array_equal(arm.q, ref.q)
            np.testing.assert_array_equal(arm.wMc, ref.wMc)
            if r_new is not None:
                break
        reasons.append(r_new)
    sim.close()
    assert {"joint_limit", "singularity"} & set(reasons), reasons  # the terminations were exercised


def test_batched_twist_step_equals_the_scalar_arm_over_many_steps(pair):
    model, arm = pair
    rng = np.random.default_rng(4)
    B, n_steps, dt = 48, 300, 0.01
    q = model.home + rng.uniform(-0.4, 0.4, (B, model.n))
    twists = _twists(rng, n_steps, B)
    # The batch, rows stopping at their termination as an env's would.
    Qb, Wb = q.copy(), model.camera_pose(q)
    stop_b, reason_b = np.full(B, n_steps), np.zeros(B, np.int8)
    for k in range(n_steps):
        live = np.flatnonzero(stop_b == n_steps)
        if not live.size:
            break
        qn, Wn, r = model.twist_step(Qb[live], Wb[live], twists[k, live], dt, arm.damping, arm.singular_threshold)
        Qb[live], Wb[live] = qn, Wn
        ended = live[r > 0]
        stop_b[ended], reason_b[ended] = k, r[r > 0]
    # The scalar reference, row by row.
    worst = 0.0
    for i in range(B):
        arm.set_joints(q[i])
        stop, reason = n_steps, None
        for k in range(n_steps):
            reason = _reference_step(arm, twists[k, i], dt)
            if reason is not None:
                stop = k
                break
        assert stop == stop_b[i] and reason == REASON_NAMES[reason_b[i]], (i, stop, stop_b[i], reason)
        worst = max(worst, float(np.abs(arm.q - Qb[i]).max()), float(np.abs(arm.wMc - Wb[i]).max()))
    # FK rounding (~1e-15 per step) carried over up to 300 steps, amplified by the DLS (|J^+| ~ 1/sigma_min).
    print(f"worst |dq|, |dwMc| after up to {n_steps} steps: {worst:.2e}")
    assert worst <= 1e-10, worst
    assert len(set(reason_b.tolist())) == 3  # rows ran out, hit a limit and a singularity


def test_twist_step_hands_back_the_next_jacobian(pair):
    """return_jacobian: the same step, plus J at the new joints (what the next step would compute)."""
    model, arm = pair
    rng = np.random.default_rng(10)
    q = model.home + rng.uniform(-0.4, 0.4, (32, model.n))
    q[0] = model.home
    q[0, 2 if model.name == "xarm6" else 3] = STRETCHED[model.name] + (0.17 if model.name == "xarm6" else 0.05)
    W, tw = model.camera_pose(q), rng.normal(0.0, 0.3, (32, 6))
    a = model.twist_step(q, W, tw, 0.01, arm.damping, 0.05)
    qn, Wn, r, Jn = model.twist_step(q, W, tw, 0.01, arm.damping, 0.05, return_jacobian=True)
    for x, y in zip(a, (qn, Wn, r)):
        np.testing.assert_array_equal(x, y)
    assert (r == 2).any() and (r != 2).any()
    np.testing.assert_array_equal(Jn, model.camera_jacobian(qn))


def test_se3_exp_rows_agrees_with_both_exponentials():
    tw = np.random.default_rng(5).normal(0.0, 1.0, (20, 6))
    np.testing.assert_array_equal(se3_exp_rows(tw[:3], 0.01), np.array([twist_exp_fast(t[:3], t[3:], 0.01) for t in tw[:3]]))
    np.testing.assert_array_equal(se3_exp_rows(tw, 0.01), se3_exp_batch(tw, 0.01))
    np.testing.assert_allclose(se3_exp_batch(tw[:3], 0.01), se3_exp_rows(tw[:3], 0.01), rtol=0, atol=8 * EPS)


# -- IK, reach, follows, joints_ok --------------------------------------------------------------


def _reachable_targets(model, rng, n):
    Q = model.home + rng.uniform(-0.5, 0.5, (n, model.n))
    return model.camera_pose(Q)


def test_batched_ik_equals_the_scalar_arm(pair):
    model, arm = pair
    rng = np.random.default_rng(6)
    T = _reachable_targets(model, rng, 24)
    far = T[:4].copy()
    far[:, :3, 3] += [3.0, 0.0, 0.0]  # out of reach
    T = np.concatenate([T, far])
    q, ok = model.ik(T, margin=0.05)
    for i in range(len(T)):
        qs = arm.solve_ik(T[i], limit_margin=0.05)
        assert ok[i] == (qs is not None), i
        if qs is not None:
            # Both converge to 1e-10 on the pose, from the same seed along (to rounding) the same iterates.
            np.testing.assert_allclose(q[i], qs, rtol=0, atol=1e-8)
    assert ok.sum() >= 16 and not ok[-4:].any()
    W = model.camera_pose(q[ok])
    np.testing.assert_allclose(W, T[ok], rtol=0, atol=1e-9)
    assert np.all(q[ok] >= model.q_lower + 0.05) and np.all(q[ok] <= model.q_upper - 0.05)


class _NoContacts:
    """The model with collisions switched off, so that reach compares IK alone with a scene without bodies."""

    def __init__(self, model):
        self.m = model

    def __getattr__(self, name):
        return getattr(self.m, name)

    def collides(self, q):
        return np.zeros(len(q), bool)


def test_batched_reach_equals_the_scalar_arm(pair):
    model, _ = pair
    sim = PyBullet()  # no table, no target: PyBullet reports no contact
    arm = Arm(sim, model.name)
    rng = np.random.default_rng(7)
    ws = _reachable_targets(model, rng, 16)
    w0 = ws @ np.array([twist_exp(rng.normal(0, [0.1, 0.1, 0.1, 0.5, 0.5, 0.5]), 1.0) for _ in range(16)])
    ws[-2:, :3, 3] += [0.0, 0.0, 3.0]
    from vs_env.sim import arm_ik

    q_star, q0, why = arm_ik.reach(_NoContacts(model), ws, w0, 0.05)
    for i in range(16):
        state, reason = arm.reach(ws[i], w0[i], 0.05)
        assert reason == arm_ik.REACH_WHY[why[i]], i
        if reason is None:
            np.testing.assert_allclose(q_star[i], state["q_star"], rtol=0, atol=1e-8)
            np.testing.assert_allclose(q0[i], state["q0"], rtol=0, atol=1e-8)
    assert {0, 1} <= set(why.tolist())
    sim.close()


def _paths(model, rng, B, P):
    """Camera paths from reachable poses along a constant twist; some leave the workspace."""
    start = _reachable_targets(model, rng, B)
    tw = rng.normal(0.0, [0.3, 0.3, 0.3, 0.8, 0.8, 0.8], (B, 6))
    steps = np.linspace(0.0, 1.0, P)
    return np.array([[start[b] @ twist_exp(tw[b], s) for s in steps] for b in range(B)])


def test_follows_and_joints_ok_equal_the_scalar_arm(pair):
    model, arm = pair
    rng = np.random.default_rng(8)
    paths = _paths(model, rng, 12, 8)
    seed = np.tile(model.home, (12, 1))
    ok_f = model.follows(paths, seed)
    ok_j, q_path, sigma = model.path_joints_ok(paths, seed, arm.singular_threshold)
    for b in range(12):
        arm.set_joints(model.home)
        assert arm.follows(paths[b]) == ok_f[b], b
        # joints_ok's oracle: IK per pose seeded by the previous one, sigma_min of PyBullet's Jacobian.
        q, expect = model.home.copy(), True
        for p in range(8):
            q = arm.solve_ik(paths[b, p], q_seed=q)
            if q is None:
                expect = False
                break
            s = np.linalg.svd(arm.jacobian(q), compute_uv=False)[-1]
            np.testing.assert_allclose(sigma[b, p], s, rtol=1e-9)
            expect &= bool(s >= 2 * arm.singular_threshold)
        assert ok_j[b] == expect, b
    assert ok_f.any() and not ok_f.all()
    assert not np.any(ok_j & ~ok_f)


def test_joints_ok_flags_a_path_toward_a_singularity(pair):
    """A path that stretches the arm (camera backing away) passes IK but not the 2x sigma_min margin."""
    model, arm = pair
    # Walk the elbow toward the stretched arm and take the camera poses: IK can follow them exactly.
    elbow = 2 if model.name == "xarm6" else 3
    Q = np.tile(model.home, (40, 1))
    Q[:, elbow] = np.linspace(model.home[elbow], STRETCHED[model.name], 40)
    path = model.camera_pose(Q)[None]
    ok, q_path, sigma = model.path_joints_ok(path, model.home[None], arm.singular_threshold)
    assert np.isfinite(sigma).all()
    assert sigma[0, 0] >= 2 * arm.singular_threshold
    assert sigma[0].min() < 2 * arm.singular_threshold and not ok[0]


def test_joint_velocities_equal_the_scalar_arm(pair):
    """The DLS velocities, sigma_min and the velocity-limit scale: numpy kinematics against robots.Arm's."""
    model, arm = pair
    rng = np.random.default_rng(9)
    Q = model.home + rng.uniform(-0.5, 0.5, (16, model.n))
    tw = rng.normal(0.0, [0.1, 0.1, 0.1, 0.5, 0.5, 0.5], (16, 6))
    tw[:4] *= 30.0  # beyond the velocity limits
    qdot, sigma, scale, _ = model.joint_velocities(Q, model.camera_pose(Q), tw, arm.damping)
    for i in range(16):
        arm.set_joints(Q[i])
        qd, s, sc, _ = arm.joint_velocities(tw[i])
        np.testing.assert_allclose(qdot[i], qd, rtol=1e-12, atol=1e-12 * np.abs(qd).max())
        assert abs(sigma[i] - s) <= 1e-12 and abs(scale[i] - sc) <= 1e-12
    assert np.all(scale[:4] < 1.0) and np.all(np.abs(qdot[:4]) <= model.qd_max * (1 + 1e-12))
    assert np.all(np.max(np.abs(qdot[:4]) / model.qd_max, axis=1) >= 1 - 1e-12)


def test_twist_step_rows_do_not_depend_on_the_batch(pair):
    """Each row of a batched step is the B = 1 step to rounding, and the same call gives the same bits."""
    model, arm = pair
    rng = np.random.default_rng(11)
    q = model.home + rng.uniform(-0.4, 0.4, (16, model.n))
    W, tw = model.camera_pose(q), rng.normal(0.0, [0.1, 0.1, 0.1, 0.5, 0.5, 0.5], (16, 6))
    qb, Wb, rb = model.twist_step(q, W, tw, 0.01)
    q2, W2, r2 = model.twist_step(q, W, tw, 0.01)
    np.testing.assert_array_equal(qb, q2), np.testing.assert_array_equal(Wb, W2), np.testing.assert_array_equal(rb, r2)
    for i in range(16):
        q1, W1, r1 = model.twist_step(q[i:i + 1], W[i:i + 1], tw[i:i + 1], 0.01)
        assert r1[0] == rb[i]
        np.testing.assert_allclose(q1[0], qb[i], rtol=0, atol=64 * EPS)
        np.testing.assert_allclose(W1[0], Wb[i], rtol=0, atol=64 * EPS)
