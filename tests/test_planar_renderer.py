"""The planar-scene renderer against TinyRenderer on the same geometry, and against the analytic projection.

Oracles:
* PyBullet's TinyRenderer drawing the SAME geometry (discs and posts as fine polygonal meshes;
  the env's GEOM_CYLINDER discs are not that geometry: PyBullet builds their visual mesh as a
  32-gon hull grown by its 1 mm collision margin, test_tinyrenderer_cylinders_are_inflated);
* the analytic images of the discs: ``cameras.project`` of their centres, and the exact centre
  of the image ellipse of a disc (the centroid of its image; a disc's centroid is not the image
  of its centre: the perspective bias);
* PyBullet for the unified camera through today's cube-map path (OmniRenderer).
"""

from __future__ import annotations

import numpy as np
import pytest

from vs_env.cameras import PinholeCamera, UnifiedCamera, fov_intrinsics
from vs_env.perception.blobs import ColourFeatureDetector
from vs_env.perception.sphere import SphereFeatureDetector
from vs_env.sim.planar_renderer import PlanarSceneRenderer
from vs_env.sim.rendering import look_at, render_camera
from vs_env.sim.targets import BOARD_THICKNESS, DISC_RADIUS, FEATURE_HEIGHT, build_table, build_target_body, make_target

pb = pytest.importorskip("pybullet")

W, H = 320, 240
WMO = np.eye(4)
WMO[:3, 3] = (0.4, 0.0, BOARD_THICKNESS)  # the arm env's board on its table


def _prism_mesh(client, radius, z0, z1, rgba, n=256):
    """A visual mesh: the n-gon prism of the disc's area (TinyRenderer draws meshes as given)."""
    rp = radius * np.sqrt(2 * np.pi / (n * np.sin(2 * np.pi / n)))
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([rp * np.cos(a), rp * np.sin(a)], axis=1)
    verts = [[x, y, z1] for x, y in ring] + [[x, y, z0] for x, y in ring] + [[0, 0, z1], [0, 0, z0]]
    idx = []
    for i in range(n):
        j = (i + 1) % n
        idx += [2 * n, i, j, 2 * n + 1, n + j, n + i, i, n + i, n + j, i, n + j, j]
    return client.createVisualShape(client.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=list(rgba))


def exact_tinyrenderer_scene(target, wMo, table=True):
    """TinyRenderer scene with the target's exact geometry: board and bars as boxes (PyBullet's are
    exact), discs and posts as fine meshes."""
    from vs_env.sim.pybullet_sim import PyBullet

    sim = PyBullet()
    c = sim.client
    T = BOARD_THICKNESS
    parts = []  # (visual, position in the object frame)
    board = c.createVisualShape(c.GEOM_BOX, halfExtents=[0.11, 0.11, T / 2], rgbaColor=[0.85, 0.85, 0.85, 1])
    parts.append((board, [0, 0, -T / 2], [0, 0, 0, 1]))
    rgba = target.rgba
    for i, (P, post) in enumerate(zip(target.points, target.post_heights)):
        if post > 0:
            parts.append((_prism_mesh(c, 0.004, 0.0, post, (0.5, 0.5, 0.5, 1), n=64), [P[0], P[1], 0], [0, 0, 0, 1]))
        parts.append((_prism_mesh(c, DISC_RADIUS, P[2] - FEATURE_HEIGHT, P[2], rgba[i]), [P[0], P[1], 0], [0, 0, 0, 1]))
    for j, (A, B) in enumerate(target.line_ends):
        mid, d = 0.5 * (A + B), B - A
        yaw = np.arctan2(d[1], d[0])
        v = c.createVisualShape(c.GEOM_BOX, halfExtents=[0.5 * np.linalg.norm(d[:2]), 0.004, FEATURE_HEIGHT / 2],
                                rgbaColor=list(rgba[target.n_points + j]))
        parts.append((v, [mid[0], mid[1], FEATURE_HEIGHT / 2], [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]))
    from vs_env.sim.pybullet_sim import pose_to_pybullet

    for v, pos, orn in parts:
        p_w = wMo[:3, :3] @ np.asarray(pos, float) + wMo[:3, 3]
        _, q = pose_to_pybullet(wMo)
        _, orn_w = c.multiplyTransforms([0, 0, 0], q, [0, 0, 0], orn)
        c.createMultiBody(baseMass=0, baseVisualShapeIndex=v, basePosition=p_w.tolist(), baseOrientation=orn_w)
    if table:
        build_table(sim)
    return sim


