"""The eye-in-hand arm as a batch of B camera carriers: the ``RobotBatch`` protocol over the numpy ``ArmModel``.

:class:`ArmBatch` is the vector env's arm (``arm_model="numpy"``, the ``-v2`` ids) and, at B = 1 through
:class:`ModelArm`, the single env's: both shells step, check and reset the arm by the same code, so a
sub-env and the single env agree to rounding. Its rules are :mod:`vs_env.sim.arm_dls` (DLS twist with the
velocity-limit scaling, the Newton-corrected kinematic step, joint limits, ``sigma_min``), :mod:`vs_env.sim.arm_ik`
(``reach`` at reset, IK along a plan) and :mod:`vs_env.sim.arm_collision` (link capsules and the camera housing
against the table and the board at ``wMo``); this module only keeps the state (joints ``q`` (B, n), the camera
poses and the Jacobians of the last forward-kinematics pass, reused by the next step and the collision check).

PyBullet stays out of the loop: ``control="dynamic"`` (its motors) is the single env's
:class:`~vs_env.sim.robots.Arm`; :class:`ModelArm` keeps a PyBullet body only to draw the external view.
"""

from __future__ import annotations

import numpy as np

from vs_env.sim import arm_dls, arm_ik
from vs_env.sim.arm_model import ArmModel
from vs_env.sim.robots import Arm, Robot

__all__ = ["ArmBatch", "ModelArm"]


class ArmBatch:
    """B arms on the numpy model (the :class:`~vs_env.sim.robots.RobotBatch` protocol, see the module docstring).

    Parameters
    ----------
    name : "xarm6" | "panda"
    num_envs : B
    wMo : (4, 4) board pose (the collision model's board; None: table only)
    damping, singular_threshold : as :class:`vs_env.sim.robots.Arm`
    codes : the caller's termination codes of ``arm_dls.REASON_NAMES`` (None, joint_limit, singularity), which
        :meth:`move` returns (the env's ``CODES``; default the reason indices themselves).
    """

    def __init__(self, name: str, num_envs: int, wMo=None, damping: float = 1e-3, singular_threshold: float = 5e-3,
                 codes=None):
        self.model = m = ArmModel(name, wMo=wMo)
        self.name, self.num_envs = name, int(num_envs)
        self.damping, self.singular_threshold = float(damping), float(singular_threshold)
        self._codes = np.arange(len(arm_dls.REASON_NAMES)) if codes is None else np.asarray(codes, np.int64)
        # The limit attributes arm_dls / arm_ik read from the arm they step.
        self.n, self.q_lower, self.q_upper, self.qd_max, self.home = m.n, m.q_lower, m.q_upper, m.qd_max, m.home
        self.q = np.tile(m.home, (self.num_envs, 1))
        self._G = m.joint_frames(self.q)
        self._wMc, self._J = m.frames_kinematics(self._G)
        self._frames = None  # the joint frames of the last kinematics() call (rows it was called on)
        self._hits = None  # collides() of the current joints, once per step

    # -- the arm protocol of arm_dls: the model's kinematics, keeping the last pass's joint frames -------

    # The joints here are the batch's state or arm_dls's iterates, never a caller's: the model's unchecked
    # passes (its public methods check q, where it enters).

    def camera_pose(self, q):
        return self.model._camera_pose(q)

    def camera_jacobian(self, q):
        return self.model.frames_kinematics(self.model._frames(q))[1]

    def kinematics(self, q):
        self._frames = G = self.model._frames(q)
        return self.model.frames_kinematics(G)

    # -- RobotBatch ------------------------------------------------------------------------------

    @property
    def wMc(self) -> np.ndarray:
        return self._wMc

    def step_rows(self, twist_c: np.ndarray, dt: float, rows) -> np.ndarray:
        """One kinematic step of the ``rows`` (a slice or an index) by camera twists ``twist_c`` (R, 6);
        their ``arm_dls`` reason codes (R,) int8."""
        self._frames, self._hits = None, None
        q, wMc, reason, J = arm_dls.twist_step(self, self.q[rows], self._wMc[rows], twist_c, dt, self.damping,
                                               self.singular_threshold, self._J[rows], return_jacobian=True)
        G = self._frames
        # The final pass covered every row unless some were singular (they keep their joints and frames).
        G = G if G is not None and len(G) == len(q) else self.model._frames(q)
        if isinstance(rows, slice) and rows == slice(None):  # every row: the step's fresh arrays are the state
            self.q, self._wMc, self._J, self._G = q, wMc, J, G
        else:
            self.q[rows], self._wMc[rows], self._J[rows], self._G[rows] = q, wMc, J, G
        return reason

    def move(self, twist_cols, dt: float, live: np.ndarray) -> np.ndarray:
        """Move the ``live`` arms by their camera twists (six (B,) columns); (B,) termination codes."""
        codes = np.zeros(self.num_envs, np.int64)
        rows = slice(None) if live.all() else np.flatnonzero(live)
        if isinstance(rows, slice) or rows.size:
            twist = np.stack([np.broadcast_to(c, (self.num_envs,)) for c in twist_cols], axis=1)
            codes[rows] = self._codes[self.step_rows(twist[rows], dt, rows)]
        return codes

    def collides(self) -> np.ndarray:
        """(B,) the capsule model at the current joints (:mod:`vs_env.sim.arm_collision`)."""
        if self._hits is None:
            self._hits = self.model.collision.collides(self.q, G=self._G, wMc=self._wMc)
        return self._hits

    def reach(self, wMc_star, wMc0, margin: float):
        """The scenario sampler's check of one draw (:func:`vs_env.sim.arm_ik.reach` on the model):
        ``({"q0", "q_star"}, None)`` or ``({}, why)``."""
        q_star, q0, why = arm_ik.reach(self.model, np.asarray(wMc_star, float)[None], np.asarray(wMc0, float)[None],
                                       margin)
        if why[0]:
            return {}, arm_ik.REACH_WHY[why[0]]
        return {"q0": q0[0], "q_star": q_star[0]}, None

    def reach_many(self, wMc_star, wMc0, margin: float) -> list:
        """:meth:`reach` of K draws in one IK batch (each row's answer is the one it gets alone,
        :func:`vs_env.sim.arm_ik.solve_ik`): a list of ``(state, why)``."""
        q_star, q0, why = arm_ik.reach(self.model, wMc_star, wMc0, margin)
        return [({"q0": q0[k], "q_star": q_star[k]}, None) if not why[k] else ({}, arm_ik.REACH_WHY[why[k]])
                for k in range(len(why))]

    def start(self, state: dict, wMc0=None, row: int | None = None) -> None:
        """Put row ``row`` (every row when None) at the reach's initial joints ``state["q0"]``."""
        rows = slice(None) if row is None else slice(row, row + 1)
        q = np.asarray(state["q0"], float).reshape(1, self.n)
        G = self.model.joint_frames(q)
        wMc, J = self.model.frames_kinematics(G)
        self.q[rows], self._G[rows], self._wMc[rows], self._J[rows] = q, G, wMc, J
        self._hits = None

    def truth(self) -> dict:
        return {"q": self.q.copy()}

    def plans_joints_ok(self, wMc_path, q_seed) -> np.ndarray:
        """(B',) whether each planned camera path (B', P, 4, 4) keeps the arm within its joint limits and
        ``sigma_min >= 2 singular_threshold`` (:func:`vs_env.sim.arm_ik.path_joints_ok`, IK seeded by ``q_seed``)."""
        return arm_ik.path_joints_ok(self.model, wMc_path, q_seed, self.singular_threshold)[0]


