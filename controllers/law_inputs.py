"""The servo laws' inputs over a batch: observation entries as arrays, stacked interaction matrices, L-hat^+.

Everything here takes a leading batch axis B (one row per sub-env; a single
env is B = 1), so a law runs as a few stacked numpy calls whatever B is.

* :func:`points`, :func:`visible`, :func:`depths`: observation entries
  ``(B, 2N)`` / ``(B, N)`` read as float64 ``(B, N, 2)`` / ``(B, N)``, validated;
* :func:`visibility_groups`: the sub-envs grouped by which points they see, so
  a group's matrices all have the same shape and are solved as one stack (one
  group when every point is visible, the usual case);
* :func:`interaction_matrices`: the pinhole assumed cameras'
  :func:`~vs_env.cameras.pinhole.pinhole_interaction_matrices` (``L_px = K_2x2 L(K^-1 x, Z)``,
  docs/math.md §Interaction matrix and control), stacked over their sub-envs, and the unified (catadioptric)
  assumed cameras' :func:`~vs_env.cameras.unified.unified_interaction_matrices`,
  stacked over theirs with a per-row K-hat and xi;
* :func:`pinv`: ``np.linalg.pinv`` over the stack, small singular values dropped.

Row by row the results are bit-identical to the camera's own
``interaction_matrix`` and ``np.linalg.pinv`` on one sub-env (test).
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras.pinhole import pinhole_interaction_matrices
from vs_env.cameras.unified import unified_interaction_matrices
from vs_env.geometry.distortion import ideal_pixel_velocities, ideal_pixels

from controllers.contexts import ContextStack

__all__ = ["PINV_RTOL", "PIXEL_KEYS", "undistorted", "pinv", "points", "visible", "depths", "visibility_groups", "take", "interaction_matrices",
           "point_features", "visible_mask"]

#: Singular values below this fraction of the largest are dropped by :func:`pinv`:
#: a degenerate L-hat (e.g. the mean matrix at a 180° roll, which has a zero
#: column) must not turn noise into an unbounded twist.
PINV_RTOL = 1e-6


def pinv(L: np.ndarray) -> np.ndarray:
    """Moore-Penrose pseudo-inverse of (..., 2N, 6) matrices, singular values ``<= PINV_RTOL s_max`` dropped.

    ``V diag(1/s) U^T`` from the thin SVD: ``np.linalg.pinv(L, rtol=PINV_RTOL)``'s
    own operations, in its order (so the same bits, test), without its generic
    argument handling, which costs as much as the SVD of a (16, 6) matrix.
    """
    u, s, vt = np.linalg.svd(L, full_matrices=False)
    large = s > PINV_RTOL * s.max(axis=-1, keepdims=True)
    s_inv = np.divide(1.0, s, where=large, out=np.zeros_like(s))
    return np.matmul(vt.swapaxes(-1, -2), s_inv[..., None] * u.swapaxes(-1, -2))


#: Observation entries in pixels, which an agent with an assumed lens distortion undistorts (:func:`undistorted`).
PIXEL_KEYS = ("features", "reference", "desired", "achieved_goal", "desired_goal")


def undistorted(obs: dict, contexts) -> dict:
    """A batched observation (B, ...) in the ideal pixels of the assumed cameras: the one place agents undistort.

    Rows whose context holds a lens distortion d-hat (:class:`~controllers.contexts.EpisodeContext`) get
    ``x_u = K-hat d-hat^-1(K-hat^-1 x)`` for every entry of :data:`PIXEL_KEYS` and
    ``dx_u/dt = K_2 J_d(m_u)^-1 K_2^-1 dx/dt`` for ``reference_velocity``
    (:mod:`vs_env.geometry.distortion`); the others, and an observation without such rows, are returned as they are.
    """
    rows = [i for i, ctx in enumerate(contexts) if ctx.distortion is not None]
    if not rows:
        return obs
    out = dict(obs)
    for key in PIXEL_KEYS + ("reference_velocity",):
        if key in obs:
            out[key] = np.array(obs[key], dtype=float)
    K = np.stack([contexts[i].camera.K for i in rows])
    d = np.stack([contexts[i].distortion for i in rows])
    R = len(rows)
    if "reference_velocity" in obs and "reference" in obs:
        ref = np.asarray(obs["reference"], float)[rows].reshape(R, -1, 2)
        vel = np.asarray(obs["reference_velocity"], float)[rows].reshape(R, -1, 2)
        out["reference_velocity"][rows] = ideal_pixel_velocities(ref, vel, K, d).reshape(R, -1)
    for key in PIXEL_KEYS:
        if key in obs:
            out[key][rows] = ideal_pixels(np.asarray(obs[key], float)[rows].reshape(R, -1, 2), K, d)[0].reshape(R, -1)
    return out


def points(obs: dict, key: str, n: int | None = None) -> np.ndarray:
    """A batched observation entry ``[u0, v0, u1, v1, ...]`` (B, 2N) as (B, N, 2) float64 pixels, validated."""
    if key not in obs:
        raise ValueError(f"the observation has no {key!r} entry; the controller needs it")
    a = obs[key]
    a = a.reshape(len(a), -1)
    m = a.shape[1]
    if m % 2 or (n is not None and m != 2 * n):
        want = "an even length" if n is None else f"length {2 * n}"
        raise ValueError(f"observation[{key!r}] must be (2N,) pixels with {want}, got length {m}")
    if not np.isfinite(a).all():
        raise ValueError(f"observation[{key!r}] has NaN or inf values{_where(a)}; every feature must be measured")
    return a.reshape(len(a), -1, 2)


def _where(a: np.ndarray) -> str:
    # Name the sub-envs at fault when there is a batch of them.
    if len(a) == 1:
        return ""
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    return f" in sub-envs {bad[:10].tolist()}{' ...' if len(bad) > 10 else ''}"


def point_features(obs: dict, key: str, n: int | None = None) -> np.ndarray:
    """One sub-env's entry (2N,) as (N, 2) float64 pixels, validated: :func:`points` for laws written per sub-env."""
    if key not in obs:
        raise ValueError(f"the observation has no {key!r} entry; the controller needs it")
    return points({key: np.asarray(obs[key], dtype=float).reshape(1, -1)}, key, n)[0]


