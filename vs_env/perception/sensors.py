"""Sensors: how the env measures image features, behind one interface.

* :class:`AnalyticSensor` projects the target's points and lines through the TRUE
  camera (pinhole, or unified: ``m = (X, Y)/(Z + xi |X|)``, Mei & Rives), with
  optional Gaussian pixel noise;
* :class:`RenderedSensor` renders the camera image with PyBullet's TinyRenderer
  and detects the coloured discs and bars in it: for a pinhole camera directly
  (:mod:`vs_env.perception.blobs`: moment centroids, ``cv2.fitLine``); for a unified
  camera through a cube map remapped by the unified model
  (:class:`~vs_env.sim.omni_rendering.OmniRenderer`), with the discs' centres and the bars'
  great circles found on the sphere (:class:`~vs_env.perception.sphere.SphereFeatureDetector`),
  so lines come out as conics.

Every sensor offers ``camera_points(wMc)``, ``project(P)`` (the one projection
routine of the env), ``measure(wMc, rng, noise_px)``, ``lines(wMc)``,
``lines_found(wMc)`` and ``end_images(wMc0, wMc_star)``. Measured pixels are clipped
to the image ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``, as a real detector would report them.
"""

from __future__ import annotations

import math

import numpy as np

from vs_env.geometry.projective import normalise_lines

__all__ = ["AnalyticSensor", "RenderedSensor", "FRONT_EPS", "make_sensor"]

# Bare ufunc reductions: ndarray.sum/min/max go through a Python wrapper that costs as much as the work.
_sum, _min, _max = np.add.reduce, np.minimum.reduce, np.maximum.reduce

#: A point is in front of the camera when its depth (pinhole) or ``Z + xi |X|`` (unified) exceeds
#: this many metres (times ``|X|`` for the unified camera): the projection divides by it.
FRONT_EPS = 1e-9


class AnalyticSensor:
    """Features projected through the true camera.

    Parameters: ``camera`` (the TRUE camera), ``Xw`` (N, 3) target points and
    ``Lw`` (M, 2, 3) line end points in the world frame, ``unified`` (the camera model).
    """

    rendered = False

    def __init__(self, camera, Xw: np.ndarray, Lw: np.ndarray, unified: bool):
        self.camera, self.unified = camera, bool(unified)
        self.Xw, self.Lw = np.asarray(Xw, float), np.asarray(Lw, float)
        self.N, self.M = len(self.Xw), len(self.Lw)
        K = camera.K
        self._K2T = np.ascontiguousarray(K[:2, :2].T)
        self._c = K[:2, 2].copy()
        self.lo = np.array([-0.5, -0.5])
        self.hi = np.array([camera.width - 0.5, camera.height - 0.5])
        self._mid, self._half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        self._xi = float(getattr(camera, "xi", 0.0))
        self.all_visible = np.ones(self.N, bool)
        self.all_visible.setflags(write=False)
        # Plain-float constants of the pinhole fast path.
        self._intrinsics = [K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2], camera.width - 0.5, camera.height - 0.5]
        self._Xw_list = self.Xw.tolist()

    # -- projection ------------------------------------------------------------------------

    def camera_points(self, wMc) -> np.ndarray:
        """Target points in the camera frame: ``X_c = wRc^T (X_w - t_wc)``."""
        return (self.Xw - wMc[:3, 3]) @ wMc[:3, :3]

    def project(self, P):
        """(uv, visible) of camera-frame points (N, 3) through the true camera."""
        if self.unified:
            return self.camera.project_masked(P)
        Z = P[:, 2]
        front = Z > FRONT_EPS
        uv = (P[:, :2] / np.where(front, Z, FRONT_EPS)[:, None]) @ self._K2T + self._c
        vis = front & ((uv >= self.lo) & (uv <= self.hi)).all(axis=1)
        return uv, vis

    def add_noise(self, uv, rng, noise_px: float):
        return np.minimum(np.maximum(uv + rng.normal(0.0, noise_px, uv.shape), self.lo), self.hi)

    # -- per step ------------------------------------------------------------------------

    def fast_points(self, wMc):
        """The common pinhole case in plain floats: every point in front and inside the image.

        For N <= 9 points a loop over floats beats a dozen numpy calls on (N, 2) arrays.
        Returns ``(uv list [u0, v0, u1, ...], depths list, min depth)``, or None when a point
        is behind the camera or outside the image (then :meth:`measure` handles visibility).
        """
        (r00, r01, r02, tx), (r10, r11, r12, ty), (r20, r21, r22, tz), _ = wMc.tolist()
        fx, sk, cx, fy, cy, u_hi, v_hi = self._intrinsics
        uv, depths = [], []
        zmin = math.inf
        for x, y, z in self._Xw_list:
            dx, dy, dz = x - tx, y - ty, z - tz
            Z = r02 * dx + r12 * dy + r22 * dz
            if Z <= FRONT_EPS:
                return None
            xn, yn = (r00 * dx + r10 * dy + r20 * dz) / Z, (r01 * dx + r11 * dy + r21 * dz) / Z
            u, v = fx * xn + sk * yn + cx, fy * yn + cy
            if not (-0.5 <= u <= u_hi and -0.5 <= v <= v_hi):
                return None
            if Z < zmin:
                zmin = Z
            uv.append(u)
            uv.append(v)
            depths.append(Z)
        return uv, depths, zmin

    def measure(self, wMc, rng, noise_px: float):
        """``(uv (N, 2), visible (N,), all visible, nearest distance, P (N, 3))`` at camera pose wMc.

        The nearest distance is the smallest depth Z (pinhole) or ``|X|`` (unified): ``too_close``
        tests it. Without noise, a camera that sees every point in front takes the inline projection.
        """
        P = self.camera_points(wMc)
        if self.unified:
            rho = np.sqrt(_sum(P * P, axis=1))
            Dm = (P[:, 2] + self._xi * rho)[:, None]
            zmin = float(_min(rho))
            front = float(_min(Dm[:, 0] - FRONT_EPS * rho)) > 0.0
        else:
            Dm = P[:, 2:3]
            zmin = float(_min(P[:, 2]))
            front = zmin > FRONT_EPS
        if noise_px == 0.0 and front and not self.rendered:
            uv = (P[:, :2] / Dm) @ self._K2T + self._c
            all_in = bool(_max(np.abs(uv - self._mid) - self._half, axis=None) <= 0.0)
            vis = self.all_visible if all_in else self.project(P)[1]
            return uv, vis, all_in, zmin, P
        uv, vis = self._points(wMc, P)
        if noise_px > 0:
            uv = self.add_noise(uv, rng, noise_px)
        return uv, vis, bool(vis.all()), zmin, P

    def _points(self, wMc, P):
        return self.project(P)

    def lines(self, wMc):
        """Current lines (M, 3) ``(a, b, c)``, a^2 + b^2 = 1 (pinhole) or unit-Frobenius conics (M, 3, 3) (unified)."""
        L = (self.Lw - wMc[:3, 3]) @ wMc[:3, :3]
        if self.unified:
            C = self.camera.project_line(L[:, 0], L[:, 1])
            return C / np.linalg.norm(C, axis=(1, 2), keepdims=True)
        return normalise_lines(np.cross(L[:, 0], L[:, 1]) @ self.camera.K_inv)

    def lines_found(self, wMc) -> bool:
        """Both end points of every line visible."""
        L = (self.Lw - wMc[:3, 3]) @ wMc[:3, :3]
        _, vis = self.project(L.reshape(-1, 3))
        return bool(vis.reshape(-1, 2).all(axis=1).all())

    def end_images(self, wMc0, wMc_star):
        """Noise-free ``(s0, s*, lines0, lines*, why)`` at the two ends of an episode (why: None)."""
        s0, _ = self.project(self.camera_points(wMc0))
        sd, _ = self.project(self.camera_points(wMc_star))
        l0 = self.lines(wMc0) if self.M else None
        ld = self.lines(wMc_star) if self.M else None
        return s0, sd, l0, ld, None

    def start(self, lines0) -> None:
        """A new episode begins with these lines measured."""