def _poses(n, seed, z=(0.25, 0.45), spread=0.2):
    """Camera poses looking at the board from above, tilted up to about 35 degrees."""
    rng = np.random.default_rng(seed)
    centre = WMO[:3, 3]
    out = []
    for _ in range(n):
        eye = centre + rng.uniform([-spread, -spread, z[0]], [spread, spread, z[1]])
        up = rng.normal(size=3)
        up[2] = 0.0
        out.append(look_at(eye, centre + rng.uniform(-0.03, 0.03, 3), up=up))
    return np.array(out)


def _camera_points(target, wMc):
    X = target.points @ WMO[:3, :3].T + WMO[:3, 3]
    return (X - wMc[:3, 3]) @ wMc[:3, :3]


def _ellipse_centres(camera, target, wMc, z_offset=0.0):
    """Exact centres (= centroids) of the images of the discs' circles at height z_offset below their tops.

    The circle of radius r in its plane has the conic Q = diag(1, 1, -r^2) in plane coordinates;
    through the plane-to-image homography Hp its image conic is C = Hp^-T Q Hp^-1, centre -C2^-1 c.
    """
    out = []
    for P in target.points:
        oMd = np.eye(4)
        oMd[:3, 3] = P - [0.0, 0.0, z_offset]
        cMd = np.linalg.inv(wMc) @ WMO @ oMd
        Hp = camera.K @ cMd[:3, [0, 1, 3]]
        Hi = np.linalg.inv(Hp)
        C = Hi.T @ np.diag([1.0, 1.0, -DISC_RADIUS ** 2]) @ Hi
        out.append(-np.linalg.solve(C[:2, :2], C[:2, 2]))
    return np.array(out)


def _masks_iou(det, a, b):
    ious = []
    for (xa, ya), (xb, yb) in zip(det.feature_pixels(a), det.feature_pixels(b)):
        A = set(zip(xa.tolist(), ya.tolist()))
        B = set(zip(xb.tolist(), yb.tolist()))
        if A or B:
            ious.append(len(A & B) / len(A | B))
    return np.array(ious)


