"""The eye-in-hand arms in numpy, batched over a leading axis B: kinematics, DLS twist steps, IK, collisions.

Interface (every array batched: ``q`` is (B, n), poses (B, 4, 4), twists (B, 6))::

    arm = ArmModel("xarm6")            # or "panda"; wMb = base pose, wMo = board pose (None: no board)
    arm.n, arm.q_lower, arm.q_upper, arm.qd_max, arm.effort, arm.home
    arm.camera_pose(q)                 # wMc (B, 4, 4): OpenCV camera axes, eMc on the flange link
    arm.camera_jacobian(q)             # (B, 6, n) world-frame [J_v; J_w] of the camera centre
    arm.kinematics(q)                  # (wMc, J) in one pass; arm.frames_kinematics(arm.joint_frames(q)) the same
    arm.joint_velocities(q, wMc, twist_c, damping, J=None) # -> qdot, sigma_min, scale, (U, gain, Vt)
    arm.twist_step(q, wMc, twist_c, dt, damping, singular_threshold, J=None, return_jacobian=False)
                                       # -> q_new, wMc_new, reason (B,) int8: REASON_NAMES[reason] [, J_new]
    arm.ik(wMc_target, q_seed=None, margin=0.0)            # -> q (B, n), ok (B,)
    arm.reach(wMc_star, wMc0, margin)  # -> q_star, q0, why (B,) int8: REACH_WHY[why]
    arm.follows(wMc_path, q_seed)      # wMc_path (B, P, 4, 4) -> ok (B,)
    arm.path_joints_ok(wMc_path, q_seed, singular_threshold)  # -> ok, q_path, sigma_min
    arm.collides(q)                    # (B,) bool, see :mod:`vs_env.sim.arm_collision`

The rules (DLS, velocity scaling, Newton correction, limits, singularity, IK,
reach) live once, in :mod:`vs_env.sim.arm_dls` and :mod:`vs_env.sim.arm_ik`,
written against any object with ``camera_pose``, ``camera_jacobian`` and the
limit attributes: this model, or :class:`vs_env.sim.robots.Arm` (PyBullet's
forward kinematics, B = 1), so the scalar arm and the batch step by one rule.

Forward kinematics (docs/math.md, "Arm kinematics in numpy"): every joint of the
URDF tree from the root to ``ee_link`` is a constant transform (its origin), and
each driven revolute joint adds ``Rot(axis, q)``. Writing ``Rot(a, q) = A Rz(q) A^T``
with ``A e_z = a``, the constants fold into one ``C_k`` per driven joint:
``G_k = G_{k-1} C_k Rz(q_k)``, ``wMc = G_{n-1} E``; the Jacobian column of joint
k is ``[z_k x (p_c - o_k); z_k]`` with ``z_k, o_k`` the z axis and origin of ``G_k``.
Other movable joints (the Panda's fingers) are held at their spec values.
"""

from __future__ import annotations

import os

import numpy as np

from vs_env.sim import arm_dls, arm_ik
from vs_env.sim.arm_specs import ARMS
from vs_env.sim.arm_urdf import read_urdf

__all__ = ["ArmModel", "REASON_NAMES", "REACH_WHY"]

REASON_NAMES = arm_dls.REASON_NAMES
REACH_WHY = arm_ik.REACH_WHY
# The cyclic index shifts of a cross product: (a x b)_i = a_{i+1} b_{i+2} - a_{i+2} b_{i+1}.
_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def _z_to_axis(a) -> np.ndarray:
    """A rotation whose third column is the unit axis ``a`` (the identity for +z, exactly)."""
    A = np.eye(4)
    if np.allclose(a, (0.0, 0.0, 1.0), rtol=0, atol=1e-15):
        return A
    if np.allclose(a, (0.0, 0.0, -1.0), rtol=0, atol=1e-15):
        A[1, 1] = A[2, 2] = -1.0
        return A
    x = np.cross((0.0, 0.0, 1.0) if abs(a[2]) < 0.9 else (1.0, 0.0, 0.0), a)
    x /= np.linalg.norm(x)
    A[:3, 0], A[:3, 1], A[:3, 2] = x, np.cross(a, x), a
    return A


def _joint_motion(jt, value) -> np.ndarray:
    """The joint's transform at a fixed value (fingers): Rot(axis, value) or Trans(axis value)."""
    from scipy.spatial.transform import Rotation

    M = np.eye(4)
    if jt.type in ("revolute", "continuous"):
        M[:3, :3] = Rotation.from_rotvec(jt.axis * value).as_matrix()
    elif jt.type == "prismatic":
        M[:3, 3] = jt.axis * value
    return M


