"""Oracles for the rendered catadioptric images (independent of vs_env's renderer and detector).

The unified projection and lift are written out in numpy from the model
(X_s = X/|X|, m = (x_s, y_s)/(z_s + xi), x = K m; the lift solves |X_s| = 1 for
X_s = (lam x, lam y, lam - xi)). ``disc_coverage`` is an exact, supersampled
image of a 3D disc: each sub-pixel ray is intersected with the disc's plane.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vs_env.cameras import UnifiedCamera, intrinsics
from vs_env.sim.targets import BOARD_THICKNESS

#: The board's centre on the table, as the arm envs place it (its front face above the table top).
TARGET_POSITION = (0.40, 0.0, BOARD_THICKNESS)


def env_camera(width=640, height=480, xi=0.8, fov_deg=120.0) -> UnifiedCamera:
    """The env's default unified camera: a ray at fov/2 from the axis reaches the top and bottom borders."""
    half = np.radians(fov_deg) / 2
    f = 0.5 * height * (np.cos(half) + xi) / np.sin(half)
    return UnifiedCamera(intrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5), xi, width, height)


def project(K, xi, X):
    Xs = X / np.linalg.norm(X, axis=-1, keepdims=True)
    m = Xs[..., :2] / (Xs[..., 2] + xi)[..., None]
    return m @ K[:2, :2].T + K[:2, 2]


def lift(K, xi, uv):
    m = np.linalg.solve(K, np.c_[uv, np.ones(len(uv))].T).T
    r2 = m[:, 0] ** 2 + m[:, 1] ** 2
    # |(lam x, lam y, lam - xi)| = 1  <=>  (1 + r2) lam^2 - 2 xi lam + xi^2 - 1 = 0, the root with lam > 0.
    a, b, c = 1 + r2, -2 * xi, xi**2 - 1
    lam = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    return np.stack([lam * m[:, 0], lam * m[:, 1], lam - xi], axis=1)


def scene(target):
    """A PyBullet scene with ``target`` (a vs_env Target) on the table, as the arm envs build it."""
    from vs_env.sim.pybullet_sim import PyBullet
    from vs_env.sim.targets import build_table, build_target_body

    sim = PyBullet()
    wMo = np.eye(4)
    wMo[:3, 3] = TARGET_POSITION
    build_target_body(sim, target, wMo)
    build_table(sim)
    return sim, wMo


def camera_poses(rng, camera, target, wMo, n, max_off_axis_deg=70.0, margin_px=10.0):
    """``n`` camera poses wMc that see every feature of ``target``, from the env's desired-pose sampler
    turned about the camera centre by up to ``max_off_axis_deg`` (so the target also sits near the rim)."""
    from vs_env.envs.scenarios import ScenarioConfig, sample_desired
    from vs_env.geometry.se3 import inverse_pose

    cfg = ScenarioConfig(depth_range=(0.3, 0.55))
    ends = target.line_ends.reshape(-1, 3)
    poses = []
    while len(poses) < n:
        oMc = inverse_pose(sample_desired(rng, cfg))
        axis = np.r_[rng.normal(size=2), 0.0]
        turn = Rotation.from_rotvec(np.radians(rng.uniform(0, max_off_axis_deg)) * axis / np.linalg.norm(axis))
        oMc[:3, :3] = oMc[:3, :3] @ turn.as_matrix()
        wMc = wMo @ oMc
        X = to_camera(wMc, wMo, np.vstack([target.points, ends]))
        uv = project(camera.K, camera.xi, X)
        if np.all((uv >= margin_px) & (uv <= [camera.width - 1 - margin_px, camera.height - 1 - margin_px])):
            poses.append(wMc)
    return poses


def to_camera(wMc, wMo, X_o):
    X_w = X_o @ wMo[:3, :3].T + wMo[:3, 3]
    return (X_w - wMc[:3, 3]) @ wMc[:3, :3]


def sampson(C, uv):
    """Sampson distance (px) of pixels to the conic C: |x^T C x| / (2 |(C x)_{1,2}|)."""
    x = np.c_[uv, np.ones(len(uv))]
    Cx = x @ C.T
    return np.abs(np.einsum("ij,ij->i", x, Cx)) / (2 * np.linalg.norm(Cx[:, :2], axis=1))


def disc_coverage(K, xi, width, height, centre, normal, radius, sub=8):
    """(H, W) fraction of each pixel covered by the image of a 3D disc (camera frame), ``sub x sub`` rays per pixel.

    Only a window around the disc's projected rim is traced.
    """
    centre, normal = np.asarray(centre, float), np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    phi = np.linspace(0, 2 * np.pi, 256)
    rim = project(K, xi, centre + radius * (np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2)))
    lo = np.maximum(np.floor(rim.min(axis=0)) - 2, 0).astype(int)
    hi = np.minimum(np.ceil(rim.max(axis=0)) + 2, [width - 1, height - 1]).astype(int)
    us, vs = np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1)
    offs = (np.arange(sub) + 0.5) / sub - 0.5
    U, V, dU, dV = np.meshgrid(us, vs, offs, offs, indexing="ij")
    uv = np.stack([(U + dU).ravel(), (V + dV).ravel()], axis=1)
    Xs = lift(K, xi, uv)
    den = Xs @ normal
    t = np.where(np.abs(den) > 1e-12, (centre @ normal) / np.where(np.abs(den) > 1e-12, den, 1.0), -1.0)
    P = t[:, None] * Xs
    inside = (t > 0) & (np.linalg.norm(P - centre, axis=1) <= radius)
    cov = np.zeros((height, width))
    cov[vs[0]: vs[-1] + 1, us[0]: us[-1] + 1] = inside.reshape(len(us), len(vs), sub * sub).mean(axis=2).T
    return cov
