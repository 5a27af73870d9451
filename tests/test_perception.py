"""Rendered features against the analytic projection, and the detector on synthetic images."""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401
from vs_env.cameras import intrinsics, normalise_lines
from vs_env.perception import ColourFeatureDetector
from vs_env.perception.sensors import AnalyticSensor
from vs_env.sim.rendering import intrinsics_from_projection, projection_matrix


def _analytic(env, info):
    gt = info["ground_truth"]
    X = env.target.points @ gt["cMo"][:3, :3].T + gt["cMo"][:3, 3]
    return X[:, :2] / X[:, 2:] @ gt["K"][:2, :2].T + gt["K"][:2, 2]


@pytest.mark.parametrize("robot, target, size", [("free", "plane8", (320, 240)), ("free", "nonplanar9", (640, 480)),
                                                 ("xarm6", "square4", (320, 240))])
def test_rendered_features_agree_with_analytic_ones(robot, target, size):
    env = gym.make("vs_env/FreeCamera-v0", robot=robot, target=target, features="rendered", width=size[0], height=size[1]).unwrapped
    try:
        errs = []
        for seed in (0, 1):
            obs, info = env.reset(seed=seed)
            errs.append(np.linalg.norm(env.current_features - _analytic(env, info), axis=1))
            for _ in range(5):
                obs, _, _, _, info = env.step(np.array([0.3, -0.2, 0.1, 0.1, 0.2, -0.3]))
            errs.append(np.linalg.norm(env.current_features - _analytic(env, info), axis=1))
            assert obs["visible"].all()
        errs = np.concatenate(errs)
        assert np.median(errs) <= 0.5, np.median(errs)
        assert errs.max() < 1.0
    finally:
        env.close()


def test_rendered_lines_agree_with_analytic_lines():
    env = gym.make("vs_env/FreeCamera-v0", target="lines4", features="rendered").unwrapped
    try:
        obs, info = env.reset(seed=0)
        # The independent oracle: the same scene through the analytic sensor (true camera, no rendering).
        analytic = AnalyticSensor(env.camera, env.sensor.Xw, env.sensor.Lw, unified=False).lines(info["ground_truth"]["wMc"])
        measured = obs["lines"].reshape(-1, 3).astype(float)
        # Same unit normal (a, b) to 1e-2 rad, and the same offset to a pixel at the image centre.
        np.testing.assert_allclose(measured[:, :2], analytic[:, :2], atol=1e-2)
        centre = np.array([320.0, 240.0, 1.0])
        np.testing.assert_allclose(measured @ centre, analytic @ centre, atol=1.0)
    finally:
        env.close()


def test_projection_matrix_round_trip():
    K = intrinsics(500.0, 480.0, 300.2, 250.7, skew=1.5)
    np.testing.assert_allclose(intrinsics_from_projection(projection_matrix(K, 640, 480), 640, 480), K, rtol=0, atol=2**5 * np.finfo(float).eps * np.abs(K).max())


def test_detector_on_a_synthetic_image():
    """Discs drawn with sub-pixel centres (OpenCV, shift=8) and a bar, found by colour."""
    img = np.full((240, 320, 3), 200, np.uint8)
    hues = np.array([0.0, 1 / 3, 2 / 3])
    centres = np.array([[60.3, 80.7], [200.55, 120.25], [150.0, 40.5]])
    for h, c in zip(hues[:2], centres[:2]):
        bgr = cv2.cvtColor(np.uint8([[[int(h * 180), 255, 255]]]), cv2.COLOR_HSV2RGB)[0, 0].tolist()
        cv2.circle(img, (int(round(c[0] * 256)), int(round(c[1] * 256))), 8 * 256, bgr, -1, cv2.LINE_8, 8)
    rgb_bar = cv2.cvtColor(np.uint8([[[120, 255, 255]]]), cv2.COLOR_HSV2RGB)[0, 0].tolist()
    cv2.line(img, (20, 200), (300, 160), rgb_bar, 5)
    det = ColourFeatureDetector(hues[:2], hues[2:])
    pts, found, lines, lfound = det.detect(img)
    assert found.all() and lfound.all()
    # Sub-pixel: the binary-mask centroid of an 8 px disc is within a quarter pixel of the drawn
    # centre, where integer pixel positions would be off by up to half a pixel.
    np.testing.assert_allclose(pts, centres[:2], atol=0.25)
    truth = normalise_lines(np.cross([20.0, 200.0, 1.0], [300.0, 160.0, 1.0]))
    np.testing.assert_allclose(lines[0, :2], truth[:2], atol=1e-2)  # direction to 0.01 rad
    assert abs(lines[0] @ [160.0, 180.0, 1.0]) < 0.5  # the bar's midpoint is on the fitted line
    # An image without the colours: nothing found, NaN coordinates.
    pts, found, _, _ = det.detect(np.full((50, 50, 3), 128, np.uint8))
    assert not found.any() and np.isnan(pts).all()


