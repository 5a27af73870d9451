"""Robots that carry the camera: a kinematic free-flying camera and PyBullet arms.

Every robot exposes the camera pose ``wMc`` (OpenCV camera axes) and
``apply_twist(twist, dt)``, which moves the camera by the twist ``[v; w]``
expressed in the camera frame and returns ``None`` or a termination reason
(``"joint_limit"``, ``"singularity"``).

The arm maps the twist to joint velocities with damped least squares on the
camera Jacobian (``calculateJacobian`` at the camera point):

    qdot = J^T (J J^T + lambda^2 I)^-1 [wRc v; wRc w],

then scales ``qdot`` uniformly so that no joint exceeds its URDF velocity limit
(the camera keeps its direction of motion, slower), and
* ``control="kinematic"`` integrates ``q += qdot dt``, corrects it with one
  Newton step toward the pose ``wMc exp(dt [v; w]^)`` of the constant twist
  (reusing the step's Jacobian), and sets the joints (``resetJointState``):
  near exact (relative twist error ~1e-5 at dt = 10 ms) and fast;
* ``control="dynamic"`` commands PyBullet velocity motors (URDF effort limits)
  and runs ``stepSimulation``.
A joint leaving its URDF position range is clamped and ends the episode
(``joint_limit``); ``sigma_min(J) < singular_threshold`` ends it too
(``singularity``).

These rules, and the IK of the reset, are written once, batched, in
:mod:`vs_env.sim.arm_dls` and :mod:`vs_env.sim.arm_ik`; :class:`Arm` runs them at
B = 1 on PyBullet's forward kinematics and Jacobian (its ``camera_pose`` and
``camera_jacobian``), the numpy :class:`~vs_env.sim.arm_model.ArmModel` on its own.
PyBullet stays the arm's body: rendering, the external view, contacts and
``control="dynamic"``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from vs_env.geometry.se3 import inverse_pose, make_pose
from vs_env.sim.arm_specs import ARMS, ArmSpec
from vs_env.sim import arm_dls, arm_ik
from vs_env.sim.kinematics import (ARRAY_OPS, compose_columns, pose_columns, pose_from_columns, pose_from_pybullet,
                                   se3_exp_columns, twist_exp_fast)

__all__ = ["Robot", "FreeCamera", "RobotBatch", "Arm", "ArmSpec", "ARMS", "ROBOTS"]

ROBOTS = ("xarm6", "panda", "free")


class Robot:
    """A camera carrier: what the env asks of it, so that the env never checks which robot it has."""

    name: str
    #: Where the external view of ``render()`` looks from, relative to the target (m).
    view_offset = (0.7, -0.7, 0.9)

    @property
    def wMc(self) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def apply_twist(self, twist: np.ndarray, dt: float):  # pragma: no cover - interface
        raise NotImplementedError

    def collides(self) -> bool:
        return False

    def reach(self, wMc_star: np.ndarray, wMc0: np.ndarray, margin: float) -> tuple[dict, str | None]:
        """``(state, None)`` when both camera poses are reachable, else ``({}, why)``; ``state`` is what
        :meth:`start` needs to put the camera at ``wMc0``."""
        return {}, None

    def start(self, state: dict, wMc0: np.ndarray) -> None:
        """Put the camera at the episode's initial pose."""
        raise NotImplementedError  # pragma: no cover - interface

    def snapshot(self) -> dict:
        """The state that :meth:`restore` needs to continue an episode (pickling)."""
        return {"wMc": self.wMc.copy()}

    def restore(self, snap: dict) -> None:
        raise NotImplementedError  # pragma: no cover - interface

    def truth(self) -> dict:
        """Robot-specific ground truth for ``info["ground_truth"]`` (the arm's joints)."""
        return {}

    def follows(self, wMc_path) -> bool | None:
        """Whether IK along a camera path stays within the joint limits (None: no joints to limit)."""
        return None


