"""What a ``vs-train`` run records beside its policy: package versions, the git state it trained from, the curve.

Split from :mod:`benchmarks.train` (the command line and the training loop) so that file stays one job."""

from __future__ import annotations

import os
import platform

import numpy as np

__all__ = ["versions", "git_state", "plot_curve"]


def versions() -> dict:
    import gymnasium
    import pybullet  # noqa: F401
    import stable_baselines3
    import torch

    import vs_env

    from importlib.metadata import PackageNotFoundError, version

    def v(pkg):
        try:
            return version(pkg)
        except PackageNotFoundError:
            return None

    return {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "pybullet": v("pybullet"), "scipy": v("scipy"), "vs_env": vs_env.__version__, "platform": platform.platform()}


def git_state() -> dict:
    """The commit this checkout trains from, and whether tracked files differ from it (None outside git)."""
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def git(*args):
        return subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, timeout=30, check=True).stdout.strip()

    try:
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}



def plot_curve(history, path, title, suite="default"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["steps"] for r in history]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, [r["success_rate"] for r in history], "o-")
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"success rate, {suite} suite")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
