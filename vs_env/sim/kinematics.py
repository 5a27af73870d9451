"""Small-matrix kinematics on the per-step hot path, written over columns.

``vs_env.geometry.se3`` is the reference implementation (scipy Rotation); these
helpers compute the same quantities without scipy's per-call overhead, because
the free-flying camera must run tens of thousands of steps per second. The
tests check them against ``se3`` to 1e-12.

A pose is handled as the 12 entries of ``[R | t]`` (:func:`pose_columns`), each a
plain float for one env (:data:`FLOAT_OPS`) or a (B,) array for a batch
(:data:`ARRAY_OPS`): the SE(3) exponential, the product and the inverse are written
once for both (:mod:`vs_env.envs.core`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FLOAT_OPS", "ARRAY_OPS", "se3_exp_columns", "pose_columns", "pose_from_columns", "inverse_pose_columns",
           "compose_columns", "twist_exp_fast", "se3_exp_batch", "rotate_rows", "compose_poses", "quat_to_matrix",
           "pose_from_pybullet", "rotation_error", "dls", "rotation_error_batch", "dls_batch", "dls_apply", "se3_exp_rows"]


class _FloatOps:
    """Column arithmetic on plain floats: one row (B = 1) of the rules, without numpy's per-call cost."""

    sqrt, sin, cos = staticmethod(math.sqrt), staticmethod(math.sin), staticmethod(math.cos)
    minimum, maximum = staticmethod(min), staticmethod(max)

    @staticmethod
    def where(c, a, b):
        return a if c else b

    @staticmethod
    def not_(c):
        return not c

    @staticmethod
    def clip(x, lo, hi):
        return hi if x > hi else lo if x < lo else x


class _ArrayOps:
    """Column arithmetic on (B,) arrays: the same rules over a batch."""

    sqrt, sin, cos = staticmethod(np.sqrt), staticmethod(np.sin), staticmethod(np.cos)
    minimum, maximum, where = staticmethod(np.minimum), staticmethod(np.maximum), staticmethod(np.where)
    not_ = staticmethod(np.logical_not)

    @staticmethod
    def clip(x, lo, hi):
        return np.minimum(np.maximum(x, lo), hi)  # two ufuncs: np.clip's wrapper costs more than the work


#: The two backends of a rule written over columns: each quantity is a float (one env) or a (B,) array (a batch).
#: ``+ - * /`` and comparisons are Python's operators for both; ``&``, ``|`` combine booleans of both.
FLOAT_OPS, ARRAY_OPS = _FloatOps(), _ArrayOps()


def pose_columns(wMc: np.ndarray, ops) -> list:
    """The 12 entries of ``[R | t]`` of a camera pose (4, 4) (floats) or of poses (B, 4, 4) ((B,) column views)."""
    if ops is FLOAT_OPS:
        r0, r1, r2, _ = wMc.tolist()
        return r0 + r1 + r2
    # One copy into contiguous columns: arithmetic on strided (B,) views costs several times more.
    return list(np.ascontiguousarray(wMc.reshape(len(wMc), 16)[:, :12].T))


def pose_from_columns(e, ops) -> np.ndarray:
    """The pose (4, 4) or poses (B, 4, 4) of 12 entries ``[R | t]`` (the inverse of :func:`pose_columns`)."""
    if ops is FLOAT_OPS:
        return np.array((*e, 0.0, 0.0, 0.0, 1.0)).reshape(4, 4)
    B = len(e[0])
    M = np.zeros((B, 4, 4))
    M.reshape(B, 16)[:, :12] = np.stack(e, axis=1)
    M[:, 3, 3] = 1.0
    return M


def inverse_pose_columns(p) -> tuple:
    """The 12 entries of ``[R^T | -R^T t]`` from those of ``[R | t]`` (floats or (B,) columns)."""
    r00, r01, r02, tx, r10, r11, r12, ty, r20, r21, r22, tz = p
    return (r00, r10, r20, -(r00 * tx + r10 * ty + r20 * tz),
            r01, r11, r21, -(r01 * tx + r11 * ty + r21 * tz),
            r02, r12, r22, -(r02 * tx + r12 * ty + r22 * tz))


def compose_columns(a, e) -> tuple:
    """The 12 entries of ``[Ra Re | Ra te + ta]`` (the pose product ``aMb bMc``) from those of both factors."""
    a00, a01, a02, ax, a10, a11, a12, ay, a20, a21, a22, az = a
    e00, e01, e02, ex, e10, e11, e12, ey, e20, e21, e22, ez = e
    return (a00 * e00 + a01 * e10 + a02 * e20, a00 * e01 + a01 * e11 + a02 * e21, a00 * e02 + a01 * e12 + a02 * e22,
            a00 * ex + a01 * ey + a02 * ez + ax,
            a10 * e00 + a11 * e10 + a12 * e20, a10 * e01 + a11 * e11 + a12 * e21, a10 * e02 + a11 * e12 + a12 * e22,
            a10 * ex + a11 * ey + a12 * ez + ay,
            a20 * e00 + a21 * e10 + a22 * e20, a20 * e01 + a21 * e11 + a22 * e21, a20 * e02 + a21 * e12 + a22 * e22,
            a20 * ex + a21 * ey + a22 * ez + az)


