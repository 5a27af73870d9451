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
        return self.batch_feature_pixels(_check_image(rgb)[None])[0]

    def batch_feature_pixels(self, images: np.ndarray) -> list[list[tuple[np.ndarray, np.ndarray]]]:
        """:meth:`feature_pixels` of every image of a (B, H, W, 3) batch: ``out[b][i] = (xs, ys)``, row-major."""
        key, xs, ys, B, F = self._labelled(images)
        starts = np.searchsorted(key, np.arange(B * F + 1))
        return [[(xs[starts[b * F + i]:starts[b * F + i + 1]], ys[starts[b * F + i]:starts[b * F + i + 1]])
                 for i in range(F)] for b in range(B)]

    def _labelled(self, images: np.ndarray):
        """The feature pixels of a batch: ``(key, xs, ys, B, F)`` sorted by ``key = b F + i`` (image b, feature i),
        row-major within a key.

        A cheap test finds the pixels that can be saturated (:func:`_colourful_pixels`), which are few; the
        HSV conversion, the saturation and value thresholds and the hue test run on those only.
        """
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8:
            raise ValueError(f"expected (B, H, W, 3) uint8 RGB images, got {images.shape} {images.dtype}")
        B, H, W, _ = images.shape
        F = len(self.hues_cv)
        images = np.ascontiguousarray(images)
        idx = _colourful_pixels(images.reshape(B * H, W * 3), W, self.min_saturation * self.min_value / 255.0)
        hsv = np.zeros((0, 3), np.uint8)
        if len(idx):  # per pixel, as over the whole image
            hsv = cv2.cvtColor(images.reshape(-1, 1, 3)[idx], cv2.COLOR_RGB2HSV)[:, 0]
        strong = (hsv[:, 1] >= self.min_saturation) & (hsv[:, 2] >= self.min_value)
        idx = idx[strong]
        hv = hsv[strong, 0].astype(np.int16)
        label = np.full(len(idx), -1, np.int64)
        for i, hue in enumerate(self.hues_cv):
            d = np.abs(hv - hue)
            d = np.minimum(d, 180 - d)  # the hue circle wraps at 180
            label[d <= self.half_width] = i  # the hue bands do not overlap (half_width < spacing / 2)
        keep = label >= 0
        idx, label = idx[keep], label[keep]
        b, rem = np.divmod(idx, H * W)
        key = b * F + label
        order = np.argsort(key, kind="stable")  # idx is increasing: row-major within a key
        ys, xs = np.divmod(rem[order], W)
        return key[order], xs, ys, B, F

    def detect(self, rgb: np.ndarray):
        """``(points (N, 2), found (N,) bool, lines (M, 3), lines_found (M,) bool)``.

        Missing features get NaN coordinates and ``found = False``.
        """
        return tuple(a[0] for a in self.detect_batch(_check_image(rgb)[None]))

    def detect_batch(self, images: np.ndarray):
        """:meth:`detect` of a (B, H, W, 3) batch: ``(points (B, N, 2), found (B, N), lines (B, M, 3),
        lines_found (B, M))``, each image's own result."""
        key, xs, ys, B, F = self._labelled(images)
        N = self.n_points
        count = np.bincount(key, minlength=B * F).reshape(B, F)
        # First-order image moments of the binary masks: the centroids (integer sums, exact in float64).
        sx = np.bincount(key, weights=xs, minlength=B * F).reshape(B, F)
        sy = np.bincount(key, weights=ys, minlength=B * F).reshape(B, F)
        ok = count >= self.min_area
        found = ok[:, :N].copy()
        with np.errstate(invalid="ignore", divide="ignore"):
            pts = np.where(found[..., None], np.stack([sx[:, :N], sy[:, :N]], axis=-1) / count[:, :N, None], np.nan)
        lines = np.full((B, self.n_lines, 3), np.nan)
        lfound = ok[:, N:].copy()
        if lfound.any():
            starts = np.searchsorted(key, np.arange(B * F + 1))
            for b, j in zip(*np.nonzero(lfound)):
                g = slice(starts[b * F + N + j], starts[b * F + N + j + 1])
                data = np.stack([xs[g], ys[g]], axis=1).astype(np.float32)
                vx, vy, x0, y0 = cv2.fitLine(data, cv2.DIST_L2, 0, 1e-3, 1e-3).ravel().astype(float)
                lines[b, j] = normalise_lines(np.array([vy, -vx, vx * y0 - vy * x0]))
        return pts, found, lines, lfound


def _colourful_pixels(rows: np.ndarray, W: int, min_chroma: float) -> np.ndarray:
    """Flat indices (sorted) of a superset of the pixels whose chroma ``max(R, G, B) - min(R, G, B)`` is at least
    ``min_chroma``, from (n, 3 W) uint8 rows of interleaved RGB.

    HSV's saturation ``S = 255 (max - min) / max`` of at least S_min with a value ``max`` of at least V_min needs a
    chroma of at least ``S_min V_min / 255``; the chroma is at most ``|R - G| + |G - B|``, so one of the two
    differences is at least half of it. Those differences are the absolute differences of neighbouring bytes
    of a row (``cv2.absdiff`` of the row and itself shifted by a byte, a single pass); a byte pair that
    straddles two pixels marks the left one, which only adds candidates. The margin of 2 grey levels covers
    OpenCV's rounding of S.
    """
    d = cv2.absdiff(rows[:, :-1], rows[:, 1:])
    q = np.flatnonzero(d >= max(min_chroma / 2.0 - 2.0, 1.0))
    r, c = np.divmod(q, rows.shape[1] - 1)
    return np.unique(r * W + c // 3)


def _check_image(rgb) -> np.ndarray:
    """One (H, W, 3) uint8 RGB image, validated."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    return rgb
