"""Central catadioptric images rendered through a cube map and the unified model.

PyBullet renders perspective images only. A catadioptric camera with a single
viewpoint sees, for every pixel x, the ray of its unit-sphere point
``X_s = lift(x)`` (Hadj-Abdelkader, Mezouar & Martinet, eqs. (3)-(4); the lift
without the paper's 0/0 is in docs/math.md §Central catadioptric cameras
(unified model)). Every such ray leaves the mirror's centre, so the unified image
is a resampling of what pinhole cameras placed at that centre see:

1. The rays are split among the six faces of a cube map (the face of the
   largest ``|X_s|`` component). A face f is a pinhole camera at the centre,
   rotated by ``cRf``, that images the ray as ``(a, b) = (p_x, p_y)/p_z`` with
   ``p = cRf^T X_s`` and ``|a|, |b| <= 1`` (a 90° view).
2. Each face is rendered only where some pixel needs it: the TinyRenderer view
   is an off-centre crop ``K_f = [[F_f, 0, c_u], [0, F_f, c_v], [0, 0, 1]]`` of the
   bounding box of its rays' ``(a, b)``, with 2 px of margin so that bilinear
   interpolation never reads outside the crop (so never across a cube edge).
   Faces that no pixel needs (the back face, for most cameras) are not rendered.
3. ``cv2.remap`` reads every pixel's ray from the atlas of face crops, with maps
   computed once per camera. Pixels outside the field of view (the model's
   ``Z + xi |X| > 0``, or a mirror rim ``max_angle_deg``) are black.

Face resolution (measured by :func:`face_sampling`): the face must be at least
as fine as the unified image wherever it is read, otherwise the remap magnifies
TinyRenderer's point-sampled (staircase) edges and discs' centroids shift by
fractions of a face pixel. With ``J = d(a, b)/d(u, v)`` the face-plane motion per
unified pixel, a face focal length ``F`` gives ``F J`` face pixels per image
pixel; the requirement is ``F sigma_min(J) >= 1`` at every pixel of the face,

    F_f = max over the face's pixels of 1 / sigma_min(J),

which is the unified image's largest angular sampling density on that face
(the density grows toward the rim: radially ``f (1 + xi cos a)/(cos a + xi)^2``
pixels per radian at angle a from the axis, against ``f/(1 + xi)`` at the centre).
Where the image is coarser than the face the remap decimates by at most
``F sigma_max(J)`` (about 4 for the env's default camera): a bilinear sample of a
finer rendering, never worse than rendering at the image's own resolution.
For the env's default camera (640x480, xi = 0.8, 120° vertical field of view)
this gives 5 faces and about 2.9 face pixels per image pixel
(``benchmarks/perf/omni_render.py`` prints both).
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env.sim.rendering import projection_matrix, view_matrix

__all__ = ["OmniRenderer", "FACES", "face_rotations", "face_sampling"]

#: Cube faces, named by the camera-frame axis they look along.
FACES = ("+z", "+x", "-x", "+y", "-y", "-z")

#: Crop margin (face pixels) around a face's needed rays: bilinear reads floor(s) and floor(s) + 1.
CROP_MARGIN = 2

#: Largest face crop side (pixels) the renderer accepts: beyond it TinyRenderer's time is
#: seconds per frame; a camera that needs more sees rays too close to its field-of-view
#: boundary (where the density diverges) and should set ``max_angle_deg`` or ``face_px``.
MAX_FACE_SIDE = 4096


def face_rotations() -> dict[str, np.ndarray]:
    """``cRf`` of each cube face: columns are the face camera's x, y, z axes in the camera frame.

    Each is right-handed (``z_f x x_f = y_f``) and looks along its named axis.
    """
    ex, ey, ez = np.eye(3)
    axes = {  # (x_f, z_f); y_f = z_f x x_f
        "+z": (ex, ez), "-z": (-ex, -ez),
        "+x": (-ez, ex), "-x": (ez, -ex),
        "+y": (ex, ey), "-y": (ex, -ey),
    }
    return {name: np.stack([x, np.cross(z, x), z], axis=1) for name, (x, z) in axes.items()}


def _face_index(Xs: np.ndarray) -> np.ndarray:
    """(N,) index into FACES of the face that sees each ray (largest |component|)."""
    ax = np.argmax(np.abs(Xs), axis=1)
    neg = Xs[np.arange(len(Xs)), ax] < 0
    # FACES order: +z, +x, -x, +y, -y, -z
    lut = np.array([[1, 2], [3, 4], [0, 5]])
    return lut[ax, neg.astype(int)]


def _face_plane(Xs: np.ndarray, cRf: np.ndarray) -> np.ndarray:
    p = Xs @ cRf
    return p[:, :2] / p[:, 2:3]


def face_sampling(camera, pixels: np.ndarray | None = None, max_angle_deg: float | None = None) -> dict:
    """Measure how finely each cube face must be rendered for the unified image of ``camera``.

    Returns a dict: ``face`` (N,) face index of every pixel (-1 outside the field of
    view), ``ab`` (N, 2) face-plane coordinates, ``focal`` {face name: F_f}, the smallest
    focal length with ``F_f sigma_min(J) >= 1`` on every pixel of that face (module
    docstring), ``decimation`` {face name: max F_f sigma_max(J)}, and ``mask`` (N,).
    ``J = d(a, b)/d(u, v)`` is taken by central differences of ``lift`` at +-1/2 px,
    each pixel projected on its own face.
    """
    if pixels is None:
        u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
        pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    Xs = camera.lift(pixels)
    mask = np.isfinite(Xs).all(axis=1)
    Xs = np.where(mask[:, None], Xs, [0.0, 0.0, 1.0])
    mask &= camera.in_fov(Xs)
    if max_angle_deg is not None:
        mask &= Xs[:, 2] >= np.cos(np.radians(max_angle_deg))
    face = np.where(mask, _face_index(Xs), -1)
    R = face_rotations()
    ab = np.zeros((len(Xs), 2))
    J = np.zeros((len(Xs), 2, 2))
    focal, decimation = {}, {}
    for k, name in enumerate(FACES):
        sel = face == k
        if not sel.any():
            continue
        cRf = R[name]
        ab[sel] = _face_plane(Xs[sel], cRf)
        for j, d in enumerate(([0.5, 0.0], [0.0, 0.5])):
            plus = _face_plane(camera.lift(pixels[sel] + d), cRf)
            minus = _face_plane(camera.lift(pixels[sel] - d), cRf)
            J[sel, :, j] = plus - minus  # per unit pixel (the step is 1 px)
        smax, smin = _singular_values_2x2(J[sel])
        focal[name] = float(np.max(1.0 / smin))
        decimation[name] = float(np.max(focal[name] * smax))
    return {"face": face, "ab": ab, "focal": focal, "decimation": decimation, "mask": mask}


#: face_sampling results of the last few cameras: an env's sub-envs share one camera, and the
#: sampling (five lifts of every pixel) dominates the renderer's construction.
_SAMPLING_CACHE: dict = {}
_SAMPLING_CACHE_SIZE = 8


def _cached_sampling(camera, pixels, max_angle_deg):
    key = (camera.K.tobytes(), float(camera.xi), camera.width, camera.height, max_angle_deg)
    s = _SAMPLING_CACHE.get(key)
    if s is None:
        s = face_sampling(camera, pixels, max_angle_deg)
        for v in s.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
        if len(_SAMPLING_CACHE) >= _SAMPLING_CACHE_SIZE:
            _SAMPLING_CACHE.pop(next(iter(_SAMPLING_CACHE)))
        _SAMPLING_CACHE[key] = s
    return s


def _singular_values_2x2(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form singular values of (N, 2, 2) matrices: ``s^2 = (|J|_F^2 +- sqrt(|J|_F^4 - 4 det^2)) / 2``."""
    fro2 = np.einsum("nij,nij->n", J, J)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    disc = np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))
    smax = np.sqrt(0.5 * (fro2 + disc))
    return smax, np.abs(det) / smax


