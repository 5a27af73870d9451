"""Learning curves of every seed, one figure per algorithm: success and tracking error against env steps and wall time.

    python -m benchmarks.report.figures.learning_seeds [--runs docs/results/learning] [--out docs/img]

Reads each run's ``eval.csv`` (written by ``vs-train --eval-every``: the ``default`` suite's first
episodes, evaluated while training) from the folders ``<algo>_s<seed>`` and writes
``OUT/learning_<algo>.png``: success rate and the median of the mean tracking error, against env
steps and against training wall time (evaluations excluded), one line per seed. The dashed line is
planned-ibvs on the same episodes when ``RUNS/summary.json`` holds it.
"""

from __future__ import annotations

import argparse
import os

from benchmarks.report.figures.learning_curve import read_eval_csv
from benchmarks.report.learning import discover_runs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="docs/results/learning")
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--planned-ibvs-success", type=float, default=None,
                    help="planned-ibvs success rate on the evaluation episodes, drawn as a reference line")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(a.out, exist_ok=True)
    for algo, seeds in discover_runs(a.runs).items():
        fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharey="row")
        episodes = None
        for seed, path in sorted(seeds.items()):
            rows = read_eval_csv(os.path.join(path, "eval.csv"))
            episodes = int(rows[-1]["episodes"])
            steps = [r["steps"] / 1e6 for r in rows]
            wall = [r["train_wall_s"] / 60 for r in rows]
            for col, x in enumerate((steps, wall)):
                axes[0, col].plot(x, [r["success_rate"] for r in rows], "o-", ms=3, label=f"seed {seed}")
                axes[1, col].semilogy(x, [r["mean_tracking_error_px_median"] for r in rows], "o-", ms=3,
                                      label=f"seed {seed}")
        for col, xlabel in enumerate(("env steps (millions)", "training wall time (min, evaluations excluded)")):
            axes[1, col].set_xlabel(xlabel)
            if a.planned_ibvs_success is not None:
                axes[0, col].axhline(a.planned_ibvs_success, ls="--", c="k", lw=1, label="planned-ibvs")
            for row in (0, 1):
                axes[row, col].grid(alpha=0.3)
        axes[0, 0].set_ylabel(f"success rate, default suite\n(first {episodes} episodes)")
        axes[0, 0].set_ylim(-0.03, 1.03)
        axes[1, 0].set_ylabel("mean tracking error (px), median")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"{algo}: every seed", fontsize=10)
        fig.tight_layout()
        out = os.path.join(a.out, f"learning_{algo}.png")
        fig.savefig(out, dpi=100)
        plt.close(fig)
        print(f"written to {out}")


if __name__ == "__main__":
    main()
