"""Property tests over the public camera and planner API: a right answer or a ValueError, nothing else.

Every drawn input either gives a result that matches its oracle, or raises ``ValueError``
(``PlanningError`` is one). Any other exception, and any RuntimeWarning (numpy's overflow
or invalid-value warnings, turned into errors here), fails the test.

* Exact images of a rigid scene (the scene drawn by hypothesis, projected with plain
  numpy): the planned path starts at the initial image and ends at the desired one, to
  ``END_POINT_RTOL * cond(K)`` times the pixel scale: rounding is amplified by the
  conditioning of K (the planner works in pixels and in K-normalised coordinates), and
  1e-12 cond(K) is about 4,500 eps cond(K); for a common K (cond ~ 1e3) it is 1e-9 of the
  pixel scale, ~1e-6 px on a 1000 px image.
* Damaged images (noise, absurd scales, swapped or duplicated points, NaN, random or
  non-boolean masks, wrong shapes, random arrays; a miscalibrated, wrong-model or missing
  camera; unknown motions and timings): a ValueError, or a path that is finite on [0, 1]
  and ends at the desired image (the same tolerance). Its start is then the model's
  least-squares fit of images that no rigid motion explains exactly: not an oracle.
* Cameras: ``project`` then ``lift`` gives the ray of the point back (pinhole: X/Z;
  unified: X/|X|), and ``interaction_matrix`` is finite, for every K and xi they accept.

CI runs these derandomized (tests/conftest.py) with ``API_EXAMPLES`` examples each, in a
few seconds. A long exploratory run draws new examples, 20,000 per property:

    HYPOTHESIS_PROFILE=explore python -m pytest -q tests/test_api_properties.py
"""

import os
import warnings

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from vs_env.cameras import PinholeCamera, UnifiedCamera, intrinsics
from vs_env.planning import plan_image_path
from vs_env.planning import catadioptric_scenes as cata

API_EXAMPLES = 20_000 if os.environ.get("HYPOTHESIS_PROFILE") == "explore" else 150
#: End points agree with the images to this fraction of cond(K) times the pixel scale max(|x|, 1).
END_POINT_RTOL = 1e-12

