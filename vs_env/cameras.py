"""Camera models: projection, lifting and the point interaction matrix in pixels.

Conventions (MATH.md, "Conventions"): camera axes follow OpenCV (x right,
y down, z forward); pixels are homogeneous ``x = K m``; the camera twist is
``[v; w]`` expressed in the camera frame.

One class per model on a small base, in the manner of the Machine Vision
Toolbox: :class:`PinholeCamera` (perspective) and :class:`UnifiedCamera`
(central catadioptric, Geyer/Barreto unified model with parameter xi).
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points

__all__ = ["Camera", "PinholeCamera", "intrinsics", "fov_intrinsics"]


def intrinsics(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    """The upper-triangular intrinsic matrix K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]."""
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def fov_intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """K of a square-pixel camera with vertical field of view ``fovy_deg``.

    The principal point is the image centre in OpenCV's pixel convention
    (pixel centres at integer coordinates), ``c = (W/2 - 1/2, H/2 - 1/2)``,
    which is what an OpenGL projection with that field of view renders.
    """
    if not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg}")
    f = 0.5 * height / np.tan(np.radians(fovy_deg) / 2.0)
    return intrinsics(f, f, width / 2.0 - 0.5, height / 2.0 - 0.5)


class Camera:
    """Base of the camera models: intrinsics, image size and pixel helpers.

    Parameters
    ----------
    K : (3, 3) array
        Intrinsic matrix; finite, invertible, with last row ``[0, 0, 1]``.
    width, height : int
        Image size in pixels; features outside ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``
        are outside the image.
    """

    def __init__(self, K, width: int = 640, height: int = 480):
        K = np.array(K, dtype=float)
        if K.shape != (3, 3):
            raise ValueError(f"K must be a (3, 3) matrix, got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise ValueError("K must be finite (no NaN or inf)")
        if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-12):
            raise ValueError(f"K's last row must be [0, 0, 1], got {K[2].tolist()}")
        if abs(np.linalg.det(K)) < 1e-12 or np.linalg.cond(K) > 1e12:
            raise ValueError("K is singular: fx and fy must be non-zero")
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        self.K = K
        self.K_inv = np.linalg.inv(K)
        self.width = int(width)
        self.height = int(height)

    # -- pixel helpers ---------------------------------------------------------------

    @property
    def K2(self) -> np.ndarray:
        """Top-left 2x2 block of K: maps normalised-coordinate rates to pixel rates."""
        return self.K[:2, :2]

    @property
    def principal_point(self) -> np.ndarray:
        return self.K[:2, 2].copy()

    def normalised(self, uv) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) normalised homogeneous coordinates ``m = K^-1 [u, v, 1]``."""
        uv = as_points(uv, 2, "uv")
        return homogeneous(uv) @ self.K_inv.T

    def in_image(self, uv) -> np.ndarray:
        """(N,) bool: the pixel lies inside the image rectangle."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= -0.5)
            & (uv[:, 0] <= self.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] <= self.height - 0.5)
        )

    def with_intrinsics(self, K) -> "Camera":
        """A copy of this camera with other intrinsics (for a miscalibrated estimate K-hat)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        fx, fy = self.K[0, 0], self.K[1, 1]
        cx, cy = self.K[0, 2], self.K[1, 2]
        return f"{type(self).__name__}(fx={fx:.6g}, fy={fy:.6g}, cx={cx:.6g}, cy={cy:.6g}, {self.width}x{self.height})"

    # Cameras are compared by value, so that pickled copies and env infos compare equal.
    def __eq__(self, other) -> bool:
        return (
            type(self) is type(other)
            and np.array_equal(self.K, other.K)
            and (self.width, self.height) == (other.width, other.height)
            and getattr(self, "xi", None) == getattr(other, "xi", None)
        )

    __hash__ = None


