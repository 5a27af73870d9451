"""Colour-coded disc and bar detection with sub-pixel centroids.

Each feature of a target has its own saturated hue (``Target.hues``); the board,
posts, table and robots are unsaturated. A pixel belongs to feature i when its
HSV hue is within half the hue spacing of feature i's and its saturation and
value are high. The point feature is the centroid of that mask from its image
moments, ``(m10/m00, m01/m00)``, which is sub-pixel and uses OpenCV's pixel
convention (pixel centres at integer coordinates, as K does). A line feature is
the total-least-squares line through its bar's pixels (``cv2.fitLine``),
returned as ``(a, b, c)`` with ``a^2 + b^2 = 1`` (the convention of
:func:`vs_env.cameras.normalise_lines`).

The centroid of a disc's image is not exactly the image of its centre
(perspective bias, of order r^2 tilt / Z^2 pixels for disc radius r); the
tests bound the disagreement with the analytic projection (median <= 0.5 px).
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env.cameras import normalise_lines

__all__ = ["ColourFeatureDetector"]


class ColourFeatureDetector:
    """Find colour-coded discs (points) and bars (lines) in RGB images.

    Parameters
    ----------
    point_hues, line_hues : hues in [0, 1) of the discs and of the bars.
    min_area : blobs of fewer pixels are "not detected" (default 4).
    min_saturation, min_value : HSV thresholds on OpenCV's 0-255 scale (default 120, 60).
    """

    def __init__(self, point_hues, line_hues=(), min_area: int = 4, min_saturation: int = 120, min_value: int = 60):
        hues = np.concatenate([np.asarray(point_hues, float), np.asarray(line_hues, float)])
        if hues.size == 0:
            raise ValueError("the detector needs at least one feature hue")
        if np.any((hues < 0) | (hues >= 1)):
            raise ValueError("hues must lie in [0, 1)")
        self.n_points = len(point_hues)
        self.n_lines = len(line_hues)
        spacing = 1.0 if len(hues) == 1 else np.min(np.diff(np.sort(np.concatenate([hues, hues[:1] + 1.0]))))
        self.half_width = 180.0 * spacing / 2.0 * 0.9  # OpenCV hue units (0-180)
        self.hues_cv = 180.0 * hues
        self.min_area = int(min_area)
        self.min_saturation, self.min_value = int(min_saturation), int(min_value)

    def feature_pixels(self, rgb: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Pixel coordinates ``(xs, ys)`` of each feature's colour mask: the discs, then the bars.

        The segmentation that :meth:`detect` uses, for detectors that fit other models to the
        same pixels (e.g. on the unit sphere, :mod:`vs_env.perception.sphere`).
        """
        return list(self._masks(rgb))

    def _masks(self, rgb: np.ndarray):
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        h = hsv[:, :, 0].astype(np.int16)
        strong = (hsv[:, :, 1] >= self.min_saturation) & (hsv[:, :, 2] >= self.min_value)
        ys, xs = np.nonzero(strong)
        hv = h[ys, xs]
        for hue in self.hues_cv:
            d = np.abs(hv - hue)
            d = np.minimum(d, 180 - d)  # the hue circle wraps at 180
            sel = d <= self.half_width
            yield xs[sel], ys[sel]

    def detect(self, rgb: np.ndarray):
        """``(points (N, 2), found (N,) bool, lines (M, 3), lines_found (M,) bool)``.

        Missing features get NaN coordinates and ``found = False``.
        """
        pts = np.full((self.n_points, 2), np.nan)
        found = np.zeros(self.n_points, bool)
        lines = np.full((self.n_lines, 3), np.nan)
        lfound = np.zeros(self.n_lines, bool)
        for i, (xs, ys) in enumerate(self._masks(rgb)):
            if len(xs) < self.min_area:
                continue
            if i < self.n_points:
                # First-order image moments of the binary mask: the centroid.
                pts[i] = xs.mean(), ys.mean()
                found[i] = True
            else:
                data = np.stack([xs, ys], axis=1).astype(np.float32)
                vx, vy, x0, y0 = cv2.fitLine(data, cv2.DIST_L2, 0, 1e-3, 1e-3).ravel().astype(float)
                lines[i - self.n_points] = normalise_lines(np.array([vy, -vx, vx * y0 - vy * x0]))
                lfound[i - self.n_points] = True
        return pts, found, lines, lfound
