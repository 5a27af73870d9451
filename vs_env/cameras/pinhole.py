"""The perspective (pinhole) camera, optionally with OpenCV's radial-tangential distortion."""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points
from vs_env.cameras.base import Camera, _depths, _finite_image, normalised_point_jacobian
from vs_env.geometry.distortion import as_distortion, distort, distortion_jacobian, undistort
from vs_env.geometry.projective import normalise_lines

__all__ = ["PinholeCamera", "pinhole_interaction_matrices"]


class PinholeCamera(Camera):
    """Perspective camera: ``x = K m`` with ``m = X / Z`` (docs/math.md §Conventions).

    ``distortion`` (optional) is OpenCV's ``(k1, k2, p1, p2, k3)``: then ``x = K d(m)`` with
    d the radial-tangential model of :mod:`vs_env.geometry.distortion` (docs/math.md §Ray-plane
    rendering and lens distortion); :meth:`lift` undoes it. None or all zeros: no distortion (bit-identical results).
    """

    xi = 0.0

    def __init__(self, K, width: int = 640, height: int = 480, distortion=None):
        super().__init__(K, width, height)
        self.distortion = as_distortion(distortion)

    def _pixels(self, m2: np.ndarray) -> np.ndarray:
        """Pixels of (N, 2) undistorted normalised points: ``K d(m)``."""
        if self.distortion is not None:
            m2 = distort(m2, self.distortion)
        return m2 @ self.K2.T + self.K[:2, 2]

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
        with np.errstate(over="ignore", invalid="ignore"):
            uv = self._pixels(P[:, :2] / P[:, 2:3])
        return _finite_image(uv)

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
        with np.errstate(over="ignore", invalid="ignore"):  # distortion of a huge m: clipped below
            uv = self._pixels(P[:, :2] / Zc[:, None])
        uv = np.clip(np.nan_to_num(uv, nan=1e6), -1e6, 1e6)
        return uv, in_front & self.in_image(uv)

    def lift(self, uv) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) normalised points ``[x, y, 1] = K^-1 [u, v, 1]`` (then undistorted).

        With distortion, ``(x, y) = d^-1(K^-1 x)`` by Newton's method
        (:func:`vs_env.geometry.distortion.undistort`); ValueError beyond the model's fold.
        """
        m = self.normalised(uv)
        if self.distortion is not None:
            m[:, :2] = undistort(m[:, :2], self.distortion, "pixels")
        return m

    def interaction_matrix(self, uv, Z) -> np.ndarray:
        """Pixel interaction matrix ``L_px = K_2x2 L(m, Z)`` of image points, shape (2N, 6), twist ``[v; w]``.

        :func:`pinhole_interaction_matrices` at B = 1 (the formula is there), with this
        camera's distortion. Rows ``2i`` and ``2i+1`` belong to point i. Z is a scalar or
        one depth per point; ValueError if one is zero or not finite.
        """
        uv = as_points(uv, 2, "uv")
        Z = _depths(Z, len(uv))
        return pinhole_interaction_matrices(self.K[None], self.K_inv[None], uv[None], Z[None], self.distortion)[0]

    def with_intrinsics(self, K) -> "PinholeCamera":
        """A copy with other intrinsics and the same distortion."""
        return PinholeCamera(K, self.width, self.height, self.distortion)

    def with_distortion(self, distortion) -> "PinholeCamera":
        """A copy with other distortion coefficients (an assumed camera's estimate)."""
        return PinholeCamera(self.K, self.width, self.height, distortion)

    def __repr__(self) -> str:
        r = super().__repr__()
        return r if self.distortion is None else r[:-1] + f", distortion={self.distortion.tolist()})"

    def project_line(self, P1, P2) -> np.ndarray:
        """Image lines through the projections of 3D points P1[i], P2[i]: (M, 3), unit (a, b).

        The line is ``l ∝ K^-T (P1 x P2)``: the normal of the interpretation plane
        mapped to pixels (Hadj-Abdelkader et al., eqs. 7-8 with xi = 0).
        """
        if self.distortion is not None:
            raise ValueError("a distorted camera images 3D lines as curves; project_line needs distortion=None")
        P1 = as_points(P1, 3, "P1")
        P2 = as_points(P2, 3, "P2")
        if len(P1) != len(P2):
            raise ValueError(f"P1 and P2 must hold as many points, got {len(P1)} and {len(P2)}")
        h = np.cross(P1, P2)
        return normalise_lines(h @ self.K_inv)


def pinhole_interaction_matrices(K, K_inv, uv, Z, distortion=None) -> np.ndarray:
    """Pixel interaction matrices of image points of B pinhole cameras, (B, 2N, 6), twist ``[v; w]``.

    Row b is camera ``K[b]`` (K_inv[b] its inverse) at its pixels ``uv[b]`` (B, N, 2) and
    depths ``Z[b]`` (B, N): ``L_px = K_2x2 L(m, Z)`` with ``m = K^-1 [u, v, 1]`` and ``L(m, Z)``
    the classical point Jacobian for normalised coordinates (Mezouar & Chaumette, Section 8,
    after Espiau et al.; :func:`~vs_env.cameras.base.normalised_point_jacobian`):

        [ -1/Z    0    x/Z    x y    -(1 + x^2)    y ]
        [   0   -1/Z   y/Z  1 + y^2     -x y      -x ]

    docs/math.md §Interaction matrix and control notes the seed's L is for normalised
    coordinates: on pixel errors it scales the gain by about f, hence the ``K_2x2`` factor.
    With OpenCV's ``distortion`` (k1, k2, p1, p2, k3), one for every row, m is undistorted
    first and the chain rule through d gives ``K_2x2 (dd/dm) L(m, Z)`` (docs/math.md §Ray-plane
    rendering and lens distortion). Rows ``2i``, ``2i+1`` of a camera belong to its point i.
    :meth:`PinholeCamera.interaction_matrix` is this function at B = 1; every operation acts
    row by row, so a row's bits do not depend on B (test).

    Raises ValueError when Z is missing or a depth is zero; the inputs' shapes and
    finiteness are the caller's (:meth:`PinholeCamera.interaction_matrix`, ``controllers.law_inputs``).
    """
    if Z is None:
        raise ValueError("a pinhole interaction matrix needs the points' depths Z")
    if not (np.abs(Z) >= 1e-12).all():
        raise ValueError("a depth Z is zero: the interaction matrix is undefined there")
    b, n = uv.shape[:2]
    m = np.matmul(np.concatenate([uv, np.ones((b, n, 1))], axis=-1), K_inv.transpose(0, 2, 1))[..., :2]
    if distortion is not None:
        m = undistort(m, distortion, "pixels")
    L = normalised_point_jacobian(m[..., 0], m[..., 1], Z)  # (B, N, 2, 6)
    if distortion is not None:
        L = distortion_jacobian(m, distortion) @ L
    return np.einsum("bij,bnjk->bnik", K[:, :2, :2], L).reshape(b, 2 * n, 6)
