"""A rendered batch of the planar-scene renderer: pinhole, unified and distorted side by side.

Rows: three camera poses of the arm env's scene (the lines4 target on its table), one batch
per camera. Columns: (a) pinhole 320x240 (60 degrees), (b) unified 320x240 (xi = 0.8, 120
degrees), (c) the pinhole with barrel distortion k1 = -0.3, k2 = 0.08, (d) the 84x84 pixel
observation (pinhole, supersample 3). Detected features are drawn over each image: disc centres
(green circles; the sphere detector for the unified camera) on the analytic projections
(red crosses), and the bars (yellow: fitted lines, or the fitted great circles' conics).

    python -m benchmarks.figures.planar_render [--out docs/img/planar_render.png]
    python -m benchmarks.figures.planar_render --omni-loss [--out docs/img/omni_feature_loss.png]

``--omni-loss`` draws the frame at which planned-ibvs's episode 1 of ``omni-rendered@v2`` ends
``feature_lost`` (the suite's own seed and env): the full image, then a zoom on the discs with each
disc's detected pixels (colour masks) in today's cube-map rendering and in the planar renderer's.
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.perf_render import WMO, poses, unified_camera  # noqa: E402
from vs_env.cameras import PinholeCamera, fov_intrinsics  # noqa: E402
from vs_env.perception import ColourFeatureDetector, SphereFeatureDetector  # noqa: E402
from vs_env.sim.planar_renderer import PlanarSceneRenderer  # noqa: E402
from vs_env.sim.targets import make_target  # noqa: E402

DISTORTION = (-0.3, 0.08, 0.0, 0.0, 0.0)


def _analytic(camera, target, wMc):
    X = target.points @ WMO[:3, :3].T + WMO[:3, 3]
    return camera.project_masked((X - wMc[:3, 3]) @ wMc[:3, :3])


def _draw_line(ax, l, w, h):
    a, b, c = l
    if abs(b) > abs(a):
        x = np.array([-0.5, w - 0.5])
        ax.plot(x, -(a * x + c) / b, color="yellow", lw=0.8)
    else:
        y = np.array([-0.5, h - 0.5])
        ax.plot(-(b * y + c) / a, y, color="yellow", lw=0.8)


def _draw_conic(ax, C, w, h):
    u, v = np.meshgrid(np.linspace(-0.5, w - 0.5, 400), np.linspace(-0.5, h - 0.5, 300))
    X = np.stack([u, v, np.ones_like(u)], axis=-1)
    f = np.einsum("...i,ij,...j->...", X, C, X)
    ax.contour(u, v, f, levels=[0.0], colors="yellow", linewidths=0.8)


def _failing_frame(episode: int = 1):
    """(env, wMc, image) at the end of planned-ibvs's episode of omni-rendered@v2 (feature_lost)."""
    import gymnasium as gym

    import vs_env  # noqa: F401
    from benchmarks.runner import resolve_controllers
    from benchmarks.suites import get_suite

    suite = get_suite("omni-rendered@v2")
    env = gym.make(suite.env_id, **suite.env_kwargs)
    agent = resolve_controllers(["planned-ibvs"])[0].make()
    ep = suite.episodes(episode + 1)[episode]
    obs, info = env.reset(seed=ep.seed, options=ep.options)
    agent.reset(obs, info)
    while True:
        obs, _, term, trunc, info = env.step(agent.act(obs))
        if term or trunc:
            break
    u = env.unwrapped
    return u, info["termination"], u.robot.wMc, u.sensor.image(u.robot.wMc)


def omni_loss(out: str) -> None:
    u, why, wMc, img = _failing_frame()
    target, cam = u.target, u.camera
    det = u.sensor.detector
    planar = PlanarSceneRenderer(cam, target, u.wMo, table=True).render(wMc)
    uv, vis = _analytic(cam, target, wMc)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.3))
    axes[0].imshow(img, interpolation="nearest")
    axes[0].plot(uv[:, 0], uv[:, 1], "+", color="red", ms=8)
    axes[0].set_title(f"omni-rendered@v2, planned-ibvs, ep. 1: {why}", fontsize=9)
    lo, hi = np.floor(uv.min(axis=0) - 8), np.ceil(uv.max(axis=0) + 8)
    for ax, im, name in ((axes[1], img, "today: cube map of TinyRenderer faces"), (axes[2], planar, "PlanarSceneRenderer")):
        ax.imshow(im, interpolation="nearest")
        masks = det.colours.feature_pixels(im)[: target.n_points]
        for i, (xs, ys) in enumerate(masks):
            ax.plot(xs, ys, "s", mfc="none", mec="white", ms=5, mew=0.6)
            ax.annotate(f"{len(xs)} px", uv[i] + [2.5, -2.5], color="white", fontsize=8)
        ax.plot(uv[:, 0], uv[:, 1], "+", color="red", ms=10)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(hi[1], lo[1])
        ax.set_title(f"{name}: disc masks (min_area = {det.colours.min_area} px)", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--omni-loss", action="store_true")
    args = ap.parse_args(argv)
    if args.omni_loss:
        omni_loss(args.out or os.path.join("docs", "img", "omni_feature_loss.png"))
        return
    args.out = args.out or os.path.join("docs", "img", "planar_render.png")
    target = make_target("lines4")
    ph, lh = target.hues[: target.n_points], target.hues[target.n_points:]
    P = poses(3, seed=4)
    pin = PinholeCamera(fov_intrinsics(60.0, 320, 240), 320, 240)
    uni = unified_camera(320, 240)
    dis = pin.with_distortion(DISTORTION)
    cases = [("pinhole 320x240", pin, {}), ("unified 320x240, xi = 0.8", uni, {}),
             ("pinhole, k1 = -0.3, k2 = 0.08", dis, {"supersample": 2}),
             ("84x84 observation (s = 3)", pin, {"size": (84, 84), "supersample": 3})]
    fig, axes = plt.subplots(len(P), len(cases), figsize=(4.2 * len(cases), 3.3 * len(P)))
    for j, (title, cam, kw) in enumerate(cases):
        r = PlanarSceneRenderer(cam, target, WMO, table=True, **kw)
        imgs = r.render(P)
        c = r.camera
        sphere = isinstance(c, type(uni))
        det = SphereFeatureDetector(c, ph, lh) if sphere else ColourFeatureDetector(ph, lh)
        for i, (wMc, img) in enumerate(zip(P, imgs)):
            ax = axes[i, j]
            ax.imshow(img, interpolation="nearest")
            pts, found, lines, lfound = det.detect(img)
            uv, vis = _analytic(c, target, wMc)
            ax.plot(uv[vis, 0], uv[vis, 1], "+", color="red", ms=9, mew=1.0)
            ax.plot(pts[found, 0], pts[found, 1], "o", mfc="none", mec="lime", ms=7, mew=1.0)
            if c.width > 100:  # lines are not drawn on the 84x84 thumbnails
                for l, ok in zip(lines, lfound):
                    if ok:
                        (_draw_conic if sphere else _draw_line)(ax, l, c.width, c.height)
            ax.set_xlim(-0.5, c.width - 0.5)
            ax.set_ylim(c.height - 0.5, -0.5)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"({'abcd'[j]}) {title}", fontsize=10)
    fig.suptitle("PlanarSceneRenderer: one batch of 3 poses per camera; detected (green) on analytic (red)", fontsize=11)
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
