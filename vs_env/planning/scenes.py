"""Synthetic pinhole scenes with ground truth: the planner's test oracle and the benchmarks' input.

A scene is a desired frame F* with the reference plane n*^T X* = d*, points on
and off it, and an initial pose (R0, b0) of F* in F. The ground-truth pose path
is R(t) = R0 exp(q log R0^T), b(t) = (1 - q) b0 (docs/math.md §Conventions),
built here with scipy and projected with plain numpy. Nothing here uses the
planner's code, so that the tests compare it with an independent truth.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vs_env.geometry import inverse_pose, transform, twist_exp

__all__ = ["Scene", "batch_images", "random_scene", "random_K", "random_rotation", "q_of", "finite_difference_interaction_matrix"]


def q_of(t, timing):
    """Ground-truth timing law: ``3t^2 - 2t^3`` ("min_acceleration") or ``t`` ("min_energy")."""
    t = np.asarray(t, float)
    return 3 * t**2 - 2 * t**3 if timing == "min_acceleration" else t


def random_K(rng, skew=True):
    """A random K: fx in [400, 1200], non-square pixels, skew in [-5, 5] unless ``skew=False``."""
    fx = rng.uniform(400, 1200)
    fy = fx * rng.uniform(0.7, 1.4)  # non-square pixels
    s = rng.uniform(-5, 5) if skew else 0.0
    return np.array([[fx, s, rng.uniform(250, 400)], [0, fy, rng.uniform(180, 300)], [0, 0, 1.0]])


def random_rotation(rng, angle_deg, axis=None):
    if axis is None:
        axis = rng.normal(size=3)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()


class Scene:
    """Ground truth of one planning problem: K, the points ``Xs`` in F*, which are on the plane, the pose path."""

    def __init__(self, K, Xs, on_plane, R0, b0, n_star, d_star):
        self.K, self.Xs, self.on_plane = np.asarray(K, float), np.asarray(Xs, float), np.asarray(on_plane, bool)
        self.R0, self.b0 = np.asarray(R0, float), np.asarray(b0, float)
        self.n_star, self.d_star = np.asarray(n_star, float), float(d_star)

    def pose(self, q):
        r = Rotation.from_matrix(self.R0.T).as_rotvec()
        R = self.R0 @ Rotation.from_rotvec(q * r).as_matrix()
        return R, (1 - q) * self.b0

    def points_3d(self, q):
        R, b = self.pose(q)
        return self.Xs @ R.T + b

    def project(self, X, K=None):
        K = self.K if K is None else K
        m = X / X[:, 2:3]
        return (m @ K.T)[:, :2]

    def pixels(self, q, K=None):
        return self.project(self.points_3d(q), K)

    @property
    def initial(self):
        return self.pixels(0.0)

    @property
    def desired(self):
        return self.pixels(1.0)

    def H(self, q):
        R, b = self.pose(q)
        return R + np.outer(b / self.d_star, self.n_star)


def random_scene(rng, angle_range=(60, 175), n_plane=6, n_off=4, K=None, translation=0.4, max_tries=500, axis=None):
    """A scene whose every point stays in front of the camera along the whole path."""
    K = random_K(rng) if K is None else K
    for _ in range(max_tries):
        # Reference plane in F*: a tilted plane at distance d*.
        n_star = np.array([0, 0, 1.0]) + 0.3 * rng.normal(size=3) * np.array([1, 1, 0])
        n_star /= np.linalg.norm(n_star)
        d_star = rng.uniform(0.8, 1.5)
        # Plane points: in-view positions, then pushed onto the plane along their rays.
        m = np.c_[rng.uniform(-0.35, 0.35, (n_plane, 2)), np.ones(n_plane)]
        Xp = m * (d_star / (m @ n_star))[:, None]
        mo = np.c_[rng.uniform(-0.35, 0.35, (n_off, 2)), np.ones(n_off)]
        Xo = mo * rng.uniform(0.6, 1.6, n_off)[:, None] * d_star
        Xs = np.vstack([Xp, Xo])
        on = np.r_[np.ones(n_plane, bool), np.zeros(n_off, bool)]
        angle = rng.uniform(*angle_range)
        R0 = random_rotation(rng, angle, axis)
        # Choose b0 so that the target centre sits in front of the initial camera.
        c = Xs.mean(axis=0)
        b0 = -R0 @ c + np.array([0, 0, rng.uniform(0.9, 1.6)]) * d_star + translation * rng.normal(size=3)
        sc = Scene(K, Xs, on, R0, b0, n_star, d_star)
        qs = np.linspace(0, 1, 101)
        # Both cameras on the front side of the plane (a board is not seen from behind).
        in_front_of_plane = d_star + n_star @ R0.T @ b0 > 0.1 * d_star
        if in_front_of_plane and all(sc.points_3d(q)[:, 2].min() > 0.15 for q in qs):
            return sc
    raise RuntimeError("no valid scene found")


def finite_difference_interaction_matrix(cam, P, h=1e-6):
    """(2N, 6) central differences of ``cam.project`` as the camera moves by ``exp(+-h e_k)``.

    The points are fixed in the world: in the moved camera, ``X' = (c M c')^-1 X``; the
    independent oracle of any camera's ``interaction_matrix`` (twist ``[v; w]``).
    """
    cols = []
    for k in range(6):
        twist = np.zeros(6)
        twist[k] = 1.0
        Xp = transform(inverse_pose(twist_exp(twist, h)), P)
        Xm = transform(inverse_pose(twist_exp(twist, -h)), P)
        cols.append((cam.project(Xp) - cam.project(Xm)).reshape(-1) / (2 * h))
    return np.stack(cols, axis=1)


def batch_images(scenes, noise_px: float = 0.0, rng=None):
    """(B, N, 2) initial and desired images of a list of scenes, with Gaussian pixel noise from ``rng``."""
    x0 = np.stack([s.initial for s in scenes])
    xs = np.stack([s.desired for s in scenes])
    if noise_px:
        x0 = x0 + rng.normal(0.0, noise_px, x0.shape)
        xs = xs + rng.normal(0.0, noise_px, xs.shape)
    return x0, xs