@pytest.mark.parametrize("target_name, table", [("plane8", True), ("lines4", False), ("nonplanar9", True)])
def test_agrees_with_tinyrenderer_on_the_same_geometry(target_name, table):
    target = make_target(target_name)
    camera = PinholeCamera(fov_intrinsics(60.0, W, H), W, H)
    sim = exact_tinyrenderer_scene(target, WMO, table)
    renderer = PlanarSceneRenderer(camera, target, WMO, table=table)
    det = ColourFeatureDetector(target.hues[: target.n_points], target.hues[target.n_points:])
    poses = _poses(6, seed=3)
    ours = renderer.render(poses)
    d, ious = [], []
    for wMc, img in zip(poses, ours):
        ref = render_camera(sim, camera.K, W, H, wMc)
        pa, fa, _, _ = det.detect(ref)
        pb_, fb, _, _ = det.detect(img)
        assert (fa == fb).all()
        d.append(np.linalg.norm(pa[fa] - pb_[fa], axis=1))
        ious.append(_masks_iou(det, ref, img))
    d, ious = np.concatenate(d), np.concatenate(ious)
    assert np.median(d) <= 0.1, np.median(d)
    assert np.median(ious) >= 0.97 and ious.min() >= 0.9, (np.median(ious), ious.min())


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_centres_match_the_analytic_disc_images(size):
    """Detected centres against the analytic images of the discs, beside today's rendered mode.

    With walls, the blob is the top face and the 1 mm wall: its centroid is the centre of the
    disc's image ellipse at mid-thickness (exact centroid, up to point sampling). As decals
    (walls=False) the blob is the top face: its centroid is the top ellipse's centre, within the
    perspective bias of cameras.project of the disc centre. Today's mode is TinyRenderer on the
    env's bodies (discs 1 mm too wide and 2 mm too thick, test_tinyrenderer_cylinders_are_inflated).
    """
    w, h = size
    target = make_target("plane8")
    camera = PinholeCamera(fov_intrinsics(60.0, w, h), w, h)
    det = ColourFeatureDetector(target.hues)
    walls = PlanarSceneRenderer(camera, target, WMO, table=True)
    decals = PlanarSceneRenderer(camera, target, WMO, table=True, walls=False)
    today = PyBulletScene(target)
    poses = _poses(10, seed=5)
    e = {"walls-ellipse": [], "today-ellipse": [], "decals-project": [], "today-project": []}
    for wMc, img_w, img_d in zip(poses, walls.render(poses), decals.render(poses)):
        uv = camera.project(_camera_points(target, wMc))
        mid = _ellipse_centres(camera, target, wMc, FEATURE_HEIGHT / 2)
        p_w, f_w, _, _ = det.detect(img_w)
        p_d, f_d, _, _ = det.detect(img_d)
        p_t, f_t, _, _ = det.detect(render_camera(today.sim, camera.K, w, h, wMc))
        assert f_w.all() and f_d.all() and f_t.all()
        e["walls-ellipse"].append(np.linalg.norm(p_w - mid, axis=1))
        e["today-ellipse"].append(np.linalg.norm(p_t - mid, axis=1))
        e["decals-project"].append(np.linalg.norm(p_d - uv, axis=1))
        e["today-project"].append(np.linalg.norm(p_t - uv, axis=1))
    med = {k: float(np.median(np.concatenate(v))) for k, v in e.items()}
    print(size, {k: round(v, 3) for k, v in med.items()})
    # Point-sampling a disc of r px moves its binary centroid by about sqrt(2 pi r / 12) / (pi r) px: 0.1 px at r = 5.
    assert med["walls-ellipse"] <= 0.12
    if w >= 640:  # discs of 11 px: TinyRenderer's inflated discs are resolved (at 320x240 both are at the 0.09 px floor)
        assert med["walls-ellipse"] <= med["today-ellipse"]
    assert med["decals-project"] <= med["today-project"]


class PyBulletScene:
    """Today's rendered-mode scene (targets.build_target_body on the table)."""

    def __init__(self, target):
        from vs_env.sim.pybullet_sim import PyBullet

        self.sim = PyBullet()
        build_target_body(self.sim, target, WMO)
        build_table(self.sim)


def test_tinyrenderer_cylinders_are_inflated():
    """Why the oracle uses meshes: PyBullet's GEOM_CYLINDER discs render 1 mm (PyBullet's collision
    margin) wider than DISC_RADIUS, which the exact-geometry mesh does not."""
    target = make_target("square4")
    K = fov_intrinsics(60.0, 640, 480)
    wMc = look_at(WMO[:3, 3] + [-0.06 + 1e-6, -0.06, 0.1], WMO[:3, 3] + [-0.06, -0.06, 0.0], up=(1, 0, 0))
    det = ColourFeatureDetector(target.hues)
    r_true = DISC_RADIUS * K[0, 0] / (0.1 - FEATURE_HEIGHT)
    today = render_camera(PyBulletScene(target).sim, K, 640, 480, wMc)
    exact = render_camera(exact_tinyrenderer_scene(target, WMO), K, 640, 480, wMc)
    r_today = np.sqrt(len(det.feature_pixels(today)[0][0]) / np.pi)
    r_exact = np.sqrt(len(det.feature_pixels(exact)[0][0]) / np.pi)
    assert abs(r_exact - r_true) < 0.5
    assert r_today > r_true * 1.08


