"""What a learned policy sees: the one preprocessing of observations, for training and for acting.

The training env (:class:`controllers.training_env.ServoPolicyEnv`) and
:class:`controllers.learned.LearnedAgent` both call :func:`policy_vector`, so
a policy acts on exactly the inputs it was trained on.

Observation (preprocessing ``"image-relative-v1"``, float32, N points; ``S = max(W, H)``
of the *assumed* camera, ``c`` its image centre ``((W - 1)/2, (H - 1)/2)``):

==========================  ======  ============================================================
block                       size    value
==========================  ======  ============================================================
tracking error              2N      ``clip((s - s*(t)) / (TRACK_SCALE S), -CLIP, CLIP)``
goal error                  2N      ``(s - s*(1)) / S``
current features            2N      ``(s - c) / S``
reference velocity          2N      ``clip(T ds*/dt / S, -CLIP, CLIP)`` with T = plan duration
reference depth             N       ``clip(d-hat* rho-hat_i(t), 0, DEPTH_CLIP)`` (m)
phase, visible              1 + N   as in the env
planner parts (residual)    12      :func:`controllers.residual.base_inputs`, given as ``extra``
==========================  ======  ============================================================

Pixels are divided by the image size so that one policy serves any resolution;
the tracking error gets a finer scale (``TRACK_SCALE S`` = 12.8 px at 640x480)
because it is small when the plan is followed, and that is where a residual
matters. Only observation entries and the reset info's assumed values are read,
never ``info["ground_truth"]``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["PREPROCESSING", "TRACK_SCALE", "CLIP", "DEPTH_CLIP", "policy_vector", "policy_space", "policy_size"]

PREPROCESSING = "image-relative-v1"
#: The tracking error is divided by TRACK_SCALE * max(W, H) (12.8 px at 640x480).
TRACK_SCALE = 0.02
#: Bound of the clipped blocks (tracking error, reference velocity).
CLIP = 10.0
#: Depths beyond this (m) are clipped: the desired distances are ~0.5 m.
DEPTH_CLIP = 3.0


def policy_size(n_points: int, residual: bool) -> int:
    """Length of :func:`policy_vector`: ``10N + 1 (+ 12)``."""
    return 10 * n_points + 1 + (12 if residual else 0)


def policy_space(n_points: int, residual: bool) -> spaces.Box:
    """The Box of :func:`policy_vector` (finite bounds from the clipping above)."""
    n = int(n_points)
    lo = np.concatenate([
        np.full(2 * n, -CLIP), np.full(2 * n, -3.0), np.full(2 * n, -2.0), np.full(2 * n, -CLIP),
        np.zeros(n), np.zeros(1), np.zeros(n), np.full(12 if residual else 0, -CLIP),
    ])
    hi = np.concatenate([
        np.full(2 * n, CLIP), np.full(2 * n, 3.0), np.full(2 * n, 2.0), np.full(2 * n, CLIP),
        np.full(n, DEPTH_CLIP), np.ones(1), np.ones(n), np.full(12 if residual else 0, CLIP),
    ])
    return spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)


def policy_vector(obs: dict, width: int, height: int, plan_duration: float, extra=None) -> np.ndarray:
    """The float32 policy input of one (unbatched) env observation (see the module table).

    ``width``, ``height`` and ``plan_duration`` come from the reset info
    (``assumed_camera``, ``plan_duration``). Computed in float64 from the
    observation's values, so the float32 env observation and the agent's
    float64 copy of it give identical vectors.
    """
    f = lambda k: np.asarray(obs[k], dtype=np.float64).reshape(-1)  # noqa: E731
    s, ref, vel, des = f("features"), f("reference"), f("reference_velocity"), f("desired")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(ref))):
        raise ValueError("the observation's features or reference hold NaN or inf; the policy needs finite pixels")
    S = float(max(width, height))
    c = np.tile([(width - 1) / 2.0, (height - 1) / 2.0], len(s) // 2)
    parts = [
        np.clip((s - ref) / (TRACK_SCALE * S), -CLIP, CLIP),
        np.clip((s - des) / S, -3.0, 3.0),
        np.clip((s - c) / S, -2.0, 2.0),
        np.clip(plan_duration * vel / S, -CLIP, CLIP),
        np.clip(f("reference_depth"), 0.0, DEPTH_CLIP),
        f("phase"),
        f("visible"),
    ]
    if extra is not None:
        parts.append(np.asarray(extra, dtype=np.float64).reshape(-1))
    return np.concatenate(parts).astype(np.float32)
