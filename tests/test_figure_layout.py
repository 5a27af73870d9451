"""The benchmark figures' fixed layout keeps every text inside the figure and off the other texts.

``tight_layout`` used to guarantee this by measuring; the fixed inch margins must keep it. The
oracle is matplotlib's own renderer: the drawn window extents of the texts after a full draw.
"""

import numpy as np
import pytest

import benchmarks.report.figures.benchmark as B

NAMES = ["ibvs", "planned-ibvs-replan-limits", "pbvs", "a-long-plugged-in-agent-name"] + [f"agent-{k}" for k in range(9)]


def _inputs(n_names):
    names = NAMES[:n_names]
    rng = np.random.default_rng(0)
    summary, rows, trajs, picks = {}, [], {}, {}
    for k, n in enumerate(names):
        summary[n] = {"success_rate": 0.5, "success_ci": [0.3, 0.7], "successes": 100, "episodes": 200}
        picks[n] = [0, 1]
        trajs[n] = {}
        for i, term in ((0, "success" if k % 2 else "feature_lost"), (1, "time_limit")):
            rows.append({"controller": n, "episode": i, "label": "general 170° + 0.1 m, K-hat 30%", "termination": term})
            T = 50
            feats = 320 + np.cumsum(rng.normal(size=(T, 8)), axis=0)
            trajs[n][i] = {"error_px": np.abs(rng.normal(size=T)) * 100, "dt": 0.01, "success_tol_px": 1.0,
                           "features": feats, "reference": feats + 5, "desired": feats[-1], "image_size": (640, 480),
                           "centres": np.cumsum(rng.normal(size=(T, 3)), axis=0) * 0.01,
                           "planned_centres": np.cumsum(rng.normal(size=(T, 3)), axis=0) * 0.01,
                           "termination": term, "error": "" if term != "feature_lost" else "a point left the image"}
    labels = {(r["controller"], int(r["episode"])): r for r in rows}
    return summary, trajs, picks, labels


@pytest.mark.parametrize("n_names", [1, 4, 13])  # 13: the main job's agents, the tallest figures
@pytest.mark.parametrize("figure", ["_error_curves", "_image_trajectories", "_camera_paths"])
def test_texts_inside_the_figure_and_titles_clear_of_the_suptitle(tmp_path, monkeypatch, figure, n_names):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = {}

    def keep(fig, out_dir, name):
        drawn["fig"] = fig
        return name

    monkeypatch.setattr(B, "_save", keep)
    summary, trajs, picks, labels = _inputs(n_names)
    with plt.rc_context(B.FONT):
        getattr(B, figure)(str(tmp_path), summary, trajs, picks, labels, "suite default@v2 on vs_env/FreeCamera-v1")
    fig = drawn["fig"]
    try:
        fig.set_dpi(120)
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        W, H = fig.bbox.width, fig.bbox.height
        sup = fig._suptitle.get_window_extent(r)
        assert sup.y1 <= H + 1 and sup.y0 >= 0
        for ax in fig.axes:
            if not ax.get_visible():
                continue
            title = ax.title.get_window_extent(r)
            # Vertically inside the figure; below the suptitle, never through it.
            assert 0 <= title.y0 and title.y1 <= sup.y0 + 1, (figure, ax.get_title())
            for t in (ax.xaxis.label, ax.yaxis.label):
                if t.get_text():
                    e = t.get_window_extent(r)
                    assert e.x0 >= -1 and e.x1 <= W + 1 and e.y0 >= -1 and e.y1 <= H + 1, (figure, t.get_text())
    finally:
        plt.close(fig)
