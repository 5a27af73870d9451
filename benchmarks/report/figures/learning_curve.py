"""The learning curves of the shipped policies: default-suite success and tracking error against env steps.

    python -m benchmarks.report.figures.learning_curve [--out docs/img/learning_curve.png]

Reads the evaluation records that ``vs-train --eval-every`` wrote and that ship
beside each policy (``controllers/policies/<name>.eval.csv``); the dashed line
is planned-ibvs on the same episodes (the residual policy's step-0 evaluation
is planned-ibvs with a near-zero residual).
"""

from __future__ import annotations

import argparse
import csv
import os

from controllers.learning.agent import POLICY_DIR

CURVES = {"residual-ppo": "residual_ppo.eval.csv", "ppo": "ppo.eval.csv"}


def read_eval_csv(path):
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img/learning_curve.png")
    ap.add_argument("--planned-ibvs-success", type=float, default=None,
                    help="planned-ibvs success rate on the same episodes, drawn as a reference line")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, fname in CURVES.items():
        path = os.path.join(POLICY_DIR, fname)
        if not os.path.exists(path):
            continue
        rows = read_eval_csv(path)
        steps = [r["steps"] / 1e3 for r in rows]
        ax1.plot(steps, [r["success_rate"] for r in rows], "o-", label=name)
        ax2.semilogy(steps, [r["mean_tracking_error_px_median"] for r in rows], "o-", label=name)
    if a.planned_ibvs_success is not None:
        ax1.axhline(a.planned_ibvs_success, ls="--", c="k", lw=1, label="planned-ibvs")
    ax1.set_xlabel("env steps (thousands)")
    ax1.set_ylabel("success rate, default suite (20 episodes)")
    ax1.set_ylim(-0.03, 1.03)
    ax2.set_xlabel("env steps (thousands)")
    ax2.set_ylabel("mean tracking error (px), median")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"written to {a.out}")


if __name__ == "__main__":
    main()
