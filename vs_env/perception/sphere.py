"""Discs and bars measured on the unit sphere of a central catadioptric (unified-model) camera.

The colour segmentation is :class:`~vs_env.perception.blobs.ColourFeatureDetector`'s
(its :meth:`feature_pixels`); what changes is the model fitted to the pixels.
The mirror bends the image: a disc's image is not a scaled copy of the disc, and
a bar's image is a conic arc. Both are simple on the unit sphere, where every
pixel x has the direction ``X_s = lift(x)`` of its ray (Hadj-Abdelkader, Mezouar
& Martinet, eqs. (3)-(4); docs/math.md §Central catadioptric cameras (unified model)).

Points. The disc is seen as a patch of the sphere; its centre is the normalised
mean direction over the patch's solid angle,

    X_c = sum_i w_i X_s,i / |sum_i w_i X_s,i|,     x_c = project(X_c),

with ``w_i`` the solid angle of pixel i, ``|X_s . (dX_s/du x dX_s/dv)|``. The plain
image centroid ``mean(x_i)`` is biased by the mirror's distortion (the image's
angular density grows toward the rim, so the far side of a disc covers more
pixels), and so is the unweighted mean of ``X_s,i``; ``benchmarks/perf/omni_render.py``
tabulates the three biases against the analytic projection of the disc centre.

Lines. The pixels of a bar lie on the great circle of its interpretation plane,
``h . X_s = 0`` with h the plane's unit normal (eq. (6)'s h; its polar line is
``l ∝ K^-T h``, eqs. (7)-(8)). The total-least-squares normal is the right
singular vector of the smallest singular value of ``[sqrt(w_i) X_s,i^T]``, and the
image conic is ``UnifiedCamera.line_conic(h)`` scaled to unit Frobenius norm, the
convention of ``UnifiedCamera.project_line`` (quadratic in h: the sign of h does
not matter) and of the env's observations.
"""

from __future__ import annotations

import numpy as np

from vs_env.perception.blobs import ColourFeatureDetector

__all__ = ["SphereFeatureDetector", "pixel_solid_angles"]


def pixel_solid_angles(camera) -> np.ndarray:
    """(H, W) solid angle (sr) of every pixel of ``camera``: ``|X_s . (dX_s/du x dX_s/dv)|``.

    The derivatives are central differences of ``lift`` at +-1/2 px (one pixel's extent).
    """
    W, H = camera.width, camera.height
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    du = camera.lift(uv + [0.5, 0.0]) - camera.lift(uv - [0.5, 0.0])
    dv = camera.lift(uv + [0.0, 0.5]) - camera.lift(uv - [0.0, 0.5])
    return np.abs(np.einsum("ij,ij->i", camera.lift(uv), np.cross(du, dv))).reshape(H, W)


#: Lookup tables (rays, solid angles) of the last few cameras: an env's sub-envs share one camera.
_TABLES: dict = {}
_TABLES_SIZE = 8


def _pixel_tables(camera):
    """(H, W, 3) ray of every pixel and (H, W) solid angles, computed once per camera (read-only)."""
    key = (camera.K.tobytes(), float(camera.xi), camera.width, camera.height)
    if key not in _TABLES:
        W, H = camera.width, camera.height
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        Xs = camera.lift(np.stack([u.ravel(), v.ravel()], axis=1)).reshape(H, W, 3)
        w = pixel_solid_angles(camera)
        Xs.setflags(write=False)
        w.setflags(write=False)
        if len(_TABLES) >= _TABLES_SIZE:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = (Xs, w)
    return _TABLES[key]


