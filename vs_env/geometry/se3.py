"""SO(3) / SE(3) helpers on top of ``scipy.spatial.transform.Rotation``.

Frames follow ViSP naming: ``aMb`` is the (4, 4) pose of frame b expressed in
frame a, so a point with coordinates ``X_b`` in b has ``X_a = aMb X_b``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "skew",
    "exp_so3",
    "log_so3",
    "make_pose",
    "inverse_pose",
    "transform",
    "twist_exp",
    "project_to_so3",
]


def skew(w) -> np.ndarray:
    """[w]x for w of shape (..., 3): the matrix with [w]x v = w x v."""
    w = np.asarray(w, dtype=float)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def exp_so3(rotvec) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    rotvec = np.asarray(rotvec, dtype=float)
    flat = rotvec.reshape(-1, 3)
    return Rotation.from_rotvec(flat).as_matrix().reshape(rotvec.shape[:-1] + (3, 3))


def log_so3(R) -> np.ndarray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3), angle in [0, pi]."""
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def project_to_so3(M) -> np.ndarray:
    """Nearest rotation (Frobenius) to a (..., 3, 3) matrix, by SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.ones(U.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


def make_pose(R, t) -> np.ndarray:
    """(4, 4) homogeneous matrix from a rotation (3, 3) and a translation (3,)."""
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = t
    return M


def inverse_pose(aMb) -> np.ndarray:
    R, t = aMb[:3, :3], aMb[:3, 3]
    return make_pose(R.T, -R.T @ t)


def transform(aMb, X_b) -> np.ndarray:
    """Points (N, 3) in frame b -> their coordinates in frame a."""
    X_b = np.asarray(X_b, dtype=float)
    return X_b @ aMb[:3, :3].T + aMb[:3, 3]


def twist_exp(twist, dt: float) -> np.ndarray:
    """Pose increment ``exp(dt [v; w]^)`` (4, 4) of a constant body twist held for dt.

    For a camera moving with twist ``[v; w]`` expressed in its own frame c,
    ``wMc(t + dt) = wMc(t) @ twist_exp([v; w], dt)`` exactly (closed-form SE(3)
    exponential with the left Jacobian of SO(3)).
    """
    twist = np.asarray(twist, dtype=float)
    v, w = twist[:3] * dt, twist[3:] * dt
    theta = np.linalg.norm(w)
    W = skew(w)
    if theta < 1e-8:
        V = np.eye(3) + 0.5 * W + W @ W / 6.0
    else:
        V = (
            np.eye(3)
            + (1.0 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * (W @ W)
        )
    return make_pose(exp_so3(w), V @ v)
