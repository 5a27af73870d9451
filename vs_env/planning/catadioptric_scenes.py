"""Synthetic central catadioptric scenes with ground truth, for the planner's oracles and the benchmarks.

Scenes are built with scipy and projected with the sphere formula written out
in numpy (not with :class:`~vs_env.cameras.UnifiedCamera`, and nothing here
uses the planner's code). The pose path is R(t) = R0 exp(q log R0^T),
b(t) = (1 - q) b0 with X = R X* + b (docs/math.md §Conventions).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vs_env.cameras import intrinsics
from vs_env.planning.scenes import q_of

__all__ = ["Scene", "random_scene", "random_K", "project", "q_of"]


def project(K, xi, X):
    """Ground-truth unified projection: X_s = X/|X|, m = (x_s, y_s)/(z_s + xi), x = K m."""
    Xs = X / np.linalg.norm(X, axis=-1, keepdims=True)
    m = Xs[..., :2] / (Xs[..., 2] + xi)[..., None]
    return m @ K[:2, :2].T + K[:2, 2]


def random_K(rng):
    """A random generalised K of a 1024x768 catadioptric image: f in [220, 340], slight skew."""
    f = rng.uniform(220, 340)
    return intrinsics(f, f * rng.uniform(0.85, 1.15), rng.uniform(480, 540), rng.uniform(360, 400), rng.uniform(-3, 3))


class Scene:
    """Desired frame F*, plane n*^T X* = d*, points (plane first), plane lines, initial pose (R0, b0)."""

    def __init__(self, K, xi, Xs, on_plane, lines, R0, b0, n_star, d_star):
        self.K, self.xi, self.Xs, self.on_plane, self.lines = K, xi, Xs, on_plane, lines
        self.R0, self.b0, self.n_star, self.d_star = R0, b0, n_star, d_star

    def pose(self, q):
        r = Rotation.from_matrix(self.R0.T).as_rotvec()
        return self.R0 @ Rotation.from_rotvec(q * r).as_matrix(), (1 - q) * self.b0

    def X(self, q, P=None):
        R, b = self.pose(q)
        return (self.Xs if P is None else P) @ R.T + b

    def pixels(self, q):
        return project(self.K, self.xi, self.X(q))

    def conics(self, q, cam):
        L = self.X(q, self.lines.reshape(-1, 3)).reshape(-1, 2, 3)
        return cam.project_line(L[:, 0], L[:, 1])

    def H(self, q):
        R, b = self.pose(q)
        return R + np.outer(b / self.d_star, self.n_star)


class _Retry(Exception):
    pass


def random_scene(rng, xi, K=None, n_plane=6, n_off=4, n_lines=0, angle=(60.0, 170.0), tilt=0.15, translation=0.3):
    """A scene whose points stay inside the field of view along the whole path, one plane point at Z* < 0."""
    K = random_K(rng) if K is None else K

    def direction(ok):
        for _ in range(1000):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            if u[2] > -xi + 0.15 and ok(u):
                return u
        raise _Retry

    for _ in range(2000):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        if n[2] < -xi + 0.4:
            continue
        d = rng.uniform(0.8, 1.5)
        facing = lambda u: u @ n > 0.25  # noqa: E731 - rays that meet the plane not too far away
        zneg = (lambda u: facing(u) and u[2] < -0.03) if xi > 0 else facing
        try:
            u = np.array([direction(zneg)] + [direction(facing) for _ in range(n_plane - 1 + 2 * n_lines)])
            Xo = np.array([direction(lambda u: True) for _ in range(n_off)]).reshape(-1, 3)
        except _Retry:  # this plane has (almost) no visible part facing the camera
            continue
        Xp = u * (d / (u @ n))[:, None]
        Xo = Xo * rng.uniform(0.6, 2.0, (n_off, 1)) * d
        axis = np.array([0.0, 0.0, 1.0]) + tilt * rng.normal(size=3)
        R0 = Rotation.from_rotvec(np.radians(rng.uniform(*angle)) * axis / np.linalg.norm(axis)).as_matrix()
        b0 = translation * d * rng.normal(size=3)
        if d + n @ R0.T @ b0 < 0.1 * d:  # both cameras on the plane's front side
            continue
        sc = Scene(K, xi, np.vstack([Xp[:n_plane], Xo]), np.r_[np.ones(n_plane, bool), np.zeros(n_off, bool)],
                   Xp[n_plane:].reshape(-1, 2, 3), R0, b0, n, d)
        ok = True
        for q in np.linspace(0, 1, 101):
            X = sc.X(q)
            r = np.linalg.norm(X, axis=1)
            if np.any(X[:, 2] / r < -xi + 0.05) or np.any(r < 0.2 * d):
                ok = False
                break
        if ok:
            return sc
    raise RuntimeError("no valid scene found")
