"""Image trajectories of points and lines along a planned collineation path, for one episode or B.

Mezouar & Chaumette, Section 6, corrected in docs/math.md §Image trajectories of points:

    h_i(t) = alpha_i(t) x_i(t) = G(t) x*_i + tau_i e(t),   e(t) = (1 - q) e0,

with ``alpha_i = Z_i/Z*_i > 0``, ``tau_i = 0`` on the reference plane, and e0 at
the scale ``K t0`` so that ``tau_i = (d* - n*^T X*_i)/Z*_i``. Velocities follow
the corrected eq. (31), ``x_i' = (G' x*_i + tau_i e' - alpha_i' x_i)/alpha_i``
with ``e' = -q' e0`` (the printed beta_i is tau_i). Depth ratios
``rho_i = Z_i/d* = alpha_i Z*_i/d*`` with ``Z*_i/d* = 1/(tau_i + n*^T m*_i)``,
which equals Section 8.1's ``det G / ((K^-1 (G0 - Phi0) Gamma K n*)^T K^-1 x)``
on the plane and replaces the printed eq. (3).

Both cameras evaluate one form (:class:`RayPaths`, over a leading batch axis B; the
scalar paths are its case B = 1): rays ``h_i(q) = H(q) r*_i + tau_i (1 - q) t0`` in
the normalised (pinhole, ``r* = K^-1 x*``) or mirror (unified, ``r* = X*_s``) frame,
with ``H(q) = sum_k f_k(q) H_k`` (:func:`~vs_env.planning.collineation.basis_coefficients`),
projected by the unified model ``m = h_xy/(h_z + xi |h|)``, ``x = K m`` (xi = 0: the
pinhole ``h_xy/h_z``; docs/math.md §Central catadioptric cameras) with velocities
``m' = (h'_xy - m D')/D``, ``D = h_z + xi |h|``, ``D' = h'_z + xi h.h'/|h|``.
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras import Camera
from vs_env.geometry.projective import homogeneous, normalise_lines
from vs_env.planning.collineation import ONE_MINUS_Q_SLOT, basis_coefficients
from vs_env.planning.timing import check_instants, timing_law

__all__ = ["ImagePath", "PerspectiveImagePath", "RayPaths", "desired_scale", "cofactor", "planned_lines"]

#: Rows x instants x points per evaluation chunk: the chunk's temporaries stay in the cache
#: (whole (T, 3, N) arrays would be fresh pages on every call: page faults cost more than
#: the arithmetic at T = 1000, N = 100).
_CHUNK = 16384


def desired_scale(rays_star, tau, n_star):
    """``1/(tau_i + n*^T r*_i)`` (B, N): Z*_i/d* (pinhole rays m*) or |X*_i|/d* (unit sphere rays), and the fallback flags.

    From ``tau_i = (d* - n*^T X*_i)/Z*_i`` (or ``/|X*_i|``). Under a poor K-hat the
    off-plane estimate can come out non-positive; such points fall back to their ray's
    intersection with the plane, ``1/(n*^T r*)``, and where the ray misses the plane to
    d* itself (as plain IBVS assumes). They are flagged: an estimate for L-hat, never a NaN.
    """
    plane = np.einsum("bnj,bj->bn", rays_star, n_star)
    denom = tau + plane
    fallback = ~(denom > 1e-9)
    denom = np.where(fallback, plane, denom)
    return 1.0 / np.where(denom > 1e-9, denom, 1.0), fallback


def cofactor(A: np.ndarray) -> np.ndarray:
    """cof(A) = det(A) A^-T for (..., 3, 3): lines map by it even where A is singular (columns: cross products)."""
    a1, a2, a3 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    return np.stack([np.cross(a2, a3), np.cross(a3, a1), np.cross(a1, a2)], axis=-1)


def planned_lines(G, lines_star):
    """Lines ``l(t) ∝ G(t)^-T l*`` with unit (a, b) and the sign of ``normalise_lines``: G (..., T, 3, 3), l* (..., M, 3) -> (..., T, M, 3).

    ``G^-T = cof(G)/det G``, with the sign of det G so that the scale stays positive.
    """
    cof = cofactor(G) * np.sign(np.linalg.det(G))[..., None, None]
    return normalise_lines(np.einsum("...tij,...mj->...tmi", cof, lines_star))


class RayPaths:
    """B planned paths as ray bases, evaluated on a grid of instants (module docstring for the formulas).

    ``basis`` names the form of ``Hk`` (B, 4, 3, 3) ("general", "rotation", "translation"),
    ``angle`` (B,) its angle, ``rays_star`` (B, N, 3) the desired rays, ``tau`` (B, N),
    ``t0`` (B, 3) the off-plane direction (normalised or mirror frame), ``xi`` (B,), ``K``
    (B, 3, 3) the assumed intrinsics, ``scale`` (B, N) ``Z*_i/d*`` or ``|X*_i|/d*``.
    """

    def _init_rays(self, basis, timing, Hk, angle, rays_star, tau, t0, xi, K, scale, pixel_basis=False) -> None:
        self.basis, self.timing = basis, timing
        self.Hk, self.angle = Hk, angle
        self.xi, self.K = np.asarray(xi, float), K
        self.scale = scale
        # A pinhole projection is linear in the rays: K is folded into the basis, the rays are
        # then ``K h`` (pixel frame, same z) and a pixel is ``(K h)_xy/h_z`` with no K applied per instant.
        self._pixel_basis = bool(pixel_basis)
        self._P = self._ray_basis(Hk, rays_star, tau, t0)

    def _ray_basis(self, Hk, rays_star, tau, t0):
        """P[b, k, c, i] = (H_k r*_i)_c, plus tau_i t0 on the (1 - q) slot; times K in the pixel basis."""
        P = np.einsum("bkcj,bij->bkci", Hk, rays_star)
        slot = ONE_MINUS_Q_SLOT[self.basis]
        if slot is not None:
            P[:, slot] += t0[:, :, None] * tau[:, None, :]
        if self._pixel_basis:
            P = np.einsum("bcj,bkji->bkci", self.K, P)
        return P

    def _instants(self, t):
        """(q, dq) of shape (B, T) for instants (T,) shared or (B, T) per row."""
        B = len(self.angle)
        t = np.asarray(t, dtype=float)
        if t.ndim == 2:
            if t.shape[0] != B:
                raise ValueError(f"per-row instants must have shape (B, T) with B = {B}, got {t.shape}")
            flat, _ = check_instants(t.reshape(-1))
            q, dq = timing_law(self.timing)(flat.reshape(t.shape))
            return np.asarray(q, float), np.asarray(dq, float)
        t, scalar = check_instants(t)
        if scalar:
            raise ValueError("t must be a 1-D array of instants (T,) or (B, T); for one instant pass [t]")
        q, dq = timing_law(self.timing)(t)  # once for the shared grid
        shape = (B, len(t))
        return np.broadcast_to(np.asarray(q, float), shape), np.broadcast_to(np.asarray(dq, float), shape)

    def _chunks(self, B, T, N):
        """(rows, instants) slices whose (rows x instants x points) stays below _CHUNK."""
        if T * max(N, 1) >= _CHUNK:
            step = max(1, _CHUNK // N)
            return [(slice(b, b + 1), slice(s, s + step)) for b in range(B) for s in range(0, T, step)]
        step = max(1, _CHUNK // (T * max(N, 1)))
        return [(slice(s, s + step), slice(None)) for s in range(0, B, step)]

    def _rays(self, q, dq=None, rows=slice(None)):
        """(b, T, 3, N) rays ``h`` (or, given dq, ``dh/dt``) of the rows ``rows``."""
        P = self._P[rows]
        b, N = P.shape[0], P.shape[-1]
        F = basis_coefficients(self.basis, self.angle[rows], q, dq)
        if N == 0:
            return np.zeros(F.shape[:2] + (3, 0))
        return np.matmul(F, P.reshape(b, 4, 3 * N)).reshape(b, -1, 3, N)

    def evaluate(self, t, velocities: bool = True, depths: bool = True):
        """``(points, point_velocities, depth_ratios)`` on one grid: (B, T, N, 2), (B, T, N, 2), (B, T, N).

        One pass for all three, which share the rays; a part not asked for is None.
        ``rho = h_z s`` with s = ``scale``. For B paths stepped each at its own instant,
        pass t of shape (B, 1).
        """
        return self._evaluate_all(t, velocities, depths)[:3]

    def distance_ratios(self, t):
        """Estimated ``|X_i(t)|/d* = |h| s`` (B, T, N) (the unified camera's interaction matrices take it)."""
        return self._evaluate_all(t, False, False, True)[3]

    def _evaluate_all(self, t, velocities: bool = True, depths: bool = True, distances: bool = False):
        """:meth:`evaluate` plus the distance ratios (None unless asked for)."""
        q, dq = self._instants(t)
        B, T = q.shape
        N = self._P.shape[-1]
        pts = np.empty((B, T, N, 2))
        vel = np.empty((B, T, N, 2)) if velocities else None
        rho = np.empty((B, T, N)) if depths else None
        dist = np.empty((B, T, N)) if distances else None
        K2, c = self.K[:, :2, :2], self.K[:, :2, 2]
        unified = bool(np.any(self.xi != 0.0))
        for rs, ts in self._chunks(B, T, N):
            qq = q[rs, ts]
            h = self._rays(qq, rows=rs)
            xi = self.xi[rs, None, None]
            nrm = np.sqrt(np.einsum("btcn,btcn->btn", h, h)) if unified or distances else None
            iD = 1.0 / (h[:, :, 2] + xi * nrm if unified else h[:, :, 2])
            x = pts[rs, ts]
            if self._pixel_basis:
                np.multiply(h[:, :, 0], iD, out=x[..., 0])
                np.multiply(h[:, :, 1], iD, out=x[..., 1])
                m = None
            else:
                m = h[:, :, :2] * iD[:, :, None]  # (b, t, 2, N)
                self._apply_K(K2[rs, None, None], m, x, c[rs, None, None])
            if velocities:
                hd = self._rays(qq, dq[rs, ts], rows=rs)
                Dd = hd[:, :, 2] + xi * np.einsum("btcn,btcn->btn", h, hd) / nrm if unified else hd[:, :, 2]
                v = vel[rs, ts]
                if self._pixel_basis:  # x' = (h'_xy - x h'_z)/h_z
                    for k in (0, 1):
                        np.multiply(x[..., k], Dd, out=v[..., k])
                        np.subtract(hd[:, :, k], v[..., k], out=v[..., k])
                        v[..., k] *= iD
                else:  # m' = (h'_xy - m D')/D, x' = K2 m'
                    md = hd[:, :, :2]
                    md -= m * Dd[:, :, None]
                    md *= iD[:, :, None]
                    self._apply_K(K2[rs, None, None], md, v)
            if depths:
                np.multiply(h[:, :, 2], self.scale[rs, None, :], out=rho[rs, ts])
            if distances:
                np.multiply(nrm, self.scale[rs, None, :], out=dist[rs, ts])
        return pts, vel, rho, dist

    @staticmethod
    def _apply_K(k, m, out, c=None):
        """out[..., i, c] = sum_j K2[c, j] m[..., j, i] (+ c): pixels of normalised points (b, t, 2, N) into (b, t, N, 2)."""
        for r in (0, 1):
            o = out[..., r]
            np.multiply(m[:, :, r], k[..., r, r], out=o)
            if np.any(k[..., r, 1 - r]):
                o += m[:, :, 1 - r] * k[..., r, 1 - r]
            if c is not None:
                o += c[..., r]

    def alphas(self, t):
        """The positive factor of each ray, (B, T, N): ``Z_i/Z*_i`` (pinhole) or ``|X_i|/|X*_i|`` (unified)."""
        q, _ = self._instants(t)
        h = self._rays(q)
        return np.where(self.xi[:, None, None] != 0.0, np.sqrt(np.einsum("btcn,btcn->btn", h, h)), h[:, :, 2])

    def euclidean(self, t):
        """``H(t)`` (B, T, 3, 3), the Euclidean path at exact scale."""
        q, _ = self._instants(t)
        F = basis_coefficients(self.basis, self.angle, q)
        B, T = F.shape[:2]
        return np.matmul(F, self.Hk.reshape(B, 4, 9)).reshape(B, T, 3, 3)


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
        """``1/(tau_i + n*^T r*_i)`` and ``depth_fallback`` (:func:`desired_scale` at B = 1)."""
        scale, fallback = desired_scale(np.asarray(rays_star, float)[None], self.tau[None], self.n_star[None])
        self.depth_fallback = fallback[0]
        return scale[0]

    def _one(self, rays_star, t0, xi, pixel_basis=False):
        """This path as a :class:`RayPaths` of one row (its points are evaluated by the batched evaluator)."""
        p = self._path
        Hk = p.Hk if hasattr(p, "Hk") else self.camera.K_inv @ p.Gk @ self.camera.K
        one = RayPaths()
        scale = self._desired_scale(rays_star)
        one._init_rays(p.basis, self.timing, Hk[None], np.array([p.angle]), np.asarray(rays_star, float)[None],
                       self.tau[None], np.asarray(t0, float)[None], np.array([xi]), self.camera.K[None], scale[None],
                       pixel_basis)
        return one, scale

    def _evaluate(self, t, **parts):
        """The batched evaluator at B = 1, for scalar or 1-D t."""
        t, scalar = check_instants(t)
        out = self._rays_one._evaluate_all(t, **parts)
        return [None if a is None else self._out(a[0], scalar) for a in out]


class PerspectiveImagePath(ImagePath):
    """Image path of a pinhole camera (see the module docstring for the formulas).

    Points are rays ``h = H(q) m* + tau (1 - q) K^-1 e0`` of the normalised frame (``h_z = alpha``),
    evaluated by :class:`RayPaths` with xi = 0.
    """

    def __init__(self, camera, path, timing, x_star, x0, tau, on_plane, lines_star=None):
        self._init_common(camera, path, timing, x_star, x0, tau, on_plane)
        self.e0 = np.asarray(path.e0, float)
        m_star = homogeneous(self.x_star) @ camera.K_inv.T
        self._rays_one, self.Z_star_over_d = self._one(m_star, camera.K_inv @ self.e0, 0.0, pixel_basis=True)
        self.lines_star = None if lines_star is None else np.asarray(lines_star, float)

    # -- public ------------------------------------------------------------------------

    def points(self, t):
        """Planned pixels: (N, 2) for scalar t, (T, N, 2) for an array of instants."""
        return self._evaluate(t, velocities=False, depths=False)[0]

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time (corrected eq. (31)).

        ``x' = K_2x2 (h'_xy - m h'_z) / h_z`` with ``m = h_xy/h_z``, ``h = alpha m``.
        """
        return self._evaluate(t, depths=False)[1]

    def alphas(self, t):
        """alpha_i(t) = Z_i(t)/Z*_i, (N,) or (T, N)."""
        t, scalar = check_instants(t)
        return self._out(self._rays_one.alphas(t)[0], scalar)

    def depth_ratios(self, t):
        """Estimated ``rho_i(t) = Z_i(t)/d*``, (N,) or (T, N); multiply by d-hat* for depths."""
        return self._evaluate(t, velocities=False)[2]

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
        return self._out(planned_lines(self._path.G(q), self.lines_star), scalar)