def visible_mask(obs: dict, n: int) -> np.ndarray:
    """One sub-env's (N,) visibility flags: :func:`visible` for laws written per sub-env."""
    if "visible" not in obs:
        return np.ones(n, bool)
    return visible({"visible": np.asarray(obs["visible"], dtype=float).reshape(1, -1)}, n)[0]


def visible(obs: dict, n: int) -> np.ndarray:
    """(B, N) bool from the observation's ``visible`` entry (all visible when absent)."""
    if "visible" not in obs:
        return np.ones((len(obs["features"]), n), bool)
    vis = obs["visible"]
    vis = vis.reshape(len(vis), -1)
    if vis.shape[1] != n:
        raise ValueError(f"observation['visible'] must hold one flag per point ({n}), got {vis.shape[1]}")
    return vis > 0.5


def depths(obs: dict, n: int, key: str = "reference_depth") -> np.ndarray:
    """(B, N) planned depths ``d-hat* rho-hat_i(t)`` (or distances) from the observation, validated."""
    if key not in obs:
        raise ValueError(f"the observation has no {key!r} entry; the controller needs it")
    Z = obs[key]
    Z = Z.reshape(len(Z), -1)
    if Z.shape[1] != n:
        raise ValueError(f"observation[{key!r}] must hold one value per point ({n}), got {Z.shape[1]}")
    if not np.isfinite(Z).all():
        raise ValueError(f"observation[{key!r}] has NaN or inf values{_where(Z)}; it must be {n} finite values")
    return Z


def visibility_groups(vis: np.ndarray):
    """Yield ``(rows, cols)``: sub-envs ``rows`` all see exactly the points ``cols`` (see :func:`take`).

    One group, ``(None, None)`` for every sub-env and every point, when all
    points are visible, so the usual step costs no grouping; otherwise one
    group per distinct pattern, ``rows`` an index array and ``cols`` a mask.
    """
    if vis.all():
        yield None, None
        return
    patterns, inverse = np.unique(vis, axis=0, return_inverse=True)
    for k, pattern in enumerate(patterns):
        yield np.flatnonzero(inverse.reshape(-1) == k), pattern


def take(a: np.ndarray | None, rows, cols) -> np.ndarray | None:
    """The rows and point columns of a (B, N, ...) array that a visibility group selects."""
    if a is None or rows is None:
        return a
    return a[rows][:, cols]


def interaction_matrices(stack: ContextStack, rows, uv: np.ndarray, Z=None, distance=None) -> np.ndarray:
    """(b, 2n, 6) pixel interaction matrices of sub-envs ``rows`` (None: all) at pixels uv (b, n, 2).

    ``Z`` (b, n) are depths; ``distance`` (b, n) the distances ``|X|``, which
    a unified assumed camera prefers (a depth does not fix a point at
    ``Z <= 0``); the pinhole rows take Z. Rows ``2i``, ``2i+1`` belong to
    point i, the twist is ``[v; w]`` in the camera frame.
    """
    if rows is None:
        rows = slice(None)
        if stack.all_pinhole:
            return pinhole_interaction_matrices(stack.K, stack.K_inv, uv, Z)
    K, K_inv, pinhole = stack.K[rows], stack.K_inv[rows], stack.pinhole[rows]
    b, n = uv.shape[:2]
    if n == 0:
        return np.zeros((b, 0, 6))
    if pinhole.all():
        return pinhole_interaction_matrices(K, K_inv, uv, Z)
    L = np.empty((b, 2 * n, 6))
    at = np.flatnonzero(pinhole)
    if len(at):
        L[at] = pinhole_interaction_matrices(K[at], K_inv[at], uv[at], Z[at])
    at = np.flatnonzero(~pinhole)  # unified cameras: their own model, stacked with a per-row K and xi
    far = distance is not None  # a distance fixes a point that a depth cannot (Z <= 0)
    L[at] = unified_interaction_matrices(K[at], K_inv[at], stack.xi[rows][at], uv[at], None if far else Z[at],
                                         distance[at] if far else None)
    return L
