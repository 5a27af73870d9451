"""The seed's Fig. 9/10 on vs-env: planned-IBVS tracking a large motion, correct vs bad calibration.

Mezouar & Chaumette, Section 8.2, Figs. 9 and 10: (a) planned image
trajectories, (b) followed trajectories, (c) error to the desired image,
(d) tracking error to the plan. Here on ``vs_env/FreeCamera-v0`` with the
``square4`` target, a 170° roll about the optical axis, and two rows:

* correct calibration: K-hat = K, d-hat* = d*;
* bad calibration: K-hat 30% off on fx, fy, cx and cy, and d-hat* = 2 d*
  (the seed used 30% on K and d-hat* = 0.5 m for a true 0.9 m).

Both rows use ``planned-ibvs`` with lambda = 4: with lambda = 1 the
miscalibrated run has not settled below 0.5 px when the episode ends.

    python -m benchmarks.studies.figures.tracking [--out docs/img/planned_ibvs_tracking.png]
    python -m benchmarks.studies.figures.tracking --table [--env vs_env/EyeInHand-v0]   # the README's roll table
"""

from __future__ import annotations

import argparse
import os

import gymnasium
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import vs_env  # noqa: F401,E402  (registers the ids)
from controllers import make_controller  # noqa: E402
from vs_env.geometry import exp_so3, inverse_pose, make_pose  # noqa: E402
from vs_env._json import dumps_json  # noqa: E402

ROLL_DEG = 170.0
GAIN = 4.0
CASES = [
    ("correct calibration", {"calibration_error": 0.0, "depth_error": 1.0}),
    ("bad calibration: K-hat +30%, d-hat* = 2 d*", {"calibration_error": 0.3, "depth_error": 2.0}),
]


def roll_poses(angle_deg: float, depth: float = 0.5):
    cdMo = inverse_pose(make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, depth]))
    cdMc = make_pose(exp_so3([0.0, 0.0, np.radians(angle_deg)]), np.zeros(3))
    return inverse_pose(cdMc) @ cdMo, cdMo


def run_case(options: dict, gain: float = GAIN) -> dict:
    """One episode; histories of the features, the reference and the errors (px)."""
    env = gymnasium.make("vs_env/FreeCamera-v0", success_tol_px=0.5)
    cMo, cdMo = roll_poses(ROLL_DEG)
    obs, info = env.reset(seed=0, options={"cMo": cMo, "cdMo": cdMo, **options})
    agent = make_controller("planned-ibvs", gain=gain)
    agent.reset(obs, info)
    n = len(obs["visible"])
    feats, refs = [np.array(obs["features"], float).reshape(n, 2)], [np.array(obs["reference"], float).reshape(n, 2)]
    desired = obs["desired"].reshape(n, 2)
    termination = None
    while True:
        obs, _, term, trunc, inf = env.step(agent.act(obs))
        feats.append(np.array(obs["features"], float).reshape(n, 2))
        refs.append(np.array(obs["reference"], float).reshape(n, 2))
        if term or trunc:
            termination = inf["termination"]
            break
    # The full plan, sampled finely, for panel (a).
    plan = env.unwrapped.path.points(np.linspace(0.0, 1.0, 400))
    s, r = np.array(feats, float), np.array(refs, float)
    out = {
        "t": np.arange(len(s)) * info["dt"],
        "features": s,
        "reference": r,
        "plan": plan,
        "desired": desired,
        "error": np.linalg.norm(s - desired, axis=2),
        "tracking": np.linalg.norm(s - r, axis=2),
        "termination": termination,
        "size": (env.unwrapped.camera.width, env.unwrapped.camera.height),
    }
    env.close()
    return out


