"""Batched, exact rendering of the camera's planar scene by ray-plane intersection.

Every pixel's ray, lifted through the camera model, meets the scene's textured planes
(:mod:`vs_env.sim.planar_scene`: table, board, discs' and bars' top faces, raised discs)
and the colour is a bilinear texture look-up; layers are painted lowest first (each where
its coverage is at least 1/2), the posts of ``nonplanar9`` are ray-cast and depth-tested
(docs/math.md §Ray-plane rendering and lens distortion).

For a plane ``z_l = 0`` of a layer frame l and a camera at ``lMc = [R | c]`` (rows r_k of
R), the ray ``q`` of a pixel (camera frame) meets the plane at

    [x, y, 1] ~ M q,   M = [[c_x r_3 - c_z r_1], [c_y r_3 - c_z r_2], [r_3]],

in front of the camera iff ``r_3 . q < 0`` (the camera is above the plane, c_z > 0).
With the texture's affine map A, ``G = A M`` takes rays to texels:

* pinhole without distortion: ``q = K^-1 [u, v, 1]``, so ``G K^-1`` is a homography and the
  layer is one ``cv2.warpPerspective`` (pixels beyond the plane's horizon masked);
* unified (``q = lift(u, v)``, the unit sphere) and distorted pinhole (``q`` undistorted by
  Newton's method, :mod:`vs_env.geometry.distortion`): the rays are a per-camera table and
  each layer is ``G q`` then ``cv2.remap``.

Exact up to texture sampling (texels of 0.125 mm on the board, bilinear). Without
anti-aliasing a pixel is point-sampled at its centre, like TinyRenderer. With
``supersample = s`` every pixel is the mean of an s x s grid of rays at sub-pixel centres
``u + (2k + 1 - s) / (2s)`` (a box filter), which costs about s^2 the work.
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env.cameras import PinholeCamera, UnifiedCamera
from vs_env.geometry.distortion import undistort_masked
from vs_env.sim.planar_scene import build_scene, shade

__all__ = ["PlanarSceneRenderer", "render_camera_of"]

#: TinyRenderer's clear colour: what no surface covers (white: frames are cleared with a fill of 255).
BACKGROUND = (255, 255, 255)
_WARP = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
_FAR = 1e9  # a ray slope that maps outside every texture (transparent)
#: Texture level: the coarsest mip level with at least this many texels per (sub-)pixel everywhere,
#: so that a look-up is a point sample blurred by at most 1/MIP_TEXELS_PER_PIXEL of a pixel.
MIP_TEXELS_PER_PIXEL = 4.0
#: The cost of one look-up call of the homography path, in looked-up pixels (its fixed cost over its cost per
#: pixel, measured on cv2.warpPerspective): separate content boxes are looked up as their union below this.
_CALL_PIXELS = 3000.0
#: Frames of at most this many sub-pixels are composited over the whole batch at once (:meth:`_paint_boxes`).
_BATCH_OVER_PIXELS = 20000


def _scaled_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of the same camera sampled sx (sy) times as finely: ``u' = sx (u + 1/2) - 1/2``."""
    S = np.array([[sx, 0.0, 0.5 * (sx - 1.0)], [0.0, sy, 0.5 * (sy - 1.0)], [0.0, 0.0, 1.0]])
    return S @ K


def render_camera_of(camera, width: int, height: int):
    """``camera`` (same model, xi and distortion) resampled to a ``width`` x ``height`` image.

    The field of view is kept: K is scaled by ``(width / W, height / H)`` about pixel corners.
    """
    if (width, height) == (camera.width, camera.height):
        return camera
    K = _scaled_K(camera.K, width / camera.width, height / camera.height)
    if isinstance(camera, UnifiedCamera):
        return UnifiedCamera(K, camera.xi, width, height)
    return PinholeCamera(K, width, height, getattr(camera, "distortion", None))