class RenderedSensor(AnalyticSensor):
    """Features detected in the TinyRenderer image of the camera's own scene (``camera_sim``).

    A feature that is not detected is reported invisible; an undetected line keeps its last value.
    """

    rendered = True

    def __init__(self, camera, Xw, Lw, unified, camera_sim, detector, renderer=None):
        super().__init__(camera, Xw, Lw, unified)
        self.camera_sim, self.detector = camera_sim, detector
        self.renderer = renderer  # the unified camera's cube-map renderer; None for TinyRenderer's pinhole image
        self._detected_lines = (None, np.ones(0, bool))
        self._last_lines = None

    def image(self, wMc) -> np.ndarray:
        """The camera's rendered (H, W, 3) image at pose wMc."""
        if self.renderer is not None:
            return self.renderer.render(self.camera_sim, wMc)
        from vs_env.sim.rendering import render_camera

        return render_camera(self.camera_sim, self.camera.K, self.camera.width, self.camera.height, wMc)

    def _detect(self, wMc):
        pts, found, lines, lfound = self.detector.detect(self.image(wMc))
        self._detected_lines = (lines, lfound)
        return np.where(found[:, None], pts, 0.0), found

    def _points(self, wMc, P):
        return self._detect(wMc)

    def lines(self, wMc):
        lines, found = self._detected_lines
        if not found.all():
            lines = np.where(found.reshape((-1,) + (1,) * (lines.ndim - 1)), lines, self._last_lines)
        self._last_lines = lines
        return lines

    def lines_found(self, wMc) -> bool:
        return bool(self._detected_lines[1].all())

    def end_images(self, wMc0, wMc_star):
        s0, vis0 = self._detect(wMc0)
        l0, lvis0 = self._detected_lines
        sd, visd = self._detect(wMc_star)
        ld, lvisd = self._detected_lines
        if not (vis0.all() and visd.all() and lvis0.all() and lvisd.all()):
            return s0, sd, None, None, "a feature is not detected in the rendered initial or desired image"
        return s0, sd, (l0 if self.M else None), (ld if self.M else None), None

    def start(self, lines0) -> None:
        self._last_lines = None if lines0 is None else lines0.copy()


def make_sensor(kind: str, camera, Xw, Lw, unified: bool, camera_sim=None, target=None):
    """``"analytic"`` or ``"rendered"`` (needs the camera's scene and the target's hues)."""
    if kind == "analytic":
        return AnalyticSensor(camera, Xw, Lw, unified)
    point_hues, line_hues = target.hues[: target.n_points], target.hues[target.n_points:]
    if unified:
        from vs_env.perception.sphere import SphereFeatureDetector
        from vs_env.sim.omni_rendering import OmniRenderer

        return RenderedSensor(camera, Xw, Lw, unified, camera_sim, SphereFeatureDetector(camera, point_hues, line_hues),
                              renderer=OmniRenderer(camera))
    from vs_env.perception.blobs import ColourFeatureDetector

    return RenderedSensor(camera, Xw, Lw, unified, camera_sim, ColourFeatureDetector(point_hues, line_hues))