def test_unified_camera_matches_the_analytic_projection_and_the_cube_map():
    """Unified camera (xi = 0.8, 120 degrees), sphere detection: decals land on cameras.project at
    least as well as today's cube map of TinyRenderer faces (exact-geometry scene) does, and with
    walls the two renderings agree to the cube map's own resampling error (about 0.3 px at 320x240)."""
    from vs_env.sim.omni_rendering import OmniRenderer

    target = make_target("plane8")
    half = np.radians(60.0)
    K = fov_intrinsics(120.0, W, H)
    K[0, 0] = K[1, 1] = 0.5 * H * (np.cos(half) + 0.8) / np.sin(half)
    camera = UnifiedCamera(K, 0.8, W, H)
    walls = PlanarSceneRenderer(camera, target, WMO, table=True)
    decals = PlanarSceneRenderer(camera, target, WMO, table=True, walls=False)
    det = SphereFeatureDetector(camera, target.hues)
    omni = OmniRenderer(camera)
    sim = exact_tinyrenderer_scene(target, WMO)
    poses = _poses(4, seed=7, z=(0.2, 0.3))
    e_decals, e_cube, e_walls_cube = [], [], []
    for wMc, img_w, img_d in zip(poses, walls.render(poses), decals.render(poses)):
        uv, vis = camera.project_masked(_camera_points(target, wMc))
        p_w, f_w, _, _ = det.detect(img_w)
        p_d, f_d, _, _ = det.detect(img_d)
        ref, f_ref, _, _ = det.detect(omni.render(sim, wMc))
        assert f_w[vis].all() and f_d[vis].all() and f_ref[vis].all()
        e_decals.append(np.linalg.norm(p_d[vis] - uv[vis], axis=1))
        e_cube.append(np.linalg.norm(ref[vis] - uv[vis], axis=1))
        e_walls_cube.append(np.linalg.norm(p_w[vis] - ref[vis], axis=1))
    e_decals, e_cube, e_walls_cube = map(np.concatenate, (e_decals, e_cube, e_walls_cube))
    assert np.median(e_decals) <= min(0.15, np.median(e_cube)), (np.median(e_decals), np.median(e_cube))
    assert np.median(e_walls_cube) <= 0.35, np.median(e_walls_cube)


def test_pixels_beyond_the_distortion_fold_are_black():
    """k1 = -0.3: r (1 - 0.3 r^2) peaks at 0.703 (r = 1.054); image points farther out have no ray."""
    camera = PinholeCamera(fov_intrinsics(60.0, 160, 120), 160, 120, distortion=(-0.3, 0.0, 0.0, 0.0, 0.0))
    r = PlanarSceneRenderer(camera, make_target("square4"), WMO, table=True)
    m = camera.normalised(np.array([[0.0, 0.0], [80.0, 60.0]]))
    assert np.hypot(*m[0, :2]) > 0.71 and not r.mask[0, 0] and r.mask[60, 80]
    img = r.render(_poses(1, seed=0)[0])
    assert (img[~r.mask] == 0).all() and (img[r.mask] > 0).any(axis=-1).all()


def test_distorted_rendering_matches_the_distorted_projection():
    """The renderer and the camera share one distortion model: detected centres of a rendered
    distorted image sit on cameras.project (which cv2.projectPoints checks, test_distortion)."""
    target = make_target("plane8")
    dist = (-0.25, 0.08, 0.001, -0.0015, 0.0)
    camera = PinholeCamera(fov_intrinsics(60.0, W, H), W, H, distortion=dist)
    plain = PinholeCamera(camera.K, W, H)
    det = ColourFeatureDetector(target.hues)
    poses = _poses(8, seed=11)
    imgs = PlanarSceneRenderer(camera, target, WMO, table=True, supersample=3, walls=False).render(poses)
    e, shift = [], []
    for wMc, img in zip(poses, imgs):
        pts, found, _, _ = det.detect(img)
        P = _camera_points(target, wMc)
        assert found.all()
        e.append(np.linalg.norm(pts - camera.project(P), axis=1))
        shift.append(np.linalg.norm(camera.project(P) - plain.project(P), axis=1))
    e, shift = np.concatenate(e), np.concatenate(shift)
    far = shift > 1.0  # features the distortion moves by more than a pixel (up to about 4) ...
    assert far.sum() >= 10
    assert np.median(e[far]) <= 0.15 and np.median(e) <= 0.15, (np.median(e[far]), np.median(e))  # ... and detections follow


