"""``render()`` of the env: the camera's image with the features and the plan drawn on it, beside an external view.

The camera image is TinyRenderer's for a pinhole camera, and for a unified camera the
cube map remapped through the unified model (:class:`~vs_env.sim.omni_rendering.OmniRenderer`),
with the planned conics of the current step drawn where ``x^T C x`` changes sign.
"""

from __future__ import annotations

import numpy as np

from vs_env.sim.rendering import annotate, look_at, render_camera

__all__ = ["render_rgb", "draw_conics"]


def render_rgb(camera, omni_renderer, sim, camera_sim, robot, wMo, target, features, reference_rows, k, desired, visible,
               conics=None):
    """(H, 2W, 3) uint8: the annotated camera image, then the scene seen from outside.

    ``reference_rows`` (n+1, N, 2) is the planned reference and ``k`` the current step;
    ``conics`` (n+1, M, 3, 3), for a unified camera, the planned line conics.
    """
    W, H = camera.width, camera.height
    wMc = robot.wMc
    if omni_renderer is not None:
        cam_img = omni_renderer.render(camera_sim, wMc)
    else:
        cam_img = render_camera(camera_sim, camera.K, W, H, wMc)
    n = len(reference_rows) - 1
    if conics is not None:
        cam_img = draw_conics(cam_img, conics[min(k, n)], omni_renderer.mask if omni_renderer is not None else None)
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


def draw_conics(img: np.ndarray, conics, mask=None, colour=(255, 255, 0)) -> np.ndarray:
    """Paint the pixels where the sign of ``x^T C x`` (x = [u, v, 1]) changes to a neighbour's, for each conic."""
    img = img.copy()
    H, W = img.shape[:2]
    v, u = np.mgrid[0:H, 0:W].astype(float)
    for C in np.asarray(conics, float):
        f = C[0, 0] * u * u + 2 * C[0, 1] * u * v + 2 * C[0, 2] * u + C[1, 1] * v * v + 2 * C[1, 2] * v + C[2, 2]
        s = f > 0
        edge = np.zeros((H, W), bool)
        edge[:, 1:] |= s[:, 1:] != s[:, :-1]
        edge[1:, :] |= s[1:, :] != s[:-1, :]
        if mask is not None:
            edge &= mask
        img[edge] = colour
    return img
