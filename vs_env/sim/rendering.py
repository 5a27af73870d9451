"""Rendering: the camera's image through PyBullet's TinyRenderer, and the annotated ``rgb_array``.

The OpenGL matrices reproduce a pinhole camera with intrinsics K in OpenCV's
pixel convention (pixel centres at integer coordinates, rows from the top).
With GL eye coordinates ``(x, -y, -z)`` of the OpenCV camera point (X, Y, Z),
the projection

    [ 2fx/W    -2s/W   1 - 2(cx + 1/2)/W       0      ]
    [   0      2fy/H   2(cy + 1/2)/H - 1       0      ]
    [   0        0     -(f + n)/(f - n)   -2fn/(f - n) ]
    [   0        0           -1                0      ]

maps it to the normalised device coordinates of pixel ``K [X/Z, Y/Z, 1]``;
conversely K is derived from this matrix (:func:`intrinsics_from_projection`),
so the rendered and the analytic features share one camera model.
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env.geometry.se3 import inverse_pose

__all__ = ["view_matrix", "projection_matrix", "intrinsics_from_projection", "render_camera", "annotate", "look_at"]

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
#: TinyRenderer samples pixel i at window coordinate x_w = i and returns rows top-down,
#: j = H - 1 - y_w (measured: with the OpenGL half-pixel convention the rendered discs sat
#: +0.5 px in u and -0.5 px in v from the analytic projection). So u = x_w, v = H - 1 - y_w.
_DX, _DY = 0.0, 1.0


def view_matrix(wMc: np.ndarray) -> list:
    """Column-major GL view matrix (world -> GL eye) of an OpenCV camera at pose wMc."""
    return (_GL_FROM_CV @ inverse_pose(np.asarray(wMc, float))).T.reshape(-1).tolist()


def projection_matrix(K: np.ndarray, width: int, height: int, near: float = 0.01, far: float = 10.0) -> list:
    """Column-major GL projection of the pinhole K (module docstring)."""
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    W, H = float(width), float(height)
    P = np.array([
        [2 * fx / W, -2 * s / W, 1 - 2 * (cx + _DX) / W, 0.0],
        [0.0, 2 * fy / H, 2 * (cy + _DY) / H - 1, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.T.reshape(-1).tolist()


def intrinsics_from_projection(proj: list, width: int, height: int) -> np.ndarray:
    """The pinhole K that a column-major GL projection matrix renders (inverse of :func:`projection_matrix`)."""
    P = np.asarray(proj, float).reshape(4, 4).T
    W, H = float(width), float(height)
    fx, s = P[0, 0] * W / 2, -P[0, 1] * W / 2
    cx = (1 - P[0, 2]) * W / 2 - _DX
    fy = P[1, 1] * H / 2
    cy = (P[1, 2] + 1) * H / 2 - _DY
    return np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def render_camera(sim, K, width: int, height: int, wMc: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB image seen by a pinhole camera at wMc."""
    return sim.camera_image(width, height, view_matrix(wMc), projection_matrix(K, width, height))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """wMc of an OpenCV camera at ``eye`` looking at ``target`` (for the external view)."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, :3] = np.stack([x, y, z], axis=1)
    M[:3, 3] = eye
    return M


def _pt(p):
    return int(round(float(p[0]) * 16)), int(round(float(p[1]) * 16))


def annotate(img: np.ndarray, current, reference, desired, trajectory=None, visible=None) -> np.ndarray:
    """Draw the features on a copy of ``img``: planned trajectories (thin grey), desired (red squares),
    reference s*(t) (yellow crosses) and current features (green circles; hollow when not visible)."""
    out = np.ascontiguousarray(img.copy())
    sh = 4  # sub-pixel drawing: coordinates carry 4 fractional bits
    if trajectory is not None:
        for i in range(trajectory.shape[1]):
            pts = np.round(trajectory[:, i, :] * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], False, (150, 150, 150), 1, cv2.LINE_AA, sh)
    for p in desired:
        x, y = _pt(p)
        cv2.rectangle(out, (x - 96, y - 96), (x + 96, y + 96), (230, 40, 40), 1, cv2.LINE_AA, sh)
    for p in reference:
        x, y = _pt(p)
        cv2.line(out, (x - 112, y), (x + 112, y), (240, 220, 0), 1, cv2.LINE_AA, sh)
        cv2.line(out, (x, y - 112), (x, y + 112), (240, 220, 0), 1, cv2.LINE_AA, sh)
    for i, p in enumerate(current):
        filled = visible is None or bool(visible[i])
        cv2.circle(out, _pt(p), 80, (30, 200, 60), 2 if filled else 1, cv2.LINE_AA, sh)
    return out