class OmniRenderer:
    """Render central catadioptric (unified-model) images of a PyBullet scene.

    Parameters
    ----------
    camera : :class:`~vs_env.cameras.UnifiedCamera` (its K, xi and image size).
    face_px : side in pixels of a full 90° cube face (focal length ``face_px / 2`` on every
        face). Default None: each face gets the smallest focal length at which it is at least
        as fine as the unified image everywhere it is read (:func:`face_sampling`).
    density : factor on the measured focal lengths when ``face_px`` is None (default 1: the
        requirement; below 1 the remap magnifies the faces, above 1 it decimates them).
    max_angle_deg : optional mirror rim: rays more than this from the optical axis are outside
        the field of view (black). Default None: the model's field of view ``z_s > -xi``.
    near, far : clipping distances (m) of the face renderings (default 0.01, 10).

    Attributes
    ----------
    faces : names (in :data:`FACES`) of the faces that are rendered.
    face_focal : {name: F_f}; ``face_K`` {name: K_f}; ``face_size`` {name: (width, height)}.
    mask : (H, W) bool, the field of view.
    pixels_per_frame : face pixels rendered per frame.
    """

    def __init__(self, camera, face_px: int | None = None, max_angle_deg: float | None = None,
                 near: float = 0.01, far: float = 10.0, density: float = 1.0):
        from vs_env.cameras import UnifiedCamera

        if not isinstance(camera, UnifiedCamera):
            raise ValueError(f"OmniRenderer needs a vs_env.cameras.UnifiedCamera, got {type(camera).__name__}")
        if face_px is not None:
            if isinstance(face_px, bool) or not isinstance(face_px, (int, np.integer)) or face_px < 2:
                raise ValueError(f"face_px must be an integer >= 2 (pixels of a 90° cube face) or None, got {face_px!r}")
        if not (_is_real(density) and density > 0):
            raise ValueError(f"density must be a positive finite factor on the measured face focal lengths, got {density!r}")
        if max_angle_deg is not None and not (_is_real(max_angle_deg) and 0.0 < max_angle_deg <= 180.0):
            raise ValueError(f"max_angle_deg must be in (0, 180] degrees or None, got {max_angle_deg!r}")
        if not (_is_real(near) and _is_real(far) and 0.0 < near < far):
            raise ValueError(f"need 0 < near < far (finite), got near={near}, far={far}")
        self.camera = camera
        W, H = camera.width, camera.height
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        pixels = np.stack([u.ravel(), v.ravel()], axis=1)
        s = _cached_sampling(camera, pixels, max_angle_deg)
        self.mask = s["mask"].reshape(H, W)
        self.required_focal = dict(s["focal"])
        self.decimation = dict(s["decimation"])
        R = face_rotations()

        self.faces, self.face_focal, self.face_K, self.face_size = [], {}, {}, {}
        self._cMf, self._proj, self._rows = [], [], []
        map_u = np.full(len(pixels), -10.0)
        map_v = np.full(len(pixels), -10.0)
        row = 0
        for k, name in enumerate(FACES):
            sel = s["face"] == k
            if not sel.any():
                continue
            F = density * s["focal"][name] if face_px is None else 0.5 * float(face_px)
            ab = s["ab"][sel]
            lo, hi = ab.min(axis=0), ab.max(axis=0)
            # Crop: the needed (a, b) box, CROP_MARGIN px on each side; c puts a = lo[0] at u = CROP_MARGIN.
            w, h = (int(np.ceil(F * (hi[i] - lo[i]))) + 2 * CROP_MARGIN + 1 for i in (0, 1))
            if max(w, h) > MAX_FACE_SIDE:
                raise ValueError(
                    f"face {name} would need a {w}x{h} px rendering (focal {F:.0f} px): the image holds rays too "
                    f"close to the field-of-view boundary, where the angular sampling density diverges; "
                    f"set max_angle_deg (a mirror rim) or a smaller face_px"
                )
            cu, cv = CROP_MARGIN - F * lo[0], CROP_MARGIN - F * lo[1]
            Kf = np.array([[F, 0.0, cu], [0.0, F, cv], [0.0, 0.0, 1.0]])
            map_u[sel] = F * ab[:, 0] + cu
            map_v[sel] = F * ab[:, 1] + cv + row
            cMf = np.eye(4)
            cMf[:3, :3] = R[name]
            self.faces.append(name)
            self.face_focal[name], self.face_K[name], self.face_size[name] = F, Kf, (w, h)
            self._cMf.append(cMf)
            self._proj.append(projection_matrix(Kf, w, h, near, far))
            self._rows.append(row)
            row += h
        self.pixels_per_frame = int(sum(w * h for w, h in self.face_size.values()))
        atlas_w = max((w for w, _ in self.face_size.values()), default=1)
        self._atlas = np.zeros((max(row, 1), atlas_w, 3), np.uint8)
        # Outside the field of view the maps point at -10: BORDER_CONSTANT makes those pixels black.
        self._map_u = map_u.reshape(H, W).astype(np.float32)
        self._map_v = map_v.reshape(H, W).astype(np.float32)

    def render_faces(self, sim, wMc: np.ndarray) -> dict[str, np.ndarray]:
        """The rendered face crops {name: (h, w, 3) uint8} for the camera at pose wMc."""
        wMc = _check_pose(wMc)
        out = {}
        for name, cMf, proj in zip(self.faces, self._cMf, self._proj):
            w, h = self.face_size[name]
            out[name] = sim.camera_image(w, h, view_matrix(wMc @ cMf), proj)
        return out

    def render(self, sim, wMc: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB unified image of ``sim``'s scene seen from the mirror's centre at wMc.

        ``wMc`` is the camera pose in the world (OpenCV axes: z forward, as for
        :func:`vs_env.sim.rendering.render_camera`).
        """
        return self.resample(self.render_faces(sim, wMc))

    def resample(self, faces: dict[str, np.ndarray]) -> np.ndarray:
        """The unified image from the face crops of :meth:`render_faces` (the ``cv2.remap`` step)."""
        for name, row in zip(self.faces, self._rows):
            w, h = self.face_size[name]
            img = faces[name]
            if img.shape != (h, w, 3):
                raise ValueError(f"face {name} must be an ({h}, {w}, 3) image, got {np.shape(img)}")
            self._atlas[row:row + h, :w] = img
        return cv2.remap(self._atlas, self._map_u, self._map_v, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))


def _is_real(x) -> bool:
    """A finite real number (not a bool, a string or an array)."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and bool(np.isfinite(x))


def _check_pose(wMc) -> np.ndarray:
    M = np.asarray(wMc, dtype=float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ValueError(f"wMc must be a finite (4, 4) homogeneous pose, got shape {M.shape}")
    R = M[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("wMc's rotation block must be a rotation matrix (orthonormal, det +1)")
    return M
