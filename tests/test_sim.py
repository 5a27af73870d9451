"""The simulator layer: fast kinematics against the reference SE(3) code, the arm's Jacobian and
twist tracking against finite differences of its forward kinematics, IK, the facade's lifecycle,
and the arm-specific terminations in constructed cases."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import vs_env  # noqa: F401
from vs_env.geometry.se3 import inverse_pose, twist_exp
from vs_env.sim.kinematics import matrix_to_quat, pose_from_pybullet, rotation_error, twist_exp_fast
from vs_env.sim.pybullet_sim import PyBullet
from vs_env.sim.robots import Arm

from test_env import SMALL, se3_log

vec = st.lists(st.floats(-3, 3, allow_nan=False), min_size=6, max_size=6)


@settings(max_examples=30, deadline=None)
@given(vec, st.floats(1e-4, 0.5))
def test_fast_twist_exp_matches_reference(tw, dt):
    tw = np.array(tw)
    np.testing.assert_allclose(twist_exp_fast(tw[:3], tw[3:], dt), twist_exp(tw, dt), rtol=0, atol=2**6 * np.finfo(float).eps)


def test_fast_twist_exp_small_angle_branch():
    tw = np.array([0.1, -0.2, 0.3, 1e-9, -2e-9, 3e-9])
    np.testing.assert_allclose(twist_exp_fast(tw[:3], tw[3:], 0.01), twist_exp(tw, 0.01), rtol=0, atol=2**3 * np.finfo(float).eps)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_round_trip_and_rotation_error(q):
    q = np.array(q) / np.linalg.norm(q)
    R = Rotation.from_quat(q).as_matrix()
    np.testing.assert_allclose(pose_from_pybullet([0, 0, 0], q)[:3, :3], R, rtol=0, atol=2**6 * np.finfo(float).eps)
    np.testing.assert_allclose(Rotation.from_quat(matrix_to_quat(R)).as_matrix(), R, rtol=0, atol=2**6 * np.finfo(float).eps)
    R2 = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix() @ R
    np.testing.assert_allclose(rotation_error(R2, R), [0.3, -0.2, 0.5], rtol=0, atol=2**6 * np.finfo(float).eps)


def test_rotation_error_near_pi():
    R = np.eye(3)
    R_t = Rotation.from_rotvec(np.pi * np.array([0.0, 0.6, 0.8])).as_matrix()
    e = rotation_error(R_t, R)
    np.testing.assert_allclose(Rotation.from_rotvec(e).as_matrix(), R_t, rtol=0, atol=2**6 * np.finfo(float).eps)


@pytest.fixture(scope="module", params=["xarm6", "panda"])
def arm(request):
    sim = PyBullet()
    arm = Arm(sim, request.param)
    yield arm
    sim.close()


def test_jacobian_matches_finite_differences_of_forward_kinematics(arm):
    q = np.array(arm.spec.home) + 0.1
    arm.set_joints(q)
    J = arm.jacobian(q)
    h = 1e-6
    Jfd = np.zeros_like(J)
    for j in range(arm.n):
        dq = np.zeros(arm.n)
        dq[j] = h
        arm.set_joints(q + dq)
        Wp = arm.wMc.copy()
        arm.set_joints(q - dq)
        Wm = arm.wMc.copy()
        Jfd[:3, j] = (Wp[:3, 3] - Wm[:3, 3]) / (2 * h)
        Jfd[3:, j] = Rotation.from_matrix(Wp[:3, :3] @ Wm[:3, :3].T).as_rotvec() / (2 * h)
    np.testing.assert_allclose(J, Jfd, rtol=0, atol=2**6 * np.finfo(float).eps / h)  # metres ~1 and O(1) rotations: central differences carry eps / h


def test_ik_gives_the_pose_back_within_joint_limits(arm):
    arm.set_joints(arm.spec.home)
    target = arm.wMc @ twist_exp(np.array([0.05, -0.03, 0.02, 0.2, -0.1, 0.5]), 1.0)
    q = arm.solve_ik(target)
    assert q is not None
    assert np.all(q >= arm.q_lower) and np.all(q <= arm.q_upper)
    np.testing.assert_allclose(arm.wMc, target, atol=1e-9)
    # Out of reach: 3 m away.
    far = target.copy()
    far[:3, 3] += [3.0, 0.0, 0.0]
    assert arm.solve_ik(far) is None


def _twist_errors(dt, robot="xarm6", control="kinematic", n=15):
    env = gym.make("vs_env/EyeInHand-v0", robot=robot, dt=dt, control=control)
    info = env.reset(seed=0)[1]
    u, rng, errs = env.unwrapped, np.random.default_rng(0), []
    for _ in range(n):
        a = rng.uniform(-0.5, 0.5, 6)
        wMc = u.robot.wMc.copy()
        env.step(a)
        fd = se3_log(inverse_pose(wMc) @ u.robot.wMc) / dt
        tw = a * info["action_scale"]
        errs.append(np.linalg.norm(fd - tw) / np.linalg.norm(tw))
    env.close()
    return np.array(errs)


@pytest.mark.parametrize("robot", ["xarm6", "panda"])
def test_arm_camera_twist_matches_the_command(robot):
    """Finite difference of the camera pose vs the commanded twist, away from limits.

    Kinematic control integrates q += qdot dt (explicit Euler, first order) and then takes one
    Newton step toward the exact pose of the constant twist with the same Jacobian, which
    leaves a second-order error: ten times smaller dt must give a hundred times smaller error.
    """
    e1, e2 = _twist_errors(0.01, robot), _twist_errors(0.001, robot)
    assert e1.max() < 2e-4
    ratio = e1 / e2
    assert np.all((ratio > 70) & (ratio < 130)), ratio


def test_dynamic_control_follows_the_command_roughly():
    """Velocity motors and stepSimulation: the motors lag the command, but the camera moves with it."""
    errs = _twist_errors(0.01, control="dynamic", n=30)
    assert np.median(errs[10:]) < 0.2


def _run(env, action, n=3000):
    for _ in range(n):
        _, r, term, trunc, info = env.step(np.asarray(action, float))
        if term or trunc:
            return info
    return info


@pytest.mark.parametrize(
    "kwargs, action, reason",
    [
        ({}, [0, 0, 0, 0, 0, 1], "joint_limit"),  # rolling about the optical axis until joint 6 stops
        ({}, [0, 0, -1, 0, 0, 0], "singularity"),  # backing away until the arm is stretched
        ({"min_depth": 0.005, "fov_deg": 160.0}, [0, 0, 1, 0, 0, 0], "collision"),  # into the board
        ({}, [0, 1, 0, 0, 0, 0], "feature_lost"),
    ],
)
def test_arm_terminations_in_constructed_cases(kwargs, action, reason):
    env = gym.make("vs_env/EyeInHand-v0", max_episode_steps=3000, **kwargs)
    try:
        env.reset(seed=0, options=SMALL)
        info = _run(env, action)
        assert info["termination"] == reason
        q = info["ground_truth"]["q"]
        arm = env.unwrapped.robot
        if reason == "joint_limit":
            assert np.any(np.isclose(q, arm.q_lower) | np.isclose(q, arm.q_upper))
        if reason == "singularity":
            assert np.linalg.svd(arm.jacobian(q), compute_uv=False)[-1] < 2 * arm.singular_threshold
    finally:
        env.close()


def test_arm_link_touching_the_table_is_a_collision():
    env = gym.make("vs_env/EyeInHand-v0").unwrapped
    env.reset(seed=0)
    arm = env.robot
    assert not arm.collides()
    # Fold the shoulder down into the table.
    q = arm.q.copy()
    q[1] = 2.0
    arm.set_joints(q)
    assert arm.collides()
    env.close()


def test_facade_close_is_idempotent():
    sim = PyBullet()
    cid = sim.client._client
    sim.close()
    sim.close()
    import pybullet

    assert not pybullet.getConnectionInfo(cid)["isConnected"]