class SphereFeatureDetector:
    """Colour-coded discs (points) and bars (lines as conics) in unified-model images.

    Parameters
    ----------
    camera : :class:`~vs_env.cameras.UnifiedCamera` that took the images (its size is the images').
    point_hues, line_hues, min_area, min_saturation, min_value : as for
        :class:`~vs_env.perception.blobs.ColourFeatureDetector` (defaults 4, 120, 60).
    weighting : "solid_angle" (default: each pixel weighs its solid angle, the module docstring's
        estimator) | "pixel" (every pixel weighs 1; kept to measure its bias).
    """

    def __init__(self, camera, point_hues, line_hues=(), min_area: int = 4, min_saturation: int = 120,
                 min_value: int = 60, weighting: str = "solid_angle"):
        from vs_env._checks import check_choice
        from vs_env.cameras import UnifiedCamera

        if not isinstance(camera, UnifiedCamera):
            raise ValueError(f"SphereFeatureDetector needs a vs_env.cameras.UnifiedCamera, got {type(camera).__name__}")
        check_choice(weighting, ("solid_angle", "pixel"), "weighting")
        self.camera = camera
        self.colours = ColourFeatureDetector(point_hues, line_hues, min_area, min_saturation, min_value)
        self.n_points, self.n_lines = self.colours.n_points, self.colours.n_lines
        self._Xs, w = _pixel_tables(camera)
        self._w = w if weighting == "solid_angle" else np.ones_like(w)

    def _check(self, images):
        images = np.asarray(images)
        shape = (self.camera.height, self.camera.width, 3)
        if images.shape[-3:] != shape:
            raise ValueError(f"expected images of the camera's size {shape}, got {images.shape}")
        return images

    def detect_sphere(self, rgb: np.ndarray):
        """``(directions (N, 3), found (N,), normals h (M, 3), found_lines (M,))`` on the unit sphere.

        ``directions[i]`` is disc i's unit centre direction X_c; ``normals[j]`` the unit normal h of
        bar j's interpretation plane (sign: largest |component| positive). Missing features are NaN
        with ``found = False``.
        """
        rgb = self._check(rgb)
        if rgb.ndim != 3:
            raise ValueError(f"expected one (H, W, 3) image, got shape {rgb.shape}")
        return tuple(a[0] for a in self.detect_sphere_batch(rgb[None]))

    def detect_sphere_batch(self, images: np.ndarray):
        """:meth:`detect_sphere` of a (B, H, W, 3) batch (one colour segmentation for the batch)."""
        images = self._check(images)
        B = len(images)
        dirs = np.full((B, self.n_points, 3), np.nan)
        found = np.zeros((B, self.n_points), bool)
        h = np.full((B, self.n_lines, 3), np.nan)
        lfound = np.zeros((B, self.n_lines), bool)
        for b, groups in enumerate(self.colours.batch_feature_pixels(images)):
            for i, (xs, ys) in enumerate(groups):
                if len(xs) < self.colours.min_area:
                    continue
                X, w = self._Xs[ys, xs], self._w[ys, xs]
                if i < self.n_points:
                    c = w @ X
                    dirs[b, i] = c / np.linalg.norm(c)
                    found[b, i] = True
                else:
                    _, sv, Vt = np.linalg.svd(np.sqrt(w)[:, None] * X, full_matrices=False)
                    if sv[1] <= 1e-12 * sv[0]:  # all pixels on one ray: no plane is defined
                        continue
                    n = Vt[2]
                    j = i - self.n_points
                    h[b, j] = n * np.sign(n[np.argmax(np.abs(n))])
                    lfound[b, j] = True
        return dirs, found, h, lfound

    def detect(self, rgb: np.ndarray):
        """``(points (N, 2), found (N,), conics (M, 3, 3), found_lines (M,))``, like the pinhole detector.

        Points are the projections of the discs' centre directions; conics are ``line_conic(h)``
        with unit Frobenius norm (the sign convention of ``UnifiedCamera.project_line``).
        A disc whose centre direction falls outside the field of view or the image is not found.
        """
        rgb = self._check(rgb)
        if rgb.ndim != 3:
            raise ValueError(f"expected one (H, W, 3) image, got shape {rgb.shape}")
        return tuple(a[0] for a in self.detect_batch(rgb[None]))

    def detect_batch(self, images: np.ndarray):
        """:meth:`detect` of a (B, H, W, 3) batch: ``(points (B, N, 2), found (B, N), conics (B, M, 3, 3),
        found_lines (B, M))``."""
        dirs, found, h, lfound = self.detect_sphere_batch(images)
        pts = np.full(found.shape + (2,), np.nan)
        if found.any():
            uv, ok = self.camera.project_masked(dirs[found])
            idx = np.flatnonzero(found)
            pts.reshape(-1, 2)[idx[ok]] = uv[ok]
            found.reshape(-1)[idx[~ok]] = False
        conics = np.full(lfound.shape + (3, 3), np.nan)
        if lfound.any():
            C = self.camera.line_conic(h[lfound])
            conics[lfound] = C / np.linalg.norm(C, axis=(1, 2), keepdims=True)
        return pts, found, conics, lfound