class PinholeCamera(Camera):
    """Perspective camera: ``x = K m`` with ``m = X / Z`` (MATH.md, "Conventions")."""

    xi = 0.0

    def project(self, P) -> np.ndarray:
        """(N, 3) points in the camera frame -> (N, 2) pixels.

        Raises ``ValueError`` if a point is at or behind the camera plane (Z <= 0):
        its perspective image does not exist. Use :meth:`project_masked` to get a
        visibility mask instead.
        """
        P = as_points(P, 3, "P")
        if np.any(P[:, 2] <= 0.0):
            bad = np.flatnonzero(P[:, 2] <= 0.0).tolist()
            raise ValueError(f"points {bad} are at or behind the camera (Z <= 0); a pinhole camera cannot see them")
        return (P[:, :2] / P[:, 2:3]) @ self.K2.T + self.K[:2, 2]

    def project_masked(self, P) -> tuple[np.ndarray, np.ndarray]:
        """Projection that never raises on geometry: ``(uv, visible)``.

        ``visible[i]`` is False when point i is behind the camera (Z <= 1e-9) or
        outside the image; its ``uv`` is then still finite (the projection of the
        point pushed just in front of the camera) so downstream arrays stay finite.
        """
        P = as_points(P, 3, "P")
        Z = P[:, 2]
        in_front = Z > 1e-9
        Zc = np.where(in_front, Z, 1e-9)
        uv = (P[:, :2] / Zc[:, None]) @ self.K2.T + self.K[:2, 2]
        uv = np.clip(uv, -1e6, 1e6)
        return uv, in_front & self.in_image(uv)

    def lift(self, uv) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) normalised points ``[x, y, 1] = K^-1 [u, v, 1]``."""
        return self.normalised(uv)

    def interaction_matrix(self, uv, Z) -> np.ndarray:
        """Pixel interaction matrix ``L_px = K_2x2 L(m, Z)``, shape (2N, 6).

        ``L(m, Z)`` is the classical point Jacobian for normalised coordinates
        (Mezouar & Chaumette, Section 8, after Espiau et al.):

            [ -1/Z    0    x/Z    x y    -(1 + x^2)    y ]
            [   0   -1/Z   y/Z  1 + y^2     -x y      -x ]

        with ``(x, y) = K^-1 (u, v)``. MATH.md ("Interaction matrix") notes the
        seed's L is for normalised coordinates: using it on pixel errors scales
        the gain by about f, hence the ``K_2x2`` factor. Rows ``2i`` and ``2i+1``
        belong to point i; the twist is ``[v; w]`` in the camera frame.
        """
        m = self.lift(uv)
        Z = _depths(Z, len(m))
        return _stack_rows(np.einsum("ij,njk->nik", self.K2, normalised_point_jacobian(m[:, 0], m[:, 1], Z)))

    def with_intrinsics(self, K) -> "PinholeCamera":
        return PinholeCamera(K, self.width, self.height)

    def project_line(self, P1, P2) -> np.ndarray:
        """Image lines through the projections of 3D points P1[i], P2[i]: (M, 3), unit (a, b).

        The line is ``l ∝ K^-T (P1 x P2)``: the normal of the interpretation plane
        mapped to pixels (Hadj-Abdelkader et al., eqs. 7-8 with xi = 0).
        """
        P1 = as_points(P1, 3, "P1")
        P2 = as_points(P2, 3, "P2")
        if len(P1) != len(P2):
            raise ValueError(f"P1 and P2 must hold as many points, got {len(P1)} and {len(P2)}")
        h = np.cross(P1, P2)
        return normalise_lines(h @ self.K_inv)


# -- shared helpers ---------------------------------------------------------------------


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


def normalised_point_jacobian(x, y, Z) -> np.ndarray:
    """(N, 2, 6) interaction matrices of normalised points (x, y) at depth Z."""
    x, y, Z = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(Z, float))
    iZ = 1.0 / Z
    zero = np.zeros_like(x)
    row_x = np.stack([-iZ, zero, x * iZ, x * y, -(1.0 + x * x), y], axis=-1)
    row_y = np.stack([zero, -iZ, y * iZ, 1.0 + y * y, -x * y, -x], axis=-1)
    return np.stack([row_x, row_y], axis=-2)


def _stack_rows(J: np.ndarray) -> np.ndarray:
    """(N, 2, 6) per-point blocks -> (2N, 6) with rows 2i, 2i+1 for point i."""
    return J.reshape(-1, J.shape[-1])


def _depths(Z, n: int) -> np.ndarray:
    Z = np.asarray(Z, dtype=float)
    if Z.ndim == 0:
        Z = np.full(n, float(Z))
    if Z.shape != (n,):
        raise ValueError(f"Z must be a scalar or hold one depth per point ({n}), got shape {Z.shape}")
    if not np.all(np.isfinite(Z)):
        raise ValueError("depths Z must be finite")
    if np.any(np.abs(Z) < 1e-12):
        raise ValueError("a depth Z is zero: the interaction matrix is undefined there")
    return Z
