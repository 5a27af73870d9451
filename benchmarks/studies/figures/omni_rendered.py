"""A rendered catadioptric image with the planned point and conic trajectories (cf. the seed's Figs. 5-7).

The lines4 target (4 discs, 4 bars) on the table, seen by the env's default unified
camera (640x480, xi = 0.8, 120° vertical field of view) through :class:`OmniRenderer`.
The camera starts turned by 91° about its centre and 10 cm away from its desired pose,
which faces the board from 0.3 m; the whole board stays in the image at both ends. The planner
(``plan_image_path`` with the unified camera, the discs and the bars' end points as plane
points, the bars' conics as lines) gives the image trajectories; q(t) = t (minimum energy,
as in the seed's Fig. 6).

(a) the rendered initial image, with the planned disc trajectories and the planned conics at
11 instants, drawn between the planned images of the bars' end points; (b) the rendered desired
image with the features detected on the sphere (:class:`SphereFeatureDetector`: disc centres,
and the whole conics of the fitted great circles) over the analytic ones.

    python -m benchmarks.studies.figures.omni_rendered [--out docs/img/omni_rendered.png]
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.studies.figures.catadioptric import conic_arc  # noqa: E402
from benchmarks.studies import omni_scenes  # noqa: E402
from vs_env.envs.scenarios import initial_from_desired  # noqa: E402
from vs_env.geometry.se3 import inverse_pose, make_pose  # noqa: E402
from vs_env.perception import SphereFeatureDetector  # noqa: E402
from vs_env.planning import plan_image_path  # noqa: E402
from vs_env.sim.omni_rendering import OmniRenderer  # noqa: E402
from vs_env.sim.targets import make_target  # noqa: E402


def poses():
    """cdMo (facing the board from 0.4 m, rolled by 20°) and the initial cMo."""
    from vs_env.geometry.se3 import exp_so3

    oRc = exp_so3([0.0, 0.0, np.radians(20.0)]) @ np.diag([1.0, -1.0, -1.0])
    cdMo = inverse_pose(make_pose(oRc, oRc @ np.array([0.0, 0.0, -0.3])))
    axis = np.array([0.191, -0.476, 0.859])
    cMo = initial_from_desired(cdMo, np.radians(91.0), axis / np.linalg.norm(axis), np.array([-0.093, -0.015, -0.034]), False)
    return cdMo, cMo


def make_figure(out: str) -> dict:
    osc = omni_scenes
    cam = osc.env_camera()
    target = make_target("lines4")
    sim, wMo = osc.scene(target)
    renderer = OmniRenderer(cam)
    N = target.n_points
    det = SphereFeatureDetector(cam, target.hues[:N], target.hues[N:])
    cdMo, cMo = poses()
    ends = target.line_ends
    allp = np.vstack([target.points, ends.reshape(-1, 3)])

    def camera_frame(cXo, X):
        return X @ cXo[:3, :3].T + cXo[:3, 3]

    x0, xs = cam.project(camera_frame(cMo, allp)), cam.project(camera_frame(cdMo, allp))
    C0 = cam.project_line(*camera_frame(cMo, ends.reshape(-1, 3)).reshape(-1, 2, 3).transpose(1, 0, 2))
    Cs = cam.project_line(*camera_frame(cdMo, ends.reshape(-1, 3)).reshape(-1, 2, 3).transpose(1, 0, 2))
    path = plan_image_path(x0, xs, cam, timing="min_energy", initial_conics=C0, desired_conics=Cs)
    img0 = renderer.render(sim, wMo @ inverse_pose(cMo))
    imgs = renderer.render(sim, wMo @ inverse_pose(cdMo))
    sim.close()
    pts_s, found, conics_s, lfound = det.detect(imgs)
    pts_0, found0, conics_0, _ = det.detect(img0)

    t_dense = np.linspace(0, 1, 201)
    traj = path.points(t_dense)[:, :N]
    t_conics = np.linspace(0, 1, 11)
    normals = path.polar_lines(t_conics) @ cam.K  # h = K^T l (eq. 8)
    tips = path.sphere_points(t_conics)[:, N:].reshape(len(t_conics), -1, 2, 3)
    cmap = plt.get_cmap("viridis")

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    for ax, img in zip(axes, (img0, imgs)):
        ax.imshow(img, extent=(-0.5, cam.width - 0.5, cam.height - 0.5, -0.5))
        ax.set_xlim(-0.5, cam.width - 0.5)
        ax.set_ylim(cam.height - 0.5, -0.5)
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
    ax = axes[0]
    for k, tk in enumerate(t_conics):
        end = k in (0, len(t_conics) - 1)
        colour = "tab:red" if k == 0 else "lime" if end else cmap(0.1 + 0.8 * tk)
        for j in range(normals.shape[1]):
            uv = conic_arc(cam, normals[k, j], *tips[k, j])
            ax.plot(uv[:, 0], uv[:, 1], "-", color=colour, lw=2.0 if end else 0.9)
    for i in range(N):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", color="tab:blue", lw=1.4)
    ax.plot(x0[:N, 0], x0[:N, 1], "o", mfc="none", mec="tab:red", ms=8, mew=1.5, label="initial points (t = 0)")
    ax.plot(xs[:N, 0], xs[:N, 1], "x", color="lime", ms=7, mew=2, label="desired points (t = 1)")
    ax.plot([], [], "-", color="tab:blue", label="planned point trajectories")
    ax.plot([], [], "-", color=cmap(0.5), label="planned conics, t = 0.1 ... 0.9")
    ax.set_title("(a) rendered initial image, planned trajectories")
    ax.legend(loc="lower left", fontsize=8)
    ax = axes[1]
    _, _, h_fit, _ = det.detect_sphere(imgs)
    for j in range(len(h_fit)):
        uv = conic_arc(cam, h_fit[j])
        ax.plot(uv[:, 0], uv[:, 1], "-", color="white", lw=0.8, alpha=0.8)
    for j, (A, B) in enumerate(camera_frame(cdMo, ends.reshape(-1, 3)).reshape(-1, 2, 3)):
        uv = conic_arc(cam, np.cross(A, B), A / np.linalg.norm(A), B / np.linalg.norm(B))
        ax.plot(uv[:, 0], uv[:, 1], "--", color="black", lw=1.0)
    ax.plot(xs[:N, 0], xs[:N, 1], "+", color="black", ms=12, mew=1.2, label="analytic projection")
    ax.plot(pts_s[:, 0], pts_s[:, 1], "o", mfc="none", mec="white", ms=8, mew=1.2, label="detected on the sphere")
    ax.plot([], [], "-", color="white", lw=0.8, label="detected conics (great-circle fits)")
    ax.plot([], [], "--", color="black", lw=1.0, label="analytic conic arcs of the bars")
    ax.set_title("(b) rendered desired image, features detected on the sphere")
    ax.legend(loc="lower left", fontsize=8, facecolor="0.8")
    fig.tight_layout()
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)

    ends_s = camera_frame(cdMo, ends.reshape(-1, 3)).reshape(-1, 2, 3)
    s = np.linspace(0, 1, 50)[:, None]
    samp = np.concatenate([osc.sampson(C, cam.project(A + s * (B - A))) for C, (A, B) in zip(conics_s, ends_s)])
    return {
        "out": out,
        "desired_point_error_px": np.linalg.norm(pts_s - xs[:N], axis=1).round(3).tolist(),
        "initial_point_error_px": np.linalg.norm(pts_0 - x0[:N], axis=1).round(3).tolist(),
        "desired_conic_sampson_median_px": float(np.median(samp)),
        "found": bool(found.all() and lfound.all() and found0.all()),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img/omni_rendered.png")
    args = ap.parse_args(argv)
    print(make_figure(args.out))


if __name__ == "__main__":
    main()
