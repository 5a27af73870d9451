"""Frames/s of the planar-scene renderer beside TinyRenderer, in the same run.

``run()`` returns a dict of figures; ``python -m benchmarks.perf.render`` prints it as JSON and
a Markdown table. Cases (issue 25's targets):

* 84x84 RGB, pinhole, batched (B = 256): the pixel-observation size;
* 320x240 pinhole (B = 64);
* 320x240 unified (xi = 0.8, 120 degrees, B = 32), against today's cube map of TinyRenderer faces;
* supersampling cost at 84x84 (s = 2, 3);
* ``--env``: pixel observations through the vector env (``EyeInHand-v3``, ``observation="pixels"``,
  B = 64, zero twists): frames/s at 84x84 (supersample 1 and the default 2) and at the camera's 320x240,
  beside the same vector env's steps/s without images, and rendered features (320x240) beside today's
  rendered mode (the single ``EyeInHand-v2``, TinyRenderer) in the same run.

The scene is the arm env's (plane8 on the table); the poses look at the board from 0.25-0.45 m,
tilted up to about 35 degrees. Each planar figure is measured with 1 and 2 threads; TinyRenderer
(today's rendered mode: ``render_camera`` on the env's bodies, one frame at a time) at the same
poses, interleaved in the same run, since the machine is shared: the ratio is the figure to read.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.studies.render_scenes import WMO, poses, unified_camera
from vs_env.cameras import PinholeCamera, fov_intrinsics
from vs_env.sim.planar_renderer import PlanarSceneRenderer
from vs_env.sim.rendering import render_camera
from vs_env.sim.targets import make_target
from vs_env._json import dumps_json

__all__ = ["run", "run_env", "poses", "unified_camera"]

def _fps(fn, frames: int, repeat: int, clock=time.perf_counter) -> float:
    """Best of ``repeat`` runs (the least disturbed by other processes), frames per second of ``clock``."""
    best = np.inf
    for _ in range(repeat):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return frames / best


def _tinyrenderer_scene(target):
    from vs_env.sim.pybullet_sim import PyBullet
    from vs_env.sim.targets import build_table, build_target_body

    sim = PyBullet()
    build_target_body(sim, target, WMO)
    build_table(sim)
    return sim


def _case(camera, target, B, sim, tiny, repeat, supersample=1, n_tiny=8):
    P = poses(B, seed=1)
    out = {"batch": B, "size": f"{camera.width}x{camera.height}", "supersample": supersample}
    for threads in (1, 2):
        r = PlanarSceneRenderer(camera, target, WMO, table=True, supersample=supersample, threads=threads)
        r.render(P[:2])  # warm up (textures are cached)
        out[f"planar_fps_{threads}_thread{'s' if threads > 1 else ''}"] = _fps(lambda: r.render(P), B, repeat)
        if threads == 1:
            # Frames per CPU-second of this process (its threads' CPU time): what a core gives it, which moves
            # far less with the machine's load than the wall-clock figure.
            out["planar_frames_per_cpu_second"] = _fps(lambda: r.render(P), B, repeat, time.process_time)
    if tiny is not None:
        Pt = P[:n_tiny]
        out["tinyrenderer_fps"] = _fps(lambda: [tiny(sim, wMc) for wMc in Pt], len(Pt), repeat)
        out["speedup_2_threads"] = out["planar_fps_2_threads"] / out["tinyrenderer_fps"]
    return out


def run(quick: bool = False) -> dict:
    import os

    target = make_target("plane8")
    sim = _tinyrenderer_scene(target)
    repeat = 2 if quick else 5
    res = {"load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count()}
    pin84 = PinholeCamera(fov_intrinsics(60.0, 84, 84), 84, 84)
    pin320 = PinholeCamera(fov_intrinsics(60.0, 320, 240), 320, 240)
    uni320 = unified_camera(320, 240)

    def tiny_pinhole(cam):
        return lambda s, wMc: render_camera(s, cam.K, cam.width, cam.height, wMc)

    from vs_env.sim.omni_rendering import OmniRenderer

    omni = OmniRenderer(uni320)
    res["pinhole_84x84"] = _case(pin84, target, 256, sim, tiny_pinhole(pin84), repeat)
    res["pinhole_320x240"] = _case(pin320, target, 64, sim, tiny_pinhole(pin320), repeat)
    res["unified_320x240"] = _case(uni320, target, 32, sim, lambda s, wMc: omni.render(s, wMc), repeat, n_tiny=4)
    for s in (2, 3):
        res[f"pinhole_84x84_supersample_{s}"] = _case(pin84, target, 256, sim, None, repeat, supersample=s)
    return res


def _env_steps(B: int, steps: int, repeat: int, **kwargs) -> float:
    """Sub-env steps/s of the vector EyeInHand-v3 (zero twists; an ended sub-env restarts, next-step autoreset)."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids)

    venv = gym.make_vec("vs_env/EyeInHand-v3", num_envs=B, vectorization_mode="vector_entry_point", ground_truth=False,
                        width=320, height=240, **kwargs)
    venv.reset(seed=0)
    a = np.zeros((B, 6), np.float32)

    def go():
        for _ in range(steps):
            venv.step(a)

    fps = _fps(go, B * steps, repeat)
    venv.close()
    return fps


