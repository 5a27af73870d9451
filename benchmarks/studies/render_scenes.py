"""Camera poses and cameras for the renderer's figures and speed measurements (benchmarks/perf/render.py).

The board sits where the arms see it (``vs_env.envs.servo_env.ARM_TARGET_POSITION``); the unified
camera is the env's own default at another image size (``vs_env.envs.config.make_camera``).
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras import UnifiedCamera
from vs_env.envs.config import EnvConfig, make_camera
from vs_env.envs.servo_env import ARM_TARGET_POSITION
from vs_env.sim.rendering import look_at

__all__ = ["WMO", "poses", "unified_camera"]

WMO = np.eye(4)
WMO[:3, 3] = ARM_TARGET_POSITION


def poses(n: int, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) world poses of cameras looking at the board from above (0.25-0.45 m)."""
    rng = np.random.default_rng(seed)
    c = WMO[:3, 3]
    out = []
    for _ in range(n):
        up = rng.normal(size=3)
        up[2] = 0.0
        out.append(look_at(c + rng.uniform([-0.2, -0.2, 0.25], [0.2, 0.2, 0.45]), c + rng.uniform(-0.03, 0.03, 3), up=up))
    return np.array(out)


def unified_camera(width: int, height: int, xi: float = 0.8, fov_deg: float = 120.0) -> UnifiedCamera:
    """The env's default unified camera at another size: a ray at fov/2 on the image border."""
    return make_camera(EnvConfig.from_kwargs(robot="free", camera="unified", width=width, height=height, xi=xi,
                                             fov_deg=fov_deg))
