"""Summaries (JSON, Markdown) and figures (PNG) of a benchmark run."""

from __future__ import annotations

import glob
import json
import math
import os
import platform
import subprocess

import numpy as np

from benchmarks.metrics import METRICS

__all__ = ["summarise", "write_summary", "markdown_table", "write_figures", "versions"]

#: Metrics summarised as {median, mean, max} (the non-numeric ones are left out).
NUMERIC = tuple(m for m in METRICS if m not in ("success", "termination")) + ("wall_s",)
#: Columns of the Markdown table: (metric, statistic, header).
TABLE = (
    ("final_error_px", "median", "final error (px, median)"),
    ("max_tracking_error_px", "median", "max tracking error (px, median)"),
    ("max_retreat_m", "max", "max retreat (m)"),
    ("path_length_ratio", "median", "path / planned (median)"),
    ("convergence_time_s", "median", "convergence (s, median)"),
)


def _float(v) -> float:
    if isinstance(v, (int, float)):
        return float(v)
    s = str(v).strip().lower()
    if s in ("true", "false"):
        return 1.0 if s == "true" else 0.0
    try:
        return float(s)
    except ValueError:
        return math.nan


def _stats(values) -> dict:
    a = np.array([_float(v) for v in values], float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": None, "mean": None, "max": None}
    return {"median": float(np.median(a)), "mean": float(np.mean(a)), "max": float(np.max(a))}


def summarise(rows: list[dict]) -> dict:
    """Per controller: episodes, success_rate, termination counts and each metric's median/mean/max."""
    out: dict = {}
    for name in dict.fromkeys(r["controller"] for r in rows):
        rs = [r for r in rows if r["controller"] == name]
        succ = [_float(r["success"]) for r in rs]
        entry = {"episodes": len(rs), "success_rate": float(np.mean(succ)) if rs else 0.0}
        terms: dict = {}
        for r in rs:
            terms[r["termination"]] = terms.get(r["termination"], 0) + 1
        entry["terminations"] = dict(sorted(terms.items()))
        for m in NUMERIC:
            entry[m] = _stats(r[m] for r in rs)
        out[name] = entry
    return out


def versions() -> dict:
    import importlib.metadata as md

    v = {"python": platform.python_version()}
    for pkg in ("vs-env", "numpy", "scipy", "opencv-python-headless", "gymnasium", "pybullet", "stable-baselines3", "torch"):
        try:
            v[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            v[pkg] = None
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        v["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True).stdout.strip()
        v["git_dirty"] = bool(dirty)
    except (OSError, subprocess.CalledProcessError):
        v["git_commit"] = None
    return v


def markdown_table(summary: dict, suite: str, env_id: str, seed: int) -> str:
    head = ["controller", "episodes", "success"] + [h for _, _, h in TABLE]
    lines = [f"Suite `{suite}` on `{env_id}`, seed {seed}.", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, e in summary.items():
        cells = [f"`{name}`", str(e["episodes"]), f"{100 * e['success_rate']:.0f}%"]
        for m, stat, _ in TABLE:
            v = e[m][stat]
            cells.append("-" if v is None else f"{v:.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Terminations: " + "; ".join(
        f"`{n}`: " + ", ".join(f"{k} {c}" for k, c in e["terminations"].items()) for n, e in summary.items()
    ))
    return "\n".join(lines)


def write_summary(out_dir: str, rows: list[dict], suite: str, env_id: str, seed: int, extra: dict | None = None) -> dict:
    summary = summarise(rows)
    doc = {"suite": suite, "env_id": env_id, "seed": seed, "versions": versions(), "controllers": summary}
    if extra:
        doc.update(extra)
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(doc, f, indent=2)
    md = markdown_table(summary, suite, env_id, seed)
    with open(os.path.join(out_dir, "summary.md"), "w") as f:
        f.write(md + "\n")
    return doc


# -- figures -------------------------------------------------------------------------------


def _load_trajectories(out_dir: str) -> dict:
    trajs: dict = {}
    for p in sorted(glob.glob(os.path.join(out_dir, "trajectories", "*.npz"))):
        stem = os.path.basename(p)[:-4]
        name, _, idx = stem.rpartition("_")
        with np.load(p) as z:
            trajs.setdefault(name, {})[int(idx)] = {k: z[k] for k in z.files}
    return trajs


def write_figures(out_dir: str, rows: list[dict], summary: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    names = list(summary)
    colours = {n: plt.cm.tab10(i % 10) for i, n in enumerate(names)}

    # 1. Success rate per controller.
    fig, ax = plt.subplots(figsize=(max(4, 1.1 * len(names)), 3.2))
    ax.bar(names, [100 * summary[n]["success_rate"] for n in names], color=[colours[n] for n in names])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Success rate")
    plt.setp(ax.get_xticklabels(), rotation=20, ha="right")
    fig.tight_layout()
    paths.append(_save(fig, out_dir, "success_rate.png"))

    trajs = _load_trajectories(out_dir)
    if not trajs:
        return paths
    eps = sorted({i for t in trajs.values() for i in t})

    # 2. Error curves: max feature error to the desired image, per episode kept.
    fig, axes = plt.subplots(1, len(eps), figsize=(4.2 * len(eps), 3.2), squeeze=False)
    for j, i in enumerate(eps):
        ax = axes[0, j]
        for n in names:
            tr = trajs.get(n, {}).get(i)
            if tr is None:
                continue
            t = np.arange(len(tr["error_px"])) * float(tr["dt"])
            ax.semilogy(t, np.maximum(tr["error_px"], 1e-3), color=colours[n], label=n)
        ax.set_title(_label(rows, i))
        ax.set_xlabel("time (s)")
        ax.set_ylabel("max feature error (px)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out_dir, "error_curves.png"))

    # 3. Image trajectories, planned against followed (the seed's Fig. 9), first episode kept.
    i0 = eps[0]
    shown = [n for n in names if i0 in trajs.get(n, {})]
    ncols = min(4, len(shown))
    nrows = -(-len(shown) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 3.2 * nrows), squeeze=False)
    for ax in axes.ravel()[len(shown):]:
        ax.set_visible(False)
    for j, n in enumerate(shown):
        tr = trajs[n][i0]
        ax = axes.ravel()[j]
        ref = tr["reference"].reshape(len(tr["reference"]), -1, 2)
        cur = tr["features"].reshape(len(tr["features"]), -1, 2)
        for p in range(ref.shape[1]):
            ax.plot(ref[:, p, 0], ref[:, p, 1], "--", color="0.5", lw=1)
            ax.plot(cur[:, p, 0], cur[:, p, 1], color=colours[n], lw=1.2)
        d = tr["desired"].reshape(-1, 2)
        ax.plot(cur[0, :, 0], cur[0, :, 1], "o", mfc="none", color="k", ms=5)
        ax.plot(d[:, 0], d[:, 1], "x", color="k", ms=6)
        ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_title(f"{n}\n{_label(rows, i0)}", fontsize=8)
    fig.suptitle("image trajectories: planned (dashed) vs followed; o start, x desired", fontsize=8)
    fig.tight_layout()
    paths.append(_save(fig, out_dir, "image_trajectories.png"))

    # 4. 3D camera paths in the desired camera frame.
    fig = plt.figure(figsize=(4.5 * len(eps), 4))
    for j, i in enumerate(eps):
        ax = fig.add_subplot(1, len(eps), j + 1, projection="3d")
        planned = None
        for n in names:
            tr = trajs.get(n, {}).get(i)
            if tr is None:
                continue
            c = tr["centres"]
            ax.plot(c[:, 0], c[:, 1], c[:, 2], color=colours[n], label=n)
            planned = tr["planned_centres"]
        if planned is not None:
            ax.plot(planned[:, 0], planned[:, 1], planned[:, 2], "k--", lw=1, label="planned")
        ax.scatter([0], [0], [0], color="k", marker="x")
        ax.set_title(_label(rows, i), fontsize=8)
        ax.set_xlabel("x* (m)")
        ax.set_ylabel("y* (m)")
        ax.set_zlabel("z* (m)")
    fig.axes[0].legend(fontsize=6)
    fig.tight_layout()
    paths.append(_save(fig, out_dir, "camera_paths.png"))
    return paths


def _label(rows, i) -> str:
    for r in rows:
        if int(r["episode"]) == i:
            return f"episode {i}: {r['label']}"
    return f"episode {i}"


def _save(fig, out_dir, name) -> str:
    import matplotlib.pyplot as plt

    p = os.path.join(out_dir, name)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
