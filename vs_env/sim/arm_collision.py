"""The arm's collision model in numpy, batched: link capsules against the table and the target board, and the
camera housing against both.

**What is checked** (``collides(q)``, (B,) bool, True when any of these holds):

* every capsule of the links that joint 2 and beyond move (for the Panda also the hand and the fingers, held at
  their spec opening) against the table, the plane ``z = 0`` (its top face; the table is wider than either
  arm's reach): signed distance ``min(z_a, z_b) - r``;
* the same capsules against the target board, the slab ``|x_o|, |y_o| <= BOARD_HALF``,
  ``-BOARD_THICKNESS <= z_o <= 0`` of the object frame at ``wMo`` (its 1 mm features are decorations, as in
  PyBullet): signed distance ``dist(segment, box) - r``, the exact segment-box distance;
* the camera housing (a sphere of ``CAMERA_RADIUS`` at the camera centre) against the board,
  :func:`vs_env.sim.targets.camera_housing_hits_board_batch` (the rule the envs already apply), and against the
  table (``z_c < CAMERA_RADIUS``).

A link touches when its signed distance is below ``-CONTACT_DEPTH`` (0.1 mm), the depth
:meth:`vs_env.sim.robots.Arm.collides` asks of PyBullet's contacts. The base and the first link (which only
turns about the vertical axis on the base) are not checked, as in PyBullet's check.

**The capsules** are fitted to the URDF collision geometry: one per convex piece (an ``o``/``g`` group of
the collision OBJ, which PyBullet turns into one convex hull each), enclosing all its vertices: the axis is
the axis through its centroid, of the three principal axes and 400 directions spread over the sphere, that
gives the least capsule volume; the radius the largest distance of a vertex from that axis, and the end points
the shortest segment for which every vertex lies within the radius (``a = min_i t_i + s_i``, ``b = max_i t_i - s_i``, ``s_i = sqrt(r^2 - d_i^2)``
for a vertex at axial ``t_i`` and radial ``d_i``). Enclosing makes the model conservative: it reports some
contacts PyBullet's hulls do not have, never misses one of a hull's vertices.
"""

from __future__ import annotations

import numpy as np

from vs_env.sim.targets import BOARD_HALF, BOARD_THICKNESS, CAMERA_RADIUS, camera_housing_hits_board_batch

__all__ = ["ArmCollision", "fit_capsule", "segment_box_distance", "CONTACT_DEPTH"]

#: Penetration (m) beyond which a link touches: PyBullet contacts deeper than this count in robots.Arm.collides.
CONTACT_DEPTH = 1e-4
#: Candidate axes besides the principal ones when fitting a capsule (the least-volume one is kept).
FIT_DIRECTIONS = 400
#: Board distances are exact within this band (m) of contact, lower bounds beyond (all ``collides`` needs).
EXACT_BAND = 0.05
#: The board slab in its object frame: ``|x_o|, |y_o| <= BOARD_HALF``, ``-BOARD_THICKNESS <= z_o <= 0``.
_BOARD_LO = np.array([-BOARD_HALF, -BOARD_HALF, -BOARD_THICKNESS])
_BOARD_HI = np.array([BOARD_HALF, BOARD_HALF, 0.0])
_BOARD_LO.setflags(write=False), _BOARD_HI.setflags(write=False)


def _capsules_along(X, U):
    """The enclosing capsules of centred vertices ``X`` (K, 3) with axes ``U`` (A, 3) through their centroid:
    ``(ta, tb, r)`` (A,) each, end points at ``ta u`` and ``tb u``."""
    t = X @ U.T  # (K, A)
    d2 = np.maximum(np.sum(X * X, axis=1)[:, None] - t * t, 0.0)
    r = np.sqrt(d2.max(axis=0))
    s = np.sqrt(np.maximum(r * r - d2, 0.0))
    ta, tb = np.min(t + s, axis=0), np.max(t - s, axis=0)
    # Short and fat: a sphere at the middle, grown to hold every vertex.
    fat = ta > tb
    mid = 0.5 * (ta + tb)
    r = np.where(fat, np.sqrt(np.max(d2 + (t - mid) ** 2, axis=0)), r)
    return np.where(fat, mid, ta), np.where(fat, mid, tb), r


