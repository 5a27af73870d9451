"""How the catadioptric plan reacts to a wrong K-hat or xi-hat (a finding, not in the seed).

For random scenes (60-170° rotations about an axis near the optical axis,
translation, points at Z < 0; ``vs_env.planning.catadioptric_scenes``) this plans with
a wrong camera estimate and compares the planned points with the true
projections along the true pose path:

* ``t1_max_px``: the end point t = 1 is exact under any estimate (H(1) = I, and
  lifting then reprojecting with the same model is the identity);
* ``t0_max_px``: the start point is *not* exact, unlike the pinhole planner's:
  lifting with a wrong model is non-linear, so the lifted plane points obey no
  exact homography (median over scenes of the worst point);
* ``mid_median_px``: the median deviation at t = 0.5;
* ``refused``: plans refused (ValueError/PlanningError) out of the scenes.

    python -m benchmarks.studies.calibration_catadioptric [--scenes 60]
"""

from __future__ import annotations

import argparse

import numpy as np

from vs_env.cameras import UnifiedCamera
from vs_env.planning import catadioptric_scenes as scenes
from vs_env.planning import plan_image_path
from vs_env._json import dumps_json

#: (label, relative error on fx and fy, error on cx and cy in pixels, error on xi)
CASES = [
    ("fx, fy +10%", 0.10, 0.0, 0.0),
    ("fx, fy +30%", 0.30, 0.0, 0.0),
    ("cx, cy +10 px", 0.0, 10.0, 0.0),
    ("xi - 0.05", 0.0, 0.0, -0.05),
    ("xi - 0.2", 0.0, 0.0, -0.2),
]


def run(n_scenes: int = 60, seed: int = 0) -> dict:
    t = np.array([0.0, 0.5, 1.0])
    out = {}
    for label, df, dc, dxi in CASES:
        t0, mid, t1, refused = [], [], [], 0
        for k in range(n_scenes):
            xi = (0.8, 1.0)[k % 2]
            sc = scenes.random_scene(np.random.default_rng([seed, k]), xi)
            K_hat = sc.K * np.array([[1 + df, 1, 1], [1, 1 + df, 1], [1, 1, 1]]) + np.array([[0, 0, dc], [0, 0, dc], [0, 0, 0]])
            cam = UnifiedCamera(K_hat, float(np.clip(xi + dxi, 0.0, 1.0)), 1024, 768)
            try:
                path = plan_image_path(sc.pixels(0.0), sc.pixels(1.0), cam, on_plane=sc.on_plane)
            except ValueError:
                refused += 1
                continue
            X = np.array([sc.X(q) for q in scenes.q_of(t, "min_acceleration")])
            e = np.linalg.norm(path.points(t) - scenes.project(sc.K, xi, X), axis=-1)
            t0.append(e[0].max())
            mid.append(np.median(e[1]))
            t1.append(e[2].max())
        out[label] = {
            "t0_max_px": float(np.median(t0)),
            "mid_median_px": float(np.median(mid)),
            "t1_max_px": float(np.max(t1)),
            "refused": refused,
            "scenes": n_scenes,
        }
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=60)
    print(dumps_json(run(ap.parse_args().scenes), indent=2))
