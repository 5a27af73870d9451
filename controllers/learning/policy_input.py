"""What a learned policy sees: the one preprocessing of observations, for training and for acting.

The training envs (:class:`controllers.learning.training_env.ServoPolicyEnv`, one env, and
:class:`controllers.learning.vector_training_env.VectorPolicyEnv`, the native vector env) and
:class:`controllers.learning.agent.LearnedAgent` all call :func:`policy_vector` (or its batched
form :func:`policy_matrix`, the same arithmetic row by row), so a policy acts on exactly the
inputs it was trained on.

Observation (float32, N points; ``S = max(W, H)`` of the *assumed* camera, ``c`` its image
centre ``((W - 1)/2, (H - 1)/2)``, ``e_i = s_i - s*_i`` the goal error of point i and
``e_rms = sqrt(mean_i |e_i|^2)`` in px):

==========================  ======  ============================================================
block                       size    value
==========================  ======  ============================================================
tracking error              2N      ``clip((s - s*(t)) / (TRACK_SCALE S), -CLIP, CLIP)``
goal error                  2N      ``(s - s*(1)) / S``
current features            2N      ``(s - c) / S``
reference velocity          2N      ``clip(T ds*/dt / S, -CLIP, CLIP)`` with T = plan duration
reference depth             N       ``clip(d-hat* rho-hat_i(t), 0, DEPTH_CLIP)`` (m)
phase, visible              1 + N   as in the env
*v2 only:* goal direction   2N      ``e / max(e_rms, E_FLOOR)``
*v2 only:* error magnitude  1       ``log10(max(e_rms, E_FLOOR)) / 2``
planner parts (residual)    12      :func:`controllers.learning.residual.base_inputs`, given as ``extra``
==========================  ======  ============================================================

Pixels are divided by the image size so that one policy serves any resolution;
the tracking error gets a finer scale (``TRACK_SCALE S`` = 12.8 px at 640x480)
because it is small when the plan is followed, and that is where a residual
matters. ``image-relative-v1`` is the input of the policies trained before the
error-scaled action (:mod:`controllers.learning.actions`); ``image-relative-v2`` adds
the goal error's direction and the log of its size. Near the goal the v1 goal
block is a few thousandths, below what a small network resolves; the direction
block is the same at 100 px and at 1 px, so a policy that learned where to move at
100 px knows where to move at 1 px (the error-scaled action sets how fast).
Only observation entries and the reset info's assumed values are read, never
``info["ground_truth"]``.

``pixels-v1`` is the input of a policy that learns from images (``observation="pixels"``, the ``-v3``
ids, :mod:`vs_env.envs.pixels`): the camera's image and the desired image stacked as the 6 channels of
one ``(6, h, w)`` uint8 array, channel first, as SB3's ``CnnPolicy`` takes it (:func:`pixel_input`).
It reads no feature, reference or depth: only the two images.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["PREPROCESSING", "PREPROCESSINGS", "LATEST", "PIXELS", "is_pixels", "pixel_input", "pixel_space",
           "TRACK_SCALE", "CLIP", "DEPTH_CLIP", "E_FLOOR", "check_preprocessing",
           "policy_vector", "policy_matrix", "policy_space", "policy_size", "goal_rms_px"]

#: The first preprocessing (the shipped v0-era policies).
PREPROCESSING = "image-relative-v1"
#: Every preprocessing this build can compute; LATEST is what vs-train writes by default.
PREPROCESSINGS = ("image-relative-v1", "image-relative-v2", "pixels-v1")
LATEST = "image-relative-v2"
#: The pixel input: the image and the desired image as 6 channels (see the module docstring).
PIXELS = "pixels-v1"
#: The tracking error is divided by TRACK_SCALE * max(W, H) (12.8 px at 640x480).
TRACK_SCALE = 0.02
#: Bound of the clipped blocks (tracking error, reference velocity).
CLIP = 10.0
#: Depths beyond this (m) are clipped: the desired distances are ~0.5 m.
DEPTH_CLIP = 3.0
#: Goal errors below E_FLOOR px (far under the 1 px success tolerance) count as E_FLOOR in the v2 blocks.
E_FLOOR = 1e-3


def check_preprocessing(name) -> str:
    if name not in PREPROCESSINGS:
        raise ValueError(f"unknown preprocessing {name!r}; this build knows {', '.join(PREPROCESSINGS)}")
    return name


def _v2(preprocessing: str) -> bool:
    if check_preprocessing(preprocessing) == PIXELS:
        raise ValueError(f"preprocessing {PIXELS!r} is an image (pixel_input, pixel_space), not a feature vector")
    return preprocessing == "image-relative-v2"


def is_pixels(preprocessing: str) -> bool:
    """Whether ``preprocessing`` is the image input (:data:`PIXELS`)."""
    return check_preprocessing(preprocessing) == PIXELS


def pixel_space(height: int, width: int) -> spaces.Box:
    """The Box of :func:`pixel_input`: (6, h, w) uint8 in [0, 255]."""
    return spaces.Box(0, 255, (6, int(height), int(width)), np.uint8)


def pixel_input(obs: dict) -> np.ndarray:
    """``image`` and ``desired_image`` ((..., h, w, 3) uint8, channel last) -> (..., 6, h, w) uint8, channel first.

    Channels 0-2 are the current image, 3-5 the desired one. One observation (h, w, 3) gives (6, h, w),
    a batch (B, h, w, 3) gives (B, 6, h, w)."""
    if "image" not in obs or "desired_image" not in obs:
        raise ValueError(f"preprocessing {PIXELS!r} needs the pixel observation (observation='pixels' on a -v3 id: "
                         "the keys 'image' and 'desired_image')")
    im, des = (_as_uint8(obs[k], k) for k in ("image", "desired_image"))
    if im.shape != des.shape or im.ndim not in (3, 4) or im.shape[-1] != 3:
        raise ValueError(f"obs['image'] and obs['desired_image'] must be (..., h, w, 3) images of one shape, "
                         f"got {im.shape} and {des.shape}")
    return np.moveaxis(np.concatenate([im, des], axis=-1), -1, -3).copy()


def _as_uint8(x, name: str) -> np.ndarray:
    """A uint8 image, or a numeric copy of one (an agent's float64 view of the observation), as uint8."""
    x = np.asarray(x)
    if x.dtype == np.uint8:
        return x
    if not (np.issubdtype(x.dtype, np.number) and np.all((x >= 0) & (x <= 255) & (x == np.round(x)))):
        raise ValueError(f"obs[{name!r}] must hold uint8 pixel values (integers in [0, 255]), got {x.dtype}")
    return x.astype(np.uint8)


def goal_rms_px(features, desired) -> np.ndarray:
    """``e_rms = sqrt(mean_i |s_i - s*_i|^2)`` (px) of flat feature rows (..., 2N)."""
    e = np.asarray(features, dtype=np.float64) - np.asarray(desired, dtype=np.float64)
    return np.sqrt(np.mean(e * e, axis=-1) * 2.0)


def policy_size(n_points: int, residual: bool, preprocessing: str = PREPROCESSING) -> int:
    """Length of :func:`policy_vector`: ``10N + 1 (+ 2N + 1 in v2) (+ 12)``."""
    v2 = _v2(preprocessing)
    return 10 * n_points + 1 + (2 * n_points + 1 if v2 else 0) + (12 if residual else 0)


def policy_space(n_points: int, residual: bool, preprocessing: str = PREPROCESSING) -> spaces.Box:
    """The Box of :func:`policy_vector` (finite bounds from the clipping above)."""
    n = int(n_points)
    v2 = _v2(preprocessing)
    # |e_i| / e_rms <= sqrt(N) for every component; log10 of [E_FLOOR, 3 S] / 2 lies within [-1.5, 2].
    d = float(np.sqrt(n))
    lo2 = [np.full(2 * n, -d), np.full(1, -1.5)] if v2 else []
    hi2 = [np.full(2 * n, d), np.full(1, 2.0)] if v2 else []
    lo = np.concatenate([
        np.full(2 * n, -CLIP), np.full(2 * n, -3.0), np.full(2 * n, -2.0), np.full(2 * n, -CLIP),
        np.zeros(n), np.zeros(1), np.zeros(n), *lo2, np.full(12 if residual else 0, -CLIP),
    ])
    hi = np.concatenate([
        np.full(2 * n, CLIP), np.full(2 * n, 3.0), np.full(2 * n, 2.0), np.full(2 * n, CLIP),
        np.full(n, DEPTH_CLIP), np.ones(1), np.ones(n), *hi2, np.full(12 if residual else 0, CLIP),
    ])
    return spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)


