"""A thin facade over one private PyBullet client (in the manner of panda-gym's ``PyBullet``).

The facade owns its ``BulletClient`` in DIRECT mode (never the global
``pybullet`` module, so that several envs live in one process), names its
bodies, and is closed exactly once (``close`` is idempotent).
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import numpy as np

from vs_env.sim.kinematics import matrix_to_quat

__all__ = ["PyBullet"]


class PyBullet:
    """Simulator facade.

    Parameters
    ----------
    dt : float
        Control period (s). ``stepSimulation`` runs ``n_substeps`` physics
        steps of ``dt / n_substeps`` per control step (dynamic control only).
    n_substeps : int
        Physics sub-steps per control step; the default keeps the physics step
        at or below PyBullet's default 1/240 s.
    """

    def __init__(self, dt: float = 0.01, n_substeps: int | None = None):
        import pybullet
        import pybullet_data
        from pybullet_utils.bullet_client import BulletClient

        self._p = pybullet
        with _quiet_stdout():  # PyBullet prints "argv[0]=" on C stdout at every connection
            self.client = BulletClient(connection_mode=pybullet.DIRECT)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.n_substeps = int(n_substeps) if n_substeps else max(1, int(np.ceil(dt * 240.0 - 1e-9)))
        self.client.setTimeStep(dt / self.n_substeps)
        self.client.setGravity(0.0, 0.0, -9.81)
        self.bodies: dict[str, int] = {}

    # -- lifecycle ---------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self.client is None

    def close(self) -> None:
        """Disconnect the client; safe to call twice."""
        if self.client is not None:
            try:
                self.client.disconnect()
            except Exception:  # already gone (interpreter shutdown)
                pass
            # BulletClient.__del__ would disconnect again; mark it as done.
            self.client._client = -1
            self.client = None
            self.bodies = {}

    def __del__(self):
        self.close()

    # -- bodies ------------------------------------------------------------------------

    def load_urdf(self, name: str, file: str, wMb: np.ndarray, fixed_base: bool = True, flags: int = 0) -> int:
        pos, orn = pose_to_pybullet(wMb)
        uid = self.client.loadURDF(file, basePosition=pos, baseOrientation=orn, useFixedBase=fixed_base, flags=flags)
        self.bodies[name] = uid
        return uid

    def create_box(self, name: str, half_extents, wMb: np.ndarray, rgba=(0.8, 0.8, 0.8, 1.0), collision: bool = True) -> int:
        c = self.client
        vis = c.createVisualShape(c.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba))
        col = c.createCollisionShape(c.GEOM_BOX, halfExtents=list(half_extents)) if collision else -1
        pos, orn = pose_to_pybullet(wMb)
        uid = c.createMultiBody(0.0, col, vis, pos, orn)
        self.bodies[name] = uid
        return uid

    def create_compound(self, name: str, base_shape: dict, parts: list[dict], wMb: np.ndarray) -> int:
        """A fixed body made of a base shape and rigidly attached parts, each with its own colour.

        Each shape is a dict ``{"type": "box"|"cylinder", "half_extents" | "radius", "length",
        "rgba", "position", "orientation" (xyzw), "collision": bool}``; parts are placed in the body frame.
        """
        c = self.client

        def shapes(s):
            if s["type"] == "box":
                vis = c.createVisualShape(c.GEOM_BOX, halfExtents=list(s["half_extents"]), rgbaColor=list(s["rgba"]))
                col = c.createCollisionShape(c.GEOM_BOX, halfExtents=list(s["half_extents"])) if s.get("collision") else -1
            else:
                vis = c.createVisualShape(c.GEOM_CYLINDER, radius=s["radius"], length=s["length"], rgbaColor=list(s["rgba"]))
                col = c.createCollisionShape(c.GEOM_CYLINDER, radius=s["radius"], height=s["length"]) if s.get("collision") else -1
            return vis, col

        bvis, bcol = shapes(base_shape)
        link_vis, link_col, link_pos, link_orn = [], [], [], []
        for part in parts:
            v, cl = shapes(part)
            link_vis.append(v)
            link_col.append(cl)
            link_pos.append([float(x) for x in part["position"]])
            link_orn.append(list(part.get("orientation", (0.0, 0.0, 0.0, 1.0))))
        n = len(parts)
        pos, orn = pose_to_pybullet(wMb)
        uid = c.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=bcol,
            baseVisualShapeIndex=bvis,
            basePosition=pos,
            baseOrientation=orn,
            linkMasses=[0.0] * n,
            linkCollisionShapeIndices=link_col,
            linkVisualShapeIndices=link_vis,
            linkPositions=link_pos,
            linkOrientations=link_orn,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n,
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[c.JOINT_FIXED] * n,
            linkJointAxis=[[0.0, 0.0, 1.0]] * n,
        )
        self.bodies[name] = uid
        return uid

    def set_base_pose(self, name: str, wMb: np.ndarray) -> None:
        pos, orn = pose_to_pybullet(wMb)
        self.client.resetBasePositionAndOrientation(self.bodies[name], pos, orn)

    def step(self) -> None:
        for _ in range(self.n_substeps):
            self.client.stepSimulation()

    def contacts(self, name_a: str, name_b: str, max_penetration: float = 1e-4) -> list:
        """Contact points between two named bodies penetrating deeper than ``max_penetration``.

        Call :meth:`detect_collisions` first when bodies were moved by resets.
        """
        pts = self.client.getContactPoints(self.bodies[name_a], self.bodies[name_b])
        return [cp for cp in pts if cp[8] < -max_penetration]

    def detect_collisions(self) -> None:
        self.client.performCollisionDetection()

    def camera_image(self, width: int, height: int, view: list, projection: list) -> np.ndarray:
        """(H, W, 3) uint8 RGB image from TinyRenderer (CPU, deterministic)."""
        c = self.client
        _, _, rgba, _, _ = c.getCameraImage(
            width, height, viewMatrix=view, projectionMatrix=projection,
            renderer=c.ER_TINY_RENDERER, flags=c.ER_NO_SEGMENTATION_MASK, shadow=0,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]


def pose_to_pybullet(wMb: np.ndarray) -> tuple[list, tuple]:
    wMb = np.asarray(wMb, float)
    return [float(x) for x in wMb[:3, 3]], matrix_to_quat(wMb[:3, :3])


@contextmanager
def _quiet_stdout():
    """Silence the C-level stdout (file descriptor 1) for the duration of the block."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no real fd 1 (embedded interpreters)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
