"""What the arm models read from a URDF: the joint tree (origins, axes, limits) and the collision geometry.

Parsed with the standard library's XML reader from the same file of
``pybullet_data`` that PyBullet loads, so that the numpy kinematics
(:mod:`vs_env.sim.arm_model`) and the simulator see one robot. URDF
conventions: a joint's ``<origin xyz rpy>`` places the joint frame (which is
the child link's frame) in the parent link's frame, with
``R = Rz(yaw) Ry(pitch) Rx(roll)``; ``<axis>`` is expressed in the joint frame.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["UrdfJoint", "UrdfRobot", "read_urdf", "mesh_pieces"]


@dataclass
class UrdfJoint:
    name: str
    type: str  # revolute | continuous | prismatic | fixed | ...
    parent: str
    child: str
    origin: np.ndarray  # (4, 4) child (joint) frame in the parent link frame
    axis: np.ndarray  # (3,) unit axis in the joint frame
    lower: float = -np.inf
    upper: float = np.inf
    effort: float = np.inf
    velocity: float = np.inf


@dataclass
class UrdfRobot:
    path: str
    root: str
    joints: dict  # name -> UrdfJoint
    child_joints: dict  # link name -> [joint names], in file order
    collisions: dict = field(default_factory=dict)  # link name -> [(linkMg (4, 4), (K, 3) vertices)] per piece


def _origin(el) -> np.ndarray:
    M = np.eye(4)
    if el is None:
        return M
    xyz = [float(x) for x in el.get("xyz", "0 0 0").split()]
    rpy = [float(x) for x in el.get("rpy", "0 0 0").split()]
    # Extrinsic x-y-z: R = Rz(y) Ry(p) Rx(r), the URDF convention.
    M[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    M[:3, 3] = xyz
    return M


def read_urdf(path: str) -> UrdfRobot:
    """The joint tree and collision geometry of the URDF at ``path`` (meshes resolved beside it)."""
    if not os.path.isfile(path):
        raise ValueError(f"urdf: no such file {path!r}")
    tree = ET.parse(path).getroot()
    base_dir = os.path.dirname(path)
    joints, child_joints, children = {}, {}, set()
    for j in tree.findall("joint"):
        axis_el, limit = j.find("axis"), j.find("limit")
        axis = np.array([float(x) for x in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()])
        nrm = np.linalg.norm(axis)
        jt = UrdfJoint(j.get("name"), j.get("type"), j.find("parent").get("link"), j.find("child").get("link"),
                       _origin(j.find("origin")), axis / nrm if nrm > 0 else axis)
        if limit is not None:
            for key in ("lower", "upper", "effort", "velocity"):
                if limit.get(key) is not None:
                    setattr(jt, key, float(limit.get(key)))
        joints[jt.name] = jt
        child_joints.setdefault(jt.parent, []).append(jt.name)
        children.add(jt.child)
    links = [link.get("name") for link in tree.findall("link")]
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ValueError(f"urdf: expected one root link in {path!r}, found {roots}")
    collisions = {}
    for link in tree.findall("link"):
        pieces = []
        for col in link.findall("collision"):
            linkMg = _origin(col.find("origin"))
            geom = col.find("geometry")
            for shape in geom:
                pieces.extend((linkMg, v) for v in _shape_vertices(shape, base_dir))
        if pieces:
            collisions[link.get("name")] = pieces
    return UrdfRobot(path, roots[0], joints, child_joints, collisions)


def _shape_vertices(shape, base_dir) -> list:
    """Vertices (in the geometry frame) of each convex piece of a collision shape."""
    if shape.tag == "mesh":
        name = shape.get("filename")
        if name.startswith("package://"):
            name = name[len("package://"):]
        scale = np.array([float(x) for x in shape.get("scale", "1 1 1").split()])
        return [v * scale for v in mesh_pieces(os.path.join(base_dir, name))]
    if shape.tag == "box":
        h = 0.5 * np.array([float(x) for x in shape.get("size").split()])
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return [corners * h]
    if shape.tag == "sphere":
        r, k = float(shape.get("radius")), np.arange(200) + 0.5  # a Fibonacci sphere of points
        z, a = 1.0 - 2.0 * k / 200, np.pi * (1.0 + 5 ** 0.5) * k
        rho = np.sqrt(1.0 - z * z)
        return [r * np.stack([rho * np.cos(a), rho * np.sin(a), z], 1)]
    if shape.tag == "cylinder":
        r, length = float(shape.get("radius")), float(shape.get("length"))
        a = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
        ring = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], 1)
        return [np.concatenate([ring + [0, 0, -length / 2], ring + [0, 0, length / 2]])]
    raise ValueError(f"urdf: unsupported collision geometry <{shape.tag}>")


def mesh_pieces(path: str) -> list:
    """The vertices of each object (``o``/``g`` group) of a Wavefront OBJ file: PyBullet makes one convex hull
    of each group of a URDF collision mesh, so the pieces are the hulls it collides with."""
    pieces, current = [], []
    with open(path) as f:
        for line in f:
            if line.startswith(("o ", "g ")):
                if current:
                    pieces.append(np.array(current))
                current = []
            elif line.startswith("v "):
                current.append([float(x) for x in line.split()[1:4]])
    if current:
        pieces.append(np.array(current))
    return pieces
