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


#: Points are evaluated this many instants at a time: the (B, 3, N) temporaries then stay
#: small enough for the allocator to reuse, where whole (T, 3, N) arrays are fresh pages
#: on every call (page faults cost more than the arithmetic at T = 1000, N = 100).
EVAL_BLOCK = 128


def _blocks(T: int):
    """Slices of at most EVAL_BLOCK instants covering range(T)."""
    return [slice(s, s + EVAL_BLOCK) for s in range(0, T, EVAL_BLOCK)]


class PerspectiveImagePath(ImagePath):
    """Image path of a pinhole camera (see the module docstring for the formulas)."""

    def __init__(self, camera, path, timing, x_star, x0, tau, on_plane, lines_star=None):
        self._init_common(camera, path, timing, x_star, x0, tau, on_plane)
        self.e0 = np.asarray(path.e0, float)
        self._hs = homogeneous(self.x_star)  # (N, 3)
        self._hs_tau = np.vstack([self._hs.T, self.tau])  # (4, N): [x*; tau]
        self.Z_star_over_d = self._desired_scale(self._hs @ camera.K_inv.T)
        self.lines_star = None if lines_star is None else np.asarray(lines_star, float)

    # -- internals ---------------------------------------------------------------------
    # Points are kept as (T, 3, N): one (3T, 4) @ (4, N) product per block of instants gives
    # them all, and each homogeneous coordinate is a contiguous (T, N) block for the divisions.
    # ``tau`` is fixed at construction (``_hs_tau``): the path treats it as read-only.

    def _h(self, q):
        """(T, 3, N) homogeneous points at exact scale: alpha_i x_i, coordinates on axis 1.

        ``[G(q) | (1 - q) e0] @ [x*; tau]``: the parallax term rides in the same product.
        """
        return self._apply(self._path.G(q), (1.0 - q)[:, None] * self.e0)

    def _hdot(self, q, dq):
        """(T, 3, N) derivative of :meth:`_h` per unit of normalised time: ``q' [G'(q) | -e0] @ [x*; tau]``."""
        hd = self._apply(self._path.dG_dq(q), np.broadcast_to(-self.e0, (len(q), 3)))
        hd *= dq[:, None, None]
        return hd

    def _apply(self, M, e):
        """(T, 3, N) ``M x*_i + tau_i e`` for (T, 3, 3) M and (T, 3) e, as one (3T, 4) @ (4, N) product."""
        T = len(M)
        if not self.tau.any():
            return (M.reshape(3 * T, 3) @ self._hs.T).reshape(T, 3, -1)
        A = np.concatenate([M, e[:, :, None]], axis=2)
        return (A.reshape(3 * T, 4) @ self._hs_tau).reshape(T, 3, -1)

    # -- public ------------------------------------------------------------------------

    def points(self, t):
        """Planned pixels: (N, 2) for scalar t, (T, N, 2) for an array of instants."""
        _, q, _, scalar = self._q(t)
        G, e = self._path.G(q), (1.0 - q)[:, None] * self.e0
        out = np.empty((len(q), self.n_points, 2))
        for sl in _blocks(len(q)):
            h = self._apply(G[sl], e[sl])
            np.divide(h[:, 0], h[:, 2], out=out[sl, :, 0])
            np.divide(h[:, 1], h[:, 2], out=out[sl, :, 1])
        return self._out(out, scalar)

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time (corrected eq. (31)).

        ``x' = (h'_xy - x h'_z) / h_z`` with ``h = alpha x``, evaluated per coordinate.
        """
        _, q, dq, scalar = self._q(t)
        G, e = self._path.G(q), (1.0 - q)[:, None] * self.e0
        dG, de = self._path.dG_dq(q), np.broadcast_to(-self.e0, (len(q), 3))
        out = np.empty((len(q), self.n_points, 2))
        for sl in _blocks(len(q)):
            h = self._apply(G[sl], e[sl])
            hd = self._apply(dG[sl], de[sl])
            hd *= dq[sl, None, None]
            for k in range(2):
                x = h[:, k] / h[:, 2]
                out[sl, :, k] = (hd[:, k] - x * hd[:, 2]) / h[:, 2]
        return self._out(out, scalar)

    def alphas(self, t):
        """alpha_i(t) = Z_i(t)/Z*_i, (N,) or (T, N)."""
        _, q, _, scalar = self._q(t)
        return self._out(self._h(q)[:, 2], scalar)

    def depth_ratios(self, t):
        """Estimated ``rho_i(t) = Z_i(t)/d*``, (N,) or (T, N); multiply by d-hat* for depths."""
        _, q, _, scalar = self._q(t)
        return self._out(self._h(q)[:, 2] * self.Z_star_over_d, scalar)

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