def _directions(n: int = FIT_DIRECTIONS) -> np.ndarray:
    """``n`` unit vectors spread over a half sphere (a Fibonacci lattice): the candidate capsule axes."""
    k = np.arange(n) + 0.5
    z = 1.0 - k / n
    a = np.pi * (1.0 + 5 ** 0.5) * k
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(a), rho * np.sin(a), z], 1)


def fit_capsule(V: np.ndarray):
    """The enclosing capsule ``(a (3,), b (3,), r)`` of vertices ``V`` (K, 3) (module docstring): of the
    principal axis and ``FIT_DIRECTIONS`` other axes through the centroid, the one of least volume."""
    m = V.mean(axis=0)
    X = V - m
    U = np.concatenate([np.linalg.eigh(X.T @ X)[1].T, _directions()])
    ta, tb, r = _capsules_along(X, U)
    i = int(np.argmin(r * r * ((tb - ta) + 4.0 * r / 3.0)))
    return m + ta[i] * U[i], m + tb[i] * U[i], float(r[i])


def segment_box_distance(a: np.ndarray, b: np.ndarray, lo, hi) -> np.ndarray:
    """Distance (...,) from segments ``a -> b`` (..., 3) to the axis-aligned box ``[lo, hi]`` (0 when they meet).

    ``f(t) = dist(a + t (b - a), box)^2`` is convex and piecewise quadratic in ``t``, with breaks where a
    coordinate crosses a face plane; its minimum over ``[0, 1]`` is at a break, an end, or the stationary point
    of the quadratic of the piece between two breaks: all of them are evaluated.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.concatenate([(lo - a) / d, (hi - a) / d], axis=-1)
    cross = np.where(np.isfinite(cross), np.clip(cross, 0.0, 1.0), 0.0)
    ends = np.zeros(a.shape[:-1] + (2,))
    ends[..., 1] = 1.0
    t = np.sort(np.concatenate([ends, cross], axis=-1), axis=-1)  # (..., 8)
    mid = 0.5 * (t[..., 1:] + t[..., :-1])  # (..., 7)
    x = a[..., None, :] + mid[..., None] * d[..., None, :]
    below, above = x < lo, x > hi
    bound = np.where(below, lo, hi)
    active = below | above
    c = np.where(active, a[..., None, :] - bound, 0.0)
    dd = np.where(active, d[..., None, :], 0.0)
    den = np.sum(dd * dd, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where(den > 0, -np.sum(c * dd, axis=-1) / den, mid)
    ts = np.clip(ts, t[..., :-1], t[..., 1:])
    cand = np.concatenate([t, ts], axis=-1)  # (..., 15)
    x = a[..., None, :] + cand[..., None] * d[..., None, :]
    excess = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)
    return np.sqrt(np.min(np.sum(excess * excess, axis=-1), axis=-1))


#: Capsules per arm name, fitted once per process: they ride on the joint frames G_k (k >= 1), which do not
#: depend on where the base stands.
_FITTED: dict = {}


def _fit_arm(arm):
    """``(links, k, a, b, r)``: the link, joint frame index and end points (in G_k) and radius of every capsule."""
    links, ks, A, B, R = [], [], [], [], []
    for name, pieces in arm.urdf.collisions.items():
        k, kMl = arm.link_frames.get(name, (-1, None))
        if k < 1:
            continue
        for lMg, V in pieces:
            M = kMl @ lMg
            a, b, r = fit_capsule(V @ M[:3, :3].T + M[:3, 3])
            links.append(name), ks.append(k), A.append(a), B.append(b), R.append(r)
    out = [np.array(x) for x in (ks, A, B, R)]
    for x in out:
        x.setflags(write=False)  # shared by every model of this arm
    return (tuple(links), *out)


class ArmCollision:
    """Capsules of an :class:`~vs_env.sim.arm_model.ArmModel` against the table and the board at ``wMo``."""

    def __init__(self, arm, wMo=None, table_z: float = 0.0):
        self.arm = arm
        self.wMo = None if wMo is None else np.asarray(wMo, float)
        self.table_z = float(table_z)
        if arm.name not in _FITTED:
            _FITTED[arm.name] = _fit_arm(arm)
        self.links, self.k, self.a, self.b, self.radius = _FITTED[arm.name]
        # Both end points of every capsule in one product (capsules()).
        self._k2, self._ab = np.concatenate([self.k, self.k]), np.concatenate([self.a, self.b])

    def capsules(self, q, G=None):
        """World end points ``(a, b)`` (B, L, 3) of every capsule at joint angles (B, n) (``G``: their joint
        frames, if the caller has them)."""
        ends = self._ends(q, G)
        L = len(self.k)
        return ends[:, :L], ends[:, L:]

    def _ends(self, q, G):
        # (B, 2L, 3): the a end of every capsule, then the b end, in one product.
        G = (self.arm.joint_frames(q) if G is None else G)[:, self._k2]
        return (G[..., :3, :3] * self._ab[:, None, :]).sum(axis=-1) + G[..., :3, 3]

    def signed_distances(self, q, G=None):
        """(B, L, 2) signed distances of every capsule to the table (``[..., 0]``) and to the board (``[..., 1]``,
        +inf without a board; exact up to ``EXACT_BAND``, a lower bound beyond); negative means penetration."""
        ends = self._ends(q, G)
        L = len(self.k)
        a, b = ends[:, :L], ends[:, L:]
        out = np.full(a.shape[:2] + (2,), np.inf)
        out[..., 0] = np.minimum(a[..., 2], b[..., 2]) - self.table_z - self.radius
        if self.wMo is not None:
            Ro, to = self.wMo[:3, :3], self.wMo[:3, 3]
            ends_o = (ends - to) @ Ro
            ao, bo = ends_o[:, :L], ends_o[:, L:]
            lo, hi = _BOARD_LO, _BOARD_HI
            # The gap between the segment's bounding box and the board is a lower bound of their distance:
            # only capsules it puts within EXACT_BAND of contact need the exact one.
            gap = np.maximum(np.maximum(lo - np.maximum(ao, bo), np.minimum(ao, bo) - hi), 0.0)
            d = np.sqrt((gap * gap).sum(axis=-1)) - self.radius
            near = d < EXACT_BAND
            if near.any():
                d[near] = segment_box_distance(ao[near], bo[near], lo, hi) - np.broadcast_to(self.radius, d.shape)[near]
            out[..., 1] = d
        return out

    def housing_hits(self, wMc) -> np.ndarray:
        """(B,) the camera housing against the board or the table (module docstring)."""
        c = wMc[:, :3, 3]
        hits = c[:, 2] - self.table_z < CAMERA_RADIUS
        if self.wMo is not None:
            hits |= camera_housing_hits_board_batch((c - self.wMo[:3, 3]) @ self.wMo[:3, :3])
        return hits

    def collides(self, q, G=None, wMc=None) -> np.ndarray:
        """(B,) bool: any link or the housing in contact (module docstring). ``G``, ``wMc``: the joint frames and
        camera poses at ``q``, if the caller has them (the arm batch keeps its last pass's)."""
        # (the array methods reduce as np.min does, without its Python wrapper: a step makes several)
        links = self.signed_distances(q, G).min(axis=(1, 2)) < -CONTACT_DEPTH
        return links | self.housing_hits(self.arm.camera_pose(q) if wMc is None else wMc)
