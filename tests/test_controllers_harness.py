"""A minimal free-flying camera, independent of ``vs_env.envs``, to test the controllers against.

The camera pose is integrated exactly (``oMc <- oMc @ twist_exp(T, dt)``) and
the features are analytic pinhole projections of the true 3D points with the
TRUE K; the plan is computed from the initial and desired pixels with the
ASSUMED camera, as the env does. Observations use the env's dict format. The
tests at the bottom check the harness itself against ground truth, so that the
controller tests built on it rest on a verified simulator.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import logm
from scipy.spatial.transform import Rotation

from vs_env.cameras import PinholeCamera, intrinsics
from vs_env.geometry import inverse_pose, make_pose, transform, twist_exp
from vs_env.planning import plan_image_path

K_TRUE = intrinsics(800.0, 800.0, 319.5, 239.5)
SQUARE4 = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])


def roll_pose(angle_deg: float, depth: float = 1.0, translation=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
    """cMo of a camera rotated by ``angle_deg`` about ``axis`` of the desired camera frame, then shifted."""
    cdMo = make_pose(np.eye(3), [0.0, 0.0, depth])
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    cMcd = make_pose(Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix(), translation)
    return cMcd @ cdMo, cdMo


class FreeCameraHarness:
    """Kinematic camera looking at ``points_o`` (object frame); observations as the env's dict.

    ``K_hat`` and ``d_star_hat`` are what the agent is told (reset info); the
    true K and the true points drive the images.
    """

    def __init__(self, points_o, cMo, cdMo, K=K_TRUE, K_hat=None, d_star_hat=None, dt=0.01, plan_duration=2.0,
                 action_scale=(10.0, 10.0, 10.0, 10.0, 10.0, 10.0), on_plane=None, min_depth=1e-3):
        self.P_o = np.asarray(points_o, float)
        self.n = len(self.P_o)
        self.cam = PinholeCamera(K, 640, 480)
        self.cam_hat = PinholeCamera(K if K_hat is None else K_hat, 640, 480)
        self.cdMo = np.asarray(cdMo, float)
        self.oMc = inverse_pose(np.asarray(cMo, float))
        self.on_plane = np.ones(self.n, bool) if on_plane is None else np.asarray(on_plane, bool)
        # Reference plane z = 0 of the object frame, seen from the desired camera: d* = n*^T X*.
        n_star = self.cdMo[:3, 2]
        self.d_star = abs(float(n_star @ self.cdMo[:3, 3]))
        self.d_star_hat = self.d_star if d_star_hat is None else float(d_star_hat)
        self.dt, self.T = float(dt), float(plan_duration)
        self.action_scale = np.asarray(action_scale, float)
        self.min_depth = min_depth
        self.s_star = self.cam.project(transform(self.cdMo, self.P_o))
        self.k = 0

    @property
    def cMo(self):
        return inverse_pose(self.oMc)

    def depths(self):
        return transform(self.cMo, self.P_o)[:, 2]

    def reset(self):
        s0 = self.cam.project(transform(self.cMo, self.P_o))
        self.path = plan_image_path(s0, self.s_star, self.cam_hat, on_plane=self.on_plane)
        self.k = 0
        info = {
            "assumed_camera": self.cam_hat,
            "d_star_hat": self.d_star_hat,
            "action_scale": self.action_scale.copy(),
            "dt": self.dt,
            "plan_duration": self.T,
            "on_plane": self.on_plane.copy(),
        }
        return self._obs(), info

    def _obs(self):
        phase = min(self.k * self.dt / self.T, 1.0)
        Z = self.depths()
        uv, vis = self.cam.project_masked(transform(self.cMo, self.P_o))
        vel = self.path.point_velocities(phase) / self.T if phase < 1.0 else np.zeros((self.n, 2))
        obs = {
            "features": uv.reshape(-1),
            "reference": self.path.points(phase).reshape(-1),
            "reference_velocity": vel.reshape(-1),
            "desired": self.s_star.reshape(-1),
            "reference_depth": self.d_star_hat * self.path.depth_ratios(phase),
            "phase": np.array([phase]),
            "visible": (vis & (Z > 0)).astype(float),
        }
        return {k: np.asarray(v, np.float32) for k, v in obs.items()}

    def step(self, action):
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        self.oMc = self.oMc @ twist_exp(a * self.action_scale, self.dt)
        self.k += 1
        obs = self._obs()
        Z = self.depths()
        s = transform(self.cMo, self.P_o)
        crashed = bool(Z.min() < self.min_depth)
        uv = self.cam.project_masked(s)[0]
        info = {
            "error_px": float(np.abs(uv - self.s_star).max()),
            "tracking_error_px": float(np.abs(uv - obs["reference"].reshape(-1, 2)).max()),
            "crashed": crashed,
            "depths": Z,
        }
        return obs, info


def run_episode(agent, harness, steps):
    """Run ``steps`` steps; returns a dict of histories (errors in px, depths in m)."""
    obs, info = harness.reset()
    agent.reset(obs, info)
    z0 = harness.depths().mean()
    err, track, zmax, crashed = [], [], z0, False
    for _ in range(steps):
        obs, info = harness.step(agent.act(obs))
        err.append(info["error_px"])
        track.append(info["tracking_error_px"])
        zmax = max(zmax, info["depths"].mean())
        if info["crashed"]:
            crashed = True
            break
    return {"error": np.array(err), "tracking": np.array(track), "retreat": zmax - z0, "crashed": crashed}


def max_retreat(agent, harness, steps):
    """Largest rise of the mean true point depth over ``steps`` steps (m): the camera retreat."""
    obs, info = harness.reset()
    agent.reset(obs, info)
    z0, zmax = harness.depths().mean(), 0.0
    for _ in range(steps):
        obs, _ = harness.step(agent.act(obs))
        zmax = max(zmax, harness.depths().mean() - z0)
    return zmax


# -- the harness itself, against ground truth ------------------------------------------------------


def test_harness_images_follow_the_plan_when_fed_the_planned_twist():
    """Feeding the exact camera twist of the plan makes the images equal the plan (ground-truth oracle).

    The plan's camera path (R(t), b(t)) gives the camera pose in F*; its finite
    increments, integrated with twist_exp, must reproduce the planned pixels.
    """
    cMo, cdMo = roll_pose(120.0, translation=(0.1, -0.05, 0.2), axis=(0.3, 0.2, 1.0))
    h = FreeCameraHarness(SQUARE4, cMo, cdMo, dt=0.01, plan_duration=1.0, action_scale=np.full(6, 100.0))
    h.reset()
    ts = np.linspace(0.0, 1.0, 101)
    R, b = h.path.camera_path(ts)
    cMcd = [make_pose(Ri, bi * h.d_star) for Ri, bi in zip(R, b)]
    worst = 0.0
    for k in range(100):
        # The body twist that carries the camera from pose k to pose k+1 in dt (exact log of the increment).
        inc = cMcd[k] @ inverse_pose(cMcd[k + 1])
        xi = np.real(logm(inc))
        twist = np.concatenate([xi[:3, 3], [xi[2, 1], xi[0, 2], xi[1, 0]]]) / h.dt
        obs, _ = h.step(twist / h.action_scale)
        worst = max(worst, np.abs(obs["features"] - obs["reference"]).max())
    assert worst < 1e-3  # float32 observations of ~500 px values carry ~3e-5 px rounding


def test_harness_pose_after_a_constant_twist_matches_closed_form():
    """A pure roll twist held for 1 s rotates the image about the principal point by that angle."""
    # Start 10 degrees off so that there is a plan; the image rotation is measured from the initial image.
    cMo, cdMo = roll_pose(10.0)
    h = FreeCameraHarness(SQUARE4, cMo, cdMo, dt=0.01, plan_duration=1.0, action_scale=np.full(6, 1.0))
    obs0, _ = h.reset()
    w = 0.5  # rad/s about the optical axis
    for _ in range(100):
        obs, _ = h.step(np.array([0, 0, 0, 0, 0, w]))
    # Camera rolls by +0.5 rad: points appear rotated by -0.5 rad about the principal point.
    c, s = np.cos(-0.5), np.sin(-0.5)
    d = obs0["features"].reshape(-1, 2).astype(float) - K_TRUE[:2, 2]
    expected = d @ np.array([[c, -s], [s, c]]).T + K_TRUE[:2, 2]
    assert np.allclose(obs["features"].reshape(-1, 2), expected, rtol=0, atol=2**4 * np.finfo(np.float32).eps * np.abs(expected).max())  # float32 observations


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-q"])
