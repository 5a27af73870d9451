"""Catadioptric planner speed: 100 points (60 on the plane, 40 off) and 20 conics over 1,000 instants.

``run()`` returns a dict of figures (``vs-perf`` calls it); ``python -m
benchmarks.perf.catadioptric`` prints it as JSON. Figures are the best of a
few repeats (``time.perf_counter``), on exact data from a random parabolic
(xi = 1) scene with a 150° rotation. Side by side, the per-instant baseline a
user would write without the closed form: for each instant build the pose
with scipy's Rotation, project the (known!) 3D points and line end points and
rebuild each line's conic, differentiating the points by central differences.
"""

from __future__ import annotations


import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.perf.timing import best_time
from vs_env.cameras import UnifiedCamera
from vs_env.planning import catadioptric_scenes as scenes
from vs_env.planning import plan_image_path
from vs_env._json import dumps_json

__all__ = ["run"]


def run(n_plane: int = 60, n_off: int = 40, n_conics: int = 20, n_instants: int = 1000, xi: float = 1.0, seed: int = 0) -> dict:
    sc = scenes.random_scene(np.random.default_rng(seed), xi, n_plane=n_plane, n_off=n_off, n_lines=n_conics,
                             angle=(150.0, 150.0), tilt=0.1, translation=0.2)
    cam = UnifiedCamera(sc.K, xi, 1024, 768)
    x0, xs, P = sc.pixels(0.0), sc.pixels(1.0), sc.on_plane
    C0, Cs = sc.conics(0.0, cam), sc.conics(1.0, cam)
    t = np.linspace(0.0, 1.0, n_instants)

    def plan():
        return plan_image_path(x0, xs, cam, on_plane=P, initial_conics=C0, desired_conics=Cs)

    def plan_and_evaluate():
        path = plan()
        path.points(t)
        path.point_velocities(t)
        path.conics(t)
        path.depth_ratios(t)

    path = plan()
    r0 = Rotation.from_matrix(sc.R0.T).as_rotvec()
    ends = sc.lines.reshape(-1, 3)

    def truth(q):
        R = sc.R0 @ Rotation.from_rotvec(q * r0).as_matrix()
        b = (1 - q) * sc.b0
        return scenes.project(sc.K, xi, sc.Xs @ R.T + b), ends @ R.T + b

    def per_sample():
        h = 1e-6
        for ti in t:
            q, dq = 3 * ti**2 - 2 * ti**3, 6 * ti - 6 * ti**2
            _, L = truth(q)
            L = L.reshape(-1, 2, 3)
            cam.project_line(L[:, 0], L[:, 1])
            (truth(q + h)[0] - truth(q - h)[0]) * (dq / (2 * h))

    qs = 3 * t**2 - 2 * t**3
    err = max(float(np.abs(path.points(ti) - truth(qi)[0]).max()) for ti, qi in zip(t[::50], qs[::50]))
    plan_only = best_time(plan)
    full = best_time(plan_and_evaluate)
    base = best_time(per_sample, repeat=3)
    return {
        "xi": xi,
        "points": n_plane + n_off,
        "conics": n_conics,
        "instants": n_instants,
        "plan_s": plan_only,
        "plan_and_evaluate_s": full,
        "evaluate_us_per_instant": 1e6 * (full - plan_only) / n_instants,
        "per_sample_scipy_loop_s": base,
        "speedup": base / full,
        "max_error_vs_ground_truth_px": err,
    }


if __name__ == "__main__":
    print(dumps_json(run(), indent=2))