def policy_vector(obs: dict, width: int, height: int, plan_duration: float, extra=None,
                  preprocessing: str = PREPROCESSING) -> np.ndarray:
    """The float32 policy input of one (unbatched) env observation (see the module table).

    ``width``, ``height`` and ``plan_duration`` come from the reset info
    (``assumed_camera``, ``plan_duration``). Computed in float64 from the
    observation's values, so the float32 env observation and the agent's
    float64 copy of it give identical vectors. It is :func:`policy_matrix` on a batch of one.
    """
    one = {k: np.asarray(obs[k], dtype=np.float64).reshape(1, -1) for k in _KEYS}
    ex = None if extra is None else np.asarray(extra, dtype=np.float64).reshape(1, -1)
    return policy_matrix(one, width, height, plan_duration, ex, preprocessing)[0]


_KEYS = ("features", "reference", "reference_velocity", "desired", "reference_depth", "phase", "visible")


def policy_matrix(obs: dict, width, height, plan_duration, extra=None, preprocessing: str = PREPROCESSING) -> np.ndarray:
    """:func:`policy_vector` of B observation rows at once -> (B, size) float32.

    ``obs`` holds (B, n) arrays (a vector env's observation); ``width``, ``height`` and
    ``plan_duration`` are scalars or (B,) arrays (each sub-env's assumed camera and plan).
    Every operation is elementwise or a reduction along a row, so row b equals
    :func:`policy_vector` of sub-env b's observation.
    """
    v2 = _v2(preprocessing)
    f = lambda k: np.asarray(obs[k], dtype=np.float64).reshape(len(np.asarray(obs["features"])), -1)  # noqa: E731
    s, ref, vel, des = f("features"), f("reference"), f("reference_velocity"), f("desired")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(ref))):
        raise ValueError("the observation's features or reference hold NaN or inf; the policy needs finite pixels")
    B, n2 = s.shape
    col = lambda x: np.broadcast_to(np.asarray(x, dtype=np.float64).reshape(-1, 1), (B, 1))  # noqa: E731
    W, H, T = col(width), col(height), col(plan_duration)
    S = np.maximum(W, H)
    c = np.tile(np.concatenate([(W - 1) / 2.0, (H - 1) / 2.0], axis=1), n2 // 2)
    parts = [
        np.clip((s - ref) / (TRACK_SCALE * S), -CLIP, CLIP),
        np.clip((s - des) / S, -3.0, 3.0),
        np.clip((s - c) / S, -2.0, 2.0),
        np.clip(T * vel / S, -CLIP, CLIP),
        np.clip(f("reference_depth"), 0.0, DEPTH_CLIP),
        f("phase"),
        f("visible"),
    ]
    if v2:
        e_rms = np.maximum(goal_rms_px(s, des), E_FLOOR)[:, None]
        parts += [(s - des) / e_rms, np.clip(np.log10(e_rms) / 2.0, -1.5, 2.0)]
    if extra is not None:
        parts.append(np.asarray(extra, dtype=np.float64).reshape(B, -1))
    return np.concatenate(parts, axis=1).astype(np.float32)
