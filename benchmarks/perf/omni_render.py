"""Rendered catadioptric images: frame time, accuracy, face resolution and the disc-centre bias.

``run()`` returns a dict of figures; ``python -m benchmarks.perf.omni_render`` prints it as JSON
and the tables as Markdown. The camera is the env's default unified camera (640x480, xi = 0.8,
120° vertical field of view), the scene the lines4 target on the table, the poses the tests'
(:mod:`benchmarks.studies.omni_scenes`: the env's desired-pose sampler, turned by up to 70° about the camera centre).

* frame time: :class:`OmniRenderer` against one pinhole TinyRenderer frame of the same size
  (the env's default pinhole, 60° vertical field of view) at the same poses, interleaved in the
  same run; the figures are medians over the frames (the machine is shared, so the two are
  always measured side by side);
* accuracy: rendered disc centres (sphere detector) against the analytic projection, and the
  Sampson distance of the true lines' projected points to the detected conics;
* face resolution: the same at ``density`` 0.25-2 times the measured requirement;
* centroid bias: a disc facing the camera, imaged exactly (8x8 rays per pixel, coverage-weighted,
  so no quantisation noise), its centre estimated by the plain image centroid, the unweighted mean
  of the lifted rays, and the solid-angle-weighted mean (the detector's), against the analytic
  projection of its centre.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.studies import omni_scenes
from vs_env.cameras import fov_intrinsics
from vs_env.perception import SphereFeatureDetector, pixel_solid_angles
from vs_env.sim.omni_rendering import OmniRenderer
from vs_env.sim.rendering import render_camera
from vs_env.sim.targets import make_target
from vs_env._json import dump_json

__all__ = ["run", "frame_times", "accuracy", "centroid_bias"]


def _setup(n_poses: int, seed: int = 0):
    osc = omni_scenes
    cam = osc.env_camera()
    target = make_target("lines4")
    sim, wMo = osc.scene(target)
    poses = osc.camera_poses(np.random.default_rng(seed), cam, target, wMo, n_poses)
    return osc, cam, target, sim, wMo, poses


def frame_times(n_poses: int = 4, repeat: int = 5) -> dict:
    osc, cam, target, sim, wMo, poses = _setup(n_poses)
    t0 = time.perf_counter()
    renderer = OmniRenderer(cam)
    init_s = time.perf_counter() - t0
    K = fov_intrinsics(60.0, cam.width, cam.height)
    omni, pin, faces, remap = [], [], [], []
    for _ in range(repeat):
        for wMc in poses:
            t0 = time.perf_counter()
            renderer.render(sim, wMc)
            t1 = time.perf_counter()
            render_camera(sim, K, cam.width, cam.height, wMc)
            t2 = time.perf_counter()
            renderer.render_faces(sim, wMc)
            t3 = time.perf_counter()
            omni.append(t1 - t0)
            pin.append(t2 - t1)
            faces.append(t3 - t2)
    rendered = renderer.render_faces(sim, poses[0])
    t0 = time.perf_counter()
    for _ in range(20):
        renderer.resample(rendered)
    remap_ms = (time.perf_counter() - t0) / 20 * 1e3
    sim.close()
    return {
        "size": f"{cam.width}x{cam.height}",
        "omni_ms": 1e3 * float(np.median(omni)),
        "pinhole_ms": 1e3 * float(np.median(pin)),
        "ratio": float(np.median(omni) / np.median(pin)),
        "ratio_best": float(np.min(omni) / np.min(pin)),
        "faces_ms": 1e3 * float(np.median(faces)),
        "remap_ms": remap_ms,
        "init_s": init_s,
        "faces": renderer.faces,
        "face_size": {k: list(v) for k, v in renderer.face_size.items()},
        "face_focal": {k: round(v, 2) for k, v in renderer.face_focal.items()},
        "decimation": {k: round(v, 2) for k, v in renderer.decimation.items()},
        "face_pixels_per_image_pixel": renderer.pixels_per_frame / (cam.width * cam.height),
        "frames": len(omni),
    }


def accuracy(n_poses: int = 8, densities=(0.25, 0.5, 1.0, 2.0)) -> dict:
    """Rendered vs analytic discs and conics, per face-resolution factor."""
    osc, cam, target, sim, wMo, poses = _setup(n_poses, seed=1)
    N = target.n_points
    hp, hl = target.hues[:N], target.hues[N:]
    detectors = {w: SphereFeatureDetector(cam, hp, hl, weighting=w) for w in ("solid_angle", "pixel")}
    from vs_env.perception import ColourFeatureDetector

    plain = ColourFeatureDetector(hp, hl)
    out = {}
    for density in densities:
        renderer = OmniRenderer(cam, density=density)
        errs = {"sphere": [], "sphere_unweighted": [], "image_centroid": []}
        samp = []
        t = []
        for wMc in poses:
            t0 = time.perf_counter()
            img = renderer.render(sim, wMc)
            t.append(time.perf_counter() - t0)
            truth = osc.project(cam.K, cam.xi, osc.to_camera(wMc, wMo, target.points))
            pts, found, conics, lfound = detectors["solid_angle"].detect(img)
            errs["sphere"].append(np.linalg.norm(pts - truth, axis=1))
            errs["sphere_unweighted"].append(np.linalg.norm(detectors["pixel"].detect(img)[0] - truth, axis=1))
            errs["image_centroid"].append(np.linalg.norm(plain.detect(img)[0] - truth, axis=1))
            L = osc.to_camera(wMc, wMo, target.line_ends.reshape(-1, 3)).reshape(-1, 2, 3)
            s = np.linspace(0.0, 1.0, 50)[:, None]
            for C, (A, B) in zip(conics, L):
                samp.append(osc.sampson(C, osc.project(cam.K, cam.xi, A + s * (B - A))))
        row = {k: {"median": float(np.median(np.concatenate(v))), "max": float(np.max(np.concatenate(v)))} for k, v in errs.items()}
        samp = np.concatenate(samp)
        row["conic_sampson"] = {"median": float(np.median(samp)), "max": float(np.max(samp))}
        row["frame_ms"] = 1e3 * float(np.median(t))
        row["face_pixels_per_image_pixel"] = renderer.pixels_per_frame / (cam.width * cam.height)
        out[str(density)] = row
    sim.close()
    return {"poses": n_poses, "points_per_pose": N, "by_density": out}


def centroid_bias(distances=(0.5, 0.25), radii=(0.008, 0.02, 0.03), angles=(0.0, 30.0, 60.0, 75.0)) -> list[dict]:
    """Bias (px) of three disc-centre estimators on exact (coverage-weighted) images of facing discs."""
    osc = omni_scenes
    cam = osc.env_camera()
    K, xi, W, H = cam.K, cam.xi, cam.width, cam.height
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    Xs = cam.lift(np.stack([u.ravel(), v.ravel()], axis=1)).reshape(H, W, 3)
    w = pixel_solid_angles(cam)
    az = np.arctan2(H, W)  # along the image diagonal: the most room before the border
    rows = []
    for dist in distances:
        for r in radii:
            for ang in angles:
                a = np.radians(ang)
                d = np.array([np.sin(a) * np.cos(az), np.sin(a) * np.sin(az), np.cos(a)])
                cov = osc.disc_coverage(K, xi, W, H, dist * d, -d, r)
                if cov[0].any() or cov[-1].any() or cov[:, 0].any() or cov[:, -1].any():
                    continue  # clipped by the image border: no estimator can see the whole disc
                truth = osc.project(K, xi, dist * d[None])[0]
                ic = np.array([(cov * u).sum(), (cov * v).sum()]) / cov.sum()
                sp = cam.project((cov[..., None] * Xs).sum(axis=(0, 1))[None])[0]
                sw = cam.project(((cov * w)[..., None] * Xs).sum(axis=(0, 1))[None])[0]
                rows.append({
                    "distance_m": dist, "radius_m": r, "off_axis_deg": ang,
                    "image_radius_px": float(np.sqrt(cov.sum() / np.pi)),
                    "image_centroid_px": float(np.linalg.norm(ic - truth)),
                    "sphere_unweighted_px": float(np.linalg.norm(sp - truth)),
                    "sphere_solid_angle_px": float(np.linalg.norm(sw - truth)),
                })
    return rows


def run(quick: bool = False) -> dict:
    return {
        "frame_time": frame_times(n_poses=2 if quick else 4, repeat=3 if quick else 5),
        "accuracy": accuracy(n_poses=4 if quick else 8, densities=(1.0,) if quick else (0.25, 0.5, 1.0, 2.0)),
        "centroid_bias": centroid_bias(),
    }


def markdown(res: dict) -> str:
    ft = res["frame_time"]
    lines = [
        f"Frame at {ft['size']}: omni {ft['omni_ms']:.1f} ms (faces {ft['faces_ms']:.1f} ms, remap {ft['remap_ms']:.1f} ms) "
        f"vs pinhole {ft['pinhole_ms']:.1f} ms: ratio {ft['ratio']:.2f} (best-of: {ft['ratio_best']:.2f}); "
        f"faces {', '.join(ft['faces'])}, {ft['face_pixels_per_image_pixel']:.2f} face px per image px; maps built in {ft['init_s']:.2f} s.",
        "",
        "| density | disc err median / max (px) | unweighted sphere | image centroid | conic Sampson median / max (px) | frame (ms) | face px / image px |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, r in res["accuracy"]["by_density"].items():
        lines.append(
            f"| {k} | {r['sphere']['median']:.3f} / {r['sphere']['max']:.3f} | {r['sphere_unweighted']['median']:.3f} | "
            f"{r['image_centroid']['median']:.3f} | {r['conic_sampson']['median']:.3f} / {r['conic_sampson']['max']:.3f} | "
            f"{r['frame_ms']:.0f} | {r['face_pixels_per_image_pixel']:.2f} |"
        )
    lines += ["", "| distance (m) | disc radius (mm) | off axis (°) | image radius (px) | image centroid (px) | unweighted sphere mean (px) | solid-angle sphere mean (px) |",
              "|---|---|---|---|---|---|---|"]
    for r in res["centroid_bias"]:
        lines.append(f"| {r['distance_m']} | {1e3 * r['radius_m']:.0f} | {r['off_axis_deg']:.0f} | {r['image_radius_px']:.1f} | "
                     f"{r['image_centroid_px']:.3f} | {r['sphere_unweighted_px']:.3f} | {r['sphere_solid_angle_px']:.4f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    res = run(quick=args.quick)
    if args.json:
        with open(args.json, "w") as f:
            dump_json(res, f, indent=2)
    print(markdown(res))


if __name__ == "__main__":
    main()