def test_detector_rejects_bad_input():
    with pytest.raises(ValueError, match="hue"):
        ColourFeatureDetector([])
    with pytest.raises(ValueError, match="uint8"):
        ColourFeatureDetector([0.1]).detect(np.zeros((10, 10, 3)))


def test_batched_detection_is_each_images_own():
    """One colour segmentation for a batch finds, in every image, what the image alone gives, and the moment
    centroids are the means of cv2.connectedComponentsWithStats' own blobs (an independent segmentation of the
    same colour mask)."""
    from vs_env.cameras import PinholeCamera, fov_intrinsics
    from vs_env.sim.planar_renderer import PlanarSceneRenderer
    from vs_env.sim.rendering import look_at
    from vs_env.sim.targets import make_target

    target = make_target("lines4")
    cam = PinholeCamera(fov_intrinsics(60.0, 320, 240), 320, 240)
    rng = np.random.default_rng(2)
    poses = np.array([look_at(rng.uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.5]), rng.uniform(-0.02, 0.02, 3))
                      for _ in range(6)])
    images = PlanarSceneRenderer(cam, target, walls=False).render(poses)
    images[3] = 128  # an image without the colours
    n = target.n_points
    det = ColourFeatureDetector(target.hues[:n], target.hues[n:])
    batch = det.detect_batch(images)
    for b, img in enumerate(images):
        for got, own in zip(batch, det.detect(img)):
            np.testing.assert_array_equal(got[b], own)
    assert not batch[1][3].any() and batch[1][[0, 1, 2, 4, 5]].all()
    hsv = cv2.cvtColor(images[0], cv2.COLOR_RGB2HSV)
    for i, hue in enumerate(det.hues_cv[:n]):
        d = np.abs(hsv[:, :, 0].astype(float) - hue)
        mask = (np.minimum(d, 180 - d) <= det.half_width) & (hsv[:, :, 1] >= 120) & (hsv[:, :, 2] >= 60)
        _, _, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
        assert len(stats) == 2  # one blob per disc
        np.testing.assert_allclose(batch[0][0, i], cents[1], rtol=0, atol=1e3 * np.finfo(float).eps * 320)
    with pytest.raises(ValueError, match="uint8"):
        det.detect_batch(images.astype(float))


def test_colour_prefilter_misses_no_saturated_pixel():
    """On random colours (every chroma, value and hue), the detector's masks are exactly the full-image HSV
    masks of cv2.cvtColor: the cheap chroma pre-test drops no pixel that the thresholds keep."""
    rng = np.random.default_rng(7)
    images = rng.integers(0, 256, (3, 60, 80, 3), dtype=np.uint8)
    images[1] = rng.integers(40, 90, (60, 80, 3))  # dim, weakly saturated colours near the thresholds
    hues = np.array([0.0, 0.2, 0.45, 0.7])
    det = ColourFeatureDetector(hues[:3], hues[3:])
    groups = det.batch_feature_pixels(images)
    for b, img in enumerate(images):
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        strong = (hsv[:, :, 1] >= 120) & (hsv[:, :, 2] >= 60)
        for i, hue in enumerate(det.hues_cv):
            d = np.abs(hsv[:, :, 0].astype(float) - hue)
            ys, xs = np.nonzero(strong & (np.minimum(d, 180 - d) <= det.half_width))
            np.testing.assert_array_equal(groups[b][i][0], xs)
            np.testing.assert_array_equal(groups[b][i][1], ys)
    assert sum(len(g[0]) for g in groups[1]) > 0  # the dim image has pixels at the thresholds