class ModelArm(Robot):
    """The single env's arm on the numpy model: an :class:`ArmBatch` of one row behind the single-robot interface
    (``apply_twist`` returns the termination name), so that it steps exactly as a sub-env of the vector env.

    ``body``: the PyBullet :class:`~vs_env.sim.robots.Arm` of the env's scene, posed at the model's joints only
    when a picture is drawn (:meth:`sync_body`); None without a scene.
    """

    view_offset = (0.9, -0.9, 0.8)

    def __init__(self, name: str, wMo=None, body=None, damping: float = 1e-3, singular_threshold: float = 5e-3):
        self.batch = ArmBatch(name, 1, wMo, damping, singular_threshold)
        self.name, self.control, self.body = name, "kinematic", body
        self.singular_threshold = float(singular_threshold)
        self._all = slice(None)

    @property
    def q(self) -> np.ndarray:
        return self.batch.q[0]

    @property
    def wMc(self) -> np.ndarray:
        return self.batch.wMc[0]

    def apply_twist(self, twist, dt: float):
        reason = self.batch.step_rows(np.asarray(twist, float).reshape(1, 6), dt, self._all)
        return arm_dls.REASON_NAMES[reason[0]]

    def collides(self) -> bool:
        return bool(self.batch.collides()[0])

    def reach(self, wMc_star, wMc0, margin):
        return self.batch.reach(wMc_star, wMc0, margin)

    def set_joints(self, q) -> None:
        self.batch.start({"q0": q})

    # The PyBullet arm's episode-state rules, on set_joints, q and wMc (one place: vs_env.sim.robots.Arm).
    start, snapshot, restore, truth = Arm.start, Arm.snapshot, Arm.restore, Arm.truth

    def plans_joints_ok(self, wMc_path, q_seed) -> np.ndarray:
        return self.batch.plans_joints_ok(wMc_path, q_seed)

    def sync_body(self) -> None:
        """Pose the PyBullet body at the model's joints (for the external view)."""
        if self.body is not None:
            self.body.set_joints(self.q)