class PlanarSceneRenderer:
    """Render B camera poses of a target's planar scene into B RGB images.

    Parameters
    ----------
    camera : :class:`~vs_env.cameras.PinholeCamera` (optionally distorted) or
        :class:`~vs_env.cameras.UnifiedCamera`; its K, xi, distortion and image size.
    target : :class:`~vs_env.sim.targets.Target` (its geometry and hues make the textures).
    wMo : the board's pose in the world (default identity); poses ``wMc`` are world poses.
    table : draw the table (world plane z = 0 under the board), as the arm envs have it.
    size : optional ``(width, height)`` of the images, the camera's field of view resampled
        (e.g. (84, 84) for pixel observations); default the camera's size.
    supersample : s >= 1 rays per pixel side (module docstring); 1 point-samples.
    walls : draw the 1 mm sides of the discs and bars (default, the bodies' geometry, as TinyRenderer
        does); False draws their top faces only (decals), whose blob centroids carry no wall
        parallax: half the thickness, about 0.29 px at 640x480 for tilted views (docs/rendering.md).

    threads : frames of a batch are split among this many threads (OpenCV releases the GIL).

    Pixels outside the camera's field of view (unified) or beyond the distortion model's
    fold are black; pixels that meet no surface are :data:`BACKGROUND`.
    """

    def __init__(self, camera, target, wMo=None, table: bool = False, size=None, supersample: int = 1, walls: bool = True,
                 threads: int = 1):
        if not isinstance(camera, (PinholeCamera, UnifiedCamera)):
            raise ValueError(f"camera must be a PinholeCamera or a UnifiedCamera, got {type(camera).__name__}")
        if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or not 1 <= supersample <= 8:
            raise ValueError(f"supersample must be an integer in [1, 8] (rays per pixel side), got {supersample!r}")
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        self.threads = int(threads)
        if size is not None:
            if (len(size) != 2 or any(isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1 for n in size)):
                raise ValueError(f"size must be (width, height), positive integers, got {size!r}")
            camera = render_camera_of(camera, int(size[0]), int(size[1]))
        self.camera = camera
        self.width, self.height, self.s = camera.width, camera.height, int(supersample)
        wMo = np.eye(4) if wMo is None else _check_pose(wMo, "wMo")
        self.wMo, self._oMw = wMo, np.linalg.inv(wMo)
        self.scene = build_scene(target, wMo, table, walls)
        self.layers = sorted(self.scene.layers, key=lambda l: l.height)  # stable: coplanar layers keep their order
        self._lMo = [np.linalg.inv(l.oMl) for l in self.layers]
        self._A = [l.texture_affine() for l in self.layers]
        s = self.s
        self._Ws, self._Hs = s * self.width, s * self.height
        self._Ks = _scaled_K(camera.K, s, s)
        self.unified = isinstance(camera, UnifiedCamera)
        self._homography = not self.unified and getattr(camera, "distortion", None) is None
        self._Ks_inv = np.linalg.inv(self._Ks)
        W_, H_ = self._Ws - 0.5, self._Hs - 0.5
        self._corners = np.array([[-0.5, -0.5, 1.0], [W_, -0.5, 1.0], [-0.5, H_, 1.0], [W_, H_, 1.0]])
        # Rays of the sub-pixels, in the ORIGINAL camera's pixels: u = (u_s - (s - 1)/2) / s.
        us, vs = np.meshgrid(np.arange(self._Ws, dtype=float), np.arange(self._Hs, dtype=float))
        pix = np.stack([(us.ravel() - 0.5 * (s - 1)) / s, (vs.ravel() - 0.5 * (s - 1)) / s], axis=1)
        self._rays, self._ok = _ray_table(camera, pix)
        self.mask = self._ok.reshape(self._Hs, self._Ws)[s // 2::s, s // 2::s].copy() if s > 1 else self._ok.reshape(self._Hs, self._Ws).copy()
        self._rays_cv = self._rays.astype(np.float32).reshape(-1, 1, 3)
        self._ok2d = self._ok.reshape(self._Hs, self._Ws)
        self._bad = None if self._ok.all() else ~self._ok2d
        self._no_ray = (~self._ok2d).astype(np.uint8) * 255
        self._far = np.full((self._Hs, self._Ws), _FAR, np.float32)
        for layer, lMo in zip(self.layers, self._lMo):
            if not np.allclose(lMo[2, :3], [0.0, 0.0, 1.0], atol=1e-12):
                raise ValueError(f"layer {layer.name!r} is not a horizontal plane of the object frame")
        self._lMo, self._A = np.array(self._lMo), np.array(self._A)
        self._heights = np.array([l.height for l in self.layers])
        self._texels = np.array([l.texel for l in self.layers])
        self._n_mips = np.array([len(l.mips) for l in self.layers])
        nan4 = (np.nan,) * 4
        self._opaque = np.array([l.opaque if l.opaque is not None else nan4 for l in self.layers], float)
        self._post_samples = _post_samples(self.scene.posts)
        self._box_edges = [_box_edges(l) for l in self.layers]
        # Level-0 texel corners (j, i, 1) of every layer's content boxes, 4 per box (texel edges at +-1/2).
        self._box_corners = []
        for l in self.layers:
            j0, j1, i0, i1 = (l.boxes.astype(float) + [-0.5, 0.5, -0.5, 0.5]).T
            c = np.stack([np.stack([j0, i0], -1), np.stack([j1, i0], -1), np.stack([j0, i1], -1), np.stack([j1, i1], -1)], 1)
            self._box_corners.append(np.concatenate([c, np.ones(c.shape[:2] + (1,))], -1).reshape(-1, 3))
        # Smallest angle (rad) between neighbouring sub-pixel rays: a plane at height h below the
        # camera is seen with at least h * alpha_min metres per sub-pixel.
        q = self._rays / np.linalg.norm(self._rays, axis=1, keepdims=True)
        q = q.reshape(self._Hs, self._Ws, 3)
        ang = [np.linalg.norm(np.cross(q[:, 1:], q[:, :-1]), axis=-1), np.linalg.norm(np.cross(q[1:], q[:-1]), axis=-1)]
        ok2 = self._ok2d
        self._alpha_min = float(min(a[m].min() for a, m in zip(ang, (ok2[:, 1:] & ok2[:, :-1], ok2[1:] & ok2[:-1]))))

    # -- public -------------------------------------------------------------------------

    def render(self, wMc) -> np.ndarray:
        """(B, H, W, 3) uint8 images of the camera at the (B, 4, 4) world poses wMc ((H, W, 3) for one pose)."""
        single = np.ndim(wMc) == 2
        wMc = np.asarray(wMc, dtype=float)
        poses = wMc[None] if single else wMc
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"wMc must be a (4, 4) pose or a (B, 4, 4) batch of poses, got shape {wMc.shape}")
        _check_poses(poses)
        oMc = self._oMw @ poses
        above = oMc[:, 2, 3] - self.scene.top
        if np.any(above <= 0.0):
            b = int(np.argmin(above))
            raise ValueError(
                f"wMc[{b}]: the camera is {oMc[b, 2, 3]:.4g} m above the board, not above its highest surface "
                f"({self.scene.top:.4g} m): the planar renderer paints surfaces from the lowest to the highest, "
                "which is the order a ray meets them only when the camera is above all of them"
            )
        out = np.empty((len(oMc), self.height, self.width, 3), np.uint8)
        n = min(self.threads, len(oMc))
        if n <= 1:
            self._render(oMc, out)
        else:
            from concurrent.futures import ThreadPoolExecutor

            if getattr(self, "_pool", None) is None or self._pool_size != n:
                self._pool, self._pool_size = ThreadPoolExecutor(n), n
            edges = np.linspace(0, len(oMc), n + 1).astype(int)
            jobs = [self._pool.submit(self._render, oMc[a:b], out[a:b]) for a, b in zip(edges[:-1], edges[1:])]
            for j in jobs:
                j.result()
        return out[0] if single else out

    def drawable(self, wMc) -> np.ndarray:
        """(B,) bool: which of the (B, 4, 4) world poses :meth:`render` draws (the camera above the highest surface)."""
        wMc = np.asarray(wMc, dtype=float)
        if wMc.ndim != 3 or wMc.shape[1:] != (4, 4):
            raise ValueError(f"wMc must be a (B, 4, 4) batch of poses, got shape {wMc.shape}")
        height = (self._oMw @ wMc)[:, 2, 3]  # the camera's z in the object frame, as render computes it
        return np.isfinite(wMc).all(axis=(1, 2)) & (height - self.scene.top > 0.0)

    # -- a batch ------------------------------------------------------------------------

    def _homographies(self, oMc: np.ndarray):
        """Per frame and layer: ``G K_s^-1`` (B, L, 3, 3) pixels -> texels, and whether the plane's horizon
        crosses the frame (B, L) and the layer covers the whole frame opaquely (B, L) (module docstring)."""
        lMc = self._lMo[None] @ oMc[:, None]  # (B, L, 4, 4)
        R, c = lMc[..., :3, :3], lMc[..., :3, 3]
        M = np.stack([c[..., 0:1] * R[..., 2, :] - c[..., 2:3] * R[..., 0, :],
                      c[..., 1:2] * R[..., 2, :] - c[..., 2:3] * R[..., 1, :], R[..., 2, :]], axis=-2)
        Mk = M @ self._Ks_inv  # pixels -> layer-plane points
        P = Mk @ self._corners.T  # (B, L, 3, 4): the image corners on each plane
        horizon = (P[..., 2, :] >= 0.0).any(axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = P[..., 0, :] / P[..., 2, :], P[..., 1, :] / P[..., 2, :]
        box = self._opaque  # (L, 4), NaN where the layer has no opaque rectangle
        covers = ~horizon & ((x > box[None, :, 0:1]) & (x < box[None, :, 1:2])
                             & (y > box[None, :, 2:3]) & (y < box[None, :, 3:4])).all(axis=-1)
        return self._A[None] @ Mk, horizon, covers

    def _render(self, oMc: np.ndarray, out: np.ndarray) -> None:
        """Frames at the (B, 4, 4) object-frame poses oMc into out (B, H, W, 3) uint8.

        Each layer is looked up for every frame of the batch into one tall (B Hs, Ws) image, then
        painted over the batch at once (:func:`_over`, lowest layer first); a frame's lowest layer
        is looked up straight into it, composited over the background.
        """
        B, Hs, Ws, s, L = len(oMc), self._Hs, self._Ws, self.s, len(self.layers)
        frames = np.empty((B * Hs, Ws, 3), np.uint8)
        frames4 = frames.reshape(B, Hs, Ws, 3)
        if self._homography:
            Hm, horizon, covers = self._homographies(oMc)
            # The highest layer that covers a frame opaquely hides every layer below it.
            first = np.where(covers.any(axis=1), L - 1 - np.argmax(covers[:, ::-1], axis=1), 0)
        else:
            first = np.zeros(B, int)
        zbuf = np.full((B, Hs, Ws), -np.inf, np.float32) if self.scene.posts else None
        level = self._levels(oMc)
        if self._homography:
            f = 0.5 ** level  # level k: u_k = f u + (f - 1)/2 (Layer.mip_affine)
            Hk = Hm.copy()
            Hk[..., :2, :] = f[..., None, None] * Hm[..., :2, :] + (0.5 * (f - 1.0))[..., None, None] * Hm[..., 2:3, :]
            self._paint_boxes(Hm, Hk, horizon, first, level, frames4, zbuf)
        else:
            self._paint_remapped(oMc, level, frames, zbuf)
        if zbuf is not None:
            for b in range(B):
                self._draw_posts(frames4[b], zbuf[b], oMc[b])
        if self._bad is not None:
            frames4[:, self._bad] = 0
        if s > 1:  # the box filter: Hs = s H, so no block straddles two frames
            out.reshape(B * self.height, self.width, 3)[:] = cv2.resize(frames, (self.width, B * self.height),
                                                                        interpolation=cv2.INTER_AREA)
        else:
            out[:] = frames4

    def _paint_remapped(self, oMc, level, frames, zbuf) -> None:
        """The ray-table path of :meth:`_render` (unified, distorted): each layer through ``cv2.remap`` of the
        frame's ray slopes (:meth:`_remap`); the lowest layer over the whole frame and the background, every
        other one only inside the image box of its content (:meth:`_image_box` of its content boxes' edges),
        painted where its alpha is at least 1/2 (:func:`_over`)."""
        B = len(oMc)
        frames4 = frames.reshape(B, self._Hs, self._Ws, 3)
        slopes = [self._ray_slopes(oMc[b]) for b in range(B)]
        for i, layer in enumerate(self.layers):  # layer by layer: one texture in cache for the batch
            for b, ab in enumerate(slopes):
                k = level[b, i]
                if i == 0:  # the lowest layer goes straight in, over the background
                    self._remap(layer.mips_on_background[k], i, k, oMc[b], ab, frames4[b], BACKGROUND)
                    if zbuf is not None:
                        zbuf[b][self._remap_alpha(layer, i, k, oMc[b], ab)] = layer.height
                    continue
                box = self._image_box(self._box_edges[i], oMc[b])
                if box is None:
                    continue
                u0, u1, v0, v1 = box
                look = np.empty((v1 - v0, u1 - u0, 4), np.uint8)
                self._remap(layer.mips_straight[k], i, k, oMc[b], (ab[0][v0:v1, u0:u1], ab[1][v0:v1, u0:u1]), look,
                            (0, 0, 0, 0))
                over = cv2.compare(cv2.extractChannel(look, 3), 127, cv2.CMP_GT)
                cv2.copyTo(cv2.cvtColor(look, cv2.COLOR_RGBA2RGB), over, frames4[b, v0:v1, u0:u1])
                if zbuf is not None:
                    zbuf[b, v0:v1, u0:u1][over > 0] = layer.height

    def _paint_boxes(self, Hm0, Hm, horizon, first, level, frames4, zbuf) -> None:
        """The homography path of :meth:`_render`: each layer is looked up only inside the image boxes of its
        texture's content boxes (:attr:`Layer.boxes`, :meth:`_box_rois`), a frame's lowest layer over the
        background. Outside the boxes a layer is transparent, so this paints what a whole-frame look-up paints.
        """
        B, Hs, Ws = len(Hm), self._Hs, self._Ws
        full = [(0, Ws, 0, Hs)]
        # Small frames: a layer over the frames is looked up into one tall RGBA image and painted over the whole
        # batch at once (:func:`_over`: a few calls in all); large ones: box by box (a few calls per box).
        batched = Hs * Ws <= _BATCH_OVER_PIXELS
        buf = np.empty((B, Hs, Ws, 4), np.uint8) if batched else None
        for i, layer in enumerate(self.layers):
            todo = first <= i
            if not todo.any():
                continue
            # Small frames are looked up whole: there a call's fixed cost outweighs the pixels a box saves.
            rois = [full] * B if batched else self._box_rois(i, Hm0[:, i], horizon[:, i])
            over_any = batched and (first < i).any()
            warped = np.zeros(B, bool)
            for b in np.flatnonzero(todo).tolist():
                k = int(level[b, i])
                bottom = first[b] == i
                tex = layer.mips_on_background[k] if bottom else layer.mips_straight[k]
                border = BACKGROUND if bottom else (0, 0, 0, 0)
                H = Hm[b, i]
                dst = frames4[b]
                if bottom and rois[b] != full:
                    dst.fill(255)  # BACKGROUND, white
                for u0, u1, v0, v1 in rois[b]:
                    Ht = H
                    if u0 or v0:  # H @ [[1, 0, u0], [0, 1, v0], [0, 0, 1]]: the box's pixels from (u0, v0)
                        Ht = H.copy()
                        Ht[:, 2] += H[:, 0] * u0 + H[:, 1] * v0
                    size = (u1 - u0, v1 - v0)
                    region = dst[v0:v1, u0:u1]
                    if bottom:  # straight into the frame (OpenCV writes into the view)
                        look = cv2.warpPerspective(tex, Ht, size, dst=region, flags=_WARP, borderMode=cv2.BORDER_CONSTANT,
                                                   borderValue=BACKGROUND)
                    elif batched:  # the whole frame (rois is [full])
                        warped[b] = True
                        look = cv2.warpPerspective(tex, Ht, size, dst=buf[b, v0:v1, u0:u1], flags=_WARP,
                                                   borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
                    else:
                        look = cv2.warpPerspective(tex, Ht, size, flags=_WARP, borderMode=cv2.BORDER_CONSTANT,
                                                   borderValue=(0, 0, 0, 0))
                    if horizon[b, i]:  # pixels beyond the plane's horizon see the plane behind the camera
                        u, v = np.meshgrid(np.arange(Ws), np.arange(Hs))
                        look[H[2, 0] * u + H[2, 1] * v + H[2, 2] >= 0.0] = border[:look.shape[2]]
                    if bottom:
                        if zbuf is not None:
                            a = cv2.warpPerspective(layer.mips[k], Ht, size, flags=_WARP, borderMode=cv2.BORDER_CONSTANT,
                                                    borderValue=(0, 0, 0, 0))
                            zbuf[b, v0:v1, u0:u1][a[:, :, 3] >= 128] = layer.height
                    elif not batched:
                        over = cv2.compare(cv2.extractChannel(look, 3), 127, cv2.CMP_GT)  # a point sample (:func:`_over`)
                        cv2.copyTo(cv2.cvtColor(look, cv2.COLOR_RGBA2RGB), over, region)
                        if zbuf is not None:
                            zbuf[b, v0:v1, u0:u1][over > 0] = layer.height
            if over_any:
                buf[~warped] = 0
                _over(frames4.reshape(B * Hs, Ws, 3), buf.reshape(B * Hs, Ws, 4))
                if zbuf is not None:
                    zbuf[(first < i)[:, None, None] & (buf[..., 3] >= 128)] = layer.height

    def _box_rois(self, i: int, Hm0: np.ndarray, horizon: np.ndarray) -> list:
        """Per frame, the (u0, u1, v0, v1) sub-pixel boxes to look layer i up in, from the (B, 3, 3) pixels ->
        level-0 texels homographies Hm0.

        A content box's image is inside the bounding box of its four corners mapped by ``Hm0^-1`` (a homography
        maps the box to a quadrilateral), grown by 2 sub-pixels for the bilinear look-ups (a texel of the level
        looked up is at most 1/MIP_TEXELS_PER_PIXEL of a sub-pixel). The boxes are looked up one by one, or as
        their union when that costs less (:data:`_CALL_PIXELS`); the whole frame where the plane's horizon
        crosses it (``horizon``) or a box straddles the camera's plane.
        """
        Ws, Hs = self._Ws, self._Hs
        P = np.einsum("nj,bij->bni", self._box_corners[i], np.linalg.inv(Hm0))  # (B, 4 n, 3)
        B, n = len(Hm0), len(self.layers[i].boxes)
        P = P.reshape(B, n, 4, 3)
        w = P[..., 2]
        straddle = ~((w > 0.0).all(axis=-1) | (w < 0.0).all(axis=-1))  # (B, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = P[..., :2] / w[..., None]
        lo = np.clip(np.floor(uv.min(axis=2)) - 2.0, 0, [Ws, Hs])  # (B, n, 2)
        hi = np.clip(np.ceil(uv.max(axis=2)) + 3.0, 0, [Ws, Hs])
        lo, hi = np.nan_to_num(lo), np.nan_to_num(hi)
        valid = (lo < hi).all(axis=-1)
        area = np.where(valid, (hi - lo).prod(axis=-1), 0.0)
        separate = area.sum(axis=1) + _CALL_PIXELS * valid.sum(axis=1)
        ulo = np.where(valid[..., None], lo, np.inf).min(axis=1)
        uhi = np.where(valid[..., None], hi, -np.inf).max(axis=1)
        union = np.where(valid.any(axis=1), (uhi - ulo).prod(axis=-1), 0.0) + _CALL_PIXELS
        whole = horizon | straddle.any(axis=1)
        box = np.concatenate([lo[..., :1], hi[..., :1], lo[..., 1:], hi[..., 1:]], axis=-1).astype(int).tolist()
        ubox = np.concatenate([ulo[:, :1], uhi[:, :1], ulo[:, 1:], uhi[:, 1:]], axis=-1)
        ubox = np.where(np.isfinite(ubox), ubox, 0).astype(int).tolist()
        out = []
        for b in range(B):
            if whole[b]:
                out.append([(0, Ws, 0, Hs)])
            elif not valid[b].any():
                out.append([])
            elif separate[b] < union[b]:
                out.append([tuple(box[b][j]) for j in range(n) if valid[b, j]])
            else:
                out.append([tuple(ubox[b])])
        return out

    def _ray_slopes(self, oMc: np.ndarray):
        """Object-frame ray slopes ``(a, b) = (d_x, d_y) / d_z`` of every sub-pixel, (Hs, Ws) float32 each.

        Every layer is a horizontal plane z_o = z_l: its point is ``c + (z_l - c_z) (a, b)``, so one
        look-up map per layer is an affine function of (a, b) (:meth:`_remap`). Rays that go up or
        have no pixel ray get slopes that read outside every texture.
        """
        d = cv2.transform(self._rays_cv, oMc[:3, :3].astype(np.float32)).reshape(self._Hs, self._Ws, 3)
        dx, dy, dz = cv2.split(d)
        a, b = cv2.divide(dx, dz), cv2.divide(dy, dz)
        up = cv2.bitwise_or(cv2.compare(dz, 0.0, cv2.CMP_GE), self._no_ray)  # no ray, or a ray that goes up
        cv2.copyTo(self._far, up, a)
        cv2.copyTo(self._far, up, b)
        return a, b

    def _levels(self, oMc: np.ndarray) -> np.ndarray:
        """(B, L) mip level of each layer in each frame (MIP_TEXELS_PER_PIXEL)."""
        h = oMc[:, 2, 3][:, None] - self._heights[None]  # camera height above each layer
        texels = h * self._alpha_min / self._texels[None]  # level-0 texels per sub-pixel, at least
        k = np.floor(np.log2(np.maximum(texels / MIP_TEXELS_PER_PIXEL, 1.0))).astype(int)
        return np.minimum(k, self._n_mips[None] - 1)

    def _remap_alpha(self, layer, i, k, oMc, ab) -> np.ndarray:
        """(Hs, Ws) bool: where the lowest layer of a frame is opaque (>= 1/2), for the posts' depth test."""
        a = np.empty((self._Hs, self._Ws, 4), np.uint8)
        self._remap(layer.mips[k], i, k, oMc, ab, a, (0, 0, 0, 0))
        return a[:, :, 3] >= 128

    def _remap(self, tex, i: int, k: int, oMc: np.ndarray, ab, dst: np.ndarray, border) -> None:
        """Layer i into dst through the ray slopes ab of :meth:`_ray_slopes`: ``[u, v] = C [a, b] + e``."""
        a, b = ab
        lMo = self._lMo[i]
        Rz, t = lMo[:2, :2], lMo[:2, 3]
        A = self._A[i]
        sz = self.layers[i].height - oMc[2, 3]  # z_l - c_z (object frame; the layer's height)
        layer = self.layers[i]
        f = 0.5 ** k  # level k: u_k = f u + (f - 1)/2
        C = f * (A[:2, :2] @ Rz) * sz
        e = f * (A[:2, :2] @ (Rz @ oMc[:2, 3] + t) + A[:2, 2]) + 0.5 * (f - 1.0)
        mu = cv2.addWeighted(a, float(C[0, 0]), b, float(C[0, 1]), float(e[0]))
        mv = cv2.addWeighted(a, float(C[1, 0]), b, float(C[1, 1]), float(e[1]))
        cv2.remap(tex, mu, mv, cv2.INTER_LINEAR, dst=dst, borderMode=cv2.BORDER_CONSTANT, borderValue=border)

    def _draw_posts(self, out, zbuf, oMc) -> None:
        """Ray-cast the posts in their image bounding boxes; a hit paints where it is above zbuf."""
        R, c = oMc[:3, :3], oMc[:3, 3]
        Hs, Ws = self._Hs, self._Ws
        rays = self._rays.reshape(Hs, Ws, 3)
        ok = self._ok.reshape(Hs, Ws)
        for post, samples in zip(self.scene.posts, self._post_samples):
            box = self._image_box(samples, oMc)
            if box is None:
                continue
            u0, u1, v0, v1 = box
            d = rays[v0:v1, u0:u1] @ R.T  # object-frame directions
            px, py = c[0] - post.x, c[1] - post.y
            A = d[..., 0] ** 2 + d[..., 1] ** 2
            Bh = px * d[..., 0] + py * d[..., 1]
            C = px * px + py * py - post.radius ** 2
            disc = Bh * Bh - A * C
            hit = (disc >= 0.0) & (A > 0.0) & ok[v0:v1, u0:u1]
            sq = np.sqrt(np.maximum(disc, 0.0))
            with np.errstate(divide="ignore", invalid="ignore"):
                t_in = np.where(hit, (-Bh - sq) / np.where(A > 0, A, 1.0), np.inf)
                t_out = np.where(hit, (-Bh + sq) / np.where(A > 0, A, 1.0), -np.inf)
            z_in, z_out = c[2] + t_in * d[..., 2], c[2] + t_out * d[..., 2]
            # Entry through the wall between 0 and top, or through the top cap (z_in above, z_out below).
            z_hit = np.where(z_in <= post.top, z_in, post.top)
            hit &= (t_out > 0.0) & (z_out <= post.top) & (z_hit >= 0.0)
            hit &= z_hit > zbuf[v0:v1, u0:u1]
            if not hit.any():
                continue
            t, dh = t_in[hit], d[hit]
            n = np.stack([c[0] + t * dh[:, 0] - post.x, c[1] + t * dh[:, 1] - post.y, np.zeros_like(t)], axis=-1) / post.radius
            n[z_in[hit] > post.top] = (0.0, 0.0, 1.0)  # entered through the top cap
            region = out[v0:v1, u0:u1]
            region[hit] = np.rint(255.0 * np.asarray(post.rgb) * shade(n)[:, None])
            zb = zbuf[v0:v1, u0:u1]
            zb[hit] = z_hit[hit]

    def _image_box(self, samples_o, oMc):
        """(u0, u1, v0, v1) sub-pixel box holding the image of the object-frame samples (2 px margin), or None."""
        P = (samples_o - oMc[:3, 3]) @ oMc[:3, :3]
        cam = self.camera
        if self.unified:
            uv, vis = cam.project_masked(P)
            front = cam.in_fov(P)
        else:
            front = P[:, 2] > 1e-9
            uv, vis = cam.project_masked(P)
        if not front.all():  # part of the post behind the camera: search the whole image
            return 0, self._Ws, 0, self._Hs
        uvs = self.s * uv + 0.5 * (self.s - 1)
        lo = np.floor(uvs.min(axis=0)) - 2 * self.s
        hi = np.ceil(uvs.max(axis=0)) + 2 * self.s + 1
        u0, v0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        u1, v1 = int(min(hi[0], self._Ws)), int(min(hi[1], self._Hs))
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1


def _over(frame: np.ndarray, layer: np.ndarray) -> None:
    """A layer over the frame, in place: its straight colour where its alpha is at least 1/2.

    A binary "over" is a point sample of the layer's shapes at the pixel (or sub-pixel) centre, the
    1/2 level of the coverage ramp being the shape's edge; anti-aliasing is supersampling's job.
    """
    mask = cv2.compare(cv2.extractChannel(layer, 3), 127, cv2.CMP_GT)
    cv2.copyTo(cv2.cvtColor(layer, cv2.COLOR_RGBA2RGB), mask, frame)


def _box_edges(layer, per_edge: int = 16) -> np.ndarray:
    """Object-frame points along the edges of the layer's content boxes, ``per_edge`` per edge: their images
    bound the content's image (an edge images as a conic arc whose sagitta between samples stays inside the
    2-pixel margin of :meth:`PlanarSceneRenderer._image_box`)."""
    t = np.linspace(0.0, 1.0, per_edge)
    pts = []
    for j0, j1, i0, i1 in layer.boxes.astype(float):
        x0, x1 = layer.x0 + (j0 - 0.5) * layer.texel, layer.x0 + (j1 + 0.5) * layer.texel
        y0, y1 = layer.y0 + (i0 - 0.5) * layer.texel, layer.y0 + (i1 + 0.5) * layer.texel
        xs, ys = x0 + (x1 - x0) * t, y0 + (y1 - y0) * t
        pts += [np.stack([xs, np.full_like(xs, y0)], 1), np.stack([xs, np.full_like(xs, y1)], 1),
                np.stack([np.full_like(ys, x0), ys], 1), np.stack([np.full_like(ys, x1), ys], 1)]
    P = np.concatenate(pts) if pts else np.zeros((0, 2))
    P = np.concatenate([P, np.zeros((len(P), 1)), np.ones((len(P), 1))], axis=1) @ layer.oMl.T  # layer -> object
    return P[:, :3]


def _post_samples(posts) -> list:
    """Object-frame points on each post's surface whose images bound the post's image (dense enough
    that the curvature of the unified image between samples stays inside the 2 px margin)."""
    a = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    out = []
    for p in posts:
        z = np.linspace(0.0, p.top, 9)
        A, Z = np.meshgrid(a, z)
        out.append(np.stack([p.x + p.radius * np.cos(A).ravel(), p.y + p.radius * np.sin(A).ravel(), Z.ravel()], axis=1))
    return out


def _ray_table(camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) camera-frame ray of every pixel and (P,) bool: the pixel has a ray."""
    if isinstance(camera, UnifiedCamera):
        Xs = camera.lift(pixels)
        ok = np.isfinite(Xs).all(axis=1)
        Xs = np.where(ok[:, None], Xs, [0.0, 0.0, 1.0])
        return Xs, ok & camera.in_fov(Xs)
    m = camera.normalised(pixels)
    dist = getattr(camera, "distortion", None)
    if dist is None:
        return m, np.ones(len(m), bool)
    m[:, :2], ok = undistort_masked(m[:, :2], dist)
    return m, ok


def _check_poses(M: np.ndarray) -> None:
    """(B, 4, 4) finite rigid poses, or ValueError naming the first bad one."""
    R = M[:, :3, :3]
    err = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    bad = ~np.isfinite(M).all(axis=(1, 2)) | ~(err <= 1e-6) | (np.linalg.det(np.nan_to_num(R)) < 0)
    if bad.any():
        b = int(np.argmax(bad))
        _check_pose(M[b], f"wMc[{b}]")
        raise ValueError(f"wMc[{b}] must be a finite rigid pose")


def _check_pose(M, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ValueError(f"{name} must be a finite (4, 4) homogeneous pose, got shape {M.shape}")
    R = M[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}'s rotation block must be a rotation matrix (orthonormal, det +1)")
    return M
