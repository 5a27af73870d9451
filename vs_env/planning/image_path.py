"""Image trajectories of points and lines along a planned collineation path.

Mezouar & Chaumette, Section 6, corrected in docs/math.md §Image trajectories of points:

    h_i(t) = alpha_i(t) x_i(t) = G(t) x*_i + tau_i e(t),   e(t) = (1 - q) e0,

with ``alpha_i = Z_i/Z*_i > 0``, ``tau_i = 0`` on the reference plane, and e0 at
the scale ``K t0`` so that ``tau_i = (d* - n*^T X*_i)/Z*_i``. Velocities follow
the corrected eq. (31), ``x_i' = (G' x*_i + tau_i e' - alpha_i' x_i)/alpha_i``
with ``e' = -q' e0`` (the printed beta_i is tau_i). Depth ratios
``rho_i = Z_i/d* = alpha_i Z*_i/d*`` with ``Z*_i/d* = 1/(tau_i + n*^T m*_i)``,
which equals Section 8.1's ``det G / ((K^-1 (G0 - Phi0) Gamma K n*)^T K^-1 x)``
on the plane and replaces the printed eq. (3).
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras import Camera
from vs_env.geometry.projective import homogeneous, normalise_lines
from vs_env.planning.timing import check_instants, timing_law

__all__ = ["ImagePath", "PerspectiveImagePath"]


class ImagePath:
    """A planned image-space reference: features as functions of normalised time t in [0, 1].

    Every method accepts a scalar t (returning per-feature arrays) or a 1-D
    array of T instants (returning arrays with a leading T axis).
    """

    camera: Camera
    motion: str
    timing: str

    def _q(self, t):
        t, scalar = check_instants(t)
        q, dq = timing_law(self.timing)(t)
        return t, q, dq, scalar

    @staticmethod
    def _out(a, scalar):
        return a[0] if scalar else a

    def points(self, t):
        raise NotImplementedError

    def point_velocities(self, t):
        raise NotImplementedError

    def depth_ratios(self, t):
        raise NotImplementedError

    def collineation(self, t):
        raise NotImplementedError

    def collineation_velocity(self, t):
        raise NotImplementedError

    def camera_path(self, t):
        """Estimated camera path: ``(R(t), b(t)/d*)`` with X = R X* + b (for plotting).

        Returns rotations (3, 3) or (T, 3, 3) and scaled translations (3,) or
        (T, 3). The camera centre in F* is ``-R^T b``: it bows away from the
        chord even though b(t) is linear (docs/math.md §Conventions).
        """
        t, q, _, scalar = self._q(t)
        R, b = self._path.camera_path(q)
        return self._out(R, scalar), self._out(b, scalar)

    @property
    def n_points(self) -> int:
        return len(self.x_star)

    def _init_common(self, camera, path, timing, x_star, x0, tau, on_plane) -> None:
        self.camera = camera
        self._path = path
        self.motion = path.motion
        self.timing = timing
        self.x_star = np.asarray(x_star, float)
        self.x0 = np.asarray(x0, float)
        self.tau = np.asarray(tau, float)
        self.on_plane = np.asarray(on_plane, bool)
        self.n_star = np.asarray(path.n_star, float)

    def _desired_scale(self, rays_star: np.ndarray) -> np.ndarray:
        """``1/(tau_i + n*^T r*_i)``: Z*_i/d* (pinhole rays m*) or |X*_i|/d* (unit sphere rays).

        From ``tau_i = (d* - n*^T X*_i)/Z*_i`` (or ``/|X*_i|``). Under a poor K-hat the
        off-plane estimate can come out non-positive; such points fall back to their ray's
        intersection with the plane, ``1/(n*^T r*)``, and where the ray misses the plane to
        d* itself (as plain IBVS assumes). They are flagged in ``depth_fallback``: an
        estimate for L-hat, never a NaN.
        """
        plane = rays_star @ self.n_star
        denom = self.tau + plane
        self.depth_fallback = ~(denom > 1e-9)
        denom = np.where(self.depth_fallback, plane, denom)
        return 1.0 / np.where(denom > 1e-9, denom, 1.0)


class PerspectiveImagePath(ImagePath):
    """Image path of a pinhole camera (see the module docstring for the formulas)."""

    def __init__(self, camera, path, timing, x_star, x0, tau, on_plane, lines_star=None):
        self._init_common(camera, path, timing, x_star, x0, tau, on_plane)
        self.e0 = np.asarray(path.e0, float)
        self._hs = homogeneous(self.x_star)  # (N, 3)
        self.Z_star_over_d = self._desired_scale(self._hs @ camera.K_inv.T)
        self.lines_star = None if lines_star is None else np.asarray(lines_star, float)

    # -- internals ---------------------------------------------------------------------

    def _h(self, q):
        """(T, N, 3) homogeneous points at exact scale: alpha_i x_i."""
        Gx = np.matmul(self._path.G(q), self._hs.T).transpose(0, 2, 1)  # matmul: einsum is 10x slower here
        if not self.tau.any():
            return Gx
        return Gx + ((1.0 - q)[:, None, None] * self.tau[None, :, None]) * self.e0

    def _hdot(self, q, dq):
        dGx = np.matmul(self._path.dG_dq(q), self._hs.T).transpose(0, 2, 1)
        return dq[:, None, None] * (dGx - self.tau[:, None] * self.e0)

    # -- public ------------------------------------------------------------------------

    def points(self, t):
        """Planned pixels: (N, 2) for scalar t, (T, N, 2) for an array of instants."""
        _, q, _, scalar = self._q(t)
        h = self._h(q)
        return self._out(h[..., :2] / h[..., 2:3], scalar)

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time (corrected eq. (31))."""
        _, q, dq, scalar = self._q(t)
        h, hd = self._h(q), self._hdot(q, dq)
        x = h[..., :2] / h[..., 2:3]
        v = (hd[..., :2] - x * hd[..., 2:3]) / h[..., 2:3]
        return self._out(v, scalar)

    def alphas(self, t):
        """alpha_i(t) = Z_i(t)/Z*_i, (N,) or (T, N)."""
        _, q, _, scalar = self._q(t)
        return self._out(self._h(q)[..., 2], scalar)

    def depth_ratios(self, t):
        """Estimated ``rho_i(t) = Z_i(t)/d*``, (N,) or (T, N); multiply by d-hat* for depths."""
        _, q, _, scalar = self._q(t)
        return self._out(self._h(q)[..., 2] * self.Z_star_over_d, scalar)

    def collineation(self, t):
        """G(t) at exact scale, (3, 3) or (T, 3, 3); G(0) = G0 normalised, G(1) = I."""
        _, q, _, scalar = self._q(t)
        return self._out(self._path.G(q), scalar)

    def collineation_velocity(self, t):
        """dG/dt per unit of normalised time, (3, 3) or (T, 3, 3)."""
        _, q, dq, scalar = self._q(t)
        return self._out(dq[:, None, None] * self._path.dG_dq(q), scalar)

    def lines(self, t):
        """Planned homogeneous image lines ``l(t) ∝ G(t)^-T l*``: (M, 3) or (T, M, 3), unit (a, b)."""
        if self.lines_star is None:
            raise ValueError("this path was planned without lines; pass initial_lines= and desired_lines=")
        _, q, _, scalar = self._q(t)
        Ginv = np.linalg.inv(self._path.G(q))
        l = np.einsum("tji,mj->tmi", Ginv, self.lines_star)  # G^-T l*
        return self._out(normalise_lines(l), scalar)
