"""Figures and numeric checks for the project's math notes (docs/math.md).

Two figures:

* ``docs/img/math_prop3_khat.png``: the Prop. 3 plan of one scene under the
  true K and under a wrong K-hat (fx, cx +50%, fy, cy -50%), against the
  ground-truth projections along the pose path, and the camera centre
  ``-R(t)^T b(t)`` that the plan implies (docs/math.md §Proposition 3 and
  §Conventions);
* ``docs/img/math_unified_model.png``: the unified projection in the x-z
  plane (sphere, projection centre (0, 0, -xi), normalised plane, a point
  behind the camera plane and its antipode) and the lifted height z_s as a
  function of the normalised radius (docs/math.md §Central catadioptric cameras).

The checks rebuild the paper's printed equations from the *true* scene (R0,
b0/d*, n*, K), independently of the planner, and measure how far each printed
form is from the ground truth next to the corrected one; they also measure the
planner itself on the same scene. ``docs/math.md §Measured findings`` quotes
their output.

    python -m benchmarks.studies.figures.math_figures [--out-dir docs/img] [--checks-only]
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from vs_env.cameras import PinholeCamera, UnifiedCamera, intrinsics  # noqa: E402
from vs_env.planning import plan_image_path  # noqa: E402
from vs_env._json import dumps_json  # noqa: E402

W, H = 640, 480
#: The wrong K-hat of the figure: the calibration study's "+50% / -50% on the two axes".
KHAT_REL = (0.5, -0.5, 0.5, -0.5)  # fx, fy, cx, cy
T_GRID = np.linspace(0.0, 1.0, 101)


# -- one ground-truth scene (plain numpy + scipy, no planner code) --------------------------


class Scene:
    """Desired frame F*, plane n*^T X* = d*, points on and off it, initial pose (R0, b0): X = R0 X* + b0."""

    def __init__(self):
        self.K = intrinsics(800.0, 760.0, 319.5, 239.5)
        self.d_star = 1.0
        n = np.array([0.15, -0.1, 1.0])
        self.n_star = n / np.linalg.norm(n)
        e1 = np.cross(self.n_star, [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(self.n_star, e1)
        grid = np.array([(-0.2, -0.15), (0.2, -0.15), (0.2, 0.15), (-0.2, 0.15), (0.0, -0.05), (0.08, 0.1)])
        plane = self.d_star * self.n_star + grid[:, :1] * e1 + grid[:, 1:] * e2
        off = np.array([[-0.1, 0.05, 0.85], [0.12, -0.08, 0.8], [0.05, 0.12, 1.1]])
        self.Xs = np.vstack([plane, off])
        self.on_plane = np.r_[np.ones(len(plane), bool), np.zeros(len(off), bool)]
        axis = np.array([0.25, -0.2, 1.0])
        self.R0 = Rotation.from_rotvec(np.radians(100.0) * axis / np.linalg.norm(axis)).as_matrix()
        centre = plane.mean(axis=0)
        # Keep the target centred in the initial view, 1.3 d* ahead of the camera.
        self.b0 = np.array([0.06, -0.04, 1.3]) - self.R0 @ centre

    def pose(self, q):
        """R(q) = R0 exp(q log R0^T), b(q) = (1 - q) b0 (the planned motion)."""
        R = self.R0 @ Rotation.from_rotvec(q * Rotation.from_matrix(self.R0.T).as_rotvec()).as_matrix()
        return R, (1.0 - q) * self.b0

    def points_3d(self, q):
        R, b = self.pose(q)
        return self.Xs @ R.T + b

    def pixels(self, q):
        X = self.points_3d(q)
        return (X / X[:, 2:3]) @ self.K[:2].T

    def H(self, q):
        R, b = self.pose(q)
        return R + np.outer(b / self.d_star, self.n_star)


def q_min_acc(t):
    return 3.0 * t**2 - 2.0 * t**3


def wrong_K(K, rel=KHAT_REL):
    Kh = K.copy()
    for (i, j), r in zip([(0, 0), (1, 1), (0, 2), (1, 2)], rel):
        Kh[i, j] *= 1.0 + r
    return Kh


def _px(h):
    return h[..., :2] / h[..., 2:3]


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


# -- figure 1: Prop. 3 under a wrong K-hat --------------------------------------------------


def fig_prop3_khat(sc: Scene, out: str) -> dict:
    true = plan_image_path(sc.pixels(0.0), sc.pixels(1.0), PinholeCamera(sc.K, W, H), on_plane=sc.on_plane)
    Kh = wrong_K(sc.K)
    wrong = plan_image_path(sc.pixels(0.0), sc.pixels(1.0), PinholeCamera(Kh, W, H), on_plane=sc.on_plane)
    gt = np.stack([sc.pixels(q_min_acc(t)) for t in T_GRID])
    p_true, p_wrong = true.points(T_GRID), wrong.points(T_GRID)

    fig, axes = plt.subplots(1, 2, figsize=(13, 6.2), gridspec_kw={"width_ratios": [1.25, 1.0]})
    ax = axes[0]
    ax.add_patch(plt.Rectangle((-0.5, -0.5), W, H, fill=False, ec="0.5", lw=0.8, ls=":"))
    for i in range(len(sc.Xs)):
        style = "-" if sc.on_plane[i] else "-."
        ax.plot(gt[:, i, 0], gt[:, i, 1], color="0.75", lw=5, solid_capstyle="round", zorder=1)
        ax.plot(p_true[:, i, 0], p_true[:, i, 1], style, color="tab:blue", lw=1.4, zorder=2)
        ax.plot(p_wrong[:, i, 0], p_wrong[:, i, 1], style, color="tab:orange", lw=1.4, zorder=2)
    mid = len(T_GRID) // 2
    ax.plot(p_true[mid, :, 0], p_true[mid, :, 1], "o", color="tab:blue", ms=5, zorder=3)
    ax.plot(p_wrong[mid, :, 0], p_wrong[mid, :, 1], "o", color="tab:orange", ms=5, zorder=3)
    ax.plot(sc.pixels(0.0)[:, 0], sc.pixels(0.0)[:, 1], "s", mfc="none", mec="k", ms=8, zorder=4)
    ax.plot(sc.pixels(1.0)[:, 0], sc.pixels(1.0)[:, 1], "x", color="k", ms=8, mew=2, zorder=4)
    ax.plot([], [], color="0.75", lw=5, label="ground truth (true motion, true K)")
    ax.plot([], [], color="tab:blue", label="plan with the true K")
    ax.plot([], [], color="tab:orange", label="plan with K-hat: fx, cx +50%, fy, cy -50%")
    ax.plot([], [], "o", color="0.3", ms=5, label="t = 0.5")
    ax.plot([], [], "s", mfc="none", mec="k", label="initial image (t = 0)")
    ax.plot([], [], "x", color="k", mew=2, label="desired image (t = 1)")
    ax.plot([], [], "-.", color="0.3", label="off-plane points (dash-dot)")
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title("(a) Prop. 3 image paths: same end points, different middle")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=7.5, framealpha=0.9)

    # (b) the camera centre in F*, seen from above (x right, z forward): -R^T b.
    ax = axes[1]
    c_gt = np.array([-R.T @ b for R, b in (sc.pose(q_min_acc(t)) for t in T_GRID)])
    R_w, t_w = wrong.camera_path(T_GRID)  # estimated (R, b/d*); d* = 1 here
    c_w = -np.einsum("tji,tj->ti", R_w, t_w) * sc.d_star
    ax.plot(sc.Xs[sc.on_plane, 0], sc.Xs[sc.on_plane, 2], "k.", ms=6, label="target points (plane)")
    ax.plot(sc.Xs[~sc.on_plane, 0], sc.Xs[~sc.on_plane, 2], "k^", ms=5, mfc="none", label="off-plane points")
    ax.plot(c_gt[:, 0], c_gt[:, 2], "-", color="tab:blue", lw=2, label="camera centre -R^T b, true K")
    ax.plot(c_w[:, 0], c_w[:, 2], "-", color="tab:orange", lw=1.5, label="camera centre implied by K-hat")
    ax.plot(c_gt[[0, -1], 0], c_gt[[0, -1], 2], "--", color="0.4", lw=1, label="chord (not the planned path)")
    ax.plot(*c_gt[0, [0, 2]], "s", mfc="none", mec="k", ms=8, label="true start (t = 0)")
    ax.plot(*c_w[0, [0, 2]], "s", mfc="none", mec="tab:orange", ms=8, label="start implied by K-hat")
    ax.plot(*c_gt[-1, [0, 2]], "x", color="k", ms=8, mew=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x in F* (units of d*)")
    ax.set_ylabel("z in F* (units of d*)")
    ax.set_title("(b) b(t) is linear, the camera centre bows")
    ax.legend(loc="best", fontsize=7.5, framealpha=0.9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)

    chord = c_gt[-1] - c_gt[0]
    rel = c_gt - c_gt[0]
    bow = np.linalg.norm(rel - np.outer(rel @ chord / (chord @ chord), chord), axis=1).max()
    t_mid = (T_GRID >= 0.25) & (T_GRID <= 0.75)
    return {
        "true_K_max_error_px": float(np.abs(p_true - gt).max()),
        "K_hat_end_point_error_px": float(max(np.abs(p_wrong[0] - gt[0]).max(), np.abs(p_wrong[-1] - gt[-1]).max())),
        "K_hat_mid_path_median_px": float(np.median(np.linalg.norm(p_wrong[t_mid] - p_true[t_mid], axis=-1))),
        "K_hat_mid_path_max_px": float(np.linalg.norm(p_wrong[t_mid] - p_true[t_mid], axis=-1).max()),
        "camera_centre_bow_over_chord": float(bow / np.linalg.norm(chord)),
    }


# -- figure 2: the unified model ------------------------------------------------------------


def fig_unified_model(out: str, xi: float = 0.8) -> dict:
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.2), gridspec_kw={"width_ratios": [1.5, 1.0]})
    ax = axes[0]
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), color="0.3", lw=1)
    C = np.array([0.0, -xi])
    z_plane = 1.0 - xi
    ax.axhline(z_plane, color="tab:green", lw=1.2)
    ax.text(-2.35, z_plane + 0.05, "normalised plane z = 1 - xi", color="tab:green", fontsize=8)
    ax.axhline(0.0, color="0.6", lw=0.8, ls=":")
    ax.text(-2.35, -0.1, "camera plane Z = 0", color="0.4", fontsize=8)
    ax.plot(0, 0, "ko", ms=4)
    ax.annotate("M (mirror centre)", xy=(0, 0), xytext=(0.2, 0.6), fontsize=8, arrowprops=dict(arrowstyle="-", lw=0.6))
    ax.plot(*C, "o", color="tab:purple", ms=6)
    ax.text(0.07, -xi - 0.1, f"projection centre (0, -xi), xi = {xi:g}", color="tab:purple", fontsize=8)

    def image_of(Xs):  # x-z section of m = X / (Z + xi |X|)
        return Xs[0] / (Xs[1] + xi)

    # A point behind the camera plane (Z < 0), 105° off the optical axis, and its sphere point.
    ang = np.radians(105.0)
    Xs = np.array([np.sin(ang), np.cos(ang)])
    X = 2.1 * Xs
    m = image_of(Xs)
    ax.plot([0, X[0]], [0, X[1]], color="tab:blue", lw=1)
    ax.plot(*X, "o", color="tab:blue", ms=6)
    ax.text(X[0] + 0.06, X[1] - 0.12, "X (Z < 0: still visible)", color="tab:blue", fontsize=8)
    ax.plot(*Xs, "o", color="tab:blue", mfc="white", ms=6)
    ax.text(Xs[0] + 0.06, Xs[1] + 0.06, "X_s = X/|X|", color="tab:blue", fontsize=8)
    ax.plot([C[0], m], [C[1], z_plane], color="tab:blue", lw=1, ls="--")
    ax.plot(m, z_plane, "D", color="tab:blue", ms=6)
    ax.text(m, z_plane + 0.1, "m", color="tab:blue", fontsize=9, ha="center")
    # Its antipode -X_s (what -H produces) images elsewhere, on the other side.
    A = -Xs
    mA = image_of(A)
    ax.plot(*A, "o", color="tab:red", mfc="white", ms=6)
    ax.annotate("-X_s: the antipode, what -H gives", xy=A, xytext=(-2.3, 0.8), color="tab:red", fontsize=8,
                arrowprops=dict(arrowstyle="-", lw=0.6, color="tab:red"))
    ax.plot([C[0], mA], [C[1], z_plane], color="tab:red", lw=1, ls="--")
    ax.plot(mA, z_plane, "D", color="tab:red", ms=6)
    ax.annotate("image of -X_s (not m)", xy=(mA, z_plane), xytext=(-2.3, -0.5), color="tab:red", fontsize=8,
                arrowprops=dict(arrowstyle="-", lw=0.6, color="tab:red"))
    # The horizon: Z = 0 images at r = 1/xi.
    ax.plot([C[0], 1.0 / xi], [C[1], z_plane], color="0.5", lw=0.8, ls=":")
    ax.plot(1.0 / xi, z_plane, "|", color="0.3", ms=12, mew=2)
    ax.text(1.0 / xi + 0.04, z_plane + 0.12, "r = 1/xi (Z = 0)", fontsize=8, ha="center")
    # The blind cone: sphere points with z_s <= -xi have no image.
    xb = np.linspace(-np.sqrt(1.0 - xi * xi), np.sqrt(1.0 - xi * xi), 100)
    ax.plot(xb, -np.sqrt(1.0 - xb**2), color="k", lw=4, alpha=0.35)
    ax.text(0.0, -1.17, "blind cap z_s <= -xi", ha="center", fontsize=8, color="0.3")
    ax.set_xlim(-2.4, 2.4)
    ax.set_ylim(-1.35, 1.35)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("z (optical axis)")
    ax.set_title("(a) unified model, x-z section: X -> X_s -> m")

    ax = axes[1]
    r = np.linspace(0.0, 4.0, 400)
    for x in (0.0, 0.4, 0.8, 1.0):
        lam = (x + np.sqrt(1.0 + (1.0 - x * x) * r**2)) / (1.0 + r**2)
        ax.plot(r, lam - x, label=f"xi = {x:g}")
        if x > 0:
            ax.plot(1.0 / x, 0.0, "k|", ms=10)
    ax.axhline(0.0, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("r = |m| (normalised radius)")
    ax.set_ylabel("z_s of the lifted point")
    ax.set_title("(b) lifted height z_s: negative (Z < 0) beyond r = 1/xi")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)

    # The lift through vs-env equals X/|X| for a point at 105° off-axis, and -X_s images elsewhere.
    cam = UnifiedCamera(intrinsics(300.0, 300.0, 511.5, 383.5), xi)
    P = np.array([[np.sin(ang), 0.0, np.cos(ang)]]) * 2.1
    uv = cam.project(P)
    return {
        "lift_error": float(np.abs(cam.lift(uv)[0] - P[0] / np.linalg.norm(P)).max()),
        "antipode_image_distance_px": float(abs(cam.K[0, 0] * (mA - m))),
    }


# -- numeric checks of the printed equations -------------------------------------------------


def checks(sc: Scene) -> dict:
    K, Kinv = sc.K, np.linalg.inv(sc.K)
    t0, n = sc.b0 / sc.d_star, sc.n_star
    r0 = Rotation.from_matrix(sc.R0.T).as_rotvec()
    Phi0 = K @ np.outer(t0, n) @ Kinv
    G0 = K @ sc.H(0.0) @ Kinv  # exact scale
    P = sc.on_plane
    xs = np.c_[sc.pixels(1.0), np.ones(len(sc.Xs))]
    out = {}

    # Prop. 1: printed eq. (14) against the corrected angle, on G0 = c K R0 K^-1 with c < 0.
    A = -2.7 * K @ sc.R0 @ Kinv
    D, T = np.linalg.det(A), np.trace(A)
    phi = np.linalg.norm(r0)
    with np.errstate(invalid="ignore"):
        out["eq14_printed_deg"] = float(np.degrees(np.arccos(0.5 * T / np.cbrt(D) - 1.0)))
        out["eq14_numpy_power_cube_root"] = float(np.power(D, 1.0 / 3.0))
    out["eq14_corrected_deg"] = float(np.degrees(np.arccos((T / np.cbrt(D) - 1.0) / 2.0)))
    out["true_angle_deg"] = float(np.degrees(phi))

    # Prop. 3 at q = 0.5: corrected (G0 - Phi0) vs printed (G0 + Phi0), plane points.
    q = 0.5
    Gamma = K @ Rotation.from_rotvec(q * r0).as_matrix() @ Kinv
    gt = sc.pixels(q)[P]
    for name, G in (("eq22_corrected", (1 - q) * Phi0 + (G0 - Phi0) @ Gamma), ("eq22_printed", (1 - q) * Phi0 + (G0 + Phi0) @ Gamma)):
        out[f"{name}_max_px"] = float(np.abs(_px(xs[P] @ G.T) - gt).max())

    # The same formula fed an un-normalised G0 (twice its exact scale): G0 - Phi0 is no longer K R0 K^-1.
    G_doubled = (1 - q) * Phi0 + (2.0 * G0 - Phi0) @ Gamma
    out["eq22_with_doubled_G0_max_px"] = float(np.abs(_px(xs[P] @ G_doubled.T) - gt).max())

    # Section 8.1 derivative dG/dq against central differences of the true K H(q) K^-1.
    hq = 1e-6
    fd = (K @ (sc.H(q + hq) - sc.H(q - hq)) @ Kinv) / (2 * hq)
    g0 = K @ _skew(r0) @ Kinv
    dG_corr = -Phi0 + (G0 - Phi0) @ Gamma @ g0
    dG_print = -Phi0 + (G0 + Phi0) @ Gamma
    out["dG_corrected_rel_error"] = float(np.linalg.norm(dG_corr - fd) / np.linalg.norm(fd))
    out["dG_printed_rel_error"] = float(np.linalg.norm(dG_print - fd) / np.linalg.norm(fd))

    # Eq. (3), depth ratios at q = 0.3, against the true Z/d*.
    R, b = sc.pose(0.3)
    X = sc.points_3d(0.3)
    m = X / X[:, 2:3]
    rho_gt = X[:, 2] / sc.d_star
    nc = R @ n
    r_corr = np.linalg.det(sc.H(0.3))
    r_print = 1.0 + n @ R @ b / sc.d_star
    out["eq3_plane_corrected_rel_error"] = float(np.abs(r_corr / (m[P] @ nc) / rho_gt[P] - 1).max())
    out["eq3_plane_printed_rel_error"] = float(np.abs(r_print / (m[P] @ nc) / rho_gt[P] - 1).max())
    O = ~P
    ms = sc.Xs[O] / sc.Xs[O, 2:3]
    bx = _skew(b)
    beta = np.linalg.norm(ms @ R.T @ bx.T, axis=1) / np.linalg.norm(m[O] @ bx.T, axis=1)
    rho_corr = beta * np.linalg.norm(b / sc.d_star) / np.linalg.norm(beta[:, None] * m[O] - ms @ R.T, axis=1)
    # The printed form, with its bare "R" read as R m (the only reading that is a vector).
    beta_p = np.linalg.norm(m[O] @ R.T @ bx.T, axis=1) / np.linalg.norm(m[O] @ bx.T, axis=1)
    rho_print = beta_p * np.linalg.norm(b / sc.d_star) / np.linalg.norm(beta_p[:, None] * m[O] - m[O] @ R.T, axis=1)
    out["eq3_off_plane_corrected_rel_error"] = float(np.abs(rho_corr / rho_gt[O] - 1).max())
    out["eq3_off_plane_printed_rel_error"] = float(np.abs(rho_print / rho_gt[O] - 1).max())

    # Re-normalising G(t) at every instant (G / G_33) breaks the off-plane points: tau is fixed at G's exact scale.
    e0 = K @ t0
    x0 = np.c_[sc.pixels(0.0), np.ones(len(sc.Xs))]
    a = np.cross(xs @ G0.T, x0)
    c = np.cross(e0[None, :], x0)
    tau = -np.einsum("ij,ij->i", a, c) / np.einsum("ij,ij->i", c, c)
    errs_exact, errs_renorm = [], []
    for tk in T_GRID[1:-1]:
        qk = q_min_acc(tk)
        Gk = K @ sc.H(qk) @ Kinv
        gtk = sc.pixels(qk)[O]
        errs_exact.append(np.abs(_px(xs[O] @ Gk.T + tau[O, None] * (1 - qk) * e0) - gtk).max())
        Gn = Gk / Gk[2, 2]
        errs_renorm.append(np.abs(_px(xs[O] @ Gn.T + tau[O, None] * (1 - qk) * e0) - gtk).max())
    out["off_plane_exact_scale_max_px"] = float(max(errs_exact))
    out["off_plane_renormalised_G33_max_px"] = float(max(errs_renorm))

    # Eq. (31): x_dot = (G' x* + tau e' - alpha' x)/alpha against central differences of the true pixels.
    tk, ht = 0.4, 1e-6
    qk, dq = q_min_acc(tk), 6 * tk - 6 * tk**2
    Gk = K @ sc.H(qk) @ Kinv
    Gamma_k = K @ Rotation.from_rotvec(qk * r0).as_matrix() @ Kinv
    dG = dq * (-Phi0 + (G0 - Phi0) @ Gamma_k @ g0)
    de = -dq * e0
    h = xs @ Gk.T + tau[:, None] * (1 - qk) * e0
    hd = xs @ dG.T + tau[:, None] * de
    v31 = (hd[:, :2] - _px(h) * hd[:, 2:3]) / h[:, 2:3]
    fdx = (sc.pixels(q_min_acc(tk + ht)) - sc.pixels(q_min_acc(tk - ht))) / (2 * ht)
    out["eq31_corrected_rel_error"] = float(np.linalg.norm(v31 - fdx) / np.linalg.norm(fdx))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default=os.path.join("docs", "img"))
    ap.add_argument("--checks-only", action="store_true")
    a = ap.parse_args(argv)
    sc = Scene()
    res = {"checks": checks(sc)}
    if not a.checks_only:
        res["prop3_khat"] = fig_prop3_khat(sc, os.path.join(a.out_dir, "math_prop3_khat.png"))
        res["unified_model"] = fig_unified_model(os.path.join(a.out_dir, "math_unified_model.png"))
    print(dumps_json(res, indent=2))


if __name__ == "__main__":
    main()
