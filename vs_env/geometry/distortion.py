"""Lens distortion: OpenCV's radial-tangential (Brown-Conrady) model on normalised coordinates.

With ``(x, y)`` the undistorted normalised coordinates ``(X/Z, Y/Z)`` and
``r^2 = x^2 + y^2``, the coefficients ``distortion = (k1, k2, p1, p2, k3)`` give
(OpenCV's ``projectPoints``; docs/math.md §Ray-plane rendering and lens distortion)

    x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y

and the pixel is ``K [x_d, y_d, 1]``. The inverse has no closed form:
:func:`undistort` solves ``distort(x) = x_d`` by Newton's method with the analytic
2x2 Jacobian, started at ``x = x_d``, until the residual is below
``UNDISTORT_TOL`` (normalised units, 1e-9 px at f = 1000 px). Beyond the fold of
the model (for k1 < 0, the radius where ``r (1 + k1 r^2 + ...)`` stops growing)
an image point has no preimage on the branch through the centre (the radial map
``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` must increase from 0 to the solution's radius), and the
point is reported as failed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_distortion", "distort", "distort_columns", "distortion_jacobian", "undistort", "undistort_masked",
           "ideal_pixels", "distorted_pixels", "distorted_pixel_velocities", "ideal_pixel_velocities", "UNDISTORT_TOL"]

#: Newton stops when |distort(x) - x_d| (normalised units) is below this.
UNDISTORT_TOL = 1e-12
#: Newton steps before a point is declared not undistortable (quadratic convergence needs < 10).
UNDISTORT_MAX_ITER = 30


def as_distortion(distortion, name: str = "distortion") -> np.ndarray | None:
    """Validated ``(k1, k2, p1, p2, k3)`` as a (5,) float array, or None when absent or all zero.

    All-zero coefficients are the identity: returning None lets cameras skip the model, so
    results are bit-identical to a camera built without distortion.
    """
    if distortion is None:
        return None
    try:
        d = np.array(distortion, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be (k1, k2, p1, p2, k3) numbers: {exc}") from None
    if d.shape != (5,):
        raise ValueError(f"{name} must hold 5 coefficients (k1, k2, p1, p2, k3) as OpenCV orders them, got {d.shape[0]}")
    if not np.all(np.isfinite(d)):
        raise ValueError(f"{name} has NaN or inf coefficients: {d.tolist()}")
    if not d.any():
        return None
    d.setflags(write=False)
    return d


def distort(xy, distortion) -> np.ndarray:
    """(..., 2) undistorted normalised coordinates -> (..., 2) distorted ones (module docstring); ``distortion``
    one lens (5,) or a (B, 5) lens per row of (B, N, 2) points."""
    xy = np.asarray(xy, dtype=float)
    if distortion is None:
        return xy.copy()
    return np.stack(distort_columns(xy[..., 0], xy[..., 1], _coefficients(distortion, xy.ndim - 1)), axis=-1)


def distort_columns(x, y, distortion):
    """:func:`distort` of columns: ``(x_d, y_d)`` of x and y given as floats or arrays of one shape (the env's
    per-step projection, :func:`vs_env.perception.sensors.project_columns`, runs on plain floats)."""
    k1, k2, p1, p2, k3 = distortion
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)


def ideal_pixels(uv, K, distortion) -> tuple[np.ndarray, np.ndarray]:
    """(..., 2) pixels of a distorted camera -> ``(ideal pixels K [d^-1(K^-1 x)], ok)``: the pixels the same camera
    without distortion would see (the image an undistorting agent works on). ``ok`` as :func:`undistort_masked`.

    A batch of cameras: uv (B, N, 2) with K (B, 3, 3) and distortion (B, 5), one camera per row.
    """
    uv = np.asarray(uv, dtype=float)
    m, ok = undistort_masked(_normalised(uv, K), distortion)
    return _pixels(m, K), ok


def distorted_pixels(uv_ideal, K, distortion) -> np.ndarray:
    """The inverse of :func:`ideal_pixels`: ``K [d(K^-1 x_u)]``."""
    return _pixels(distort(_normalised(np.asarray(uv_ideal, dtype=float), K), distortion), K)


def distorted_pixel_velocities(uv_ideal, velocities, K, distortion) -> np.ndarray:
    """Pixel velocities of the distorted image from the ideal image's: ``K_2 J_d(m) K_2^-1 dx_u/dt`` at
    ``m = K^-1 x_u`` (the chain rule through x = K d(m))."""
    m = _normalised(np.asarray(uv_ideal, dtype=float), K)
    dm = _normalised_velocities(np.asarray(velocities, dtype=float), K)
    return _pixel_velocities((distortion_jacobian(m, distortion) @ dm[..., None])[..., 0], K)


def ideal_pixel_velocities(uv, velocities, K, distortion) -> np.ndarray:
    """The inverse of :func:`distorted_pixel_velocities` at distorted pixels uv: ``K_2 J_d(m)^-1 K_2^-1 dx/dt``
    (batches of cameras as :func:`ideal_pixels`)."""
    m, _ = undistort_masked(_normalised(np.asarray(uv, dtype=float), K), distortion)
    dm = _normalised_velocities(np.asarray(velocities, dtype=float), K)
    J = distortion_jacobian(m, distortion)
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]  # J^-1 by Cramer's rule (2 x 2)
    a = (J[..., 1, 1] * dm[..., 0] - J[..., 0, 1] * dm[..., 1]) / det
    b = (J[..., 0, 0] * dm[..., 1] - J[..., 1, 0] * dm[..., 0]) / det
    return _pixel_velocities(np.stack([a, b], axis=-1), K)


def _K_entries(K, ndim: int):
    """``(fx, s, cx, fy, cy)`` of K (3, 3), or of a batch (B, 3, 3) shaped (B, 1) to broadcast over (B, N) columns."""
    K = np.asarray(K, dtype=float)
    e = [K[..., 0, 0], K[..., 0, 1], K[..., 0, 2], K[..., 1, 1], K[..., 1, 2]]
    if K.ndim == 2:
        return e
    return [x.reshape(x.shape + (1,) * (ndim - x.ndim)) for x in e]


def _normalised(uv: np.ndarray, K) -> np.ndarray:
    """(..., 2) pixels -> (..., 2) normalised coordinates ``K^-1 [u, v, 1]`` (K upper triangular)."""
    fx, s, cx, fy, cy = _K_entries(K, uv.ndim - 1)
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - s * y) / fx
    return np.stack([x, y], axis=-1)


def _pixels(m: np.ndarray, K) -> np.ndarray:
    """(..., 2) normalised coordinates -> pixels ``K [x, y, 1]``."""
    fx, s, cx, fy, cy = _K_entries(K, m.ndim - 1)
    return np.stack([fx * m[..., 0] + s * m[..., 1] + cx, fy * m[..., 1] + cy], axis=-1)


def _normalised_velocities(v: np.ndarray, K) -> np.ndarray:
    """(..., 2) pixel velocities -> normalised ones, ``K_2^-1 dx/dt`` (K_2 the upper-left 2 x 2 block)."""
    fx, s, _, fy, _ = _K_entries(K, v.ndim - 1)
    dy = v[..., 1] / fy
    return np.stack([(v[..., 0] - s * dy) / fx, dy], axis=-1)


def _pixel_velocities(dm: np.ndarray, K) -> np.ndarray:
    """(..., 2) normalised velocities -> pixel velocities ``K_2 dm/dt``."""
    fx, s, _, fy, _ = _K_entries(K, dm.ndim - 1)
    return np.stack([fx * dm[..., 0] + s * dm[..., 1], fy * dm[..., 1]], axis=-1)


def _coefficients(distortion, ndim: int):
    """``(k1, k2, p1, p2, k3)`` as floats (one lens (5,)) or as (B, 1) arrays (a lens per row, (B, 5)) that
    broadcast over (B, N) columns."""
    d = np.asarray(distortion, dtype=float)
    if d.shape[-1:] != (5,):
        raise ValueError(f"distortion must be (k1, k2, p1, p2, k3) or a (B, 5) batch of them, got shape {d.shape}")
    if d.ndim == 1:
        return tuple(float(k) for k in d)
    return tuple(d[..., i].reshape(d.shape[:-1] + (1,) * (ndim - d.ndim + 1)) for i in range(5))


def distortion_jacobian(xy, distortion) -> np.ndarray:
    """(..., 2, 2) derivative d(x_d, y_d)/d(x, y) of :func:`distort` at undistorted points."""
    xy = np.asarray(xy, dtype=float)
    if distortion is None:
        J = np.zeros(xy.shape[:-1] + (2, 2))
        J[..., 0, 0] = J[..., 1, 1] = 1.0
        return J
    j = _jacobian_columns(xy[..., 0], xy[..., 1], _coefficients(distortion, xy.ndim - 1))
    return np.stack(j, axis=-1).reshape(xy.shape[:-1] + (2, 2))


def _jacobian_columns(x, y, coefficients):
    """The entries ``(J00, J01, J10, J11)`` of :func:`distortion_jacobian`, over columns."""
    k1, k2, p1, p2, k3 = coefficients
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r^2
    off = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    return (radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x, off, off,
            radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x)


#: Squared fractions of |x| at which the fold test of :func:`undistort_masked` evaluates the radial map's slope.
_FOLD_T2 = np.linspace(0.0, 1.0, 33)[1:] ** 2


def undistort_masked(xy_d, distortion) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort`: ``(xy (..., 2), ok (...,))``.

    Newton's method on ``distort(x) - x_d = 0`` from ``x = x_d``. ``ok`` is False where it did
    not reach ``UNDISTORT_TOL`` within ``UNDISTORT_MAX_ITER`` steps or met a singular Jacobian
    (points beyond the model's fold); those rows hold the last iterate, finite. ``distortion`` is one
    lens (5,), or a (B, 5) lens per row of (B, N, 2) points. Written over the two coordinate columns,
    since the point sets an agent undistorts every step are small and numpy's per-call cost dominates.
    """
    xd = np.asarray(xy_d, dtype=float)
    if distortion is None:
        return xd.copy(), np.ones(xd.shape[:-1], bool)
    coeffs = _coefficients(distortion, xd.ndim - 1)
    k1, k2, p1, p2, k3 = coeffs
    xd0, yd0 = xd[..., 0], xd[..., 1]
    x, y = xd0.copy(), yd0.copy()
    ok = np.zeros(xd.shape[:-1], bool)
    for _ in range(UNDISTORT_MAX_ITER):
        fx, fy = distort_columns(x, y, coeffs)
        rx, ry = fx - xd0, fy - yd0
        ok |= np.hypot(rx, ry) <= UNDISTORT_TOL
        if ok.all():
            break
        J00, J01, J10, J11 = _jacobian_columns(x, y, coeffs)
        det = J00 * J11 - J01 * J10
        good = ~ok & (np.abs(det) > 1e-12)
        safe = np.where(good, det, 1.0)
        x = x - np.where(good, (J11 * rx - J01 * ry) / safe, 0.0)
        y = y - np.where(good, (J00 * ry - J10 * rx) / safe, 0.0)
        if not good.any():
            break
    # Newton may converge to a preimage beyond the fold (for k1 < 0 the far branch flips the image):
    # the true one is reached from the centre with the radial map r (1 + k1 r^2 + k2 r^4 + k3 r^6)
    # increasing all the way, checked at 32 radii in [0, |x|].
    finite = np.isfinite(x) & np.isfinite(y)
    x, y = np.where(finite, x, 0.0), np.where(finite, y, 0.0)
    r2 = (x * x + y * y)[..., None] * _FOLD_T2
    k1, k2, k3 = (k if np.ndim(k) == 0 else k[..., None] for k in (k1, k2, k3))
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    ok &= (slope > 0.0).all(axis=-1) & finite
    return np.stack([x, y], axis=-1), ok


def undistort(xy_d, distortion, name: str = "points") -> np.ndarray:
    """:func:`undistort_masked`, raising ValueError for points that cannot be undistorted."""
    x, ok = undistort_masked(xy_d, distortion)
    if not ok.all():
        bad = np.flatnonzero(~ok.reshape(-1)).tolist()
        raise ValueError(
            f"{name} {bad[:10]} cannot be undistorted: they lie beyond the distortion model's fold "
            f"(distortion = {np.asarray(distortion).tolist()}), where the image has no unique ray"
        )
    return x
