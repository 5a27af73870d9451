"""What the perspective and the catadioptric planners share: motions, errors, input checks.

Both planners sit on this module and neither imports the other;
:func:`vs_env.planning.planner.plan_image_path` dispatches between them.
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import check_choice
from vs_env.cameras import Camera
from vs_env.planning.timing import TIMING_LAWS

__all__ = [
    "MOTIONS",
    "PlanningError",
    "CHECK_INSTANTS",
    "PLANE_MODEL_PX",
    "MOTION_MODEL_PX",
    "check_plan_inputs",
    "check_plane_model",
    "plane_model_distances",
]

#: Prop. 3 (general motion), Prop. 1 (pure rotation), Prop. 2 (pure translation).
MOTIONS = ("general", "rotation", "translation")

#: A planned path starts at the images only if the reference-plane model explains the plane
#: points: the planners refuse a fit that misses one by more than this first-order distance
#: over both images (px, :func:`plane_model_distances`). With Gaussian pixel noise of std
#: sigma in both images d^2/sigma^2 is about chi^2 with 2 dof, so a valid point exceeds it
#: with probability exp(-12.5/sigma^2): 4e-6 at 1 px, 0.4% at 1.5 px, 4% at 2 px. Points a
#: few cm off a plane seen from ~1 m miss it by 10 px or more.
PLANE_MODEL_PX = 5.0

#: The normalised DLT minimises an algebraic error, close to but not the geometric one: a
#: fit that misses by up to this many times PLANE_MODEL_PX is refined on the geometric
#: distance before the verdict (on noisy edge-on views the two differed by a factor 1.5);
#: a worse miss is a wrong model, refused at once.
REFINE_FACTOR = 3.0
#: Cap on the residual evaluations of that refinement (Levenberg-Marquardt, 9 parameters).
REFINE_MAX_NFEV = 200

#: Props 1 and 2 (both cameras) refuse images whose initial plane points their exact
#: pure-rotation or pure-translation model misses by more than this (px).
MOTION_MODEL_PX = 5.0

#: A planned path is checked on this many evenly spaced instants of [0, 1] for points that
#: leave the camera's field of view (behind a pinhole camera, outside a mirror's cone).
CHECK_INSTANTS = 201


class PlanningError(ValueError):
    """The images admit no valid plan (e.g. a planned point would pass behind the camera)."""


def check_plan_inputs(camera, initial, desired, on_plane, motion, timing):
    """Validated ``(x0, x_star, on_plane)`` of a planner call: (N, 2), (N, 2) and an (N,) bool mask.

    ``on_plane=None`` means every point is on the reference plane. The mask must be of
    boolean dtype: an index array such as ``np.arange(8)`` would otherwise be read as
    "truthy". Pixels go through ``camera.check_pixels`` (no absurd scales).
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a PinholeCamera or UnifiedCamera, got {type(camera).__name__}")
    check_choice(motion, MOTIONS, "motion")
    check_choice(timing, tuple(TIMING_LAWS), "timing law")
    x0 = camera.check_pixels(initial, "initial points")
    xs = camera.check_pixels(desired, "desired points")
    if x0.shape != xs.shape:
        raise ValueError(f"initial and desired points differ in shape: {x0.shape} vs {xs.shape}")
    n = len(x0)
    if on_plane is None:
        return x0, xs, np.ones(n, dtype=bool)
    mask = np.asarray(on_plane)
    if mask.shape != (n,):
        raise ValueError(f"on_plane must be a (N,) bool mask with N = {n} points, got shape {mask.shape}")
    if mask.dtype != bool:
        raise ValueError(
            f"on_plane must be a boolean mask (True for the reference-plane points), got dtype {mask.dtype}; "
            "for indices idx use mask = np.zeros(N, bool); mask[idx] = True"
        )
    return x0, xs, mask


