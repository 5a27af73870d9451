"""The figures of a benchmark run (``vs-bench`` writes them next to summary.md).

* ``success_rate.png``: success per controller with Wilson 95% error bars, value
  labels (k/n), the suite and its episode count in the title; a 0% bar is drawn
  as a coloured base line with its label, never left out.
* ``error_curves.png``: one panel per controller, its median and worst episodes
  (by final error) against time, the success tolerance, a legend in every panel.
* ``image_trajectories.png``: per controller (rows) the median and worst episodes
  (columns): planned (dashed) and followed image paths, image frame, equal
  pixel axes on every panel.
* ``camera_paths.png``: per controller the camera centres in the desired camera
  frame for the same two episodes and the planner's path, on equal axis scales.

A controller keeps its colour across runs (:func:`controller_colour`); a panel of
a failed episode says so in red, with the termination or the agent's error.
"""

from __future__ import annotations

import math
import os
import zlib

import numpy as np

__all__ = ["controller_colour", "write_all"]

#: Fixed colours of the registered controllers and the shipped policies (colour-blind-safe Okabe-Ito set).
COLOURS = {
    "planned-ibvs": "#009E73",
    "residual-ppo": "#E69F00",
    "ibvs": "#0072B2",
    "ibvs-mean": "#56B4E9",
    "ibvs-desired": "#CC79A7",
    "pbvs": "#D55E00",
    "ppo": "#7F7F7F",
}
FONT = {"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "legend.fontsize": 8,
        "xtick.labelsize": 9, "ytick.labelsize": 9}
FAILED = "#C00000"


def controller_colour(name: str):
    """The controller's fixed colour; other names get a tab20 colour chosen by a hash of the name."""
    if name in COLOURS:
        return COLOURS[name]
    import matplotlib

    return matplotlib.colormaps["tab20"](zlib.crc32(name.encode()) % 20)


def write_all(out_dir: str, rows: list[dict], summary: dict, trajectories: dict, picks: dict, title: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.rc_context(FONT):
        paths = [_success_rate(out_dir, summary, title)]
        if trajectories:
            labels = {(r["controller"], int(r["episode"])): r for r in rows}
            paths.append(_error_curves(out_dir, summary, trajectories, picks, labels, title))
            paths.append(_image_trajectories(out_dir, summary, trajectories, picks, labels, title))
            paths.append(_camera_paths(out_dir, summary, trajectories, picks, labels, title))
    return paths


def _margins(fig, left, right, bottom, top, wspace=0.0, hspace=0.0, nrows=1, ncols=1) -> None:
    """A fixed layout, margins and gaps in inches (the suptitle sits 0.1 in from the top edge).

    ``tight_layout`` measured every text box of every panel, about half of a figure's drawing
    time, to find margins that these fixed panel sizes and title lengths already give."""
    w, h = fig.get_size_inches()
    aw = (w - left - right - wspace * (ncols - 1)) / ncols
    ah = (h - bottom - top - hspace * (nrows - 1)) / nrows
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace / aw, hspace=hspace / ah)


def _save(fig, out_dir, name) -> str:
    import matplotlib.pyplot as plt

    p = os.path.join(out_dir, name)
    # zlib level 3, not PIL's 6: the same pixels, about 40% less encoding time, files within 10% in size.
    fig.savefig(p, dpi=120, pil_kwargs={"compress_level": 3})
    plt.close(fig)
    return p


def _success_rate(out_dir, summary, title) -> str:
    import matplotlib.pyplot as plt

    names = list(summary)
    x = np.arange(len(names))
    rate = np.array([100 * (summary[n]["success_rate"] or 0.0) for n in names])
    ci = np.array([summary[n]["success_ci"] or [math.nan, math.nan] for n in names], float) * 100
    colours = [controller_colour(n) for n in names]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.15 * len(names) + 1.5), 4.0))
    ax.bar(x, rate, color=colours, edgecolor="k", linewidth=0.6, width=0.7)
    # A 0% bar has no area: its coloured base line keeps the controller visible.
    for xi, c in zip(x, colours):
        ax.plot([xi - 0.35, xi + 0.35], [0, 0], color=c, lw=4, solid_capstyle="butt", zorder=3)
    ax.errorbar(x, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], fmt="none", ecolor="k", capsize=4, lw=1.2)
    for xi, n, top in zip(x, names, ci[:, 1]):
        e = summary[n]
        ax.text(xi, (top if np.isfinite(top) else 0) + 2, f"{100 * (e['success_rate'] or 0):.0f}%\n{e['successes']}/{e['episodes']}",
                ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, names, rotation=20, ha="right")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 119)
    ax.set_yticks(range(0, 101, 20))
    n_eps = max((summary[n]["episodes"] for n in names), default=0)
    ax.set_title(f"Success rate, {title}, {n_eps} episodes per controller\n(error bars: Wilson 95% intervals)")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, out_dir, "success_rate.png")


