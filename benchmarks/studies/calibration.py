"""The calibration-error study of Mezouar & Chaumette's Section 7.2, done honestly.

The paper claims that the Prop. 3 path does not depend on K-hat. It does
(docs/math.md §Proposition 3): the end points stay exact, the middle moves. For
random 60-120° motions with translation, this plans each scene with the true K
and with a wrong K-hat, and reports the deviation of the planned mid-path
points (t in [0.25, 0.75]) from the true-K plan.

    python -m benchmarks.studies.calibration [--scenes 200] [--out DIR]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from scipy import stats

from benchmarks.report.stats import wilson_interval
from vs_env.cameras import PinholeCamera
from vs_env.planning import plan_image_path
from vs_env.planning.scenes import random_scene
from vs_env._json import dump_json

#: (label, relative errors on fx, fy, cx, cy)
CASES = [
    ("+50% on all", (0.5, 0.5, 0.5, 0.5)),
    ("+50% / -50% on the two axes", (0.5, -0.5, 0.5, -0.5)),
    ("+90% on all", (0.9, 0.9, 0.9, 0.9)),
    ("+90% / -90% on the two axes", (0.9, -0.9, 0.9, -0.9)),
]


def wrong_K(K, rel):
    Kh = K.copy()
    for (i, j), r in zip([(0, 0), (1, 1), (0, 2), (1, 2)], rel):
        Kh[i, j] *= 1.0 + r
    return Kh


def run(n_scenes: int = 200, seed: int = 0) -> dict:
    t_mid = np.linspace(0.25, 0.75, 11)
    out = {}
    for label, rel in CASES:
        devs, refused, ends = [], 0, []
        for k in range(n_scenes):
            sc = random_scene(np.random.default_rng([seed, k]), angle_range=(60, 120))
            true = plan_image_path(sc.initial, sc.desired, PinholeCamera(sc.K), on_plane=sc.on_plane)
            try:
                path = plan_image_path(sc.initial, sc.desired, PinholeCamera(wrong_K(sc.K, rel)), on_plane=sc.on_plane)
            except ValueError:
                refused += 1  # the wrong K-hat has no consistent plan (a point behind a camera)
                continue
            devs.append(np.linalg.norm(path.points(t_mid) - true.points(t_mid), axis=-1).ravel())
            ends.append(max(np.abs(path.points(0.0) - sc.initial).max(), np.abs(path.points(1.0) - sc.desired).max()))
        d = np.concatenate(devs) if devs else np.array([np.nan])
        lo, hi = wilson_interval(refused, n_scenes)
        out[label] = {
            "scenes": n_scenes,
            "refused": refused,
            "refused_ci": [lo, hi],
            "median_px": float(np.median(d)),
            "median_ci_px": scene_bootstrap_interval(devs, 50, seed),
            "p90_px": float(np.percentile(d, 90)),
            "p90_ci_px": scene_bootstrap_interval(devs, 90, seed),
            "max_px": float(d.max()),
            "end_point_error_px": float(max(ends)) if ends else float("nan"),
        }
    return out


def scene_bootstrap_interval(per_scene: list, q: float, seed: int = 0, n_resamples: int = 2000) -> list:
    """95% percentile-bootstrap interval of the pooled ``q``-th percentile, resampling whole scenes.

    The deviations of one scene (its points at 11 instants) are not independent of each other;
    the scenes are. So the bootstrap draws scenes with replacement and pools their deviations
    (a cluster bootstrap, on scipy.stats.bootstrap).
    """
    if len(per_scene) < 2:
        return [float("nan"), float("nan")]
    sizes = {len(d) for d in per_scene}
    D = np.stack(per_scene) if len(sizes) == 1 else None
    if D is None:
        raise ValueError("every scene must give the same number of deviations")

    def stat(idx, axis=-1):
        return np.percentile(D[idx.astype(int)].reshape(idx.shape[:-1] + (-1,)), q, axis=-1)

    res = stats.bootstrap((np.arange(len(D), dtype=float),), stat, n_resamples=n_resamples, method="percentile",
                          vectorized=True, batch=100, random_state=np.random.default_rng(seed))
    return [float(res.confidence_interval.low), float(res.confidence_interval.high)]


def to_markdown(res: dict) -> str:
    lines = [
        "| error in K-hat | median deviation (px) [95% CI] | 90th percentile (px) [95% CI] | max (px) | end-point error (px) "
        "| plans refused [95% CI] |",
        "|---|---|---|---|---|---|",
    ]
    for label, r in res.items():
        (m0, m1), (p0, p1), (r0, r1) = r["median_ci_px"], r["p90_ci_px"], r["refused_ci"]
        lines.append(
            f"| {label} | {r['median_px']:.1f} [{m0:.1f}, {m1:.1f}] | {r['p90_px']:.1f} [{p0:.1f}, {p1:.1f}] | "
            f"{r['max_px']:.0f} | {r['end_point_error_px']:.1e} | {r['refused']}/{r['scenes']} "
            f"[{100 * r0:.0f}%, {100 * r1:.0f}%] |"
        )
    lines += ["", "Intervals: the median and the 90th percentile by a bootstrap over scenes (2,000 resamples of the "
              "200 scenes, each scene's deviations pooled); the refusals by Wilson's score interval."]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    res = run(a.scenes, a.seed)
    md = to_markdown(res)
    print(md)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "calibration_study.json"), "w") as f:
            dump_json(res, f, indent=2)
        with open(os.path.join(a.out, "calibration_study.md"), "w") as f:
            f.write(md + "\n")


if __name__ == "__main__":
    main()
