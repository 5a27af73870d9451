"""Planner speed: 100 points (60 on the plane, 40 off), points and velocities at 1,000 instants.

Side by side in one run with the per-sample baseline a user would write without
the closed form: for each instant build the pose with scipy's Rotation and
project the (known!) 3D points, differentiating by central differences.

    python -m benchmarks.perf.planner
"""

from __future__ import annotations


import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.perf.timing import best_time
from vs_env.cameras import PinholeCamera
from vs_env.planning import plan_image_path
from vs_env.planning.scenes import random_scene
from vs_env._json import dumps_json


def run(n_plane: int = 60, n_off: int = 40, n_instants: int = 1000, seed: int = 0) -> dict:
    sc = random_scene(np.random.default_rng(seed), n_plane=n_plane, n_off=n_off)
    cam = PinholeCamera(sc.K)
    t = np.linspace(0.0, 1.0, n_instants)

    def planner():
        path = plan_image_path(sc.initial, sc.desired, cam, on_plane=sc.on_plane)
        path.points(t)
        path.point_velocities(t)

    r0 = Rotation.from_matrix(sc.R0.T).as_rotvec()
    K = sc.K

    def project(q):
        R = sc.R0 @ Rotation.from_rotvec(q * r0).as_matrix()
        X = sc.Xs @ R.T + (1 - q) * sc.b0
        return (X[:, :2] / X[:, 2:3]) @ K[:2, :2].T + K[:2, 2]

    def per_sample():
        h = 1e-6
        for ti in t:
            q = 3 * ti**2 - 2 * ti**3
            dq = 6 * ti - 6 * ti**2
            project(q)
            (project(q + h) - project(q - h)) * (dq / (2 * h))

    plan_only = best_time(lambda: plan_image_path(sc.initial, sc.desired, cam, on_plane=sc.on_plane))
    tp = best_time(planner)
    tb = best_time(per_sample, repeat=3)
    return {
        "points": n_plane + n_off,
        "instants": n_instants,
        "plan_s": plan_only,
        "plan_and_evaluate_s": tp,
        "per_sample_scipy_loop_s": tb,
        "speedup": tb / tp,
    }


if __name__ == "__main__":
    print(dumps_json(run(), indent=2))
