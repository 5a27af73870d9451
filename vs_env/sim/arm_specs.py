"""The arms of pybullet_data that carry the eye-in-hand camera: URDF, flange link, camera offset, home pose.

Shared by the PyBullet-backed :class:`~vs_env.sim.robots.Arm` and the numpy
:class:`~vs_env.sim.arm_model.ArmModel`, so that both read the same URDF.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ArmSpec", "ARMS"]


@dataclass(frozen=True)
class ArmSpec:
    """Where the camera sits on an arm of pybullet_data.

    ``eMc`` is the camera pose in the URDF frame of ``ee_link`` (OpenCV axes,
    optical axis along the flange's z). It is offset from the flange: off the
    last joint's axis, so a roll about the optical axis moves the wrist, and
    never exactly on a joint (TinyRenderer hangs with the eye on a joint).
    """

    urdf: str
    ee_link: str
    arm_joints: tuple  # names of the joints the controller drives
    home: tuple  # joint angles the IK starts from (elbow up, flange down)
    camera_offset: tuple  # eMc translation (m)
    fixed_joint_values: tuple = ()  # (name, value) of other movable joints (fingers)


ARMS = {
    "xarm6": ArmSpec(
        urdf="xarm/xarm6_robot.urdf",
        ee_link="link6",
        arm_joints=("joint1", "joint2", "joint3", "joint4", "joint5", "joint6"),
        home=(0.0, -0.3, -1.2, 0.0, 1.5, 0.0),
        camera_offset=(0.0, 0.05, 0.02),
    ),
    "panda": ArmSpec(
        urdf="franka_panda/panda.urdf",
        ee_link="panda_hand",
        arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
        home=(0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785),
        camera_offset=(0.05, 0.0, 0.03),
        fixed_joint_values=(("panda_finger_joint1", 0.02), ("panda_finger_joint2", 0.02)),
    ),
}