class FreeCamera(Robot):
    """A kinematic free-flying camera: ``wMc <- wMc exp(dt [v; w]^)``, exact for a constant twist.

    ``FreeCamera()`` is one camera (the single env); ``FreeCamera(num_envs=B)`` is B of them, with the
    batched protocol of the vector env (:class:`RobotBatch`): ``wMc`` (B, 4, 4), ``move``, ``collides``,
    ``start(state, wMc0, row)`` and ``truth``.
    """

    name = "free"

    def __init__(self, num_envs: int | None = None):
        self.num_envs = num_envs
        self._wMc = np.eye(4) if num_envs is None else np.broadcast_to(np.eye(4), (num_envs, 4, 4)).copy()

    @property
    def wMc(self) -> np.ndarray:
        return self._wMc

    def set_pose(self, wMc: np.ndarray) -> None:
        self._wMc = np.array(wMc, dtype=float)

    def start(self, state: dict, wMc0: np.ndarray, row: int | None = None) -> None:
        if row is None:
            self.set_pose(wMc0)
        else:
            self._wMc[row] = wMc0

    def restore(self, snap: dict) -> None:
        self.set_pose(snap["wMc"])

    def apply_twist(self, twist, dt: float):
        self._wMc = self._wMc @ twist_exp_fast(twist[:3], twist[3:], dt)
        return None

    def move(self, twist_cols, dt: float, live: np.ndarray) -> np.ndarray:
        """Batched: move the ``live`` cameras by their twists (six (B,) columns); the reason codes (0: none)."""
        e = se3_exp_columns(twist_cols[:3], twist_cols[3:], dt, ARRAY_OPS)
        wMc = pose_from_columns(compose_columns(pose_columns(self._wMc, ARRAY_OPS), e), ARRAY_OPS)
        self._wMc = wMc if live.all() else np.where(live[:, None, None], wMc, self._wMc)
        return np.zeros(self.num_envs, np.int64)

    def collides(self):
        return False if self.num_envs is None else np.zeros(self.num_envs, bool)


class RobotBatch(Protocol):
    """The batched robot protocol of the vector env (the free camera now; an arm batch over ``ArmModel`` next).

    * ``wMc``: (B, 4, 4) camera poses;
    * ``move(twist_cols, dt, live) -> (B,) int``: move the live rows by their camera twists (six (B,)
      columns, camera frame); the codes of ``vs_env.envs.task.CODES`` (0, ``joint_limit``, ``singularity``);
    * ``collides() -> (B,) bool``: the robot's own collisions (links against table and target);
    * ``reach(wMc_star, wMc0, margin) -> (state, why)`` per row (the scenario sampler's check), and
      ``start(state, wMc0, row)`` to put row ``row`` there;
    * ``truth() -> dict`` of (B, ...) arrays for ``info["ground_truth"]`` (the arm's joints ``q``).
    """

    num_envs: int
    wMc: np.ndarray

    def move(self, twist_cols, dt: float, live: np.ndarray) -> np.ndarray: ...

    def collides(self) -> np.ndarray: ...

    def reach(self, wMc_star: np.ndarray, wMc0: np.ndarray, margin: float) -> tuple[dict, str | None]: ...

    def start(self, state: dict, wMc0: np.ndarray, row: int | None = None) -> None: ...

    def truth(self) -> dict: ...