def _grid(n, ncols=4):
    ncols = max(1, min(ncols, n))
    return -(-n // ncols), ncols


def _episode_text(labels, name, i, traj) -> tuple[str, bool]:
    r = labels.get((name, i))
    lab = r["label"] if r else ""
    term = (traj or {}).get("termination", r["termination"] if r else "")
    failed = str(term) != "success"
    why = ""
    if failed:
        err = str((traj or {}).get("error", "") or (r.get("error", "") if r else ""))
        why = f"FAILED: {term}" + (f" ({err[:60]})" if err else "")
    return f"ep {i}: {lab}" + (f"\n{why}" if why else ""), failed


def _title(ax, name, summary, labels, picks):
    """Controller name and success count; red, with FAILED, when even its median episode failed."""
    e = summary[name]
    p = picks.get(name, [])
    r = labels.get((name, p[0])) if p else None
    failed = r is None or r["termination"] != "success"
    ax.set_title(f"{name}: success {e['successes']}/{e['episodes']}" + ("\nFAILED on its median episode" if failed else ""),
                 color=FAILED if failed else "k")


def _kinds(picks, name):
    p = picks.get(name, [])
    return list(zip(("median", "worst"), p)) if len(p) == 2 else [("median = worst", p[0])] if p else []


def _error_curves(out_dir, summary, trajs, picks, labels, title) -> str:
    import matplotlib.pyplot as plt

    names = list(summary)
    nrows, ncols = _grid(len(names))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.4 * ncols, 3.4 * nrows), squeeze=False, sharey=True)
    for ax in axes.ravel()[len(names):]:
        ax.set_visible(False)
    for ax, n in zip(axes.ravel(), names):
        c = controller_colour(n)
        for (kind, i), ls in zip(_kinds(picks, n), ("-", "--")):
            tr = trajs.get(n, {}).get(i)
            text, failed = _episode_text(labels, n, i, tr)
            if tr is None or "error_px" not in tr:
                ax.text(0.5, 0.5 if ls == "-" else 0.3, f"{kind}: no steps\n{text}", transform=ax.transAxes,
                        ha="center", va="center", color=FAILED, fontsize=8, wrap=True)
                continue
            t = np.arange(len(tr["error_px"])) * float(tr["dt"])
            ax.semilogy(t, np.maximum(tr["error_px"], 1e-3), ls, color=c, lw=1.5, label=f"{kind}, {text}")
        tol = next((float(t["success_tol_px"]) for t in trajs.get(n, {}).values() if "success_tol_px" in t), None)
        if tol is not None:
            ax.axhline(tol, color="0.4", lw=0.8, ls=":", label=f"success tolerance {tol:g} px")
        _title(ax, n, summary, labels, picks)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("max feature error to s* (px)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="best", fontsize=7)
    fig.suptitle(f"Error curves, {title}: median and worst episode (by final error) of each controller",
                 y=1 - 0.1 / fig.get_figheight())
    _margins(fig, 0.75, 0.15, 0.5, 0.85, wspace=0.75, hspace=0.95, nrows=nrows, ncols=ncols)
    return _save(fig, out_dir, "error_curves.png")


def _image_trajectories(out_dir, summary, trajs, picks, labels, title) -> str:
    import matplotlib.pyplot as plt

    names = list(summary)
    fig, axes = plt.subplots(len(names), 2, figsize=(8.6, 3.5 * len(names)), squeeze=False)
    for row, n in enumerate(names):
        kinds = _kinds(picks, n)
        for col in range(2):
            ax = axes[row, col]
            if col >= len(kinds):
                ax.set_visible(False)
                continue
            kind, i = kinds[col]
            tr = trajs.get(n, {}).get(i)
            text, failed = _episode_text(labels, n, i, tr)
            ax.set_title(f"{n}, {kind}\n{text}", color=FAILED if failed else "k", fontsize=8)
            if tr is None or "features" not in tr:
                ax.text(0.5, 0.5, "no trajectory", transform=ax.transAxes, ha="center", color=FAILED)
                ax.set_xticks([])
                ax.set_yticks([])
                continue
            W, H = (int(v) for v in tr["image_size"])
            ref = tr["reference"].reshape(len(tr["reference"]), -1, 2)
            cur = tr["features"].reshape(len(tr["features"]), -1, 2)
            for p in range(ref.shape[1]):
                ax.plot(ref[:, p, 0], ref[:, p, 1], "--", color="0.45", lw=1)
                ax.plot(cur[:, p, 0], cur[:, p, 1], color=controller_colour(n), lw=1.3)
            d = tr["desired"].reshape(-1, 2)
            ax.plot(cur[0, :, 0], cur[0, :, 1], "o", mfc="none", color="k", ms=5, label="start")
            ax.plot(d[:, 0], d[:, 1], "x", color="k", ms=6, label="desired")
            ax.add_patch(plt.Rectangle((-0.5, -0.5), W, H, fill=False, color="0.3", lw=0.8))
            # The same frame (image plus a margin) on every panel: equal aspect, comparable panels.
            m = 0.1 * max(W, H)
            ax.set_xlim(-m, W + m)
            ax.set_ylim(H + m, -m)  # image rows grow downward
            ax.set_aspect("equal")
            ax.set_xlabel("u (px)")
            ax.set_ylabel("v (px)")
    fig.suptitle(f"Image trajectories, {title}\nplanned reference (dashed grey) vs followed; o start, x desired",
                 fontsize=10, y=1 - 0.1 / fig.get_figheight())
    _margins(fig, 0.7, 0.15, 0.5, 1.15, wspace=0.8, hspace=1.0, nrows=len(names), ncols=2)
    return _save(fig, out_dir, "image_trajectories.png")


def _camera_paths(out_dir, summary, trajs, picks, labels, title) -> str:
    import matplotlib.pyplot as plt

    names = list(summary)
    nrows, ncols = _grid(len(names), 3)
    fig = plt.figure(figsize=(5.0 * ncols, 4.6 * nrows))
    for j, n in enumerate(names):
        ax = fig.add_subplot(nrows, ncols, j + 1, projection="3d")
        pts = [np.zeros((1, 3))]
        for (kind, i), ls in zip(_kinds(picks, n), ("-", "--")):
            tr = trajs.get(n, {}).get(i)
            text, failed = _episode_text(labels, n, i, tr)
            if tr is None or "centres" not in tr:
                continue
            c, pl = tr["centres"], tr["planned_centres"]
            ax.plot(c[:, 0], c[:, 1], c[:, 2], ls, color=controller_colour(n), lw=1.5, label=f"{kind}, ep {i}"
                    + (" (failed)" if failed else ""))
            ax.plot(pl[:, 0], pl[:, 1], pl[:, 2], ls, color="k", lw=0.8, alpha=0.6, label=f"planned, ep {i}")
            pts += [c, pl]
        ax.scatter([0], [0], [0], color="k", marker="x", s=30)
        P = np.concatenate(pts)
        centre, half = (P.max(0) + P.min(0)) / 2, max(float((P.max(0) - P.min(0)).max()) / 2, 0.02)
        # One scale on all three axes: the shape of the path is not distorted.
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        _title(ax, n, summary, labels, picks)
        ax.set_xlabel("x* (m)")
        ax.set_ylabel("y* (m)")
        ax.set_zlabel("z* (m)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(f"Camera centres in the desired camera frame, {title}: median (solid) and worst (dashed) episode",
                 y=1 - 0.1 / fig.get_figheight())
    _margins(fig, 0.3, 0.3, 0.3, 1.0, wspace=0.5, hspace=0.6, nrows=nrows, ncols=ncols)
    return _save(fig, out_dir, "camera_paths.png")
