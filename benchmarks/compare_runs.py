"""Compare two ``vs-bench`` runs episode by episode: how far apart is every metric?

    python -m benchmarks.compare_runs RUN_A RUN_B            # folders written by vs-bench --out
    python -m benchmarks.compare_runs RUN_A RUN_B --exact    # exit 1 unless the exact columns are identical
    python -m benchmarks.compare_runs RUN_A RUN_B --bitwise  # exit 1 unless every column is bit-identical
    python -m benchmarks.compare_runs RUN_A RUN_B --json diff.json

Rows of ``episodes.csv`` are matched by (controller, episode). For each numeric metric it reports
how many rows are bit-identical, the largest absolute difference and the largest relative one,
``|a - b| / max(|a|, |b|)``; for the discrete outcomes (success, termination, steps, counts) how
many episodes differ, and which. Wall-clock columns (``wall_s``) differ between any two runs and
are left out. ``--exact`` checks the columns that are exact across backends and BLAS kernels
(:data:`benchmarks.run.results_file.EXACT_COLUMNS`: identity, outcome, counts, plan flags);
``--bitwise`` every column, which holds between runs on one backend and one machine.
docs/reproducibility.md reports what each gives.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys

from benchmarks.run.results_file import EXACT_COLUMNS
from vs_env._json import dump_json

__all__ = ["load_episodes", "compare", "format_report", "main"]

KEY = ("controller", "episode")
TIMING = ("wall_s",)
DISCRETE = tuple(c for c in EXACT_COLUMNS if c not in KEY)


def load_episodes(run_dir: str) -> dict[tuple[str, str], dict[str, str]]:
    """``episodes.csv`` of a vs-bench output folder, keyed by (controller, episode)."""
    path = os.path.join(run_dir, "episodes.csv") if os.path.isdir(run_dir) else run_dir
    if not os.path.exists(path):
        raise ValueError(f"{path} does not exist: pass a folder written by `vs-bench --out DIR` (or its episodes.csv)")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or any(k not in rows[0] for k in KEY):
        raise ValueError(f"{path} has no (controller, episode) rows: is it a vs-bench episodes.csv?")
    return {tuple(r[k] for k in KEY): r for r in rows}


def _float(s: str) -> float | None:
    try:
        return float(s)
    except ValueError:
        return None


def compare(a: dict, b: dict) -> dict:
    """Per-metric differences between two ``load_episodes`` results (see the module docstring)."""
    keys = sorted(set(a) & set(b), key=lambda k: (k[0], int(k[1]) if k[1].isdigit() else k[1]))
    out = {"episodes": len(keys), "only_in_a": sorted(set(a) - set(b)), "only_in_b": sorted(set(b) - set(a)),
           "numeric": {}, "discrete": {}}
    if not keys:
        return out
    columns = [c for c in a[keys[0]] if c not in KEY and c not in TIMING and c in b[keys[0]]]
    for c in columns:
        va, vb = [a[k][c] for k in keys], [b[k][c] for k in keys]
        fa, fb = [_float(x) for x in va], [_float(x) for x in vb]
        if c in DISCRETE or any(x is None for x in fa + fb):
            diff = [f"{k[0]}#{k[1]}: {x} vs {y}" for k, x, y in zip(keys, va, vb) if x != y]
            out["discrete"][c] = {"differ": len(diff), "episodes": diff}
            continue
        same, max_abs, max_rel, worst = 0, 0.0, 0.0, None
        for k, x, y in zip(keys, fa, fb):
            if x == y or (math.isnan(x) and math.isnan(y)):
                same += 1
                continue
            if math.isnan(x) or math.isnan(y):  # converged in one run only: no finite difference
                max_abs = max_rel = math.inf
                worst = f"{k[0]}#{k[1]}"
                continue
            d = abs(x - y)
            if d > max_abs:
                worst = f"{k[0]}#{k[1]}"
            max_abs = max(max_abs, d)
            max_rel = max(max_rel, d / max(abs(x), abs(y)))
        out["numeric"][c] = {"identical": same, "max_abs": max_abs, "max_rel": max_rel, "worst_episode": worst}
    same_rows = not out["only_in_a"] and not out["only_in_b"]
    out["exact_identical"] = same_rows and all(out["discrete"][c]["differ"] == 0 for c in DISCRETE if c in out["discrete"])
    out["bit_identical"] = (same_rows and all(v["differ"] == 0 for v in out["discrete"].values())
                            and all(v["identical"] == len(keys) for v in out["numeric"].values()))
    return out


def format_report(res: dict, name_a: str = "A", name_b: str = "B") -> str:
    n = res["episodes"]
    lines = [f"{n} episodes in both runs ({name_a} vs {name_b})"]
    for side, name in (("only_in_a", name_a), ("only_in_b", name_b)):
        if res[side]:
            lines.append(f"only in {name}: {len(res[side])} episodes")
    lines += ["", f"{'metric':<26} {'identical':>10} {'max |a-b|':>11} {'max rel':>9}  worst episode"]
    for c, v in res["numeric"].items():
        lines.append(f"{c:<26} {v['identical']:>6}/{n:<3} {v['max_abs']:>11.3g} {v['max_rel']:>9.2g}  {v['worst_episode'] or '-'}")
    lines.append("")
    for c, v in res["discrete"].items():
        lines.append(f"{c:<26} {'same in all' if v['differ'] == 0 else str(v['differ']) + ' differ'}")
        lines += [f"    {e}" for e in v["episodes"][:10]]
    lines += ["", "exact columns identical (identity, outcome, counts, plan flags): "
              + ("yes" if res.get("exact_identical") else "no"),
              "bit-identical (wall-clock columns aside): " + ("yes" if res.get("bit_identical") else "no")]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.compare_runs", description=__doc__.splitlines()[0])
    ap.add_argument("run_a", help="a vs-bench --out folder (or its episodes.csv)")
    ap.add_argument("run_b", help="another one, of the same suite, seed and controllers")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--exact", action="store_true",
                    help="exit 1 unless the columns exact across backends (identity, outcome, counts, plan flags) are identical")
    ap.add_argument("--bitwise", action="store_true", help="exit 1 unless every column but wall_s is bit-identical")
    a = ap.parse_args(argv)
    try:
        res = compare(load_episodes(a.run_a), load_episodes(a.run_b))
    except ValueError as exc:
        print(f"compare_runs: error: {exc}", file=sys.stderr)
        return 2
    print(format_report(res, a.run_a, a.run_b))
    if a.json:
        with open(a.json, "w") as f:
            dump_json(res, f, indent=1, default=str)
    if a.bitwise and not res.get("bit_identical"):
        return 1
    return 1 if a.exact and not res.get("exact_identical") else 0


if __name__ == "__main__":
    sys.exit(main())
