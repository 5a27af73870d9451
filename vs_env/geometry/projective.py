"""Projective helpers shared by the geometry, the cameras and the planner.

Points of the image plane are homogeneous 3-vectors ``[u, v, 1]``; lines are
homogeneous 3-vectors ``l`` with ``l . [u, v, 1] = 0`` on the line
(docs/math.md §Conventions). This module sits below :mod:`vs_env.cameras`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["homogeneous", "normalise_lines"]


def homogeneous(uv: np.ndarray) -> np.ndarray:
    """Append a column of ones: (..., 2) -> (..., 3)."""
    uv = np.asarray(uv, dtype=float)
    return np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)


def normalise_lines(l: np.ndarray) -> np.ndarray:
    """Scale homogeneous lines (..., 3) so that a^2 + b^2 = 1, with a fixed sign.

    Fixing the sign (first non-negligible of a, b positive) makes lines comparable
    across instants; the distance of a pixel to the line is then ``l . [u, v, 1]``.
    """
    l = np.asarray(l, dtype=float)
    nrm = np.linalg.norm(l[..., :2], axis=-1, keepdims=True)
    if np.any(nrm < 1e-300):
        raise ValueError("a line with a = b = 0 is the line at infinity; it has no image")
    l = l / nrm
    sign = np.where(np.abs(l[..., :1]) > 1e-9, np.sign(l[..., :1]), np.sign(l[..., 1:2]))
    return l * np.where(sign == 0, 1.0, sign)
