"""Targets: the 3D features (points, and lines) and the PyBullet body that carries them.

Every target lives in its object frame o: a square board in the plane z_o = 0
(its front face), facing +z_o. The features sit on thin coloured discs (points)
and bars (lines) whose top faces are at ``z_o = FEATURE_HEIGHT``; each feature
has its own hue so that the rendered mode matches detections by colour.

| name         | points                               | reference plane (``on_plane``)     |
|--------------|--------------------------------------|------------------------------------|
| ``square4``  | 4 corners of a 12 cm square          | all                                |
| ``plane8``   | 8 coplanar marks, no symmetry        | all                                |
| ``nonplanar9`` | 3x3 grid, 6 marks raised on posts  | 3 board marks: the virtual plane of the seed's Section 8.3 |
| ``lines4``   | 4 inner corners + 4 bars (lines)     | all                                |
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from vs_env._checks import check_choice

__all__ = ["Target", "make_target", "TARGETS", "FEATURE_HEIGHT"]

TARGETS = ("square4", "plane8", "nonplanar9", "lines4")

#: Height of the discs' and bars' top faces above the board (m): they are 1 mm thick.
FEATURE_HEIGHT = 0.001
BOARD_HALF = 0.11  # half side of the board (m)
BOARD_THICKNESS = 0.005
DISC_RADIUS = 0.008
BAR_HALF_WIDTH = 0.004
#: Radius of the camera housing (m), for collisions with the board.
CAMERA_RADIUS = 0.015


@dataclass
class Target:
    """Features of a target in its object frame.

    Attributes
    ----------
    points : (N, 3) disc centres (top faces), metres.
    on_plane : (N,) bool, the reference plane given to the planner.
    plane_point, plane_normal : a point of the reference plane and its unit normal (object frame).
    line_ends : (M, 2, 3) bar end points (the 3D lines), empty without lines.
    post_heights : (N,) height of the post under each raised disc (0 for board marks).
    hues : (N + M,) colour hue in [0, 1) of each disc, then of each bar.
    """

    name: str
    points: np.ndarray
    on_plane: np.ndarray
    plane_point: np.ndarray
    plane_normal: np.ndarray
    line_ends: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    post_heights: np.ndarray | None = None
    hues: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.points)
        if self.post_heights is None:
            self.post_heights = np.zeros(n)
        if self.hues is None:
            k = n + len(self.line_ends)
            # Evenly spread hues; the order interleaves far-apart hues for neighbouring features.
            self.hues = ((np.arange(k) * 7) % k) / k

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_lines(self) -> int:
        return len(self.line_ends)

    @property
    def rgba(self) -> np.ndarray:
        """(N + M, 4) saturated colours of the discs, then the bars."""
        return np.array([[*colorsys.hsv_to_rgb(h, 1.0, 1.0), 1.0] for h in self.hues])

    def plane_distance(self, cMo: np.ndarray) -> float:
        """d*: distance from the camera centre to the reference plane (camera at pose cMo)."""
        oMc_t = -cMo[:3, :3].T @ cMo[:3, 3]
        return float(abs(self.plane_normal @ (oMc_t - self.plane_point)))


def camera_housing_hits_board(c_o, radius: float = CAMERA_RADIUS) -> bool:
    """Whether the camera housing (a sphere of ``radius`` at ``c_o``, object frame) overlaps the board slab."""
    x, y, z = float(c_o[0]), float(c_o[1]), float(c_o[2])
    r = radius
    return abs(x) < BOARD_HALF + r and abs(y) < BOARD_HALF + r and -BOARD_THICKNESS - r < z < FEATURE_HEIGHT + r


def camera_housing_hits_board_batch(c_o: np.ndarray, radius: float = CAMERA_RADIUS) -> np.ndarray:
    """:func:`camera_housing_hits_board` of (B, 3) camera centres in the object frame: (B,) bool."""
    r = radius
    return ((np.abs(c_o[:, 0]) < BOARD_HALF + r) & (np.abs(c_o[:, 1]) < BOARD_HALF + r)
            & (c_o[:, 2] > -BOARD_THICKNESS - r) & (c_o[:, 2] < FEATURE_HEIGHT + r))


def make_target(name: str) -> Target:
    check_choice(name, TARGETS, "target")
    h = FEATURE_HEIGHT
    up = np.array([0.0, 0.0, 1.0])
    origin = np.array([0.0, 0.0, h])
    if name == "square4":
        a = 0.06
        pts = np.array([[-a, -a, h], [a, -a, h], [a, a, h], [-a, a, h]])
        return Target(name, pts, np.ones(4, bool), origin, up)
    if name == "plane8":
        xy = [(-0.07, -0.07), (0.07, -0.07), (0.07, 0.07), (-0.07, 0.07), (0.0, -0.04), (0.04, 0.01), (-0.01, 0.045), (-0.045, -0.005)]
        pts = np.array([[x, y, h] for x, y in xy])
        return Target(name, pts, np.ones(8, bool), origin, up)
    if name == "nonplanar9":
        a = 0.06
        heights = np.array([0.0, 0.04, 0.0, 0.02, 0.05, 0.03, 0.0, 0.06, 0.01])
        xy = [(x, y) for y in (-a, 0.0, a) for x in (-a, 0.0, a)]
        pts = np.array([[x, y, z + h] for (x, y), z in zip(xy, heights)])
        # The three board marks (two corners and the opposite corner of the first row) are not collinear.
        on_plane = heights == 0.0
        return Target(name, pts, on_plane, origin, up, post_heights=heights)
    # lines4: four bars on the sides of an irregular quadrilateral, and four inner discs.
    a = 0.04
    pts = np.array([[-a, -a, h], [a, -a, h], [a, a, h], [-a, a, h]])
    C = np.array([[-0.085, -0.075], [0.08, -0.085], [0.09, 0.08], [-0.075, 0.085]])
    ends = []
    for i in range(4):
        p, q = C[i], C[(i + 1) % 4]
        # Shorten the bars so that they do not overlap at the corners (each is matched by colour).
        p2, q2 = p + 0.12 * (q - p), q - 0.12 * (q - p)
        ends.append([[p2[0], p2[1], h], [q2[0], q2[1], h]])
    return Target(name, pts, np.ones(4, bool), origin, up, line_ends=np.array(ends))


def build_target_body(sim, target: Target, wMo: np.ndarray) -> int:
    """Create the target in the simulator: a light-grey board, grey posts, coloured discs and bars.

    Only the board collides (the features are 1 mm decorations on it).
    """
    import math

    rgba = target.rgba
    board = {
        "type": "box",
        "half_extents": (BOARD_HALF, BOARD_HALF, BOARD_THICKNESS / 2),
        "rgba": (0.85, 0.85, 0.85, 1.0),
        "collision": True,
    }
    parts = []
    # Part positions are relative to the base's centre (the board's centre, half a thickness below z_o = 0).
    dz = BOARD_THICKNESS / 2
    for i, (P, post) in enumerate(zip(target.points, target.post_heights)):
        if post > 0:
            parts.append({"type": "cylinder", "radius": 0.004, "length": post, "rgba": (0.5, 0.5, 0.5, 1.0),
                          "position": (P[0], P[1], post / 2 + dz)})
        parts.append({"type": "cylinder", "radius": DISC_RADIUS, "length": FEATURE_HEIGHT, "rgba": tuple(rgba[i]),
                      "position": (P[0], P[1], P[2] - FEATURE_HEIGHT / 2 + dz)})
    for j, (A, B) in enumerate(target.line_ends):
        mid, d = 0.5 * (A + B), B - A
        yaw = math.atan2(d[1], d[0])
        parts.append({
            "type": "box",
            "half_extents": (0.5 * float(np.linalg.norm(d[:2])), BAR_HALF_WIDTH, FEATURE_HEIGHT / 2),
            "rgba": tuple(rgba[target.n_points + j]),
            "position": (mid[0], mid[1], mid[2] - FEATURE_HEIGHT / 2 + dz),
            "orientation": (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
        })
    wMb = wMo.copy()
    wMb[:3, 3] = wMo[:3, 3] - wMo[:3, 2] * dz
    return sim.create_compound("target", board, parts, wMb)


def build_table(sim, half=(0.7, 0.7, 0.02)) -> int:
    """A dark, unsaturated table whose top is the world plane z = 0."""
    wMb = np.eye(4)
    wMb[2, 3] = -half[2]
    return sim.create_box("table", half, wMb, rgba=(0.35, 0.33, 0.3, 1.0))
