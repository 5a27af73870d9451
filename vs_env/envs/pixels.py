"""Pixel observations (``observation="pixels"``): the camera's image and the desired image in the observation.

The observation is the feature ``Dict`` of :mod:`vs_env.envs.observation` (``features``, ``reference``
= s*(t), ``reference_velocity``, ``desired``, depths, ... — what the analytic agents read) with two keys
added, in the layout SB3's ``CnnPolicy``/``MultiInputPolicy`` expect (channel last, uint8):

=================  =============  ================================================================
key                shape          content
=================  =============  ================================================================
``image``          (h, w, 3)      the camera's image at the current pose, ``Box(0, 255)`` uint8
``desired_image``  (h, w, 3)      the camera's image at the desired pose (rendered once per episode)
=================  =============  ================================================================

Both are drawn by :class:`~vs_env.sim.planar_renderer.PlanarSceneRenderer` from the TRUE camera
(its model, K and lens distortion) resampled to ``image_size`` (default 84x84; None: the camera's
own size), with ``image_supersample`` rays per pixel side (default 2, a box filter), the discs'
and bars' walls drawn (the bodies' geometry) and the table for the arms. The vector env draws the
whole batch in one call. A pose the renderer cannot draw (the camera not above the scene's highest
surface) gives a black image.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["PixelObservation", "IMAGE_KEYS"]

#: The keys a pixel observation adds.
IMAGE_KEYS = ("image", "desired_image")


class PixelObservation:
    """The image renderer of an env's pixel observation and the desired images of its B rows."""

    def __init__(self, cfg, camera, target, wMo, B: int):
        from vs_env.sim.planar_renderer import PlanarSceneRenderer

        size = cfg.image_size if cfg.image_size is not None else (camera.width, camera.height)
        self.renderer = PlanarSceneRenderer(camera, target, wMo, table=cfg.robot != "free", size=size,
                                            supersample=cfg.image_supersample, walls=True)
        self.width, self.height = self.renderer.width, self.renderer.height
        self.desired = np.zeros((B, self.height, self.width, 3), np.uint8)

    def space(self, feature_space: spaces.Dict) -> spaces.Dict:
        """The feature space with ``image`` and ``desired_image`` added."""
        img = spaces.Box(0, 255, (self.height, self.width, 3), np.uint8)
        return spaces.Dict({**feature_space.spaces, "image": img, "desired_image": img})

    def render(self, wMc: np.ndarray) -> np.ndarray:
        """(B, h, w, 3) uint8 images at the (B, 4, 4) world poses; black where the renderer cannot draw."""
        drawn = self.renderer.drawable(wMc)
        if drawn.all():
            return self.renderer.render(wMc)
        out = np.zeros((len(wMc), self.height, self.width, 3), np.uint8)
        if drawn.any():
            out[drawn] = self.renderer.render(wMc[drawn])
        return out

    def start(self, rows, wMc_star: np.ndarray) -> None:
        """Rows ``rows`` start episodes whose desired camera poses are ``wMc_star`` (len(rows), 4, 4)."""
        self.desired[np.asarray(rows)] = self.render(np.asarray(wMc_star, float))

    def add(self, obs: dict, wMc: np.ndarray, single: bool = False) -> dict:
        """``obs`` with the images at the (B, 4, 4) camera poses and the rows' desired images (copies)."""
        image = self.render(wMc)
        if single:
            return {**obs, "image": image[0], "desired_image": self.desired[0].copy()}
        return {**obs, "image": image, "desired_image": self.desired.copy()}
