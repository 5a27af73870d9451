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

:func:`project_columns` is the one projection routine of both env shells, written over
columns (one env: floats; a batch: (B,) arrays). Every sensor offers ``lines(wMc)``,
``lines_found(wMc)``, ``add_noise`` and ``end_images(wMc0, wMc_star)``; the rendered one
also ``detect(wMc)``. Measured pixels are clipped
to the image ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``, as a real detector would report them.
"""

from __future__ import annotations

import math

import numpy as np

from vs_env.cameras import FOV_EPS
from vs_env.geometry.distortion import distort_columns
from vs_env.geometry.projective import normalise_lines
from vs_env.sim.kinematics import FLOAT_OPS, pose_columns

__all__ = ["AnalyticSensor", "RenderedSensor", "FRONT_EPS", "make_sensor", "project_columns"]

#: A point is in front of the camera when its depth (pinhole) or ``Z + xi |X|`` (unified) exceeds
#: this many metres (times ``|X|`` for the unified camera): the projection divides by it.
FRONT_EPS = 1e-9


def project_columns(pose, X, intrinsics, xi, ops):
    """Pixels and visibility of world points through the TRUE camera, over columns (:mod:`vs_env.envs.core`).

    ``pose``: the 12 entries of ``[R | t]`` of wMc (floats, or (B,) arrays with ``ops`` =
    :data:`~vs_env.sim.kinematics.ARRAY_OPS`); ``X``: (x, y, z) world points (floats);
    ``intrinsics``: ``(fx, s, cx, fy, cy, W - 0.5, H - 0.5)``, then ``(k1, k2, p1, p2, k3)`` for a distorted
    pinhole camera; ``xi``: None for the pinhole camera.

    ``X_c = wRc^T (X_w - t_wc)``, then ``m = (X, Y)/D`` with ``D = Z`` (pinhole) or ``D = Z + xi |X|``
    (unified, Mei & Rives; Barreto's sphere model, docs/math.md §Central catadioptric cameras), and
    ``u = fx m_x + s m_y + cx``, ``v = fy m_y + cy`` (with distortion, m is first distorted:
    :func:`~vs_env.geometry.distortion.distort_columns`, OpenCV's model, docs/math.md §Ray-plane rendering and
    lens distortion). A point is in front when ``Z > FRONT_EPS``
    (pinhole) or ``D > FOV_EPS |X|`` (unified; then D is pushed onto that edge, as
    :meth:`~vs_env.cameras.UnifiedCamera.project_masked` does); visible when in front and inside
    ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.

    Returns ``(u, v, Z, visible, nearest)``: per-point lists of columns, and the smallest depth Z
    (pinhole) or distance |X| (unified) over the points, which ``too_close`` tests.
    """
    r00, r01, r02, tx, r10, r11, r12, ty, r20, r21, r22, tz = pose
    fx, sk, cx, fy, cy, u_hi, v_hi = intrinsics[:7]
    lens = intrinsics[7:] or None  # a distorted pinhole camera: (k1, k2, p1, p2, k3) follow
    us, vs, Zs, vis = [], [], [], []
    where, maximum, minimum, sqrt = ops.where, ops.maximum, ops.minimum, ops.sqrt
    nearest = math.inf
    for x, y, z in X:
        dx, dy, dz = x - tx, y - ty, z - tz
        Xc = r00 * dx + r10 * dy + r20 * dz
        Yc = r01 * dx + r11 * dy + r21 * dz
        Zc = r02 * dx + r12 * dy + r22 * dz
        if xi is None:
            front = Zc > FRONT_EPS
            D, dist = maximum(Zc, FRONT_EPS), Zc  # = Zc in front, FRONT_EPS behind
        else:
            dist = sqrt(Xc * Xc + Yc * Yc + Zc * Zc)
            D = Zc + xi * dist
            front = (dist > 0.0) & (D > FOV_EPS * dist)
            D = where(front, D, maximum(FOV_EPS * dist, 1e-300))
        xn, yn = Xc / D, Yc / D
        if lens is not None:  # behind the camera: the centre, invisible (no overflow of the polynomial)
            xn, yn = distort_columns(where(front, xn, 0.0), where(front, yn, 0.0), lens)
        u, v = fx * xn + sk * yn + cx, fy * yn + cy
        us.append(u)
        vs.append(v)
        Zs.append(Zc)
        vis.append(front & (u >= -0.5) & (u <= u_hi) & (v >= -0.5) & (v <= v_hi))
        nearest = minimum(nearest, dist)
    return us, vs, Zs, vis, nearest


class AnalyticSensor:
    """Features projected through the true camera (:func:`project_columns`).

    Parameters: ``camera`` (the TRUE camera), ``Xw`` (N, 3) target points and
    ``Lw`` (M, 2, 3) line end points in the world frame, ``unified`` (the camera model).
    """

    rendered = False

    def __init__(self, camera, Xw: np.ndarray, Lw: np.ndarray, unified: bool):
        self.camera, self.unified = camera, bool(unified)
        self.Xw, self.Lw = np.asarray(Xw, float), np.asarray(Lw, float)
        self.N, self.M = len(self.Xw), len(self.Lw)
        K = camera.K
        self.lo = np.array([-0.5, -0.5])
        self.hi = np.array([camera.width - 0.5, camera.height - 0.5])
        #: The constants of :func:`project_columns`, as plain floats.
        # (Python floats: arithmetic on numpy scalars costs several times more, and it spreads to every result.)
        dist = getattr(camera, "distortion", None)
        self.intrinsics = tuple(float(x) for x in (K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2],
                                                   camera.width - 0.5, camera.height - 0.5,
                                                   *(() if dist is None else dist)))
        self.xi = float(camera.xi) if self.unified else None
        self.Xw_list = [tuple(p) for p in self.Xw.tolist()]
        self.ends_list = [tuple(p) for p in self.Lw.reshape(-1, 3).tolist()]

    # -- projection ------------------------------------------------------------------------

    def camera_points(self, wMc) -> np.ndarray:
        """Target points in the camera frame: ``X_c = wRc^T (X_w - t_wc)``."""
        return (self.Xw - wMc[:3, 3]) @ wMc[:3, :3]

    def project(self, wMc):
        """``(uv (N, 2), visible (N,))`` of the target points at one camera pose (:func:`project_columns`)."""
        u, v, _, vis, _ = project_columns(pose_columns(wMc, FLOAT_OPS), self.Xw_list, self.intrinsics, self.xi, FLOAT_OPS)
        return np.array([u, v]).T.copy(), np.array(vis)

    def add_noise(self, uv, rng, noise_px: float):
        """``clip(uv + N(0, noise_px^2), image)``: Gaussian pixel noise, clipped as a detector would report it."""
        return np.minimum(np.maximum(uv + rng.normal(0.0, noise_px, uv.shape), self.lo), self.hi)

    def lines(self, wMc):
        """Current lines (..., M, 3) ``(a, b, c)``, a^2 + b^2 = 1 (pinhole: ``l = K^-T (X1 x X2)``) or
        unit-Frobenius conics (..., M, 3, 3) (unified, eq. (6)), for one pose (4, 4) or a batch (B, 4, 4)."""
        L = (self.Lw - wMc[..., None, None, :3, 3]) @ wMc[..., None, :3, :3]
        h = np.cross(L[..., 0, :], L[..., 1, :])
        if self.unified:
            C = self.camera.line_conic(h.reshape(-1, 3)).reshape(h.shape[:-1] + (3, 3))
            return C / np.linalg.norm(C, axis=(-2, -1), keepdims=True)
        return normalise_lines(h @ self.camera.K_inv)

    def end_columns(self, pose, ops):
        """Both end points of every line visible (:func:`project_columns` of the end points)."""
        ok = True
        for flag in project_columns(pose, self.ends_list, self.intrinsics, self.xi, ops)[3]:
            ok = ok & flag
        return ok

    def lines_found(self, wMc) -> bool:
        """Both end points of every line visible, at one camera pose."""
        return bool(self.end_columns(pose_columns(wMc, FLOAT_OPS), FLOAT_OPS))

    def end_images(self, wMc0, wMc_star):
        """Noise-free ``(s0, s*, lines0, lines*, why)`` at the two ends of an episode (why: None)."""
        s0, _ = self.project(wMc0)
        sd, _ = self.project(wMc_star)
        l0 = self.lines(wMc0) if self.M else None
        ld = self.lines(wMc_star) if self.M else None
        return s0, sd, l0, ld, None

    def start(self, lines0) -> None:
        """A new episode begins with these lines measured."""


class RenderedSensor(AnalyticSensor):
    """Features detected in the rendered image of the camera's own scene, for one pose or a batch.

    The image comes from the planar renderer (``planar``: a
    :class:`~vs_env.sim.planar_renderer.PlanarSceneRenderer`, one call for a whole batch), or from
    PyBullet's TinyRenderer drawing ``camera_sim`` (``omni``: the unified camera's cube-map renderer).
    ``detector`` finds the discs and bars in it (:mod:`vs_env.perception.blobs`, :mod:`~vs_env.perception.sphere`).
    A feature that is not detected is reported invisible; an undetected line keeps its last value.
    A camera the planar renderer cannot draw (not above the scene's highest surface) sees nothing.
    """

    rendered = True

    def __init__(self, camera, Xw, Lw, unified, detector, camera_sim=None, omni=None, planar=None):
        super().__init__(camera, Xw, Lw, unified)
        self.camera_sim, self.detector, self.planar = camera_sim, detector, planar
        self.renderer = omni  # the unified camera's cube-map renderer (None for TinyRenderer's pinhole image)
        self._detected_lines = (None, np.ones(0, bool))
        self._last_lines = None

    def image(self, wMc) -> np.ndarray:
        """The camera's rendered (H, W, 3) image at pose wMc."""
        if self.planar is not None:
            return self.planar.render(wMc)
        if self.renderer is not None:
            return self.renderer.render(self.camera_sim, wMc)
        from vs_env.sim.rendering import render_camera

        return render_camera(self.camera_sim, self.camera.K, self.camera.width, self.camera.height, wMc)

    def images(self, wMc) -> tuple[np.ndarray, np.ndarray]:
        """``(images (B, H, W, 3), drawn (B,))`` at the (B, 4, 4) poses; a frame not drawn is black."""
        wMc = np.asarray(wMc, float)
        if self.planar is None:
            return np.stack([self.image(M) for M in wMc]), np.ones(len(wMc), bool)
        drawn = self.planar.drawable(wMc)
        out = np.zeros((len(wMc), self.camera.height, self.camera.width, 3), np.uint8)
        if drawn.any():
            out[drawn] = self.planar.render(wMc[drawn])
        return out, drawn

    def detect_images(self, images, drawn=None):
        """``(uv (B, N, 2), found (B, N), lines (B, M, ...), lines_found (B, M))`` in B images (0 where not found)."""
        pts, found, lines, lfound = self.detector.detect_batch(np.asarray(images))
        if drawn is not None:
            found &= drawn[:, None]
            lfound &= drawn[:, None]
        return np.where(found[..., None], pts, 0.0), found, lines, lfound

    def _detect_poses(self, wMc, rows=None):
        single = np.ndim(wMc) == 2
        wMc = np.asarray(wMc, float)[None] if single else np.asarray(wMc, float)
        if rows is not None and not rows.all():  # only these rows: the others see nothing
            out = self._empty(len(wMc))
            if rows.any():
                for a, b in zip(out, self.detect_images(*self.images(wMc[rows]))):
                    a[rows] = b
            return out
        out = self.detect_images(*self.images(wMc))
        return tuple(a[0] for a in out) if single else out

    def _empty(self, B: int):
        line = (3, 3) if self.unified else (3,)
        return (np.zeros((B, self.N, 2)), np.zeros((B, self.N), bool), np.full((B, self.M) + line, np.nan),
                np.zeros((B, self.M), bool))

    def detect(self, wMc, rows=None):
        """``(uv (..., N, 2), found (..., N))`` detected at one pose (4, 4) or a batch (B, 4, 4) (``rows``: a (B,)
        mask of the poses to render, the others detect nothing); the lines are kept for :meth:`lines` and
        :meth:`lines_found`."""
        uv, found, lines, lfound = self._detect_poses(wMc, rows)
        self._detected_lines = (lines, lfound)
        return uv, found

    def lines(self, wMc):
        lines, found = self._detected_lines
        if not found.all():
            keep = found.reshape(found.shape + (1,) * (lines.ndim - found.ndim))
            lines = np.where(keep, lines, self._last_lines)
        self._last_lines = lines
        return lines

    def lines_found(self, wMc):
        """Every line detected: a bool for one pose, (B,) for a batch."""
        found = self._detected_lines[1]
        return bool(found.all()) if found.ndim == 1 else found.all(axis=1)

    def end_images(self, wMc0, wMc_star):
        s0, vis0, l0, lvis0 = self._detect_poses(wMc0)
        sd, visd, ld, lvisd = self._detect_poses(wMc_star)
        if not (vis0.all() and visd.all() and lvis0.all() and lvisd.all()):
            return s0, sd, None, None, "a feature is not detected in the rendered initial or desired image"
        return s0, sd, (l0 if self.M else None), (ld if self.M else None), None

    def start(self, lines0, rows=None) -> None:
        """A new episode begins with these lines measured (``rows``: those rows of a batch's memory)."""
        if rows is None:
            self._last_lines = None if lines0 is None else lines0.copy()
        elif lines0 is not None:
            self._last_lines[rows] = lines0

    def start_batch(self, B: int, line_shape) -> None:
        """Line memory for a batch of B rows (the vector env)."""
        self._last_lines = None if line_shape is None else np.zeros((B,) + tuple(line_shape))


def make_sensor(kind: str, camera, Xw, Lw, unified: bool, camera_sim=None, target=None, renderer: str = "pybullet",
                wMo=None, table: bool = False):
    """``"analytic"`` or ``"rendered"`` (needs the target's hues, and the camera's scene (``renderer="pybullet"``)
    or the target's pose and whether the table is drawn (``"planar"``))."""
    if kind == "analytic":
        return AnalyticSensor(camera, Xw, Lw, unified)
    point_hues, line_hues = target.hues[: target.n_points], target.hues[target.n_points:]
    if unified:
        from vs_env.perception.sphere import SphereFeatureDetector

        detector = SphereFeatureDetector(camera, point_hues, line_hues)
    else:
        from vs_env.perception.blobs import ColourFeatureDetector

        detector = ColourFeatureDetector(point_hues, line_hues)
    if renderer == "planar":
        from vs_env.sim.planar_renderer import PlanarSceneRenderer

        # Decals (walls=False): the blobs' centroids carry no wall parallax (docs/rendering.md, "The wall bias").
        planar = PlanarSceneRenderer(camera, target, wMo, table=table, walls=False)
        return RenderedSensor(camera, Xw, Lw, unified, detector, planar=planar)
    omni = None
    if unified:
        from vs_env.sim.omni_rendering import OmniRenderer

        omni = OmniRenderer(camera)
    return RenderedSensor(camera, Xw, Lw, unified, detector, camera_sim=camera_sim, omni=omni)
