"""Rendered catadioptric images (cube map + unified-model remap) and detection on the sphere.

Oracles (benchmarks/studies/omni_scenes.py): the unified projection and lift written out in
numpy, scenes built with vs_env.sim.targets, and exact supersampled disc images.
"""

from __future__ import annotations

import colorsys

import numpy as np
import pytest

from benchmarks.studies.omni_scenes import camera_poses, disc_coverage, env_camera, lift, project, sampson, scene, to_camera
from vs_env.cameras import PinholeCamera, UnifiedCamera, intrinsics
from vs_env.perception import ColourFeatureDetector, SphereFeatureDetector
from vs_env.sim.omni_rendering import FACES, OmniRenderer, face_rotations, face_sampling
from vs_env.sim.targets import make_target


@pytest.fixture(scope="module")
def lines4_scene():
    target = make_target("lines4")
    sim, wMo = scene(target)
    yield target, sim, wMo
    sim.close()


@pytest.fixture(scope="module")
def env_renderer():
    return OmniRenderer(env_camera())


def test_face_rotations_are_right_handed_and_look_along_their_axis():
    for name, R in face_rotations().items():
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0)
        axis = np.zeros(3)
        axis["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
        np.testing.assert_array_equal(R[:, 2], axis)


def test_rendered_discs_land_where_the_model_projects_them(lines4_scene, env_renderer):
    """The env's default camera (640x480, xi = 0.8); poses near the image rim too, so side faces are read."""
    target, sim, wMo = lines4_scene
    cam = env_renderer.camera
    det = SphereFeatureDetector(cam, target.hues[: target.n_points], target.hues[target.n_points:])
    errs, faces_used = [], set()
    for wMc in camera_poses(np.random.default_rng(0), cam, target, wMo, 10):
        X = to_camera(wMc, wMo, target.points)
        truth = project(cam.K, cam.xi, X)
        pts, found, _, _ = det.detect(env_renderer.render(sim, wMc))
        assert found.all()
        errs.append(np.linalg.norm(pts - truth, axis=1))
        dominant = np.argmax(np.abs(X), axis=1)  # the cube face that sees each disc centre
        faces_used |= set(zip(dominant, np.sign(X[np.arange(len(X)), dominant])))
    errs = np.concatenate(errs)
    assert len(faces_used) >= 2, "the poses must put discs on more than one cube face"
    assert np.median(errs) <= 0.5, np.median(errs)
    assert errs.max() < 1.0, errs.max()


def test_great_circle_fit_matches_the_analytic_conic(lines4_scene, env_renderer):
    """Sampson distance of the true line's projected points to the fitted conic, and the sign of project_line."""
    target, sim, wMo = lines4_scene
    cam = env_renderer.camera
    det = SphereFeatureDetector(cam, target.hues[: target.n_points], target.hues[target.n_points:])
    dists = []
    for wMc in camera_poses(np.random.default_rng(1), cam, target, wMo, 6):
        _, _, conics, lfound = det.detect(env_renderer.render(sim, wMc))
        assert lfound.all()
        L = to_camera(wMc, wMo, target.line_ends.reshape(-1, 3)).reshape(-1, 2, 3)
        truth = cam.project_line(L[:, 0], L[:, 1])
        truth /= np.linalg.norm(truth, axis=(1, 2), keepdims=True)
        for C, Ct, (A, B) in zip(conics, truth, L):
            np.testing.assert_allclose(np.linalg.norm(C), 1.0, rtol=1e-12)
            assert np.sum(C * Ct) > 0.99  # same conic, same sign as project_line's
            s = np.linspace(0.0, 1.0, 50)[:, None]
            dists.append(sampson(C, project(cam.K, cam.xi, A + s * (B - A))))
    assert np.median(np.concatenate(dists)) <= 1.0, np.median(np.concatenate(dists))


@pytest.fixture(scope="module")
def wide_setup():
    """A wide camera (f = 110 px, xi = 0.8) with a mirror rim at 120°."""
    cam = UnifiedCamera(intrinsics(110.0, 110.0, 319.5, 239.5), 0.8, 640, 480)
    return cam, OmniRenderer(cam, max_angle_deg=120.0)


def test_points_behind_the_camera_plane_appear(wide_setup):
    cam, renderer = wide_setup
    target = make_target("square4")
    sim, wMo = scene(target)
    try:
        det = SphereFeatureDetector(cam, target.hues)
        from vs_env.geometry.se3 import exp_so3

        errs = []
        for k, pitch in enumerate((104.0, 106.0, 108.0)):
            # Start looking straight down at the board from 0.45 m, then pitch up past the horizon:
            # the board (+-8° wide) ends up behind the camera plane (Z < 0), 96-116° from the axis.
            wMc = np.eye(4)
            wMc[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ exp_so3([np.radians(pitch), 0.0, 0.0]) @ exp_so3([0.0, 0.0, 0.7 * k])
            wMc[:3, 3] = np.asarray(wMo[:3, 3]) + [0.02 * k, -0.01, 0.45]
            X = to_camera(wMc, wMo, target.points)
            assert np.all(X[:, 2] < 0)
            truth = project(cam.K, cam.xi, X)
            pts, found, _, _ = det.detect(renderer.render(sim, wMc))
            assert found.all()
            errs.append(np.linalg.norm(pts - truth, axis=1))
        assert "+z" in renderer.faces and len(renderer.faces) == 5  # the back face lies beyond the rim
        assert np.median(np.concatenate(errs)) <= 0.5
    finally:
        sim.close()


def test_field_of_view_mask(wide_setup, lines4_scene):
    cam, renderer = wide_setup
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    Xs = lift(cam.K, cam.xi, np.stack([u.ravel(), v.ravel()], axis=1))
    inside = (Xs[:, 2] >= np.cos(np.radians(120.0))).reshape(cam.height, cam.width)
    assert 0.2 < inside.mean() < 0.95  # the rim cuts the image
    np.testing.assert_array_equal(renderer.mask, inside)
    _, sim, wMo = lines4_scene
    wMc = np.eye(4)
    wMc[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down at the board
    wMc[:3, 3] = np.asarray(wMo[:3, 3]) + [0.0, 0.0, 0.4]
    img = renderer.render(sim, wMc)
    assert not img[~inside].any()  # black outside the mirror
    assert img[inside].max(axis=1).min() > 0  # nothing in the scene is black: every seen pixel is lit
    # Without a rim the model's field of view (z_s > -xi) holds every pixel of a finite image.
    full = OmniRenderer(env_camera())
    assert full.mask.all() and "-z" not in full.faces


def test_front_face_resolution_is_the_image_density(env_renderer):
    """The front face's focal length against the analytic densities of the unified image.

    About the optical axis both the image and the front face are rotationally symmetric, so their
    sampling splits into radial and tangential parts. At angle a from the axis the image holds
    f (1 + xi cos a)/(cos a + xi)^2 px/rad radially and f/(cos a + xi) tangentially; a face of focal
    length F holds F/cos^2 a and F/cos a. The smallest F that is nowhere coarser than the image is
    the max over the face's pixels of max(rho_r cos^2 a, rho_t cos a).
    """
    cam = env_renderer.camera
    f, xi = cam.K[0, 0], cam.xi
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    Xs = lift(cam.K, xi, np.stack([u.ravel(), v.ravel()], axis=1))
    front = Xs[:, 2] >= np.abs(Xs[:, :2]).max(axis=1)
    c = Xs[front, 2]  # cos a
    rho_r, rho_t = f * (1 + xi * c) / (c + xi) ** 2, f / (c + xi)
    F = np.max(np.maximum(rho_r * c**2, rho_t * c))
    np.testing.assert_allclose(env_renderer.face_focal["+z"], F, rtol=1e-4)
    assert face_sampling(cam)["focal"]["+z"] == env_renderer.face_focal["+z"]
    # Five faces (no back face) for this camera, and their crops stay below 4 image-sizes of pixels.
    assert env_renderer.faces == ["+z", "+x", "-x", "+y", "-y"]
    assert env_renderer.pixels_per_frame < 4 * cam.width * cam.height
    # A given face_px forces F = face_px / 2 on every face.
    assert set(OmniRenderer(cam, face_px=200).face_focal.values()) == {100.0}


def test_renders_are_deterministic(lines4_scene, env_renderer):
    target, sim, wMo = lines4_scene
    wMc = camera_poses(np.random.default_rng(3), env_renderer.camera, target, wMo, 1)[0]
    a = env_renderer.render(sim, wMc)
    b = OmniRenderer(env_renderer.camera).render(sim, wMc)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)


def _disc_image(cam, discs, hues):
    img = np.full((cam.height, cam.width, 3), 90, np.uint8)
    for (C, n, r), h in zip(discs, hues):
        cov = disc_coverage(cam.K, cam.xi, cam.width, cam.height, C, n, r)
        img[cov >= 0.5] = np.round(255 * np.array(colorsys.hsv_to_rgb(h, 1.0, 1.0)))
    return img


def test_sphere_centre_removes_the_mirror_bias_of_the_image_centroid():
    """A 3 cm disc facing the camera at 0.25 m, 60° off axis: its exact image (supersampled rays), binarised."""
    cam = env_camera()
    hues = (0.0, 0.33, 0.66)
    discs, truth = [], []
    for az in (0.5, 2.4, 4.0):
        d = np.array([np.sin(np.radians(60)) * np.cos(az), np.sin(np.radians(60)) * np.sin(az), np.cos(np.radians(60))])
        discs.append((0.25 * d, -d, 0.03))
        truth.append(project(cam.K, cam.xi, 0.25 * d[None])[0])
    img, truth = _disc_image(cam, discs, hues), np.array(truth)
    plain, found, _, _ = ColourFeatureDetector(hues).detect(img)
    sphere, sfound, _, _ = SphereFeatureDetector(cam, hues).detect(img)
    unweighted, _, _, _ = SphereFeatureDetector(cam, hues, weighting="pixel").detect(img)
    assert found.all() and sfound.all()
    e_plain = np.linalg.norm(plain - truth, axis=1)
    e_sphere = np.linalg.norm(sphere - truth, axis=1)
    e_unweighted = np.linalg.norm(unweighted - truth, axis=1)
    # The coverage-weighted (noise-free) biases are 1.8 px, 1.6 px and < 0.01 px (benchmarks/perf/omni_render.py);
    # binarising adds a few hundredths of a pixel.
    assert e_plain.min() > 1.0
    assert e_unweighted.min() > 1.0
    assert e_sphere.max() < 0.1


def test_detector_rejects_bad_input():
    cam = env_camera()
    with pytest.raises(ValueError, match="UnifiedCamera"):
        SphereFeatureDetector(PinholeCamera(cam.K, 640, 480), [0.1])
    with pytest.raises(ValueError, match="hue"):
        SphereFeatureDetector(cam, [])
    with pytest.raises(ValueError, match="weighting"):
        SphereFeatureDetector(cam, [0.1], weighting="area")
    det = SphereFeatureDetector(cam, [0.1], [0.5])
    with pytest.raises(ValueError, match="size"):
        det.detect(np.zeros((240, 320, 3), np.uint8))
    pts, found, conics, lfound = det.detect(np.full((480, 640, 3), 128, np.uint8))
    assert not found.any() and not lfound.any() and np.isnan(pts).all() and np.isnan(conics).all()


def test_renderer_rejects_bad_input(lines4_scene):
    cam = env_camera()
    with pytest.raises(ValueError, match="UnifiedCamera"):
        OmniRenderer(PinholeCamera(cam.K, 640, 480))
    for bad in (0, 1.5, True, -3):
        with pytest.raises(ValueError, match="face_px"):
            OmniRenderer(cam, face_px=bad)
    for bad in (0.0, 200.0, "90", float("inf")):
        with pytest.raises(ValueError, match="max_angle_deg"):
            OmniRenderer(cam, max_angle_deg=bad)
    for bad in (0.0, -1.0, float("nan"), "2"):
        with pytest.raises(ValueError, match="density"):
            OmniRenderer(cam, density=bad)
    with pytest.raises(ValueError, match="near < far"):
        OmniRenderer(cam, near=1.0, far=0.5)
    # Rays at the field-of-view boundary need an unbounded face resolution: refused with the remedy.
    with pytest.raises(ValueError, match="max_angle_deg"):
        OmniRenderer(UnifiedCamera(intrinsics(20.0, 20.0, 319.5, 239.5), 0.8, 640, 480))
    renderer = OmniRenderer(cam, face_px=64)
    _, sim, _ = lines4_scene
    with pytest.raises(ValueError, match="wMc"):
        renderer.render(sim, np.eye(3))
    with pytest.raises(ValueError, match="rotation"):
        renderer.render(sim, np.diag([1.0, 1.0, -1.0, 1.0]))
    assert set(FACES) >= set(renderer.faces)


# -- the env with rendered omnidirectional features ---------------------------------------------


def _omni_env(**kw):
    import gymnasium as gym

    import vs_env  # noqa: F401

    return gym.make("vs_env/OmniEyeInHand-v1", features="rendered", target="lines4", width=320, height=240, **kw)


def test_env_with_rendered_omni_features_passes_check_env():
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The test pins -v1 on purpose; gymnasium's notice that -v2 exists is not a check_env finding.
        warnings.filterwarnings("ignore", message=".*is out of date", category=DeprecationWarning)
        env = _omni_env()
        try:
            check_env(env.unwrapped, skip_render_check=True)
        finally:
            env.close()


def test_env_rendered_omni_points_and_conics_follow_the_unified_model():
    """Detected discs against UnifiedCamera.project of the true points, detected conics against the true lines'."""
    from controllers import make_controller
    from vs_env.perception.sensors import AnalyticSensor

    env = _omni_env()
    u = env.unwrapped
    oracle = AnalyticSensor(u.camera, u.sensor.Xw, u.sensor.Lw, unified=True)
    obs, info = env.reset(seed=1)
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    errs, conic_cos = [], []
    for _ in range(30):
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        gt = info["ground_truth"]
        X = u.target.points @ gt["cMo"][:3, :3].T + gt["cMo"][:3, 3]
        errs.append(np.linalg.norm(u.current_features - u.camera.project(X), axis=1))
        true_conics = oracle.lines(gt["wMc"])
        # Unit-Frobenius conics of the same line: |<C_detected, C_true>| = 1 up to the fit's error.
        conic_cos.append(np.abs(np.einsum("mij,mij->m", u._lines, true_conics)))
        if terminated or truncated:
            break
    errs = np.concatenate(errs)
    assert np.median(errs) <= 0.5 and errs.max() < 1.5, (np.median(errs), errs.max())
    assert np.min(conic_cos) > 0.999, np.min(conic_cos)
    env.close()


def test_rgb_array_of_the_unified_camera_is_the_rendered_image():
    env = _omni_env(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    u = env.unwrapped
    assert img.shape == (240, 640, 3) and img.dtype == np.uint8
    raw = u.sensor.image(u.robot.wMc)
    # The left half is the remapped cube map (annotations drawn over it), not a sketch: most pixels agree.
    assert np.mean(np.all(img[:, :320] == raw, axis=2)) > 0.8
    env.close()