def se3_exp_columns(v, w, dt: float, ops):
    """The 12 entries (rows of ``[R | p]``) of ``exp(dt [v; w]^)``, the pose increment of a constant body twist.

    ``v``, ``w``: three columns each (floats or (B,) arrays, :data:`FLOAT_OPS` / :data:`ARRAY_OPS`).
    Closed-form SE(3) exponential: ``R = exp([w dt]x)`` (Rodrigues) and ``p = V (v dt)`` with the left Jacobian
    ``V = I + (1 - cos th)/th^2 [u]x + (th - sin th)/th^3 [u]x^2``, ``u = w dt``; Taylor series below th^2 = 1e-16.
    Same result as :func:`vs_env.geometry.se3.twist_exp`.
    """
    vx, vy, vz = v[0] * dt, v[1] * dt, v[2] * dt
    wx, wy, wz = w[0] * dt, w[1] * dt, w[2] * dt
    th2 = wx * wx + wy * wy + wz * wz
    small = th2 < 1e-16
    th2s = ops.where(small, 1.0, th2)
    th = ops.sqrt(th2s)
    s, c = ops.sin(th), ops.cos(th)
    # Taylor series below th^2 = 1e-16: A = sin th/th, B = (1 - cos th)/th^2, C = (th - sin th)/th^3 (one select).
    A, B, C = ops.where(small, (1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0),
                        (s / th, (1.0 - c) / th2s, (th - s) / (th2s * th)))
    # [u]x^2 = u u^T - th^2 I
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    v00, v01, v02 = 1.0 - C * (yy + zz), -B * wz + C * xy, B * wy + C * xz
    v10, v11, v12 = B * wz + C * xy, 1.0 - C * (xx + zz), -B * wx + C * yz
    v20, v21, v22 = -B * wy + C * xz, B * wx + C * yz, 1.0 - C * (xx + yy)
    return (1.0 - B * (yy + zz), -A * wz + B * xy, A * wy + B * xz, v00 * vx + v01 * vy + v02 * vz,
            A * wz + B * xy, 1.0 - B * (xx + zz), -A * wx + B * yz, v10 * vx + v11 * vy + v12 * vz,
            -A * wy + B * xz, A * wx + B * yz, 1.0 - B * (xx + yy), v20 * vx + v21 * vy + v22 * vz)


def twist_exp_fast(v, w, dt: float) -> np.ndarray:
    """``exp(dt [v; w]^)`` (4, 4) of one twist (:func:`se3_exp_columns` on floats)."""
    return pose_from_columns(se3_exp_columns(v, w, dt, FLOAT_OPS), FLOAT_OPS)


def quat_to_matrix(q) -> list:
    """Rotation matrix rows of a unit quaternion ``(x, y, z, w)`` (PyBullet's order)."""
    x, y, z, w = q
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz = x * y * s, x * z * s, y * z * s
    wx, wy, wz = w * x * s, w * y * s, w * z * s
    return [
        [1.0 - yy - zz, xy - wz, xz + wy],
        [xy + wz, 1.0 - xx - zz, yz - wx],
        [xz - wy, yz + wx, 1.0 - xx - yy],
    ]


