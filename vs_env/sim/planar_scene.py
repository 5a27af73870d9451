"""The camera's scene as planes with textures, built from a target's own geometry and hues.

Everything the eye-in-hand camera sees is a prism standing on a plane of the object
frame o: the board (a 5 mm slab), the 1 mm discs and bars on it, the raised discs of
``nonplanar9``, and the table. Each prism's top face is a textured plane (a
:class:`Layer`); its walls are drawn by the **footprint rule**: a ray that meets the
prism's base plane inside its footprint, without having met the top face, entered
through a wall. So each prism also puts its footprint, in its walls' colour, on the
layer of its base plane, and the layers are painted from the lowest to the highest
(docs/math.md §Ray-plane rendering and lens distortion). This is exact up to slivers of area O(s^3/r) for a
parallax s between top and base of a footprint of radius r (1e-3 px^2 for the 1 mm discs).
Wall texels are shaded by the normal of the nearest wall, so the footprint looks like a wall.

The posts of ``nonplanar9`` (tall cylinders) are not footprints: they are ray-cast
(:class:`Post`, :func:`vs_env.sim.planar_renderer`).

Textures are premultiplied RGBA, uint8. A texel's coverage by a shape is
``clip(1/2 + d / texel, 0, 1)`` from the signed distance d of its centre to the shape's
edge (for a rectangle, the product over its two slabs): the box-filtered coverage of a
straight edge, so that the 1/2 level of the bilinear look-up is on the edge. Shading is Lambertian and flat:
``AMBIENT + DIFFUSE max(0, n . LIGHT)`` (the top faces get 0.93 of their colour, about
what TinyRenderer gives the board).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from vs_env.sim.targets import BAR_HALF_WIDTH, BOARD_HALF, BOARD_THICKNESS, DISC_RADIUS, FEATURE_HEIGHT

__all__ = ["Layer", "Post", "PlanarScene", "build_scene", "shade", "POST_RADIUS", "TABLE_HALF"]

AMBIENT, DIFFUSE = 0.6, 0.35
LIGHT = np.array([0.25, 0.15, 0.956]) / np.linalg.norm([0.25, 0.15, 0.956])
BOARD_RGB = (0.85, 0.85, 0.85)
POST_RGB = (0.5, 0.5, 0.5)
TABLE_RGB = (0.35, 0.33, 0.3)
POST_RADIUS = 0.004  # as build_target_body makes them
TABLE_HALF = 0.7  # build_table's half side (m)
#: Texel sizes (m): features and board, the board's underside, the table.
FEATURE_TEXEL = 1.25e-4
UNDERSIDE_TEXEL = 5e-4
TABLE_TEXEL = 1e-3
_MARGIN = 2  # empty texels around every texture: bilinear reads there are transparent


def shade(n) -> np.ndarray:
    """Lambertian factor of (..., 3) unit normals (object frame)."""
    return AMBIENT + DIFFUSE * np.maximum(np.asarray(n, float) @ LIGHT, 0.0)


@dataclass
class Layer:
    """A textured plane ``z_l = 0`` of frame l (``oMl`` in the object frame).

    ``texture`` is premultiplied RGBA uint8 (h, w, 4); texel (i, j) (row i, column j) has its
    centre at ``(x0 + j texel, y0 + i texel)`` in the layer frame.
    """

    name: str
    oMl: np.ndarray
    texture: np.ndarray
    x0: float
    y0: float
    texel: float
    #: (x0, x1, y0, y1) of the layer frame where the layer is opaque (it hides what is below), or None.
    opaque: tuple | None = None
    #: Mip levels: ``mips[k]`` is the texture box-filtered by 2^k (texel k, j covers level-0 texels
    #: [2^k j, 2^k (j + 1)) ), so that a look-up far finer than the pixels stays in cache.
    mips: list = field(default_factory=list)
    mips_on_background: list = field(default_factory=list)
    mips_straight: list = field(default_factory=list)
    #: (n, 4) level-0 texel boxes ``(j0, j1, i0, i1)`` (inclusive) that hold every non-transparent texel: one per
    #: group of touching shapes, so that a frame looks up only where the layer has something (the renderer's ROIs).
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), int))

    def build_mips(self, background=(255, 255, 255), smallest: int = 8) -> None:
        """Fill :attr:`mips` (premultiplied RGBA averages correctly with INTER_AREA)."""
        h, w = self.texture.shape[:2]
        n = 0
        while min(h, w) >> (n + 1) >= smallest:
            n += 1
        pad = np.zeros((-(-h >> n) << n, -(-w >> n) << n, 4), np.uint8)  # sizes divisible by 2^n
        pad[:h, :w] = self.texture
        self.boxes = _content_boxes(self.texture[:, :, 3])
        self.mips = [self.texture]
        for k in range(1, n + 1):
            pad = cv2.resize(pad, (pad.shape[1] // 2, pad.shape[0] // 2), interpolation=cv2.INTER_AREA)
            self.mips.append(pad)
        # Straight (not premultiplied) colour with the alpha, for the layers painted over others
        # where alpha >= 1/2 (a point sample of the shape); the colour is grown by one texel into
        # the transparent ones, so that no bilinear look-up of an edge reads a black neighbour.
        self.mips_straight = []
        for t in self.mips:
            a = t[:, :, 3]
            rgb = np.rint(t[:, :, :3] * (255.0 / np.maximum(a, 1))[:, :, None]).clip(0, 255).astype(np.uint8)
            empty = a == 0
            rgb[empty] = 0
            rgb[empty] = cv2.dilate(rgb, np.ones((3, 3), np.uint8))[empty]
            self.mips_straight.append(np.dstack([rgb, a]))
        # Each level composited over the background, for the lowest layer a frame shows: it is
        # then looked up straight into the frame (no compositing pass).
        self.mips_on_background = []
        for t in self.mips:
            a = t[:, :, 3:4].astype(np.uint16)
            self.mips_on_background.append((t[:, :, :3] + ((255 - a) * np.array(background, np.uint16) + 127) // 255).astype(np.uint8))

    def mip_affine(self, k: int) -> np.ndarray:
        """(3, 3) map from level-0 texel coordinates to level-k ones (texel centres at integers)."""
        f = 0.5 ** k
        return np.array([[f, 0.0, 0.5 * f - 0.5], [0.0, f, 0.5 * f - 0.5], [0.0, 0.0, 1.0]])

    @property
    def height(self) -> float:
        return float(self.oMl[2, 3])

    def texture_affine(self) -> np.ndarray:
        """(3, 3) map from layer-plane ``[x, y, 1]`` to texture ``[column, row, 1]``."""
        s = 1.0 / self.texel
        return np.array([[s, 0.0, -self.x0 * s], [0.0, s, -self.y0 * s], [0.0, 0.0, 1.0]])


@dataclass
class Post:
    """A vertical cylinder of the object frame: axis through (x, y), radius, from z = 0 to top."""

    x: float
    y: float
    radius: float
    top: float
    rgb: tuple


@dataclass
class PlanarScene:
    layers: list  # painted in this order (ascending height)
    posts: list
    top: float  # the highest surface (object frame z): the camera must be above it


class _Canvas:
    """A premultiplied RGBA texture under construction over [x0, x1] x [y0, y1] (layer frame)."""

    def __init__(self, x0, x1, y0, y1, texel):
        self.texel = texel
        self.x0 = x0 - _MARGIN * texel
        self.y0 = y0 - _MARGIN * texel
        self.w = int(np.ceil((x1 - x0) / texel)) + 2 * _MARGIN + 1
        self.h = int(np.ceil((y1 - y0) / texel)) + 2 * _MARGIN + 1
        self.rgb = np.zeros((self.h, self.w, 3), np.float32)  # straight (not premultiplied) colour
        self.alpha = np.zeros((self.h, self.w), np.float32)

    def paint(self, box, coverage, colour):
        """Paint ``colour(x, y)`` (straight RGB, (..., 3)) over a shape within ``box`` ((x0, x1), (y0, y1)).

        ``coverage(x, y, texel)`` is each texel's covered fraction; paint is "over":
        ``rgb = c colour + (1 - c) rgb`` and ``alpha = c + (1 - c) alpha``.
        """
        (bx0, bx1), (by0, by1) = box
        j0 = max(int(np.floor((bx0 - self.x0) / self.texel)) - 1, 0)
        j1 = min(int(np.ceil((bx1 - self.x0) / self.texel)) + 2, self.w)
        i0 = max(int(np.floor((by0 - self.y0) / self.texel)) - 1, 0)
        i1 = min(int(np.ceil((by1 - self.y0) / self.texel)) + 2, self.h)
        xc = self.x0 + np.arange(j0, j1)[None, :] * self.texel
        yc = self.y0 + np.arange(i0, i1)[:, None] * self.texel
        xc, yc = np.broadcast_arrays(xc, yc)
        cov = coverage(xc, yc, self.texel)
        col = colour(xc, yc)
        c = cov[:, :, None]
        sl = (slice(i0, i1), slice(j0, j1))
        self.rgb[sl] = c * col + (1.0 - c) * self.rgb[sl]
        self.alpha[sl] = cov + (1.0 - cov) * self.alpha[sl]

    def layer(self, name, oMl, opaque=None) -> Layer:
        tex = np.empty((self.h, self.w, 4), np.uint8)
        tex[:, :, :3] = np.rint(255.0 * self.rgb * self.alpha[:, :, None])
        tex[:, :, 3] = np.rint(255.0 * self.alpha)
        return Layer(name, oMl, tex, self.x0, self.y0, self.texel, opaque)


def _content_boxes(alpha: np.ndarray, grow: int = 2) -> np.ndarray:
    """Bounding boxes (j0, j1, i0, i1) of the connected groups of non-zero texels, each grown by ``grow`` texels
    and merged with the boxes it then overlaps (so no box's bilinear look-ups read another's texels)."""
    n, _, stats, _ = cv2.connectedComponentsWithStats((alpha > 0).astype(np.uint8), connectivity=8)
    boxes = [[x - grow, x + w - 1 + grow, y - grow, y + h - 1 + grow] for x, y, w, h, _ in stats[1:]]
    merged = True
    while merged:
        merged = False
        for a in range(len(boxes)):
            for b in range(a + 1, len(boxes)):
                p, q = boxes[a], boxes[b]
                if p[0] <= q[1] and q[0] <= p[1] and p[2] <= q[3] and q[2] <= p[3]:
                    boxes[a] = [min(p[0], q[0]), max(p[1], q[1]), min(p[2], q[2]), max(p[3], q[3])]
                    del boxes[b]
                    merged = True
                    break
            if merged:
                break
    return np.array(boxes, int).reshape(-1, 4)


def _flat(rgb, n=(0.0, 0.0, 1.0)):
    c = np.asarray(rgb, float) * shade(np.asarray(n, float))
    return lambda x, y: np.broadcast_to(c, np.shape(x) + (3,))


def _ramp(d, texel):
    """Covered fraction of a texel whose centre is d (m) inside a straight edge."""
    return np.clip(0.5 + d / texel, 0.0, 1.0)


def _disc(cx, cy, r):
    box = ((cx - r, cx + r), (cy - r, cy + r))
    return box, lambda x, y, tx: _ramp(r - np.hypot(x - cx, y - cy), tx)


def _square(half):
    box = ((-half, half), (-half, half))
    return box, lambda x, y, tx: _ramp(half - np.abs(x), tx) * _ramp(half - np.abs(y), tx)


def _disc_wall(cx, cy, rgb):
    rgb = np.asarray(rgb, float)

    def colour(x, y):
        a = np.arctan2(y - cy, x - cx)
        n = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1)
        return rgb * shade(n)[..., None]
    return colour


def _rectangle(A, B, half_width):
    """Shape and wall colour of the bar from A to B (xy), half width w: nearest-side normals."""
    A, B = np.asarray(A[:2], float), np.asarray(B[:2], float)
    mid, d = 0.5 * (A + B), B - A
    half_len = 0.5 * float(np.linalg.norm(d))
    e = d / (2.0 * half_len)
    nrm = np.array([-e[1], e[0]])
    ext = np.abs(e) * half_len + np.abs(nrm) * half_width
    box = ((mid[0] - ext[0], mid[0] + ext[0]), (mid[1] - ext[1], mid[1] + ext[1]))

    def local(x, y):
        dx, dy = x - mid[0], y - mid[1]
        return dx * e[0] + dy * e[1], dx * nrm[0] + dy * nrm[1]

    def inside(x, y, tx):
        s, t = local(x, y)
        return _ramp(half_len - np.abs(s), tx) * _ramp(half_width - np.abs(t), tx)

    def wall(rgb):
        rgb = np.asarray(rgb, float)

        def colour(x, y):
            s, t = local(x, y)
            along = half_len - np.abs(s) < half_width - np.abs(t)  # nearest side: an end
            nx = np.where(along, np.sign(s) * e[0], np.sign(t) * nrm[0])
            ny = np.where(along, np.sign(s) * e[1], np.sign(t) * nrm[1])
            n = np.stack([nx, ny, np.zeros_like(nx)], axis=-1)
            return rgb * shade(n)[..., None]
        return colour
    return box, inside, wall


def _square_wall(half, rgb):
    rgb = np.asarray(rgb, float)

    def colour(x, y):
        xside = np.abs(x) >= np.abs(y)
        n = np.stack([np.where(xside, np.sign(x), 0.0), np.where(xside, 0.0, np.sign(y)), np.zeros_like(x)], axis=-1)
        return rgb * shade(n)[..., None]
    return colour


def _to_board(oMw, x, y):
    """Table-frame (world) plane points -> board-frame (x, y): the board lies on the table."""
    return (oMw[0, 0] * x + oMw[0, 1] * y + oMw[0, 3], oMw[1, 0] * x + oMw[1, 1] * y + oMw[1, 3])


def _translation(z):
    M = np.eye(4)
    M[2, 3] = z
    return M


#: Scenes of the last few (target, wMo, table): an env's renderers share one (textures are read-only).
_SCENES: dict = {}
_SCENES_SIZE = 8


def build_scene(target, wMo: np.ndarray | None = None, table: bool = False, walls: bool = True) -> PlanarScene:
    """The layers and posts of ``target`` on its board (and the table when ``table``), object frame.

    ``walls``: draw the 1 mm sides of the discs and bars (footprint rule); False makes them decals,
    their top faces only. Cached: the textures take about a second to build and are read-only.
    """
    wMo = np.eye(4) if wMo is None else np.asarray(wMo, float)
    key = (target.name, target.points.tobytes(), target.line_ends.tobytes(), np.asarray(target.post_heights).tobytes(),
           np.asarray(target.hues).tobytes(), wMo.tobytes(), bool(table), bool(walls))
    scene = _SCENES.get(key)
    if scene is None:
        scene = _build_scene(target, wMo, bool(table), bool(walls))
        for layer in scene.layers:
            layer.build_mips()
            for t in layer.mips + layer.mips_on_background + layer.mips_straight:
                t.setflags(write=False)
        if len(_SCENES) >= _SCENES_SIZE:
            _SCENES.pop(next(iter(_SCENES)))
        _SCENES[key] = scene
    return scene


def _build_scene(target, wMo: np.ndarray, table: bool, walls: bool) -> PlanarScene:
    """:func:`build_scene` without the cache.

    The table is the world plane z = 0 under a board lying on it (``wMo``'s z axis must be the
    world's, as in the env); without it, what is not the board is background.
    """
    h, T, Rb = FEATURE_HEIGHT, BOARD_THICKNESS, BOARD_HALF
    rgba = target.rgba
    layers = []
    if table:
        if not np.allclose(wMo[:3, 2], [0.0, 0.0, 1.0], atol=1e-9) or abs(wMo[2, 3] - T) > 1e-9:
            raise ValueError("table=True needs the board lying on the table: wMo's z axis the world's and its "
                             f"origin {T} m above the world plane z = 0")
        oMw = np.linalg.inv(wMo)
        cv = _Canvas(-TABLE_HALF, TABLE_HALF, -TABLE_HALF, TABLE_HALF, TABLE_TEXEL)
        cv.paint(*_square(TABLE_HALF), _flat(TABLE_RGB))
        # The board's footprint on the table, in the colour of its sides (one texture, one look-up).
        _, cover = _square(Rb)
        wc = (np.array([[-Rb, -Rb], [Rb, -Rb], [Rb, Rb], [-Rb, Rb]]) @ wMo[:2, :2].T + wMo[:2, 3])
        box = ((wc[:, 0].min(), wc[:, 0].max()), (wc[:, 1].min(), wc[:, 1].max()))
        cv.paint(box, lambda x, y, tx: cover(*_to_board(oMw, x, y), tx), lambda x, y: _square_wall(Rb, BOARD_RGB)(*_to_board(oMw, x, y)))
        e = TABLE_HALF - 2 * TABLE_TEXEL
        layers.append(cv.layer("table", oMw, (-e, e, -e, e)))
    else:
        # The board's underside plane: its footprint in the colour of its sides.
        cv = _Canvas(-Rb, Rb, -Rb, Rb, UNDERSIDE_TEXEL)
        cv.paint(*_square(Rb), _square_wall(Rb, BOARD_RGB))
        layers.append(cv.layer("board sides", _translation(-T)))
    square = _square(Rb)
    # The board's top: grey, with the footprints of the 1 mm discs and bars and of the posts.
    board = _Canvas(-Rb, Rb, -Rb, Rb, FEATURE_TEXEL)
    board.paint(*square, _flat(BOARD_RGB))
    marks = _Canvas(-Rb, Rb, -Rb, Rb, FEATURE_TEXEL)
    raised, posts = [], []
    for i, (P, post) in enumerate(zip(target.points, target.post_heights)):
        box, inside = _disc(P[0], P[1], DISC_RADIUS)
        if post > 0:
            posts.append(Post(float(P[0]), float(P[1]), POST_RADIUS, float(post), POST_RGB))
            raised.append((float(post), i, box, inside))
            continue
        if walls:
            board.paint(box, inside, _disc_wall(P[0], P[1], rgba[i][:3]))
        marks.paint(box, inside, _flat(rgba[i][:3]))
    for j, (A, B) in enumerate(target.line_ends):
        box, inside, wall = _rectangle(A, B, BAR_HALF_WIDTH)
        if walls:
            board.paint(box, inside, wall(rgba[target.n_points + j][:3]))
        marks.paint(box, inside, _flat(rgba[target.n_points + j][:3]))
    e = Rb - 2 * FEATURE_TEXEL
    layers.append(board.layer("board", _translation(0.0), (-e, e, -e, e)))
    layers.append(marks.layer("marks", _translation(h)))
    # Raised discs: footprint at the post's top, top face 1 mm above, each its own small texture.
    for post, i, box, inside in sorted(raised, key=lambda r: r[0]):
        (x0, x1), (y0, y1) = box
        P = target.points[i]
        if walls:
            foot = _Canvas(x0, x1, y0, y1, FEATURE_TEXEL)
            foot.paint(box, inside, _disc_wall(P[0], P[1], rgba[i][:3]))
            layers.append(foot.layer(f"disc {i} wall", _translation(post)))
        top = _Canvas(x0, x1, y0, y1, FEATURE_TEXEL)
        top.paint(box, inside, _flat(rgba[i][:3]))
        layers.append(top.layer(f"disc {i}", _translation(post + h)))
    tops = [post + h for post, *_ in raised]
    return PlanarScene(layers, posts, max([h] + tops))
