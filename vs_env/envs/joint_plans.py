"""Joint-aware plans on the arm (``joint_limits=True``): keep the planned camera path inside the arm's joint
limits and away from singularities, by choosing among variants of the plan checked through IK.

The image-space plan fixes the camera's path only up to what the images constrain; a retreat along the
optical axis (:class:`~vs_env.planning.constraints.RigidImagePath` with ``retreat`` delta: the camera backs
off by ``4 delta q (1 - q) d*`` at phase q, the ends untouched, the same family ``plan_within_limits`` uses for
visibility) moves the wrist through other joint configurations. The variants are the plan itself, then
retreats and advances ``delta`` of :data:`DELTAS` (units of d*, smallest ``|delta|`` first). Each variant's
camera path, anchored at the desired pose, is checked at ``n_ik`` instants by the arm's batched IK
(``plans_joints_ok``: within the joint limits and ``sigma_min >= 2 singular_threshold``, seeded at the initial
joints), all variants in one batch, and its image must stay ``margin_px`` inside the image. The first variant
that passes is the episode's plan; when none does the plan is kept as planned (``joints_ok`` False in the
reset info).
"""

from __future__ import annotations

import numpy as np

from vs_env.envs.reference import _camera_speeds, _in_image, plan_poses
from vs_env.planning.constraints import RigidImagePath

__all__ = ["DELTAS", "joint_aware_path"]

#: Retreats (> 0) and advances (< 0) along the optical axis tried, in units of d*, in order.
DELTAS = (0.0, 0.1, -0.1, 0.2, -0.2, 0.3, 0.4, 0.6, 0.8, 1.0)
#: Instants (phases in [0, 1]) at which a variant's image is checked against the margin.
_IMAGE_CHECKS = 41


def joint_aware_path(path, desired, robot, wMc_star, q_seed, d_star_hat: float, dt: float, margin_px: float,
                     camera, duration: float, n_ik: int = 11):
    """``(path, chosen delta or None)``: the first variant of the pinhole plan ``path`` (module docstring)
    whose camera path the arm follows; ``path`` itself (delta None) when none does or it cannot be rebuilt
    as a rigid path."""
    try:
        rigid = RigidImagePath.from_plan(path, desired, timing=path.timing, duration=duration)
    except ValueError:
        return path, None
    variants = [rigid.with_changes(retreat=float(d)) for d in DELTAS]
    phase = np.linspace(0.0, 1.0, max(n_ik, 2))
    paths = [v.camera_path(phase) for v in variants]
    R, b = np.stack([p[0] for p in paths]), np.stack([p[1] for p in paths])
    _, _, Rt, c = _camera_speeds(R, b, np.full(len(variants), float(d_star_hat)), dt)
    poses = plan_poses(Rt, c, np.broadcast_to(wMc_star, (len(variants), 4, 4)), n_ik)
    ok = robot.plans_joints_ok(poses, np.broadcast_to(np.asarray(q_seed, float), (len(variants), len(q_seed))))
    t = np.linspace(0.0, 1.0, _IMAGE_CHECKS)
    for k in np.flatnonzero(ok):
        if k == 0:
            return path, 0.0  # the plan as planned passes
        if _in_image(variants[k].points(t)[None], camera, margin_px)[0]:
            return variants[k], float(DELTAS[k])
    return path, None