class Arm(Robot):
    """An eye-in-hand arm of pybullet_data (xArm6 or Franka Panda), see the module docstring.

    Parameters
    ----------
    sim : :class:`~vs_env.sim.pybullet_sim.PyBullet`
    name : "xarm6" | "panda"
    control : "kinematic" | "dynamic"
    damping : DLS damping lambda (default 1e-3: relative twist error lambda^2/sigma^2 ~ 1e-6 away from singularities).
    singular_threshold : smallest singular value of the 6xn camera Jacobian (m or rad per rad) below which
        the arm is declared singular (default 5e-3).
    """

    def __init__(self, sim, name: str = "xarm6", control: str = "kinematic", wMb=None, damping: float = 1e-3,
                 singular_threshold: float = 5e-3, capsules=None):
        self.sim, self.name, self.control = sim, name, control
        # ``capsules``: the board pose wMo of the numpy capsule model (vs_env.sim.arm_collision) that then
        # replaces PyBullet's contact query in collides() (arm_model="numpy"); None: PyBullet's contacts.
        self._capsules = None
        if capsules is not None:
            from vs_env.sim.arm_model import ArmModel

            self._capsules = ArmModel(name, wMb=wMb, wMo=capsules)
        self.spec = spec = ARMS[name]
        self.damping, self.singular_threshold = float(damping), float(singular_threshold)
        c = sim.client
        self.uid = sim.load_urdf("robot", spec.urdf, np.eye(4) if wMb is None else wMb, fixed_base=True)
        names, movable, lower, upper, vmax, effort = {}, [], [], [], [], []
        link_index = None
        for j in range(c.getNumJoints(self.uid)):
            info = c.getJointInfo(self.uid, j)
            names[info[1].decode()] = j
            if info[12].decode() == spec.ee_link:
                link_index = j
            if info[2] != c.JOINT_FIXED:
                movable.append(j)
        if link_index is None:
            raise ValueError(f"link {spec.ee_link!r} not found in {spec.urdf}")
        self.ee_index = link_index
        self.movable = movable  # every non-fixed joint, the columns of calculateJacobian
        self.joints = [names[n] for n in spec.arm_joints]
        self.cols = [movable.index(j) for j in self.joints]
        # A slice when the arm's columns are contiguous (always here): fancy indexing costs 5 us a step.
        contiguous = self.cols == list(range(self.cols[0], self.cols[0] + len(self.cols)))
        self._col_index = slice(self.cols[0], self.cols[-1] + 1) if contiguous else self.cols
        for j in self.joints:
            info = c.getJointInfo(self.uid, j)
            lower.append(info[8]), upper.append(info[9]), effort.append(info[10]), vmax.append(info[11])
        self.q_lower, self.q_upper = np.array(lower), np.array(upper)
        self.qd_max, self.effort = np.array(vmax), np.array(effort)
        self.n = len(self.joints)
        self.home = np.array(spec.home, float)
        self._fixed = {names[n]: v for n, v in spec.fixed_joint_values}
        for j, v in self._fixed.items():
            c.resetJointState(self.uid, j, v)
        # getLinkState's URDF link frame comes back rounded to float32, its centre-of-mass pose in
        # double precision: the camera pose is composed from the latter, wMc = wMcom comMc.
        # calculateJacobian takes its point in the URDF link frame (checked against finite
        # differences of the forward kinematics in tests/test_sim.py).
        ls = c.getLinkState(self.uid, self.ee_index)
        linkMcom = pose_from_pybullet(ls[2], ls[3])
        eMc = make_pose(np.eye(3), spec.camera_offset)
        self.comMc = inverse_pose(linkMcom) @ eMc
        self._local = [float(x) for x in eMc[:3, 3]]
        # Bound client functions: BulletClient.__getattr__ costs a microsecond per call.
        self._reset_states = c.resetJointStatesMultiDof
        self._link_state = c.getLinkState
        self._jacobian = c.calculateJacobian
        self._joint_states = c.getJointStates
        self._motor = c.setJointMotorControlArray
        self._q_all = [0.0] * len(movable)
        for j, v in self._fixed.items():
            self._q_all[movable.index(j)] = v
        self._zeros = [0.0] * len(movable)
        self.q = np.array(spec.home, float)
        self.set_joints(self.q)

    view_offset = (0.9, -0.9, 0.8)

    # -- what the env asks ---------------------------------------------------------------

    def reach(self, wMc_star, wMc0, margin):
        """IK at the desired pose, then at the initial one seeded by it, both ``margin`` inside the limits and
        clear of the table and target (:func:`vs_env.sim.arm_ik.reach`, PyBullet's contacts)."""
        q_star, q0, why = arm_ik.reach(self, np.asarray(wMc_star, float)[None], np.asarray(wMc0, float)[None], margin)
        if why[0]:
            return {}, arm_ik.REACH_WHY[why[0]]
        return {"q0": q0[0], "q_star": q_star[0]}, None

    def start(self, state, wMc0):
        self.set_joints(state["q0"])

    def snapshot(self):
        """The joints, and with ``control="dynamic"`` PyBullet's state of every movable joint (angle and
        velocity, the fingers too): the motors integrate from the velocities, so angles alone drift."""
        snap = {"wMc": self.wMc.copy(), "q": self.q.copy()}
        if self.control == "dynamic":
            snap["joint_states"] = [tuple(s[:2]) for s in self._joint_states(self.uid, self.movable)]
        return snap

    def restore(self, snap):
        self.set_joints(snap["q"])
        if "joint_states" in snap:
            for j, (angle, rate) in zip(self.movable, snap["joint_states"]):
                self.sim.client.resetJointState(self.uid, j, angle, rate)
            self._update_pose()

    def truth(self):
        return {"q": self.q.copy()}

    def follows(self, wMc_path):
        """IK along the path, each pose seeded by the previous answer (:func:`vs_env.sim.arm_ik.follows`);
        the arm is left where it was."""
        q_before = self.q.copy()
        ok = bool(arm_ik.follows(self, np.asarray(wMc_path, float)[None], q_before[None])[0])
        self.set_joints(q_before)
        return ok

    # -- state -------------------------------------------------------------------------

    def set_joints(self, q) -> None:
        q = np.asarray(q, float)
        self.q = q.copy()
        self._reset_states(self.uid, self.joints, [[x] for x in q.tolist()])
        self._update_pose()

    def _update_pose(self) -> None:
        ls = self._link_state(self.uid, self.ee_index, computeForwardKinematics=True)
        self._wMc = pose_from_pybullet(ls[0], ls[1]) @ self.comMc

    @property
    def wMc(self) -> np.ndarray:
        return self._wMc

    def jacobian(self, q=None) -> np.ndarray:
        """(6, n) world-frame Jacobian [J_v; J_w] of the camera centre w.r.t. the arm joints."""
        q = self.q if q is None else q
        qa = self._q_all
        for i, c in enumerate(self.cols):
            qa[c] = float(q[i])
        Jv, Jw = self._jacobian(self.uid, self.ee_index, self._local, qa, self._zeros, self._zeros)
        return np.array((Jv, Jw)).reshape(6, -1)[:, self._col_index]

    # -- the batched protocol of vs_env.sim.arm_dls / arm_ik, on PyBullet's kinematics ------------------

    def camera_pose(self, q) -> np.ndarray:
        """(B, 4, 4) camera poses of joint angles (B, n); the PyBullet body is left at the last row."""
        if len(q) == 1:
            self.set_joints(q[0])
            return self._wMc[None]
        out = np.empty((len(q), 4, 4))
        for i in range(len(q)):
            self.set_joints(q[i])
            out[i] = self._wMc
        return out

    def camera_jacobian(self, q) -> np.ndarray:
        """(B, 6, n) world-frame camera Jacobians of joint angles (B, n) (``calculateJacobian``)."""
        if len(q) == 1:
            return self.jacobian(q[0])[None]
        out = np.empty((len(q), 6, self.n))
        for i in range(len(q)):
            out[i] = self.jacobian(q[i])
        return out

    # -- the twist ---------------------------------------------------------------------

    def joint_velocities(self, twist_c):
        """DLS joint velocities for a camera twist, with the velocity limits applied
        (:func:`vs_env.sim.arm_dls.joint_velocities` at the current joints).

        Returns ``(qdot, sigma_min, scale, factors)``: ``scale <= 1`` is the uniform factor the
        velocity limits imposed on the twist, and ``factors`` ``(U, gain, Vt)``, the damped inverse of J.
        """
        twist_c = np.asarray(twist_c, float)
        qdot, sigma_min, scale, (U, gain, Vt) = arm_dls.joint_velocities(
            self._wMc[None], self.jacobian()[None], twist_c[None], self.damping, self.qd_max)
        return qdot[0], float(sigma_min[0]), float(scale[0]), (U[0], gain[0], Vt[0])

    def apply_twist(self, twist, dt: float):
        if self.control == "kinematic":
            _, _, reason = arm_dls.twist_step(self, self.q[None], self._wMc[None], np.asarray(twist, float)[None], dt,
                                              self.damping, self.singular_threshold)
            return arm_dls.REASON_NAMES[reason[0]]
        qdot, sigma_min, _, _ = self.joint_velocities(twist)
        if sigma_min < self.singular_threshold:
            return "singularity"
        self._motor(self.uid, self.joints, self.sim.client.VELOCITY_CONTROL,
                    targetVelocities=qdot.tolist(), forces=self.effort.tolist())
        self.sim.step()
        self.q = np.array([s[0] for s in self._joint_states(self.uid, self.joints)])
        self._update_pose()
        if np.any(self.q < self.q_lower - 1e-3) or np.any(self.q > self.q_upper + 1e-3):
            return "joint_limit"
        return None

    def collides(self, q=None):
        """Arm links (beyond the base) touching the table or the target (PyBullet's contacts, deeper than
        0.1 mm): a bool at the current joints, or (B,) bool of joint angles (B, n) (the arm is left at the
        last row)."""
        if self._capsules is not None:
            hits = self._capsules.collides(self.q[None] if q is None else q)
            return bool(hits[0]) if q is None else hits
        if q is None:
            return self._touches()
        out = np.empty(len(q), bool)
        for i in range(len(q)):
            self.set_joints(q[i])
            out[i] = self._touches()
        return out

    def _touches(self) -> bool:
        sim = self.sim
        sim.detect_collisions()
        for other in ("table", "target"):
            if other in sim.bodies and any(cp[3] > 0 for cp in sim.contacts("robot", other)):
                return True
        return False

    # -- inverse kinematics ------------------------------------------------------------

    def solve_ik(self, wMc_target: np.ndarray, q_seed=None, max_iter: int = 200, tol: float = 1e-10,
                 limit_margin: float = 0.0):
        """Joint angles that put the camera at ``wMc_target``, or None.

        Damped Newton iterations on the pose error (position, rotation vector),
        from ``q_seed`` (default: home). The answer is accepted only when the
        forward kinematics gives the pose back (position and rotation errors
        below 1e-9 m / rad) inside the URDF joint ranges shrunk by
        ``limit_margin`` (rad). The arm is left at the answer (or at its last iterate).
        """
        seed = None if q_seed is None else np.asarray(q_seed, float)[None]
        q, ok = arm_ik.solve_ik(self, np.asarray(wMc_target, float)[None], seed, limit_margin, max_iter, tol)
        return q[0] if ok[0] else None
