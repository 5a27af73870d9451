"""The base of the camera models: intrinsic matrices, :class:`Camera` (K, image size, pixel checks) and the
helpers both models share (the normalised point's interaction matrix, depth checks)."""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points
from vs_env.geometry.projective import homogeneous

__all__ = ["Camera", "intrinsics", "fov_intrinsics", "normalised_point_jacobian", "MAX_NORMALISED"]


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


#: Measured pixels more than this many focal lengths from the principal point (|K^-1 x|, a
#: ray 89.94° off the optical axis) are refused by :meth:`Camera.check_pixels`.
MAX_NORMALISED = 1e3


class Camera:
    """Base of the camera models: intrinsics, image size and pixel helpers.

    Parameters
    ----------
    K : (3, 3) array
        Intrinsic matrix; finite, invertible, with positive fx and fy and last row ``[0, 0, 1]``.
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
        if not (K[0, 0] > 0.0 and K[1, 1] > 0.0):
            raise ValueError(
                f"K's focal lengths must be positive (fx = {K[0, 0]:g}, fy = {K[1, 1]:g}); a negative one "
                "mirrors the image, which these camera models do not describe"
            )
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

    def check_pixels(self, uv, name: str = "pixels") -> np.ndarray:
        """Validated (N, 2) measured pixels: finite, and within ``MAX_NORMALISED`` focal lengths of the principal point.

        A measured feature lies in (or near) the image; a pixel at ``|K^-1 x| > MAX_NORMALISED``
        is a ray within 0.06° of the image plane, where the planner's linear algebra no longer
        holds (wrong units, or a scale error upstream).
        """
        uv = as_points(uv, 2, name)
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 px overflows to inf: refused below
            m = uv @ self.K_inv[:2, :2].T + self.K_inv[:2, 2]
            r = np.hypot(m[:, 0], m[:, 1])
        r = np.where(np.isfinite(r), r, np.inf)
        if np.any(r > MAX_NORMALISED):
            i = int(np.argmax(r))
            raise ValueError(
                f"{name}: row {i} {uv[i].tolist()} is {r[i]:.3g} focal lengths from the principal point "
                f"(more than MAX_NORMALISED = {MAX_NORMALISED:g}, a ray 89.94° off the optical axis); "
                "pixels must be measured in this camera's image (check their units and scale)"
            )
        return uv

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
            and _same_distortion(getattr(self, "distortion", None), getattr(other, "distortion", None))
        )

    __hash__ = None


def normalised_point_jacobian(x, y, Z) -> np.ndarray:
    """(..., 2, 6) interaction matrices of normalised points (x, y) at depth Z, over any leading axes.

        [ -1/Z    0    x/Z    x y    -(1 + x^2)    y ]
        [   0   -1/Z   y/Z  1 + y^2     -x y      -x ]

    The entries are written into one array, two at a time where a column allows: np.stack's
    copies cost about three times the arithmetic at N = 8 points.
    """
    x, y, Z = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(Z, float))
    iZ = 1.0 / Z
    J = np.zeros(x.shape + (2, 6))
    J[..., 0, 0] = J[..., 1, 1] = -iZ
    J[..., 0, 2] = x * iZ
    J[..., 1, 2] = y * iZ
    J[..., 0, 3] = x_y = x * y
    J[..., 1, 4] = -x_y
    J[..., 0, 4] = -(1.0 + x * x)
    J[..., 1, 3] = 1.0 + y * y
    J[..., 0, 5] = y
    J[..., 1, 5] = -x
    return J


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


def _same_distortion(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def _finite_image(uv: np.ndarray) -> np.ndarray:
    """uv, or ValueError where a point's image is beyond the float range (a ray at grazing angle)."""
    bad = ~np.isfinite(uv).all(axis=1)
    if bad.any():
        raise ValueError(
            f"points {np.flatnonzero(bad).tolist()} project beyond the float range (|X/Z| too large): "
            "they are practically in the camera's Z = 0 plane; such points have no usable image"
        )
    return uv
