"""The central catadioptric camera, unified model (Geyer & Daniilidis; Barreto) with mirror parameter xi."""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points
from vs_env.cameras.base import Camera, _depths, _finite_image

__all__ = ["UnifiedCamera", "unified_interaction_matrices", "FOV_EPS", "EQUATOR_EPS", "DEGENERATE_RTOL"]


#: A point is inside the unified model's field of view when ``Z + xi |X| > FOV_EPS |X|``,
#: i.e. its unit-sphere point has ``z_s > -xi`` (with this margin): there the
#: projection from ``(0, 0, -xi)`` onto the normalised plane is one-to-one.
FOV_EPS = 1e-9

#: interaction_matrix() refuses to rebuild a point from its depth Z when its sphere
#: point has |z_s| below this: on the camera's Z = 0 plane the depth does not fix
#: the distance (X = (Z / z_s) X_s is 0/0); pass ``distance=`` instead.
EQUATOR_EPS = 1e-6

#: check_line_conics rejects a conic as degenerate when its normalised singular-value
#: ratio sigma_3/sigma_1 is below this fraction of the one eq. (6) predicts (xi > 0 only).
DEGENERATE_RTOL = 1e-3


class UnifiedCamera(Camera):
    """Central catadioptric camera, unified model (Geyer & Daniilidis; Barreto).

    Hadj-Abdelkader, Mezouar & Martinet, eq. (1): a point X of the mirror frame
    is projected onto the unit sphere, ``X_s = X / |X|``, then from the point
    ``(0, 0, -xi)`` onto the normalised plane,

        m = (X / (Z + xi |X|),  Y / (Z + xi |X|),  1),      x = K m,

    with ``K = K_c M`` folding the mirror's ``(psi - xi)`` into the focal lengths.
    ``xi = 0`` is the pinhole camera, ``xi = 1`` the parabolic mirror (with an
    orthographic lens). Points with Z < 0 are visible when xi > 0; the field of
    view is the cone ``Z + xi |X| > 0`` (sphere points with ``z_s > -xi``).

    Parameters
    ----------
    K : (3, 3) generalised intrinsic matrix ``K_c M``.
    xi : mirror parameter in [0, 1].
    width, height : image size in pixels.
    """

    def __init__(self, K, xi: float, width: int = 1024, height: int = 768):
        super().__init__(K, width, height)
        try:
            xi = float(xi)
        except (TypeError, ValueError):
            raise ValueError(f"xi must be a number in [0, 1], got {xi!r}") from None
        if not np.isfinite(xi) or not 0.0 <= xi <= 1.0:
            raise ValueError(
                f"xi must lie in [0, 1] (0: pinhole, 1: parabolic mirror), got {xi}; "
                "the unified model of this class covers the central catadioptric cameras up to the parabola"
            )
        self.xi = xi

    def __repr__(self) -> str:
        return super().__repr__()[:-1] + f", xi={self.xi:.6g})"

    def with_intrinsics(self, K) -> "UnifiedCamera":
        return UnifiedCamera(K, self.xi, self.width, self.height)

    # -- points ------------------------------------------------------------------------

    def _image_of(self, P):
        """Unvalidated projection of (..., 3) points: ``(uv, D, rho)`` with D = Z + xi |X|."""
        P = np.asarray(P, dtype=float)
        rho = np.linalg.norm(P, axis=-1)
        D = P[..., 2] + self.xi * rho
        m = P[..., :2] / D[..., None]
        return m @ self.K2.T + self.K[:2, 2], D, rho

    def in_fov(self, P) -> np.ndarray:
        """(N,) bool: the point is inside the mirror's field of view, ``Z + xi |X| > FOV_EPS |X|``."""
        P = _unit_scale(as_points(P, 3, "P"))
        rho = np.linalg.norm(P, axis=1)
        return (rho > 0.0) & (P[:, 2] + self.xi * rho > FOV_EPS * rho)

    def project(self, P) -> np.ndarray:
        """(N, 3) points in the mirror frame -> (N, 2) pixels (eq. (1), then x = K m).

        Raises ``ValueError`` for points outside the mirror's field of view
        (``Z + xi |X| <= 0``, e.g. Z <= 0 for the pinhole) or at the centre:
        they have no image. :meth:`project_masked` returns a mask instead.
        """
        P = as_points(P, 3, "P")
        ok = self.in_fov(P)
        if not ok.all():
            bad = np.flatnonzero(~ok).tolist()
            raise ValueError(
                f"points {bad} are outside the mirror's field of view (Z + xi |X| <= 0 with xi = {self.xi}); "
                "a central catadioptric camera cannot see them"
            )
        with np.errstate(over="ignore", invalid="ignore"):
            uv = self._image_of(_unit_scale(P))[0]
        return _finite_image(uv)

    def project_masked(self, P) -> tuple[np.ndarray, np.ndarray]:
        """Projection that never raises on geometry: ``(uv, visible)``.

        ``visible[i]`` is False when point i is outside the field of view or
        outside the image. Its ``uv`` stays finite: the point is pushed onto the
        edge of the field of view (as the pinhole camera pushes it in front of
        the lens), and pixels are clipped to +-1e6.
        """
        P = as_points(P, 3, "P")
        rho = np.linalg.norm(P, axis=1)
        D = P[:, 2] + self.xi * rho
        ok = (rho > 0.0) & (D > FOV_EPS * rho)
        Dc = np.where(ok, D, np.maximum(FOV_EPS * rho, 1e-300))
        uv = (P[:, :2] / Dc[:, None]) @ self.K2.T + self.K[:2, 2]
        uv = np.clip(uv, -1e6, 1e6)
        return uv, ok & self.in_image(uv)

    def lift(self, uv) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit-sphere points X_s (docs/math.md §Central catadioptric cameras).

        With ``(x, y, 1) = K^-1 (u, v, 1)`` and ``r^2 = x^2 + y^2``:

            lambda = (xi + sqrt(1 + (1 - xi^2) r^2)) / (1 + r^2),   X_s = (lambda x, lambda y, lambda - xi).

        This equals the paper's eqs. (3)-(4), ``X_s = (1/eta + xi) (x, y, 1/(1 + xi eta))``,
        without their 0/0 on the horizon circle r = 1/xi; docs/math.md §Central catadioptric cameras also notes the
        paper's quadratic has a typo, ``(x + y)^2`` for ``x^2 + y^2``.
        """
        m = self.normalised(uv)
        return np.stack(_sphere_point(m[:, 0], m[:, 1], self.xi), axis=1)

    def interaction_matrix(self, uv, Z=None, *, distance=None) -> np.ndarray:
        """Pixel interaction matrix of image points, shape (2N, 6), twist ``[v; w]``.

        :func:`unified_interaction_matrices` at B = 1 (the formula and the
        checks are there): the point is rebuilt from its pixel and either its
        depth Z (``X = (Z / z_s) X_s``) or its distance ``|X|`` (``X = distance
        X_s``), with ``X_s = lift(uv)``. For xi = 0 this is the pinhole matrix.
        Rows ``2i``, ``2i+1`` belong to point i, as for :class:`PinholeCamera`.

        Z is the depth coordinate (``Z_hat = d_hat* rho`` from ``path.depth_ratios``).
        Raises ValueError when it cannot fix the point: |Z| < 1e-12 (the point
        would be at the centre), Z of the wrong sign for that pixel's ray, or
        ``|z_s| < EQUATOR_EPS``: a ray in the camera's Z = 0 plane has Z = 0 at
        every distance. Catadioptric paths cross that plane; a caller that can
        hit it should pass ``distance`` (``path.distance_ratios`` times d-hat*).
        """
        uv = as_points(uv, 2, "uv")
        n = len(uv)
        if (Z is None) == (distance is None):
            raise ValueError("give exactly one of Z (depths) and distance (|X|) per point")
        Z = None if Z is None else _depths(Z, n)[None]
        distance = None if distance is None else _depths(distance, n)[None]
        return unified_interaction_matrices(self.K[None], self.K_inv[None], np.array([self.xi]), uv[None], Z,
                                            distance)[0]

    # -- lines ---------------------------------------------------------------------

    def line_conic(self, h) -> np.ndarray:
        """Image conic ``Omega_i = K^-T Omega K^-1`` of 3D lines (eq. (6)), (M, 3, 3) or (3, 3).

        ``h`` is the normal of the line's interpretation plane (through the mirror
        centre), any scale and sign; it is normalised first since eq. (6)
        needs |h| = 1:

                    [ hx^2 - xi^2 (1 - hy^2)   hx hy (1 - xi^2)          hx hz ]
            Omega = [ hx hy (1 - xi^2)         hy^2 - xi^2 (1 - hx^2)    hy hz ]
                    [ hx hz                    hy hz                     hz^2  ]

        Image points x of the line satisfy ``x^T Omega_i x = 0``. With xi = 0 the
        conic is the double line ``l l^T``, l = K^-T h.
        """
        single = np.ndim(h) == 1
        h = as_points(h, 3, "h")
        nrm = np.linalg.norm(h, axis=1)
        if np.any(nrm < 1e-300):
            raise ValueError("an interpretation-plane normal h is zero; a 3D line through the mirror centre has no image")
        hx, hy, hz = (h / nrm[:, None]).T
        xi2 = self.xi**2
        Om = np.empty((len(h), 3, 3))
        Om[:, 0, 0] = hx**2 - xi2 * (1.0 - hy**2)
        Om[:, 1, 1] = hy**2 - xi2 * (1.0 - hx**2)
        Om[:, 2, 2] = hz**2
        Om[:, 0, 1] = Om[:, 1, 0] = hx * hy * (1.0 - xi2)
        Om[:, 0, 2] = Om[:, 2, 0] = hx * hz
        Om[:, 1, 2] = Om[:, 2, 1] = hy * hz
        C = self.K_inv.T @ Om @ self.K_inv
        return C[0] if single else C

    def project_line(self, P1, P2) -> np.ndarray:
        """Image conics (M, 3, 3) of the 3D lines through P1[i] and P2[i] (h = P1 x P2)."""
        P1 = as_points(P1, 3, "P1")
        P2 = as_points(P2, 3, "P2")
        if len(P1) != len(P2):
            raise ValueError(f"P1 and P2 must hold as many points, got {len(P1)} and {len(P2)}")
        return self.line_conic(np.cross(P1, P2))

    def polar_line(self, conic) -> np.ndarray:
        """Polar line of the principal point w.r.t. a line conic: ``l ∝ Omega_i O_i ∝ K^-T h`` (eqs. 7-8).

        ``conic`` is (3, 3) or (M, 3, 3), symmetric, any scale and sign. Returns
        (3,) or (M, 3) lines with unit norm (not unit (a, b): the horizon line
        h = e_3 has l = (0, 0, 1), the line at infinity). Raises ValueError when
        the polar line is undefined, ``Omega_i O_i = 0``: that is ``h_z = 0``,
        a line whose interpretation plane holds the optical axis (a radial line).
        Recover the normal with ``h = K^T l / |K^T l|`` (eq. (8)).
        """
        single = np.ndim(conic) == 2
        C = _as_conics(conic, "conic")
        O = self.K[:, 2]
        l = C @ O
        scale = np.linalg.norm(C, axis=(1, 2)) * np.linalg.norm(O)
        nrm = np.linalg.norm(l, axis=1)
        if np.any(nrm <= 1e-8 * scale):
            bad = np.flatnonzero(nrm <= 1e-8 * scale).tolist()
            raise ValueError(
                f"conics {bad}: the polar line of the principal point is undefined (Omega_i O_i = 0, h_z = 0): "
                "the 3D line's interpretation plane contains the optical axis; such radial lines cannot be used"
            )
        l = l / nrm[:, None]
        big = np.take_along_axis(l, np.argmax(np.abs(l), axis=1)[:, None], axis=1)
        l = l * np.sign(big)
        return l[0] if single else l

    def check_line_conics(self, conic, name: str = "conics") -> np.ndarray:
        """Validate (M, 3, 3) conics as images of 3D lines; returns them symmetrised, unit Frobenius.

        Raises ValueError for NaN/inf, wrong shapes, non-symmetric or zero
        matrices, an undefined polar line (h_z = 0), and degenerate conics when
        xi > 0. The image of a line is then a proper conic (``det Omega =
        xi^4 h_z^4`` for unit h), so a conic whose ``K^T Omega_i K`` has a
        smallest-to-largest singular value ratio below ``DEGENERATE_RTOL`` times
        that of eq. (6)'s conic with the same polar line (a point, a double line
        or a line pair) images no 3D line. The test is loose on purpose: conics
        measured with the true camera pass it under an estimate K-hat.
        """
        C = _as_conics(conic, name)
        C = C / np.linalg.norm(C, axis=(1, 2), keepdims=True)
        try:
            l = self.polar_line(C)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None
        if self.xi > 0.0:
            sv = np.linalg.svd(self.K.T @ C @ self.K, compute_uv=False)
            sv_model = np.linalg.svd(self.K.T @ self.line_conic(l @ self.K) @ self.K, compute_uv=False)
            bad = sv[:, 2] / sv[:, 0] < DEGENERATE_RTOL * sv_model[:, 2] / sv_model[:, 0]
            if np.any(bad):
                raise ValueError(
                    f"{name} {np.flatnonzero(bad).tolist()} are degenerate (rank < 3: a double line, a line pair "
                    f"or a point); with xi = {self.xi} the image of a 3D line is a proper conic"
                )
        return C


def _sphere_point(x, y, xi):
    """The unit-sphere point ``(lambda x, lambda y, lambda - xi)`` of normalised coordinates (x, y), any
    broadcastable shapes: the lifting formula of :meth:`UnifiedCamera.lift`, written once."""
    r2 = x**2 + y**2
    lam = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (1.0 + r2)
    return lam * x, lam * y, lam - xi


def unified_interaction_matrices(K, K_inv, xi, uv, Z=None, distance=None) -> np.ndarray:
    """Pixel interaction matrices of image points of B unified cameras, (B, 2N, 6), twist ``[v; w]``.

    Row b is camera ``(K[b], xi[b])`` (K_inv[b] its inverse) at its pixels
    ``uv[b]`` (B, N, 2), each point rebuilt from ``X_s = lift(uv)`` and its
    depth ``Z[b]`` (B, N), ``X = (Z / z_s) X_s``, or its distance
    ``distance[b]`` (B, N), ``X = |X| X_s``: give exactly one. With
    ``D = Z + xi |X|`` and ``m = (X, Y)/D`` (Barreto et al.'s unified-model
    Jacobian written by the chain rule, docs/math.md §Central catadioptric cameras):

        J = dm/dX = (1/D) ([I_2 | 0] - m g^T),   g = e_3 + xi X/|X|,
        dX/dt = -v + [X]x w,
        L_px = K_2x2 J [-I_3 | [X]x] = K_2x2 [-J | J [X]x],

    where row r of ``J [X]x`` is ``J_r x X``. For xi = 0 this is the pinhole
    matrix. Rows ``2i``, ``2i+1`` of a camera belong to its point i.
    :meth:`UnifiedCamera.interaction_matrix` is this function at B = 1; every
    operation is elementwise over (B, N), so a row's bits do not depend on B.

    Raises ValueError where a point is not fixed: ``|Z| < 1e-12``, a ray with
    ``|z_s| < EQUATOR_EPS`` given a depth (on the camera's Z = 0 plane the
    depth does not fix the distance), Z of the wrong sign for the ray, or a
    non-positive distance. The inputs' shapes and finiteness are the caller's
    (:meth:`UnifiedCamera.interaction_matrix`, ``controllers.law_inputs``).
    """
    if (Z is None) == (distance is None):
        raise ValueError("give exactly one of Z (depths) and distance (|X|) per point")
    u, v = uv[..., 0], uv[..., 1]
    Ki = K_inv[:, None]  # (B, 1, 3, 3): broadcasts over the points
    x = Ki[..., 0, 0] * u + Ki[..., 0, 1] * v + Ki[..., 0, 2]
    y = Ki[..., 1, 0] * u + Ki[..., 1, 1] * v + Ki[..., 1, 2]
    xi = np.asarray(xi, dtype=float)[:, None]
    sx, sy, sz = _sphere_point(x, y, xi)
    if distance is not None:
        dist = distance
        if np.any(dist <= 0):
            raise ValueError(f"distances |X| must be positive{_at(dist <= 0)}")
    else:
        if not (np.abs(Z) >= 1e-12).all():
            raise ValueError(f"a depth Z is zero{_at(~(np.abs(Z) >= 1e-12))}: the interaction matrix is undefined there")
        on_plane = np.abs(sz) < EQUATOR_EPS
        if on_plane.any():
            raise ValueError(
                f"points{_at(on_plane)} lie on the camera's Z = 0 plane (|z_s| < {EQUATOR_EPS}): their depth Z "
                "does not determine their distance; pass distance=|X| instead"
            )
        dist = Z / sz
        if np.any(dist <= 0):
            raise ValueError(f"points{_at(dist <= 0)}: the sign of Z disagrees with the pixel's ray (z_s); check the depths")
    X = np.stack([dist * sx, dist * sy, dist * sz], axis=-1)  # (B, N, 3)
    rho = np.sqrt(X[..., 0] ** 2 + X[..., 1] ** 2 + X[..., 2] ** 2)
    D = X[..., 2] + xi * rho
    m = X[..., :2] / D[..., None]
    g = (xi / rho)[..., None] * X
    g[..., 2] += 1.0
    J = -m[..., :, None] * g[..., None, :]  # (B, N, 2, 3)
    J[..., 0, 0] += 1.0
    J[..., 1, 1] += 1.0
    J /= D[..., None, None]
    Xr = X[..., None, :]
    M = np.empty(J.shape[:-1] + (6,))
    M[..., :3] = -J
    M[..., 3] = J[..., 1] * Xr[..., 2] - J[..., 2] * Xr[..., 1]  # J_r x X
    M[..., 4] = J[..., 2] * Xr[..., 0] - J[..., 0] * Xr[..., 2]
    M[..., 5] = J[..., 0] * Xr[..., 1] - J[..., 1] * Xr[..., 0]
    K2 = K[:, None, :2, :2, None]  # (B, 1, 2, 2, 1): K_2x2 row by row, elementwise
    L = K2[..., 0, :] * M[..., None, 0, :] + K2[..., 1, :] * M[..., None, 1, :]
    return L.reshape(len(L), -1, 6)


def _at(bad: np.ndarray) -> str:
    """Where a (B, N) check failed: ``" [i, ...]"`` point indices for one camera, ``[[b, i], ...]`` for a batch."""
    idx = np.argwhere(bad)
    return f" {idx[:, 1].tolist()}" if len(bad) == 1 else f" (sub-env, point) {idx[:10].tolist()}"


def _unit_scale(P: np.ndarray) -> np.ndarray:
    """Rows of P with |coordinates| beyond [1e-150, 1e150] rescaled to max 1 (their images are
    scale-invariant) so that |X| neither overflows nor underflows; other rows are kept as they are."""
    s = np.max(np.abs(P), axis=1)
    far = (s > 1e150) | ((s < 1e-150) & (s > 0))
    if not far.any():
        return P
    P = P.copy()
    P[far] /= s[far, None]
    return P


def _as_conics(conic, name: str) -> np.ndarray:
    try:
        C = np.array(conic, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (M, 3, 3) array: {exc}") from None
    if C.ndim == 2:
        C = C[None]
    if C.ndim != 3 or C.shape[1:] != (3, 3):
        raise ValueError(f"{name} must have shape (M, 3, 3) or (3, 3), got {np.shape(conic)}")
    if not np.all(np.isfinite(C)):
        bad = np.flatnonzero(~np.isfinite(C).all(axis=(1, 2))).tolist()
        raise ValueError(f"{name} has NaN or inf values (conics {bad}); every conic must be measured")
    nrm = np.linalg.norm(C, axis=(1, 2))
    if np.any(nrm < 1e-300):
        raise ValueError(f"{name}: a conic is the zero matrix (degenerate); it images no line")
    if np.any(np.linalg.norm(C - np.swapaxes(C, 1, 2), axis=(1, 2)) > 1e-9 * nrm):
        raise ValueError(f"{name}: conic matrices must be symmetric")
    return 0.5 * (C + np.swapaxes(C, 1, 2))