def pose_from_pybullet(position, orientation) -> np.ndarray:
    """(4, 4) pose from a PyBullet ``(position, quaternion xyzw)`` pair."""
    R = quat_to_matrix(orientation)
    return np.array(
        [
            [R[0][0], R[0][1], R[0][2], position[0]],
            [R[1][0], R[1][1], R[1][2], position[1]],
            [R[2][0], R[2][1], R[2][2], position[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def matrix_to_quat(R) -> tuple:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    return (float(x), float(y), float(z), float(w))


def rotation_error(R_target, R) -> np.ndarray:
    """Rotation vector of ``R_target R^T`` (world frame): the angular error driving IK
    (:func:`rotation_error_batch` of one pair)."""
    return rotation_error_batch(np.asarray(R_target, float)[None], np.asarray(R, float)[None])[0]


def dls(J: np.ndarray, twist: np.ndarray, damping: float):
    """Damped least squares ``qdot = J^T (J J^T + lambda^2 I)^-1 T`` by SVD (:func:`dls_batch` of one J).

    Returns ``(qdot, sigma_min)``; sigma_min is the smallest singular value of
    J (the distance to a singularity). With ``sigma >> lambda`` the solution is
    the exact pseudo-inverse one (relative deviation ``lambda^2/sigma^2``).
    """
    qdot, S, _ = dls_batch(np.asarray(J, float)[None], np.asarray(twist, float)[None], damping)
    return qdot[0], float(S[0, -1])


# -- stacks, for the vector env ------------------------------------------------------------------


def se3_exp_batch(twist: np.ndarray, dt: float) -> np.ndarray:
    """(B, 4, 4) ``exp(dt [v; w]^)`` of body twists (B, 6) (:func:`se3_exp_columns` on (B,) columns)."""
    t = twist.T
    return pose_from_columns(se3_exp_columns(t[:3], t[3:], dt, ARRAY_OPS), ARRAY_OPS)


def rotate_rows(d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``d[b, n] @ R[b]`` for (B, N, 3) rows and (B, 3, 3) rotations, as sums of products (numpy's stacked
    matmul of 3x3 blocks costs a BLAS call per block)."""
    return d[..., 0:1] * R[:, None, 0] + d[..., 1:2] * R[:, None, 1] + d[..., 2:3] * R[:, None, 2]


def compose_poses(A: np.ndarray, E: np.ndarray) -> np.ndarray:
    """``A[b] @ E[b]`` for stacks of (4, 4) poses."""
    out = A[:, :, 0:1] * E[:, None, 0] + A[:, :, 1:2] * E[:, None, 1] + A[:, :, 2:3] * E[:, None, 2]
    out += A[:, :, 3:4] * E[:, None, 3]
    return out


# vee(E - E^T) = (E21 - E12, E02 - E20, E10 - E01)
_VEE_A, _VEE_B = np.array([2, 0, 1]), np.array([1, 2, 0])


def rotation_error_batch(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(B, 3) rotation vectors of ``R_target[b] R[b]^T``: the log map, with its two special branches
    (``sin th < 1e-9``: near the identity the vector is ``vee(E - E^T)/2``; near pi the axis comes from
    the symmetric part ``(E + I)/2``)."""
    E = (R_target[0] @ R[0].T)[None] if len(R) == 1 else R_target @ np.swapaxes(R, 1, 2)
    c = np.minimum(np.maximum(0.5 * ((E[:, 0, 0] + E[:, 1, 1]) + E[:, 2, 2] - 1.0), -1.0), 1.0)
    th = np.arccos(c)
    axis = E[:, _VEE_A, _VEE_B] - E[:, _VEE_B, _VEE_A]
    s = np.sin(th)
    tiny = s < 1e-9
    out = (th / (2.0 * np.where(tiny, 1.0, s)))[:, None] * axis
    if tiny.any():
        out[tiny & (c > 0)] = 0.5 * axis[tiny & (c > 0)]
        for b in np.flatnonzero(tiny & (c <= 0)):  # th ~ pi: rare, one at a time
            M = 0.5 * (E[b] + np.eye(3))
            k = int(np.argmax(np.diag(M)))
            out[b] = th[b] * M[:, k] / math.sqrt(max(M[k, k], 1e-300))
    return out


def dls_apply(U: np.ndarray, gain: np.ndarray, Vt: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(B, n) ``V diag(gain) U^T T`` for (B, 6) right-hand sides: the damped inverse of an SVD applied."""
    if len(U) == 1:  # the same products on the 2-D blocks: numpy's stacked matmul of transposed views is slower
        return (Vt[0].T @ (gain[0] * (U[0].T @ T[0])))[None]
    return (np.swapaxes(Vt, 1, 2) @ (gain[..., None] * (np.swapaxes(U, 1, 2) @ T[..., None])))[..., 0]


def dls_batch(J: np.ndarray, T: np.ndarray, damping):
    """Damped least squares of a stack: ``qdot[b] = J^T (J J^T + lambda^2 I)^-1 T[b]`` through the SVD
    ``J = U S V^T``: ``qdot = V diag(S / (S^2 + lambda^2)) U^T T`` (docs/math.md, "Arm kinematics in numpy").

    ``J`` (B, 6, n), ``T`` (B, 6), ``damping`` a float or (B,). Returns ``(qdot (B, n), S (B, k),
    (U, gain, Vt))``; ``S[:, -1]`` is sigma_min, the distance to a singularity.
    """
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    lam2 = damping * damping if isinstance(damping, float) else (np.asarray(damping, float) ** 2)[..., None]
    gain = S / (S * S + lam2)
    return dls_apply(U, gain, Vt, T), S, (U, gain, Vt)


#: Below this many rows :func:`se3_exp_rows` runs :func:`twist_exp_fast` per row (plain floats, a few us each)
#: rather than :func:`se3_exp_batch` (about 40 array operations whatever the batch size).
SE3_EXP_ROWS_SCALAR = 8


def se3_exp_rows(twist: np.ndarray, dt: float) -> np.ndarray:
    """(B, 4, 4) ``exp(dt [v; w]^)`` of body twists (B, 6), by whichever of :func:`twist_exp_fast` (per row)
    and :func:`se3_exp_batch` (the same formula, stacked) is cheaper at this B; they agree to rounding."""
    if len(twist) == 1:  # Python floats: numpy scalars would cost several times more per operation (same bits)
        t = twist[0].tolist()
        return twist_exp_fast(t[:3], t[3:], dt)[None]
    if len(twist) < SE3_EXP_ROWS_SCALAR:
        return np.array([twist_exp_fast(t[:3], t[3:], dt) for t in twist])
    return se3_exp_batch(twist, dt)
