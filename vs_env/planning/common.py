"""What the perspective and the catadioptric planners share: motions, errors, input checks.

Both planners sit on this module and neither imports the other;
:func:`vs_env.planning.planner.plan_image_path` dispatches between them.
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points, check_choice
from vs_env.planning.timing import TIMING_LAWS

__all__ = ["MOTIONS", "PlanningError", "CHECK_INSTANTS", "check_plan_inputs"]

#: Prop. 3 (general motion), Prop. 1 (pure rotation), Prop. 2 (pure translation).
MOTIONS = ("general", "rotation", "translation")

#: A planned path is checked on this many evenly spaced instants of [0, 1] for points that
#: leave the camera's field of view (behind a pinhole camera, outside a mirror's cone).
CHECK_INSTANTS = 201


class PlanningError(ValueError):
    """The images admit no valid plan (e.g. a planned point would pass behind the camera)."""


def check_plan_inputs(initial, desired, on_plane, motion, timing):
    """Validated ``(x0, x_star, on_plane)`` of a planner call: (N, 2), (N, 2) and an (N,) bool mask.

    ``on_plane=None`` means every point is on the reference plane.
    """
    check_choice(motion, MOTIONS, "motion")
    check_choice(timing, tuple(TIMING_LAWS), "timing law")
    x0 = as_points(initial, 2, "initial points")
    xs = as_points(desired, 2, "desired points")
    if x0.shape != xs.shape:
        raise ValueError(f"initial and desired points differ in shape: {x0.shape} vs {xs.shape}")
    n = len(x0)
    if on_plane is None:
        return x0, xs, np.ones(n, dtype=bool)
    mask = np.asarray(on_plane)
    if mask.shape != (n,):
        raise ValueError(f"on_plane must be a (N,) bool mask with N = {n} points, got shape {mask.shape}")
    return x0, xs, mask.astype(bool)