class ArmModel:
    """Numpy kinematics of an arm of :data:`vs_env.sim.arm_specs.ARMS`, see the module docstring.

    Parameters
    ----------
    name : "xarm6" | "panda"
    wMb : (4, 4) base pose in the world (default identity, as the envs load it).
    wMo : (4, 4) pose of the target board for :meth:`collides` (None: no board).
    """

    def __init__(self, name: str = "xarm6", wMb=None, wMo=None):
        import pybullet_data

        if name not in ARMS:
            raise ValueError(f"name: unknown arm {name!r}; valid choices: {', '.join(ARMS)}")
        self.name, self.spec = name, ARMS[name]
        spec = self.spec
        self.wMb = np.eye(4) if wMb is None else np.array(wMb, float)
        self.wMo = None if wMo is None else np.array(wMo, float)
        self.urdf = urdf = read_urdf(os.path.join(pybullet_data.getDataPath(), spec.urdf))
        fixed_values = dict(spec.fixed_joint_values)
        index = {jn: k for k, jn in enumerate(spec.arm_joints)}
        for jn in spec.arm_joints:
            if jn not in urdf.joints or urdf.joints[jn].type not in ("revolute", "continuous"):
                raise ValueError(f"arm_joints: {jn!r} is not a revolute joint of {spec.urdf}")
        # Depth-first over the tree: each link gets (k, kMl), its pose in the frame G_k of the last driven joint
        # above it (k = -1: the world, through wMb).
        frames = {urdf.root: (-1, self.wMb.copy())}
        C = [None] * len(spec.arm_joints)
        stack = [urdf.root]
        while stack:
            link = stack.pop()
            k, kMl = frames[link]
            for jn in urdf.child_joints.get(link, []):
                jt = urdf.joints[jn]
                if jn in index:
                    if index[jn] != k + 1:
                        raise ValueError(f"arm_joints: {jn!r} is not the next driven joint of a serial chain")
                    A = _z_to_axis(jt.axis)
                    C[k + 1] = kMl @ jt.origin @ A
                    frames[jt.child] = (k + 1, A.T.copy())
                else:
                    frames[jt.child] = (k, kMl @ jt.origin @ _joint_motion(jt, fixed_values.get(jn, 0.0)))
                stack.append(jt.child)
        if spec.ee_link not in frames or frames[spec.ee_link][0] != len(C) - 1:
            raise ValueError(f"ee_link: {spec.ee_link!r} is not below the last arm joint of {spec.urdf}")
        self.link_frames = frames
        self._C = np.array(C)  # (n, 4, 4)
        self._C_turn_c = self._C[..., :2].copy()  # [c_0, c_1]: the columns that cos(q) multiplies
        self._C_turn_s = np.stack([self._C[..., 1], -self._C[..., 0]], axis=-1)  # [c_1, -c_0]: sin(q)'s
        self._M = np.empty((0,) + self._C.shape)  # _frames' work array (never returned)
        eMc = np.eye(4)
        eMc[:3, 3] = spec.camera_offset
        self._E = frames[spec.ee_link][1] @ eMc  # camera in the frame of the last driven joint
        joints = [urdf.joints[jn] for jn in spec.arm_joints]
        self.n = len(joints)
        self.q_lower = np.array([j.lower for j in joints])
        self.q_upper = np.array([j.upper for j in joints])
        self.qd_max = np.array([j.velocity for j in joints])
        self.effort = np.array([j.effort for j in joints])
        self.home = np.array(spec.home, float)
        self._collision = None

    # -- kinematics ------------------------------------------------------------------------

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.n:
            raise ValueError(f"q: expected shape (B, {self.n}), got {q.shape}")
        if not np.isfinite(q).all():
            raise ValueError("q: joint angles must be finite")
        return q

    def joint_frames(self, q) -> np.ndarray:
        """(B, n, 4, 4) world poses ``G_k`` of the driven joints' frames (z = joint axis), after their rotation."""
        return self._frames(self._check_q(q))

    def _frames(self, q) -> np.ndarray:
        # joint_frames of trusted joints (the arm batch's state and the rules' own iterates): q is checked
        # once, where it enters (the public methods), not on every forward pass of a step.
        c, s = np.cos(q)[..., None, None], np.sin(q)[..., None, None]
        # C_k Rz(q_k): the first two columns turn, [c_0 c + c_1 s, c_1 c - c_0 s], the others stay. Both
        # turned columns are one product of the constant pairs [c_0, c_1] and [c_1, -c_0] (at B = 1 the
        # pass costs what its count of numpy calls does).
        M = self._M
        if len(M) != len(q):  # a work array of the last batch size, its constant columns written once
            self._M = M = np.empty((len(q), self.n, 4, 4))
            M[..., 2:] = self._C[..., 2:]
        M[..., :2] = self._C_turn_c * c + self._C_turn_s * s
        G = np.empty_like(M)
        Gk, Mk = G.swapaxes(0, 1), M.swapaxes(0, 1)  # joint-major views: Gk[k] is G[:, k]
        Gk[0] = Mk[0]
        for k in range(1, self.n):
            np.matmul(Gk[k - 1], Mk[k], out=Gk[k])
        return G

    def kinematics(self, q):
        """``(wMc, J)``: the camera pose (B, 4, 4) and its world-frame Jacobian (B, 6, n) ``[J_v; J_w]``."""
        return self.frames_kinematics(self.joint_frames(q))

    def frames_kinematics(self, G):
        """:meth:`kinematics` from the joint frames ``G`` (B, n, 4, 4) of :meth:`joint_frames` (a caller that
        keeps them, for the collision check, saves a pass)."""
        wMc = self._camera(G)
        z, d = G[:, :, :3, 2], wMc[:, None, :3, 3] - G[:, :, :3, 3]
        J = np.empty((len(G), 6, self.n))
        # z x d, its three rows at once: (z_1 d_2 - z_2 d_1, z_2 d_0 - z_0 d_2, z_0 d_1 - z_1 d_0).
        J[:, :3] = np.swapaxes(z[..., _NEXT] * d[..., _PREV] - z[..., _PREV] * d[..., _NEXT], 1, 2)
        J[:, 3:] = np.swapaxes(z, 1, 2)
        return wMc, J

    def _camera(self, G) -> np.ndarray:
        # One (4B, 4) x (4, 4) product: numpy's stacked matmul would make B small ones.
        return (G[:, -1].reshape(-1, 4) @ self._E).reshape(-1, 4, 4)

    def camera_pose(self, q) -> np.ndarray:
        """wMc (B, 4, 4) of joint angles (B, n)."""
        return self._camera(self.joint_frames(q))

    def _camera_pose(self, q) -> np.ndarray:
        # camera_pose of trusted joints (see _frames).
        return self._camera(self._frames(q))

    def camera_jacobian(self, q) -> np.ndarray:
        """(B, 6, n) world-frame Jacobian ``[J_v; J_w]`` of the camera centre."""
        return self.kinematics(q)[1]

    def link_poses(self, q, links) -> np.ndarray:
        """(B, L, 4, 4) world poses of the URDF frames of the named links."""
        G = self.joint_frames(q)
        out = np.empty((len(G), len(links), 4, 4))
        for i, name in enumerate(links):
            k, kMl = self.link_frames[name]
            out[:, i] = kMl if k < 0 else G[:, k] @ kMl
        return out

    # -- the rules (one place each: arm_dls, arm_ik, arm_collision) ------------------------

    def joint_velocities(self, q, wMc, twist_c, damping: float = 1e-3, J=None):
        """DLS joint velocities within the velocity limits: ``(qdot, sigma_min, scale, (U, gain, Vt))``
        (:func:`vs_env.sim.arm_dls.joint_velocities`); ``J`` the Jacobian at ``q`` if the caller has it."""
        q = self._check_q(q)
        wMc, twist_c = arm_dls.check_step_input(q, wMc, twist_c)
        return arm_dls.joint_velocities(wMc, self.camera_jacobian(q) if J is None else J, twist_c, damping, self.qd_max)

    def twist_step(self, q, wMc, twist_c, dt: float, damping: float = 1e-3, singular_threshold: float = 5e-3, J=None,
                   return_jacobian: bool = False):
        """:func:`vs_env.sim.arm_dls.twist_step`: ``(q_new, wMc_new, reason[, J_new])``."""
        q = self._check_q(q)
        wMc, twist_c = arm_dls.check_step_input(q, wMc, twist_c)
        return arm_dls.twist_step(self, q, wMc, twist_c, dt, damping, singular_threshold, J, return_jacobian)

    def ik(self, wMc_target, q_seed=None, margin: float = 0.0, max_iter: int = 200, tol: float = 1e-10):
        return arm_ik.solve_ik(self, wMc_target, q_seed, margin, max_iter, tol)

    def reach(self, wMc_star, wMc0, margin: float):
        return arm_ik.reach(self, wMc_star, wMc0, margin)

    def follows(self, wMc_path, q_seed):
        return arm_ik.follows(self, wMc_path, q_seed)

    def path_joints_ok(self, wMc_path, q_seed, singular_threshold: float = 5e-3):
        return arm_ik.path_joints_ok(self, wMc_path, q_seed, singular_threshold)

    @property
    def collision(self):
        """The capsule model (:class:`~vs_env.sim.arm_collision.ArmCollision`), fitted on first use."""
        if self._collision is None:
            from vs_env.sim.arm_collision import ArmCollision

            self._collision = ArmCollision(self, self.wMo)
        return self._collision

    def collides(self, q) -> np.ndarray:
        return self.collision.collides(self._check_q(q))
