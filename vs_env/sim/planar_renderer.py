"""Batched, exact rendering of the camera's planar scene by ray-plane intersection.

Every pixel's ray, lifted through the camera model, meets the scene's textured planes
(:mod:`vs_env.sim.planar_scene`: table, board, discs' and bars' top faces, raised discs)
and the colour is a bilinear texture look-up; layers are composited lowest first with
premultiplied alpha, the posts of ``nonplanar9`` are ray-cast and depth-tested
(docs/math.md §Ray-plane rendering).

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

import numpy as np

import cv2

from vs_env.geometry.distortion import undistort_masked
from vs_env.sim.planar_scene import build_scene, shade

__all__ = ["PlanarSceneRenderer", "render_camera_of"]

#: TinyRenderer's clear colour: what no surface covers.
BACKGROUND = (255, 255, 255)
_OUTSIDE = -10.0  # a map value that reads outside every texture (transparent)


def _scaled_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of the same camera sampled sx (sy) times as finely: ``u' = sx (u + 1/2) - 1/2``."""
    S = np.array([[sx, 0.0, 0.5 * (sx - 1.0)], [0.0, sy, 0.5 * (sy - 1.0)], [0.0, 0.0, 1.0]])
    return S @ K


def render_camera_of(camera, width: int, height: int):
    """``camera`` (same model, xi and distortion) resampled to a ``width`` x ``height`` image.

    The field of view is kept: K is scaled by ``(width / W, height / H)`` about pixel corners.
    """
    from vs_env.cameras import PinholeCamera, UnifiedCamera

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

    Pixels outside the camera's field of view (unified) or beyond the distortion model's
    fold are black; pixels that meet no surface are :data:`BACKGROUND`.
    """

    def __init__(self, camera, target, wMo=None, table: bool = False, size=None, supersample: int = 1, walls: bool = True):
        from vs_env.cameras import PinholeCamera, UnifiedCamera

        if not isinstance(camera, (PinholeCamera, UnifiedCamera)):
            raise ValueError(f"camera must be a PinholeCamera or a UnifiedCamera, got {type(camera).__name__}")
        if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or not 1 <= supersample <= 8:
            raise ValueError(f"supersample must be an integer in [1, 8] (rays per pixel side), got {supersample!r}")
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
        self._rays32 = self._rays.astype(np.float32).T.copy()  # (3, P)
        self._post_samples = _post_samples(self.scene.posts)

    # -- public -------------------------------------------------------------------------

    def render(self, wMc) -> np.ndarray:
        """(B, H, W, 3) uint8 images of the camera at the (B, 4, 4) world poses wMc ((H, W, 3) for one pose)."""
        single = np.ndim(wMc) == 2
        wMc = np.asarray(wMc, dtype=float)
        poses = wMc[None] if single else wMc
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"wMc must be a (4, 4) pose or a (B, 4, 4) batch of poses, got shape {wMc.shape}")
        for b in range(len(poses)):
            _check_pose(poses[b], f"wMc[{b}]")
        oMc = self._oMw @ poses
        above = oMc[:, 2, 3] - self.scene.top
        if np.any(above <= 0.0):
            b = int(np.argmin(above))
            raise ValueError(
                f"wMc[{b}]: the camera is {oMc[b, 2, 3]:.4g} m above the board, not above its highest surface "
                f"({self.scene.top:.4g} m): the planar renderer paints surfaces from the lowest to the highest, "
                "which is the order a ray meets them only when the camera is above all of them"
            )
        return self._render(oMc)[0] if single else self._render(oMc)

    # -- one frame ----------------------------------------------------------------------

    def _layer_G(self, i: int, oMc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G (3, 3) rays -> texels, r_3 (3,)) of layer i at camera pose oMc (module docstring)."""
        lMc = self._lMo[i] @ oMc
        R, c = lMc[:3, :3], lMc[:3, 3]
        M = np.stack([c[0] * R[2] - c[2] * R[0], c[1] * R[2] - c[2] * R[1], R[2]])
        return self._A[i] @ M, R[2]

    def _warp(self, i: int, oMc: np.ndarray, dst: np.ndarray) -> None:
        """Layer i seen from oMc into dst: (Hs, Ws, 4) premultiplied RGBA uint8."""
        G, r3 = self._layer_G(i, oMc)
        tex = self.layers[i].texture
        Ws, Hs = self._Ws, self._Hs
        if self._homography:
            Hm = G @ self._Ks_inv
            cv2.warpPerspective(tex, Hm, (Ws, Hs), dst=dst, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
            # Pixels beyond the plane's horizon (r_3 . q >= 0) map to the plane behind the camera.
            den = r3 @ self._Ks_inv  # linear in (u, v): test the corners first
            if np.any(self._corners @ den >= 0.0):
                u, v = np.meshgrid(np.arange(Ws), np.arange(Hs))
                dst[den[0] * u + den[1] * v + den[2] >= 0.0] = 0
            return
        T = G.astype(np.float32) @ self._rays32  # (3, P)
        valid = self._ok & (T[2] < 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            mu = np.where(valid, T[0] / T[2], _OUTSIDE).astype(np.float32).reshape(Hs, Ws)
            mv = np.where(valid, T[1] / T[2], _OUTSIDE).astype(np.float32).reshape(Hs, Ws)
        cv2.remap(tex, mu, mv, cv2.INTER_LINEAR, dst=dst, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))

    def _first_layer(self, oMc: np.ndarray) -> int:
        """Index of the lowest layer that can show in the frame at oMc.

        A layer whose opaque rectangle holds the plane points of the four image corners hides
        everything below it (pinhole: the frame maps to the convex quadrilateral they span).
        """
        if not self._homography:
            return 0
        for i in range(len(self.layers) - 1, -1, -1):
            box = self.layers[i].opaque
            if box is None:
                continue
            G, _ = self._layer_G(i, oMc)
            M = np.linalg.inv(self.layers[i].texture_affine()) @ G @ self._Ks_inv @ self._corners.T
            if np.any(M[2] >= 0.0):  # a corner's ray misses the plane
                continue
            xy = M[:2] / M[2]
            if np.all((xy[0] > box[0]) & (xy[0] < box[1]) & (xy[1] > box[2]) & (xy[1] < box[3])):
                return i
        return 0

    def _render(self, oMc: np.ndarray) -> np.ndarray:
        """(B, H, W, 3) uint8 frames at the (B, 4, 4) object-frame poses oMc."""
        B, Hs, Ws, s = len(oMc), self._Hs, self._Ws, self.s
        out = np.empty((B, self.height, self.width, 3), np.uint8)
        layer_img = np.empty((Hs, Ws, 4), np.uint8)
        frame = np.empty((Hs, Ws, 3), np.uint8)
        bad = None if self._ok.all() else ~self._ok.reshape(Hs, Ws)
        for b in range(B):
            frame[:] = BACKGROUND
            zbuf = np.full((Hs, Ws), -np.inf, np.float32) if self.scene.posts else None
            for i in range(self._first_layer(oMc[b]), len(self.layers)):
                self._warp(i, oMc[b], layer_img)
                _over(frame, layer_img)
                if zbuf is not None:
                    zbuf[layer_img[:, :, 3] >= 128] = self.layers[i].height
            if zbuf is not None:
                self._draw_posts(frame, zbuf, oMc[b])
            if bad is not None:
                frame[bad] = 0
            if s > 1:
                cv2.resize(frame, (self.width, self.height), dst=out[b], interpolation=cv2.INTER_AREA)
            else:
                out[b] = frame
        return out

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
    """Premultiplied "over", in place: ``frame = rgb + (255 - alpha) frame / 255`` (uint8, OpenCV's rounding)."""
    inv = cv2.bitwise_not(layer[:, :, 3])
    cv2.multiply(frame, cv2.merge((inv, inv, inv)), dst=frame, scale=1.0 / 255.0)
    cv2.add(frame, cv2.cvtColor(layer, cv2.COLOR_RGBA2RGB), dst=frame)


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
    from vs_env.cameras import UnifiedCamera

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


def _check_pose(M, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ValueError(f"{name} must be a finite (4, 4) homogeneous pose, got shape {M.shape}")
    R = M[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}'s rotation block must be a rotation matrix (orthonormal, det +1)")
    return M
