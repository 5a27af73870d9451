"""Batched planner speed: B episodes planned and evaluated at once, against ``plan_image_path`` per episode.

A vector env resets many episodes at once; the question is whether a reset costs less
than an env step. Both planners run in the same process on the same random scenes
(FreeCamera-like: one K, plane points seen from random poses), each episode evaluated
over the plan's instants (points, velocities, depth ratios). Also reported: the share of
rows the batched planner hands to the scalar one (see ``vs_env.planning.batch``), on these
scenes and on harder ones (off-plane points, 0.5 px noise, 30% wrong K-hat).

Also, ``catadioptric()``: the batched unified-camera planner
(``plan_catadioptric_paths_batch``) against ``plan_image_path`` per episode, on random
parabolic-mirror scenes (6 plane points, 4 off the plane).

    python -m benchmarks.perf.planner_batch [--batch 1024] [--points 4] [--instants 401] [--catadioptric]
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.perf.timing import best_time
from vs_env.cameras import PinholeCamera, UnifiedCamera
from vs_env.planning import PlanningError, plan_image_path
from vs_env.planning import catadioptric_scenes
from vs_env.planning.batch import plan_image_paths_batch
from vs_env.planning.catadioptric_batch import plan_catadioptric_paths_batch

from vs_env.planning.scenes import batch_images, random_K, random_scene
from vs_env._json import dumps_json


def _scenes(rng, batch, n_plane, n_off, K=None):
    return [random_scene(rng, n_plane=n_plane, n_off=n_off, K=random_K(rng) if K is None else K) for _ in range(batch)]


def fallback_share(batch: int = 512, seed: int = 1) -> dict:
    """Rows planned by the scalar planner, per scene family (agreement 1e-9 px and unbounded)."""
    out = {}
    families = {
        "plane4_exact": dict(n_plane=4, n_off=0, noise=0.0, wrong_K=0.0),
        "plane4_noise0.5px": dict(n_plane=4, n_off=0, noise=0.5, wrong_K=0.0),
        "plane6_off4_noise0.5px_wrongK30%": dict(n_plane=6, n_off=4, noise=0.5, wrong_K=0.3),
    }
    for name, f in families.items():
        rng = np.random.default_rng(seed)
        K = random_K(rng)
        scenes = _scenes(rng, batch, f["n_plane"], f["n_off"], K)
        x0, xs = batch_images(scenes, f["noise"], rng)
        K_hat = np.broadcast_to(K, (batch, 3, 3)).copy()
        if f["wrong_K"]:
            K_hat[:, [0, 1, 0, 1], [0, 1, 2, 2]] *= 1.0 + f["wrong_K"] * rng.uniform(-1, 1, (batch, 4))
        row = {}
        for label, agreement in (("agreement_1e-9px", 1e-9), ("agreement_inf", float("inf"))):
            bp = plan_image_paths_batch(x0, xs, K_hat, scenes[0].on_plane, agreement_px=agreement)
            row[label] = {"fallback_rows": int(len(bp.fallback_rows)), "fallback_share": len(bp.fallback_rows) / batch,
                          "refused_rows": int((~bp.ok).sum())}
        out[name] = row
    return out


def _scalar_plans(x0, xs, cam, on, t) -> None:
    """The scalar baseline, one episode at a time: plan, then points, velocities and depth ratios at t."""
    for x0_b, xs_b in zip(x0, xs):
        try:
            p = plan_image_path(x0_b, xs_b, cam, on_plane=on)
        except (PlanningError, ValueError):
            continue
        p.points(t)
        p.point_velocities(t)
        p.depth_ratios(t)


def run(batch: int = 1024, n_points: int = 4, n_instants: int = 401, n_scalar: int = 64, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    K = random_K(rng, skew=False)
    scenes = _scenes(rng, batch, n_points, 0, K)
    x0, xs = batch_images(scenes)
    on = scenes[0].on_plane
    t = np.linspace(0.0, 1.0, n_instants)
    cam = PinholeCamera(K)

    def scalar():
        _scalar_plans(x0[:n_scalar], xs[:n_scalar], cam, on, t)

    def scalar_plan():
        for b in range(n_scalar):
            try:
                plan_image_path(x0[b], xs[b], cam, on_plane=on)
            except (PlanningError, ValueError):
                continue

    def batched():
        plan_image_paths_batch(x0, xs, K, on).evaluate(t)

    bp = plan_image_paths_batch(x0, xs, K, on)
    t_step = np.full((batch, 1), 0.37)
    us = 1e6
    res = {
        "batch": batch,
        "points": n_points,
        "instants": n_instants,
        "scalar_plan_and_evaluate_us_per_env": best_time(scalar, repeat=3) * us / n_scalar,
        "scalar_plan_us_per_env": best_time(scalar_plan, repeat=3) * us / n_scalar,
        "batched_plan_and_evaluate_us_per_env": best_time(batched, repeat=3) * us / batch,
        "batched_plan_us_per_env": best_time(lambda: plan_image_paths_batch(x0, xs, K, on), repeat=3) * us / batch,
        "batched_plan_unbounded_agreement_us_per_env": best_time(
            lambda: plan_image_paths_batch(x0, xs, K, on, agreement_px=float("inf")), repeat=3) * us / batch,
        "batched_evaluate_us_per_env": best_time(lambda: bp.evaluate(t), repeat=3) * us / batch,
        "batched_evaluate_one_instant_us_per_env": best_time(lambda: bp.evaluate(t_step), repeat=5) * us / batch,
        "fallback_rows": int(len(bp.fallback_rows)),
        "refused_rows": int((~bp.ok).sum()),
    }
    res["speedup_plan_and_evaluate"] = res["scalar_plan_and_evaluate_us_per_env"] / res["batched_plan_and_evaluate_us_per_env"]
    res["speedup_plan"] = res["scalar_plan_us_per_env"] / res["batched_plan_us_per_env"]
    return res


def catadioptric(batch: int = 256, n_instants: int = 401, n_scalar: int = 32, xi: float = 1.0, seed: int = 0) -> dict:
    """Per-episode cost of the batched unified-camera planner against the scalar one, same run, same scenes."""
    rng = np.random.default_rng(seed)
    K = catadioptric_scenes.random_K(rng)
    scenes = [catadioptric_scenes.random_scene(rng, xi, K=K, n_plane=6, n_off=4) for _ in range(batch)]
    x0 = np.stack([s.pixels(0.0) for s in scenes])
    xs = np.stack([s.pixels(1.0) for s in scenes])
    on = scenes[0].on_plane
    t = np.linspace(0.0, 1.0, n_instants)
    cam = UnifiedCamera(K, xi)

    def scalar():
        _scalar_plans(x0[:n_scalar], xs[:n_scalar], cam, on, t)

    def batched():
        plan_catadioptric_paths_batch(x0, xs, K, xi, on).evaluate(t)

    bp = plan_catadioptric_paths_batch(x0, xs, K, xi, on)
    us = 1e6
    res = {
        "batch": batch, "instants": n_instants, "xi": xi,
        "scalar_plan_and_evaluate_us_per_env": best_time(scalar, repeat=3) * us / n_scalar,
        "batched_plan_and_evaluate_us_per_env": best_time(batched, repeat=3) * us / batch,
        "batched_plan_us_per_env": best_time(lambda: plan_catadioptric_paths_batch(x0, xs, K, xi, on), repeat=3) * us / batch,
        "fallback_rows": int(len(bp.fallback_rows)),
        "refused_rows": int((~bp.ok).sum()),
    }
    res["speedup_plan_and_evaluate"] = res["scalar_plan_and_evaluate_us_per_env"] / res["batched_plan_and_evaluate_us_per_env"]
    return res


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--points", type=int, default=4)
    ap.add_argument("--instants", type=int, default=401)
    ap.add_argument("--scalar-episodes", type=int, default=64)
    ap.add_argument("--no-fallback-share", action="store_true", help="skip the fallback-share families")
    ap.add_argument("--catadioptric", action="store_true", help="also the batched unified-camera planner")
    a = ap.parse_args(argv)
    out = {"speed": run(a.batch, a.points, a.instants, a.scalar_episodes)}
    if a.catadioptric:
        out["catadioptric"] = catadioptric()
    if not a.no_fallback_share:
        out["fallback"] = fallback_share()
    print(dumps_json(out, indent=2))


if __name__ == "__main__":
    main()