api_settings = settings(max_examples=API_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _call(fn, *args, **kwargs):
    """fn(...) with RuntimeWarnings as errors; returns the result, or None on ValueError.

    Each outcome is a hypothesis event (``--hypothesis-show-statistics`` shows how many
    examples planned and which errors the others got).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            out = fn(*args, **kwargs)
        except ValueError as exc:
            event(f"{fn.__name__}: {type(exc).__name__}: {str(exc)[:60]}")
            return None
    event(f"{fn.__name__}: ok")
    return out


def _assert_ends(path, x0, xs, check_start=True):
    t = np.linspace(0.0, 1.0, 11)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        pts = path.points(t)
        vel = path.point_velocities(t)
    assert np.all(np.isfinite(pts)) and np.all(np.isfinite(vel))
    scale = max(1.0, float(np.abs(xs).max()), float(np.abs(x0).max()))
    tol = END_POINT_RTOL * max(np.linalg.cond(path.camera.K), 1e3) * scale
    np.testing.assert_allclose(pts[-1], xs, rtol=0, atol=tol)
    if check_start:
        np.testing.assert_allclose(pts[0], x0, rtol=0, atol=tol)


# -- strategies ------------------------------------------------------------------------------

finite = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def camera_K(draw, positive=False):
    lo = 1.0 if positive else -2e3
    fx = draw(st.floats(lo, 5e3))
    fy = fx * draw(st.floats(0.5, 2.0)) if positive else draw(st.floats(-2e3, 5e3))
    skew = draw(st.floats(-10.0, 10.0))
    return intrinsics(fx, fy, draw(st.floats(-500.0, 1500.0)), draw(st.floats(-500.0, 1500.0)), skew)


@st.composite
def pinhole_scene(draw):
    """(K, X* (N, 3), on_plane, R0, b0, motion): exact rigid scenes, every point in front at both ends."""
    K = draw(camera_K(positive=True))
    n_plane = draw(st.integers(3, 10))
    n_off = draw(st.integers(0, 6)) if n_plane > 3 else draw(st.integers(5, 6))
    motion = draw(st.sampled_from(["general", "rotation", "translation"]))
    tilt = np.array([draw(st.floats(-0.6, 0.6)), draw(st.floats(-0.6, 0.6)), 1.0])
    n_star = tilt / np.linalg.norm(tilt)
    d_star = draw(st.floats(0.3, 5.0))
    uv = draw(hnp.arrays(np.float64, (n_plane + n_off, 2), elements=st.floats(-0.6, 0.6), unique=True))
    rays = np.c_[uv, np.ones(n_plane + n_off)]
    depth = draw(hnp.arrays(np.float64, n_off, elements=st.floats(0.5, 2.0)))
    Xs = np.r_[rays[:n_plane] * (d_star / (rays[:n_plane] @ n_star))[:, None], rays[n_plane:] * depth[:, None] * d_star]
    on = np.r_[np.ones(n_plane, bool), np.zeros(n_off, bool)]
    angle = draw(st.floats(0.0, 175.0)) if motion != "translation" else 0.0
    axis = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(0.05, 1))])
    R0 = Rotation.from_rotvec(np.radians(angle) * axis / np.linalg.norm(axis)).as_matrix()
    if motion == "rotation":
        b0 = np.zeros(3)
    else:
        shift = draw(hnp.arrays(np.float64, 3, elements=st.floats(-0.5, 0.5))) * d_star
        b0 = -R0 @ Xs.mean(axis=0) + Xs.mean(axis=0) + shift
    return K, Xs, on, R0, b0, motion


def _pixels(K, X):
    return (X[:, :2] / X[:, 2:3]) @ K[:2, :2].T + K[:2, 2]


# -- properties ------------------------------------------------------------------------------


@api_settings
@given(scene=pinhole_scene(), timing=st.sampled_from(["min_acceleration", "min_energy"]), mask_none=st.booleans())
def test_pinhole_plan_of_exact_images_is_exact_or_refused(scene, timing, mask_none):
    K, Xs, on, R0, b0, motion = scene
    X0 = Xs @ R0.T + b0
    if X0[:, 2].min() <= 1e-3 * np.abs(X0).max():
        return  # a point behind (or in the plane of) the initial camera has no image: not an input
    x0, xs = _pixels(K, X0), _pixels(K, Xs)
    on_plane = None if (mask_none and on.all()) else on
    path = _call(plan_image_path, x0, xs, PinholeCamera(K), on_plane=on_plane, motion=motion, timing=timing)
    if path is not None:
        _assert_ends(path, x0, xs)


@settings(api_settings, max_examples=API_EXAMPLES // 3)
@given(
    seed=st.integers(0, 2**31 - 1),
    xi=st.sampled_from([0.0, 0.3, 0.8, 1.0]),
    n_plane=st.integers(4, 8),
    n_off=st.integers(0, 4),
    n_lines=st.integers(0, 3),
    motion=st.sampled_from(["general", "rotation", "translation"]),
)
def test_catadioptric_plan_of_exact_images_is_exact_or_refused(seed, xi, n_plane, n_off, n_lines, motion):
    rng = np.random.default_rng(seed)
    if motion == "general":
        sc = cata.random_scene(rng, xi, n_plane=n_plane, n_off=n_off, n_lines=n_lines)
    elif motion == "rotation":
        sc = cata.random_scene(rng, xi, n_plane=n_plane, n_off=n_off, n_lines=n_lines, translation=0.0)
    else:
        sc = cata.random_scene(rng, xi, n_plane=n_plane, n_off=n_off, n_lines=n_lines, angle=(0.0, 0.0))
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    x0, xs = sc.pixels(0.0), sc.pixels(1.0)
    kw = {}
    if n_lines:
        kw = dict(initial_conics=sc.conics(0.0, cam), desired_conics=sc.conics(1.0, cam))
    path = _call(plan_image_path, x0, xs, cam, on_plane=sc.on_plane, motion=motion, **kw)
    if path is not None:
        _assert_ends(path, x0, xs)


def _arrays(n_max=12):
    elements = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.floats(-2e3, 2e3)
    shape = st.tuples(st.integers(0, n_max), st.sampled_from([2, 2, 2, 3, 1]))
    return hnp.arrays(np.float64, shape, elements=elements)


@st.composite
def damaged_images(draw):
    """Exact images of a drawn scene, then one kind of damage, and the camera to plan with."""
    K, Xs, on, R0, b0, motion = draw(pinhole_scene())
    X0 = Xs @ R0.T + b0
    x0, xs = _pixels(K, X0), _pixels(K, Xs)
    mask = on.copy()
    damage = draw(st.sampled_from(["noise", "scale", "swap", "duplicate", "nan", "mask", "int-mask", "shape", "garbage"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if damage == "noise":
        x0 = x0 + rng.normal(0.0, 10.0 ** draw(st.floats(-6, 2)), x0.shape)
    elif damage == "scale":
        f = 10.0 ** draw(st.floats(-12, 12))
        x0, xs = x0 * f, xs * f
    elif damage == "swap":
        i, j = rng.choice(len(x0), 2, replace=False)
        x0[[i, j]] = x0[[j, i]]
    elif damage == "duplicate":
        i, j = rng.choice(len(x0), 2, replace=False)
        xs[i] = xs[j]
    elif damage == "nan":
        x0[rng.integers(len(x0)), rng.integers(2)] = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e300]))
    elif damage == "mask":
        mask = rng.random(len(x0)) < draw(st.floats(0.0, 1.0))
    elif damage == "int-mask":
        mask = np.arange(len(x0)) if draw(st.booleans()) else mask.astype(int)
    elif damage == "shape":
        xs = xs[:-1] if draw(st.booleans()) else np.c_[xs, np.ones(len(xs))]
    else:
        x0, xs = draw(_arrays()), draw(_arrays())
        mask = None
    kind = draw(st.sampled_from(["true", "miscalibrated", "unified", "not-a-camera"]))
    if kind == "true":
        camera = PinholeCamera(K)
    elif kind == "miscalibrated":
        camera = _call(PinholeCamera, K * np.r_[draw(st.floats(0.2, 3.0)), draw(st.floats(0.2, 3.0)), 1.0][:, None])
    elif kind == "unified":
        camera = _call(UnifiedCamera, K, draw(st.floats(-0.1, 1.1)))
    else:
        camera = K
    motion = draw(st.sampled_from([motion, motion, "general", "rotation", "translation", "screw"]))
    return x0, xs, mask, camera, motion, damage


@api_settings
@given(images=damaged_images(), timing=st.sampled_from(["min_acceleration", "min_energy", "fast"]))
def test_planner_on_damaged_input_answers_or_raises_value_error(images, timing):
    x0, xs, mask, camera, motion, damage = images
    if camera is None:
        return  # the camera itself refused its K or xi with a ValueError
    path = _call(plan_image_path, x0, xs, camera, on_plane=mask, motion=motion, timing=timing)
    if path is not None:
        event(f"planned after damage {damage!r}")
        _assert_ends(path, np.asarray(x0), np.asarray(xs), check_start=False)


@api_settings
@given(K=camera_K() | camera_K(positive=True) | camera_K(positive=True), xi=st.floats(-0.2, 1.2),
       P=_arrays(8) | hnp.arrays(np.float64, st.tuples(st.integers(1, 8), st.just(3)), elements=st.floats(-10.0, 10.0)),
       unified=st.booleans())
def test_cameras_round_trip_or_raise_value_error(K, xi, P, unified):
    cam = _call(UnifiedCamera, K, xi) if unified else _call(PinholeCamera, K)
    if cam is None:
        return
    uv = _call(cam.project, P)
    if uv is None:
        return
    assert uv.shape == (len(P), 2) and np.all(np.isfinite(uv))
    Pf = np.asarray(P, float)
    if len(Pf) == 0:
        return
    rays = _call(cam.lift, uv)
    if rays is None:
        return
    truth = Pf / (np.linalg.norm(Pf, axis=1, keepdims=True) if unified else Pf[:, 2:3])
    # Compare directions (unit vectors): projecting and lifting loses about eps cond(K).
    assert np.all(np.isfinite(rays)), "a finite point projected and lifted to a non-finite ray"

    def unit(a):  # scaled first, so that huge rays do not overflow the norm
        a = a / np.abs(a).max(axis=1, keepdims=True)
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    if np.all(np.isfinite(truth)):
        np.testing.assert_allclose(unit(rays), unit(truth), rtol=0, atol=1e-13 * np.linalg.cond(cam.K) + 1e-14)
    Z = Pf[:, 2]
    L = _call(cam.interaction_matrix, uv, Z)
    if L is not None:
        assert L.shape == (2 * len(Pf), 6) and np.all(np.isfinite(L))
