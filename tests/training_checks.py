"""A check shared by the training tests: vs-bench's rows of a trained policy against its in-training evaluation."""

from __future__ import annotations

import numpy as np
import pytest


def assert_bench_matches_training_eval(meta: dict, bench, episodes: int) -> None:
    """``bench/episodes.csv`` (one agent, ``episodes`` rows) ran without error and agrees with ``meta["final_eval"]``.

    The same policy on the same episodes: the mean final error equals the training record's to 1e-12 relative
    and the success rate exactly.
    """
    rows = [line.split(",") for line in (bench / "episodes.csv").read_text().splitlines()]
    col = {k: i for i, k in enumerate(rows[0])}
    assert len(rows) == episodes + 1 and all(r[col["error"]] == "" for r in rows[1:])
    final = [float(r[col["final_error_px"]]) for r in rows[1:]]
    assert meta["final_eval"]["episodes"] == episodes
    assert meta["final_eval"]["final_error_px_mean"] == pytest.approx(float(np.mean(final)), rel=1e-12)
    assert meta["final_eval"]["success_rate"] == np.mean([r[col["success"]] == "true" for r in rows[1:]])