def plane_model_distances(transfer, x_star, x, step_px: float = 1e-3) -> np.ndarray:
    """(..., N) first-order distances (px) of the pairs (x*_i, x_i) to a fitted planar model.

    ``transfer`` maps (..., N, 2) desired pixels to (..., N, 2) current pixels through the plane's
    collineation (and the camera model); a leading batch axis B is allowed. With the transfer error ``e = transfer(x*) - x``
    and its Jacobian J (central differences of ``step_px``), the smallest joint move of
    both pixels that makes the pair fit is, to first order (Sampson's distance),

        d^2 = e^T (I + J J^T)^-1 e.

    It counts both images: a foreshortened view does not inflate it the way a one-image
    transfer error does. Where the model sends a point out of view, d = inf.
    """
    x_star = np.asarray(x_star, float)
    x = np.asarray(x, float)
    with np.errstate(all="ignore"):
        e, J = _transfer_error(transfer, x_star, x, step_px)
        M = np.eye(2) + J @ np.swapaxes(J, -1, -2)
        d2 = np.einsum("...i,...i->...", e, np.linalg.solve(M, e[..., None])[..., 0])
    d = np.sqrt(np.maximum(d2, 0.0))
    return np.where(np.isfinite(d), d, np.inf)


def _transfer_error(transfer, x_star, x, step_px):
    """The transfer error ``e_i = transfer(x*_i) - x_i`` (..., N, 2) and its Jacobian in x* (..., N, 2, 2), by central differences."""
    e = transfer(x_star) - x
    J = np.empty(x.shape + (2,))
    for k in range(2):
        dx = np.zeros(2)
        dx[k] = step_px
        J[..., k] = (transfer(x_star + dx) - transfer(x_star - dx)) / (2.0 * step_px)
    return e, J


def _sampson_residuals(transfer, x_star, x, step_px: float = 1e-3) -> np.ndarray:
    """(2N,) whitened residuals ``L_i^-1 e_i`` with ``L_i L_i^T = I + J_i J_i^T``: their squares sum to d_i^2."""
    with np.errstate(all="ignore"):
        e, J = _transfer_error(transfer, x_star, x, step_px)
        L = np.linalg.cholesky(np.eye(2) + J @ np.swapaxes(J, -1, -2))
        r = np.linalg.solve(L, e[..., None])[..., 0]
    return np.where(np.isfinite(r), r, 1e6 * PLANE_MODEL_PX).ravel()


def check_plane_model(make_transfer, M, x_star, x, index=None, motion: str = "general") -> np.ndarray:
    """The planar model M, refined if needed; ValueError if it misses a plane point by more than ``PLANE_MODEL_PX``.

    ``make_transfer(M)`` is the pixel transfer of a (3, 3) collineation M (pixels or sphere
    points). The DLT minimises an algebraic error, which under strong foreshortening can
    miss noisy points by more than their geometric distance: when it fails the test by
    less than ``REFINE_FACTOR``, M is first refined on the distance itself
    (``scipy.optimize.least_squares``), and only a model that still misses is refused. Returns M unchanged when it passes at once.
    ``index`` maps the rows back to the caller's point numbers (default 0..N-1). Under
    ``motion="rotation"`` every point must fit the model (the infinite homography).
    """
    M = np.asarray(M, float)
    d = plane_model_distances(make_transfer(M), x_star, x)
    if len(d) > 4 and PLANE_MODEL_PX < d.max() <= REFINE_FACTOR * PLANE_MODEL_PX:
        from scipy.optimize import least_squares

        scale = np.linalg.norm(M)

        def residuals(p):
            return np.r_[_sampson_residuals(make_transfer(p.reshape(3, 3)), x_star, x), np.sum(p * p) / scale**2 - 1.0]

        sol = least_squares(residuals, M.ravel(), method="lm", max_nfev=REFINE_MAX_NFEV)
        M_ref = sol.x.reshape(3, 3)
        d_ref = plane_model_distances(make_transfer(M_ref), x_star, x)
        if d_ref.max() < d.max():
            M, d = M_ref, d_ref
    if len(d) and d.max() > PLANE_MODEL_PX:
        index = np.arange(len(d)) if index is None else np.asarray(index)
        bad = index[d > PLANE_MODEL_PX].tolist()
        fit = f"misses points {bad} by up to {d.max():.3g} px (first-order distance over both images; limit PLANE_MODEL_PX = {PLANE_MODEL_PX:g} px)"
        if motion == "rotation":
            raise ValueError(
                f"the images are not related by a pure rotation: the one homography that moves every point then {fit}; "
                "the camera translated: use motion='general'"
            )
        raise ValueError(
            f"the reference-plane model does not explain the plane points: the homography fitted to them {fit}. "
            "Points off the plane need on_plane=False; outliers need ransac=True"
        )
    return M
