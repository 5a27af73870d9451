"""``render()`` of the env: the camera's image with the features and the plan drawn on it, beside an external view.

The camera image is TinyRenderer's for a pinhole camera. PyBullet renders
perspective images only, so a unified camera's half is a drawn sketch: the
board's outline sampled and projected with the unified model (straight edges
bend), the bars as conic arcs and the discs in their colours.
"""

from __future__ import annotations

import numpy as np

from vs_env.sim.rendering import annotate, look_at, render_camera
from vs_env.sim.targets import BOARD_HALF

__all__ = ["render_rgb", "sketch_unified_image"]


def render_rgb(camera, unified: bool, sim, camera_sim, robot, wMo, target, features, reference_rows, k, desired, visible):
    """(H, 2W, 3) uint8: the annotated camera image, then the scene seen from outside.

    ``reference_rows`` (n+1, N, 2) is the planned reference; ``k`` the current step.
    """
    W, H = camera.width, camera.height
    wMc = robot.wMc
    cam_img = sketch_unified_image(camera, wMo, target, wMc) if unified else render_camera(camera_sim, camera.K, W, H, wMc)
    n = len(reference_rows) - 1
    traj = reference_rows[:: max(1, n // 50)]
    img = annotate(cam_img, features, reference_rows[min(k, n)], desired, traj, visible)
    if "camera_marker" not in sim.bodies:
        sim.create_box("camera_marker", (0.02, 0.015, 0.01), wMc, rgba=(0.1, 0.1, 0.1, 1.0), collision=False)
    else:
        sim.set_base_pose("camera_marker", wMc)
    centre = wMo[:3, 3]
    ext_K = np.array([[0.9 * W, 0.0, W / 2 - 0.5], [0.0, 0.9 * W, H / 2 - 0.5], [0.0, 0.0, 1.0]])
    eye = centre + np.asarray(robot.view_offset, float)
    ext = render_camera(sim, ext_K, W, H, look_at(eye, centre + np.array([0.0, 0.0, 0.2])))
    return np.concatenate([img, ext], axis=1)


def sketch_unified_image(camera, wMo, target, wMc) -> np.ndarray:
    """A drawn stand-in for the catadioptric image (board outline, bars and discs through the unified model)."""
    import cv2

    W, H = camera.width, camera.height
    img = np.full((H, W, 3), 60, np.uint8)

    def to_camera(X_o):
        X_w = X_o @ wMo[:3, :3].T + wMo[:3, 3]
        return (X_w - wMc[:3, 3]) @ wMc[:3, :3]

    s = np.linspace(-1.0, 1.0, 41) * BOARD_HALF
    edges = [np.stack([s, np.full_like(s, y), np.zeros_like(s)], axis=1) for y in (-BOARD_HALF, BOARD_HALF)]
    edges += [np.stack([np.full_like(s, x), s, np.zeros_like(s)], axis=1) for x in (-BOARD_HALF, BOARD_HALF)]
    edges += [A + np.linspace(0.0, 1.0, 21)[:, None] * (B - A) for A, B in target.line_ends]
    grey = (200, 200, 200)
    colours = [grey] * 4 + [tuple(int(255 * c) for c in rgba[:3]) for rgba in target.rgba[target.n_points:]]
    for pts, colour in zip(edges, colours):
        uv, vis = camera.project_masked(to_camera(pts))
        for a, b, ok in zip(uv[:-1], uv[1:], vis[:-1] & vis[1:]):
            if ok:
                cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), colour, 1 if colour == grey else 2)
    uv, vis = camera.project_masked(to_camera(target.points))
    for (u, v), ok, rgba in zip(uv, vis, target.rgba[: target.n_points]):
        if ok:
            cv2.circle(img, (int(u), int(v)), 3, tuple(int(255 * c) for c in rgba[:3]), -1)
    return img
