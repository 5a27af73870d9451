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
    """(..., 2) undistorted normalised coordinates -> (..., 2) distorted ones (module docstring)."""
    xy = np.asarray(xy, dtype=float)
    if distortion is None:
        return xy.copy()
    return np.stack(distort_columns(xy[..., 0], xy[..., 1], distortion), axis=-1)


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
    without distortion would see (the image an undistorting agent works on). ``ok`` as :func:`undistort_masked`."""
    uv = np.asarray(uv, dtype=float)
    m, ok = undistort_masked(_normalised(uv, K), distortion)
    return m @ K[:2, :2].T + K[:2, 2], ok


def distorted_pixels(uv_ideal, K, distortion) -> np.ndarray:
    """The inverse of :func:`ideal_pixels`: ``K [d(K^-1 x_u)]``."""
    return distort(_normalised(np.asarray(uv_ideal, dtype=float), K), distortion) @ K[:2, :2].T + K[:2, 2]


def distorted_pixel_velocities(uv_ideal, velocities, K, distortion) -> np.ndarray:
    """Pixel velocities of the distorted image from the ideal image's: ``K_2 J_d(m) K_2^-1 dx_u/dt`` at
    ``m = K^-1 x_u`` (the chain rule through x = K d(m))."""
    K2 = K[:2, :2]
    m = _normalised(np.asarray(uv_ideal, dtype=float), K)
    dm = np.linalg.solve(K2, np.asarray(velocities, dtype=float)[..., None])
    return (K2 @ (distortion_jacobian(m, distortion) @ dm))[..., 0]


def ideal_pixel_velocities(uv, velocities, K, distortion) -> np.ndarray:
    """The inverse of :func:`distorted_pixel_velocities` at distorted pixels uv: ``K_2 J_d(m)^-1 K_2^-1 dx/dt``."""
    K2 = K[:2, :2]
    m, _ = undistort_masked(_normalised(np.asarray(uv, dtype=float), K), distortion)
    dm = np.linalg.solve(K2, np.asarray(velocities, dtype=float)[..., None])
    return (K2 @ np.linalg.solve(distortion_jacobian(m, distortion), dm))[..., 0]


def _normalised(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 2) pixels -> (..., 2) normalised coordinates ``K^-1 [u, v, 1]`` (K upper triangular)."""
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y], axis=-1)


def distortion_jacobian(xy, distortion) -> np.ndarray:
    """(..., 2, 2) derivative d(x_d, y_d)/d(x, y) of :func:`distort` at undistorted points."""
    xy = np.asarray(xy, dtype=float)
    J = np.zeros(xy.shape[:-1] + (2, 2))
    if distortion is None:
        J[..., 0, 0] = J[..., 1, 1] = 1.0
        return J
    k1, k2, p1, p2, k3 = distortion
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r^2
    J[..., 0, 0] = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    J[..., 0, 1] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    J[..., 1, 0] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    J[..., 1, 1] = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    return J


def undistort_masked(xy_d, distortion) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort`: ``(xy (..., 2), ok (...,))``.

    Newton's method on ``distort(x) - x_d = 0`` from ``x = x_d``. ``ok`` is False where it did
    not reach ``UNDISTORT_TOL`` within ``UNDISTORT_MAX_ITER`` steps or met a singular Jacobian
    (points beyond the model's fold); those rows hold the last iterate, finite.
    """
    xd = np.asarray(xy_d, dtype=float)
    if distortion is None:
        return xd.copy(), np.ones(xd.shape[:-1], bool)
    x = xd.copy()
    ok = np.zeros(xd.shape[:-1], bool)
    for _ in range(UNDISTORT_MAX_ITER):
        res = distort(x, distortion) - xd
        done = np.hypot(res[..., 0], res[..., 1]) <= UNDISTORT_TOL
        ok |= done
        if ok.all():
            break
        J = distortion_jacobian(x, distortion)
        det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
        good = ~ok & (np.abs(det) > 1e-12)
        safe = np.where(good, det, 1.0)
        dx = (J[..., 1, 1] * res[..., 0] - J[..., 0, 1] * res[..., 1]) / safe
        dy = (J[..., 0, 0] * res[..., 1] - J[..., 1, 0] * res[..., 0]) / safe
        step = np.stack([np.where(good, dx, 0.0), np.where(good, dy, 0.0)], axis=-1)
        x = x - step
        if not good.any():
            break
    # Newton may converge to a preimage beyond the fold (for k1 < 0 the far branch flips the image):
    # the true one is reached from the centre with the radial map r (1 + k1 r^2 + k2 r^4 + k3 r^6)
    # increasing all the way, checked at 32 radii in [0, |x|].
    k1, k2, _, _, k3 = distortion
    r2 = np.sum(np.where(np.isfinite(x), x, 0.0) ** 2, axis=-1)[..., None] * np.linspace(0.0, 1.0, 33)[1:] ** 2
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    ok &= (slope > 0.0).all(axis=-1)
    ok &= np.isfinite(x).all(axis=-1)
    return np.where(np.isfinite(x), x, 0.0), ok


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