def test_batch_equals_single_frames_and_is_deterministic():
    target = make_target("lines4")
    camera = PinholeCamera(fov_intrinsics(60.0, 84, 84), 84, 84)
    r = PlanarSceneRenderer(camera, target, WMO, table=True, supersample=2)
    poses = _poses(5, seed=1)
    batch = r.render(poses)
    assert batch.shape == (5, 84, 84, 3) and batch.dtype == np.uint8
    for b in range(5):
        np.testing.assert_array_equal(batch[b], r.render(poses[b]))
    threaded = PlanarSceneRenderer(camera, target, WMO, table=True, supersample=2, threads=2)
    np.testing.assert_array_equal(batch, threaded.render(poses))


def test_size_resamples_the_field_of_view():
    """size=(84, 84) renders the same view: the features land at the scaled analytic projection."""
    target = make_target("square4")
    camera = PinholeCamera(fov_intrinsics(60.0, W, H), W, H)
    r = PlanarSceneRenderer(camera, target, WMO, table=True, size=(160, 120), supersample=2)
    assert r.camera.width == 160 and r.camera.height == 120
    wMc = _poses(1, seed=2)[0]
    pts, found, _, _ = ColourFeatureDetector(target.hues).detect(r.render(wMc))
    uv = camera.project(_camera_points(target, wMc))
    np.testing.assert_allclose(pts, (uv + 0.5) * 0.5 - 0.5, atol=0.3)


def test_bad_input_is_refused():
    target = make_target("square4")
    camera = PinholeCamera(fov_intrinsics(60.0, 84, 84), 84, 84)
    r = PlanarSceneRenderer(camera, target, WMO, table=True)
    with pytest.raises(ValueError, match="wMc"):
        r.render(np.eye(3))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="wMc"):
        r.render(bad)
    below = look_at(WMO[:3, 3] + [0.3, 0.0, 0.0005], WMO[:3, 3])
    with pytest.raises(ValueError, match="above"):
        r.render(below)
    with pytest.raises(ValueError, match="supersample"):
        PlanarSceneRenderer(camera, target, supersample=0)
    with pytest.raises(ValueError, match="size"):
        PlanarSceneRenderer(camera, target, size=(84,))
    with pytest.raises(ValueError, match="camera"):
        PlanarSceneRenderer("pinhole", target)
    tilted = WMO.copy()
    tilted[:3, :3] = look_at((0, 0, 0), (1, 0, 0))[:3, :3]
    with pytest.raises(ValueError, match="table"):
        PlanarSceneRenderer(camera, target, tilted, table=True)


def test_nonplanar9_posts_through_the_ray_table():
    """Raised discs and posts through the unified and the distorted cameras' ray tables: every disc
    found, on cameras.project (decals) to the same accuracy as the planar targets."""
    target = make_target("nonplanar9")
    K = fov_intrinsics(120.0, W, H)
    K[0, 0] = K[1, 1] = 0.5 * H * (np.cos(np.radians(60.0)) + 0.8) / np.sin(np.radians(60.0))
    cams = (UnifiedCamera(K, 0.8, W, H), PinholeCamera(fov_intrinsics(60.0, W, H), W, H, distortion=(-0.2, 0.05, 0, 0, 0)))
    for camera in cams:
        det = SphereFeatureDetector(camera, target.hues) if camera.xi else ColourFeatureDetector(target.hues)
        poses = _poses(4, seed=3)
        e = []
        for wMc, img in zip(poses, PlanarSceneRenderer(camera, target, WMO, table=True, walls=False).render(poses)):
            uv, vis = camera.project_masked(_camera_points(target, wMc))
            pts, found, _, _ = det.detect(img)
            assert vis.all() and found.all()
            e.append(np.linalg.norm(pts - uv, axis=1))
        assert np.median(np.concatenate(e)) <= 0.2, (camera, np.median(np.concatenate(e)))