def run_env(quick: bool = False) -> dict:
    """Pixel observations through the vector env (module docstring)."""
    import os

    B, steps, repeat = 64, (5 if quick else 20), (2 if quick else 3)
    res = {"load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(), "batch": B}
    res["features_only_steps_per_s"] = _env_steps(B, steps, repeat)
    res["pixels_84x84_supersample_1_frames_per_s"] = _env_steps(B, steps, repeat, observation="pixels", image_supersample=1)
    res["pixels_84x84_supersample_2_frames_per_s"] = _env_steps(B, steps, repeat, observation="pixels")
    res["pixels_320x240_frames_per_s"] = _env_steps(B, steps, repeat, observation="pixels", image_size=None,
                                                    image_supersample=1)
    res["rendered_features_320x240_steps_per_s"] = _env_steps(B, steps, repeat, features="rendered")
    res["tinyrenderer_single_env_320x240_steps_per_s"] = _tinyrenderer_env_steps(4 * steps, repeat)
    return res


def _tinyrenderer_env_steps(steps: int, repeat: int) -> float:
    """The baseline in the same run: today's rendered mode, the single EyeInHand-v2 (TinyRenderer), steps/s."""
    import gymnasium as gym

    from benchmarks.run.suites import pinned_version

    with pinned_version():
        env = gym.make("vs_env/EyeInHand-v2", features="rendered", width=320, height=240).unwrapped
    env.reset(seed=0)
    a = np.zeros(6, np.float32)

    def go():
        for _ in range(steps):
            if any(env.step(a)[2:4]):
                env.reset()

    fps = _fps(go, steps, repeat)
    env.close()
    return fps


def markdown(res: dict) -> str:
    rows = ["| case | batch | planar, 1 thread | planar, 2 threads | planar, per CPU-second | TinyRenderer | ratio (2 threads) |",
            "|---|---|---|---|---|---|---|"]
    for k, v in res.items():
        if not isinstance(v, dict):
            continue
        tr = v.get("tinyrenderer_fps")
        tr_s = "" if tr is None else f"{tr:,.1f}"
        ratio = "" if tr is None else f"{v['speedup_2_threads']:,.0f}x"
        rows.append(f"| {k} | {v['batch']} | {v['planar_fps_1_thread']:,.0f} | {v['planar_fps_2_threads']:,.0f} | "
                    f"{v['planar_frames_per_cpu_second']:,.0f} | {tr_s} | {ratio} |")
    rows.append(f"\nload average (1 min) {res['load_average_1min']:.1f} on {res['cpus']} CPUs")
    return "\n".join(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--env", action="store_true", help="pixel observations through the vector env (run_env)")
    args = ap.parse_args(argv)
    if args.env:
        print(dumps_json(run_env(quick=args.quick), indent=2))
        return
    res = run(quick=args.quick)
    print(dumps_json(res, indent=2))
    print(markdown(res))


if __name__ == "__main__":
    main()