def plot(results, out_path: str) -> None:
    fig, axes = plt.subplots(len(results), 4, figsize=(17, 4.2 * len(results)), constrained_layout=True)
    colours = plt.cm.tab10(np.arange(10))
    for row, (label, res) in enumerate(results):
        W, H = res["size"]
        ax_plan, ax_follow, ax_err, ax_track = axes[row]
        for ax, traj, title in ((ax_plan, res["plan"], "(a) planned trajectories"), (ax_follow, res["features"], "(b) followed trajectories")):
            for i in range(traj.shape[1]):
                ax.plot(traj[:, i, 0], traj[:, i, 1], color=colours[i], lw=1.5)
                ax.plot(*traj[0, i], "o", color=colours[i], ms=6, mfc="none")
                ax.plot(*res["desired"][i], "x", color=colours[i], ms=8, mew=2)
            ax.add_patch(plt.Rectangle((-0.5, -0.5), W, H, fill=False, ls="--", color="0.5"))
            ax.set_xlim(-20, W + 20)
            ax.set_ylim(H + 20, -20)  # image rows grow downward
            ax.set_aspect("equal")
            ax.set_title(f"{title}\n{label}", fontsize=9)
            ax.set_xlabel("u (px)")
            ax.set_ylabel("v (px)")
        for i in range(res["error"].shape[1]):
            ax_err.plot(res["t"], res["error"][:, i], color=colours[i], lw=1.2, label=f"point {i}")
            ax_track.plot(res["t"], res["tracking"][:, i], color=colours[i], lw=1.2)
        ax_err.set_title(f"(c) error to the desired image |s - s*(1)| (px)\nfinal {res['error'][-1].max():.2f} px, {res['termination']}", fontsize=9)
        ax_track.set_title(f"(d) tracking error |s - s*(t)| (px)\nmax {res['tracking'].max():.2f} px", fontsize=9)
        for ax in (ax_err, ax_track):
            ax.set_xlabel("time (s)")
            ax.grid(alpha=0.3)
        ax_err.legend(fontsize=7)
    fig.suptitle(f"planned-ibvs (lambda = {GAIN:g}) on FreeCamera-v0, square4, {ROLL_DEG:g}° roll about the optical axis", fontsize=11)
    os.makedirs(os.path.dirname(out_path) or ".", exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)


def roll_table(env_id: str = "vs_env/FreeCamera-v0", angles=(160.0, 175.0, 180.0), **env_kwargs) -> str:
    """Markdown table: final error, max tracking error and camera retreat per controller on rolls.

    Default env settings (v_max = 0.25 m/s, w_max = 1.5 rad/s, T = 4 s, 600
    steps, features lost end the episode), default controller parameters,
    desired camera 0.5 m from the board. The retreat is the largest increase
    of the mean ground-truth depth of the points (read by this script, never
    by the agents).
    """
    from controllers import CONTROLLERS

    env = gymnasium.make(env_id, **env_kwargs)
    head = "| controller | " + " | ".join(f"{a:g}° roll: final / max tracking (px), retreat (m), end" for a in angles) + " |"
    lines = [head, "|---" * (len(angles) + 1) + "|"]
    for name in CONTROLLERS:
        cells = []
        for angle in angles:
            cMo, cdMo = roll_poses(angle)
            obs, info = env.reset(seed=0, options={"cMo": cMo, "cdMo": cdMo})
            agent = make_controller(name)
            agent.reset(obs, info)
            z0 = info["ground_truth"]["depths"].mean()
            retreat, track = 0.0, 0.0
            while True:
                obs, _, term, trunc, inf = env.step(agent.act(obs))
                retreat = max(retreat, inf["ground_truth"]["depths"].mean() - z0)
                track = max(track, inf["tracking_error_px"])
                if term or trunc:
                    break
            end = inf["termination"] or "truncated"
            cells.append(f"{inf['error_px']:.2f} / {track:.2f}, {retreat:.2f}, {end}")
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    env.close()
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img/planned_ibvs_tracking.png")
    ap.add_argument("--table", action="store_true", help="print the roll table (Markdown) instead of drawing the figure")
    ap.add_argument("--env", default="vs_env/FreeCamera-v0", help="env id for --table")
    args = ap.parse_args(argv)
    if args.table:
        table = roll_table(args.env)
        print(table)
        return {"table": table}
    results = [(label, run_case(opts)) for label, opts in CASES]
    plot(results, args.out)
    summary = {
        label: {
            "termination": r["termination"],
            "final_error_px": float(r["error"][-1].max()),
            "max_tracking_error_px": float(r["tracking"].max()),
            "steps": int(len(r["t"]) - 1),
        }
        for label, r in results
    }
    print(dumps_json({"figure": args.out, "cases": summary}, indent=2))
    return summary


if __name__ == "__main__":
    main()
