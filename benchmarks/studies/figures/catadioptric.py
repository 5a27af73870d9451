"""Planned point and conic trajectories in a catadioptric image (the seed's Figs. 5-7).

Hadj-Abdelkader, Mezouar & Martinet, Section V: a paracatadioptric camera
(xi = 1) sees a planar target through a large displacement; the planner gives
the image trajectories of points and of the conics that image 3D lines. Here a
wall-like plane beside the camera carries 12 points and 6 lines (some of both
below the mirror's horizon, Z < 0), the camera turns by 150° about an axis near
the optical axis and moves by 0.45 d*. Left: the planned point trajectories;
right: the planned conics at 11 instants, drawn between the planned images of
the segments' end points (whole conics, faint, at t = 0 and 1). The dashed circle is the image of the
camera's Z = 0 plane (points outside it have Z < 0). Both use q(t) = t (minimum
energy, as in the seed's Fig. 6).

    python -m benchmarks.studies.figures.catadioptric [--out docs/img/catadioptric_paths.png]
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from vs_env.cameras import UnifiedCamera, intrinsics  # noqa: E402
from vs_env.planning import plan_image_path  # noqa: E402

XI = 1.0
W, H = 1024, 768


def scene():
    """Desired-frame points and line end points on the plane n*^T X* = d*, and the initial pose (R0, b0)."""
    n = np.array([0.8, -0.25, 0.3])
    n /= np.linalg.norm(n)
    d = 1.0
    e1 = np.cross(n, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    grid = np.array([(a, b) for a in (-0.9, -0.3, 0.3, 0.9) for b in (-0.5, 0.1, 0.7)])
    pts = d * n + grid[:, :1] * e1 + grid[:, 1:] * e2
    seg = np.array([[(-1.0, -0.8), (1.0, 0.2)], [(-1.0, 0.9), (1.0, -0.3)], [(-0.6, -0.9), (-0.2, 1.0)],
                    [(0.4, -0.9), (0.9, 1.0)], [(-1.1, 0.3), (1.1, 0.5)], [(-0.2, -0.9), (0.6, 1.0)]])
    ends = d * n + seg[..., :1] * e1 + seg[..., 1:] * e2
    axis = np.array([0.15, -0.1, 1.0])
    R0 = Rotation.from_rotvec(np.radians(150.0) * axis / np.linalg.norm(axis)).as_matrix()
    b0 = np.array([0.3, 0.25, -0.25])
    return pts, ends, R0, b0


def conic_arc(cam, h, A=None, B=None, n=361):
    """Pixels of the line conic with interpretation normal h: its great circle's image.

    With the sphere points A, B of the segment's end points, only the arc of the
    circle between them (the image of the segment); else the whole conic.
    """
    h = h / np.linalg.norm(h)
    if A is None:
        a = np.cross(h, [1.0, 0.0, 0.0] if abs(h[0]) < 0.9 else [0.0, 1.0, 0.0])
        th = np.linspace(0, 2 * np.pi, n)
    else:
        a = A - (A @ h) * h  # both end points lie on the circle up to rounding
        bb = B - (B @ h) * h
        th = np.linspace(0, np.arctan2(np.cross(a, bb) @ h, a @ bb), n)
    a /= np.linalg.norm(a)
    b = np.cross(h, a)
    Xs = np.cos(th)[:, None] * a + np.sin(th)[:, None] * b
    uv, vis = cam.project_masked(Xs)
    uv[~vis] = np.nan  # break the curve where it leaves the image or the field of view
    return uv


def make_figure(out: str) -> dict:
    K = intrinsics(230.0, 230.0, W / 2 - 0.5, H / 2 - 0.5)
    cam = UnifiedCamera(K, XI, W, H)
    pts, ends, R0, b0 = scene()
    # The segments' end points ride along as plane points, so the arcs can be cut on the planned conics.
    allp = np.vstack([pts, ends.reshape(-1, 3)])
    x_star, x0 = cam.project(allp), cam.project(allp @ R0.T + b0)
    C_star = cam.project_line(ends[:, 0], ends[:, 1])
    C0 = cam.project_line(*(ends @ R0.T + b0).transpose(1, 0, 2))
    path = plan_image_path(x0, x_star, cam, timing="min_energy", initial_conics=C0, desired_conics=C_star)

    t_dense = np.linspace(0, 1, 201)
    traj = path.points(t_dense)[:, : len(pts)]
    t_conics = np.linspace(0, 1, 11)
    normals = path.polar_lines(t_conics) @ K  # h = K^T l (eq. 8)
    tips = path.sphere_points(t_conics)[:, len(pts):].reshape(len(t_conics), -1, 2, 3)
    x0, x_star = x0[: len(pts)], x_star[: len(pts)]

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    horizon = np.linspace(0, 2 * np.pi, 200)
    r_px = K[0, 0] / XI  # Z = 0 images at r = 1/xi in normalised coordinates
    cmap = plt.get_cmap("viridis")
    for ax in axes:
        ax.plot(K[0, 2] + r_px * np.cos(horizon), K[1, 2] + r_px * np.sin(horizon), "k--", lw=0.8, alpha=0.6)
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
    ax = axes[0]
    for i in range(traj.shape[1]):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", color="tab:blue", lw=1.2)
    ax.plot(x0[:, 0], x0[:, 1], "o", mfc="none", mec="tab:red", ms=7, label="initial image (t = 0)")
    ax.plot(x_star[:, 0], x_star[:, 1], "x", color="tab:green", ms=7, mew=2, label="desired image (t = 1)")
    ax.plot([], [], "-", color="tab:blue", label="planned trajectories")
    ax.plot([], [], "k--", lw=0.8, label="image of Z = 0")
    ax.set_title(f"(a) planned point trajectories, xi = {XI:g}")
    ax.legend(loc="lower left", fontsize=8)
    ax = axes[1]
    for k, tk in enumerate(t_conics):
        end = k in (0, len(t_conics) - 1)
        colour = "tab:red" if k == 0 else "tab:green" if end else cmap(0.1 + 0.8 * tk)
        for j in range(normals.shape[1]):
            if end:  # the whole conic, faint, at the two ends
                uv = conic_arc(cam, normals[k, j])
                ax.plot(uv[:, 0], uv[:, 1], "-", color=colour, lw=0.7, alpha=0.35)
            uv = conic_arc(cam, normals[k, j], *tips[k, j])
            ax.plot(uv[:, 0], uv[:, 1], "-", color=colour, lw=2.2 if end else 1.0)
    ax.plot([], [], "-", color="tab:red", lw=2, label="initial conics (t = 0)")
    ax.plot([], [], "-", color="tab:green", lw=2, label="desired conics (t = 1)")
    ax.plot([], [], "-", color=cmap(0.5), label="planned conics, t = 0.1 ... 0.9 (dark to light)")
    ax.set_title("(b) planned conic trajectories (images of 6 segments of the plane)")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    X = np.array([allp @ Rt.T + bt for Rt, bt in zip(*_true_poses(R0, b0, t_dense))])
    err = float(np.abs(path.points(t_dense) - np.array([cam.project(Xk) for Xk in X])).max())
    return {"out": out, "points": len(pts), "conics": len(ends), "points_below_horizon": int((X[..., 2] < 0).any(axis=0).sum()),
            "max_error_vs_ground_truth_px": err}


def _true_poses(R0, b0, t):
    r = Rotation.from_matrix(R0.T).as_rotvec()
    return [R0 @ Rotation.from_rotvec(ti * r).as_matrix() for ti in t], [(1 - ti) * b0 for ti in t]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join("docs", "img", "catadioptric_paths.png"))
    print(make_figure(ap.parse_args(argv).out))


if __name__ == "__main__":
    main()
