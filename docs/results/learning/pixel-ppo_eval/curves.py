"""Learning curves of every pixel PPO seed: success and the median goal error after 10 s, against env steps and wall time.

    PYTHONPATH=$PWD python docs/results/learning/pixel-ppo_eval/curves.py [RUNS] [OUT.png]

Reads RUNS/pixel-ppo_s<seed>/eval.csv (the in-training evaluations on the first 30 ``default-pixels``
episodes; default RUNS docs/results/learning) and writes OUT (default docs/img/learning_pixel-ppo.png).
``benchmarks.report.figures.learning_seeds`` draws the feature policies; it reads the runs the learning
report scores, which leaves pixel policies out.
"""
import glob
import os
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from benchmarks.report.figures.learning_curve import read_eval_csv  # noqa: E402


def main():
    runs = sys.argv[1] if len(sys.argv) > 1 else "docs/results/learning"
    out = sys.argv[2] if len(sys.argv) > 2 else "docs/img/learning_pixel-ppo.png"
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharey="row")
    for path in sorted(glob.glob(os.path.join(runs, "pixel-ppo_s*", "eval.csv"))):
        seed = re.search(r"pixel-ppo_s(\d+)", path).group(1)
        rows = read_eval_csv(path)
        for col, x in enumerate(([r["steps"] / 1e6 for r in rows], [r["train_wall_s"] / 60 for r in rows])):
            axes[0, col].plot(x, [r["success_rate"] for r in rows], "o-", label=f"seed {seed}")
            axes[1, col].plot(x, [r["final_error_px_median"] for r in rows], "o-", label=f"seed {seed}")
    n = int(rows[-1]["episodes"])
    axes[0, 0].set_ylabel(f"success, first {n} default-pixels episodes")
    axes[1, 0].set_ylabel("goal error after 10 s (px, median)")
    for ax in axes[1]:
        ax.axhline(135.4, color="k", ls="--", lw=0.8, label="initial error (median, 200 episodes)")
    axes[1, 0].set_xlabel("env steps (M)")
    axes[1, 1].set_xlabel("training wall time (min, evaluations excluded)")
    axes[0, 0].set_ylim(-0.02, 1.02)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[1, 1].legend(fontsize=8)
    fig.suptitle("PPO from 84x84 pixels (pixels-v1, SmallCNN, twist action), every seed", fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=100)
    print(out)


if __name__ == "__main__":
    main()
