"""The arm and omnidirectional results page: arm@v3, omni@v3 and arm-joints@v3 side by side, written into the
generated blocks of ``docs/results/arm_omni.md`` (the prose around them is kept).

    vs-bench --out docs/results/default                                     # the main job: default + arm@v3
    vs-bench --suite omni@v3 --out docs/results/omni_v3 --backend vector
    vs-bench --suite arm-joints@v3 --out docs/results/arm_joints_v3 --backend vector \\
        --controllers planned-ibvs,planned-ibvs-replan,planned-ibvs-replan-limits,planned-ibvs-selfcal
    vs-bench --suite arm@v3 --env vs_env/FreeCamera-v2 --out docs/results/arm_v3_free --backend vector --no-figures
    python -m benchmarks.studies.arm_omni                                   # the page's tables

Blocks (``<!-- arm-omni NAME -->`` ... ``<!-- /arm-omni NAME -->``):

* ``overview``: every agent's successes on the free camera (default@v2, the suite the learned policies were
  trained for), the arm (arm@v3) and the omnidirectional arm (omni@v3), with Wilson 95% intervals;
* ``arm`` and ``omni``: each run's summary table, plan feasibility and paired comparisons against planned-ibvs
  (:func:`benchmarks.report.summary.summary_markdown`, the run's own summary.md);
* ``joints``: each agent with and without joint-aware plans on the same 200 episodes (arm-joints@v3 uses arm@v3's
  seeds): successes (McNemar), and the episodes ended by ``joint_limit`` or ``singularity``, paired;
* ``transfer``: each agent on arm@v3's episodes on the free camera (``--env vs_env/FreeCamera-v2``) against the
  same episodes on the arm, paired: what the arm itself costs an agent, the free-camera policies included;
* ``timing``: each agent's seconds (the sum of its episodes' ``wall_s``) and episodes per run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from benchmarks.report.main_job_table import replace_table
from benchmarks.report.stats import mcnemar_exact
from benchmarks.report.summary import compare_agents, summarise, summary_markdown, verdict_text
from benchmarks.run.results_file import read_rows

__all__ = ["overview_table", "paired_table", "joints_table", "transfer_table", "timing_table", "main"]

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_RES = os.path.join(_ROOT, "docs", "results")
PAGE = os.path.join(_RES, "arm_omni.md")
RUNS = {"free": os.path.join(_RES, "default"), "arm": os.path.join(_RES, "default", "arm"),
        "omni": os.path.join(_RES, "omni_v3"), "joints": os.path.join(_RES, "arm_joints_v3"),
        "arm_free": os.path.join(_RES, "arm_v3_free")}
#: The terminations a joint-aware plan is meant to avoid.
ARM_FAILURES = ("joint_limit", "singularity")


def _load(folder: str):
    """(run, rows) of a vs-bench folder; ``run["controllers"]`` is the summary of the rows it holds (so that an
    unfinished run reports what it has: the summary of its finished agents, as summary.json would hold them)."""
    with open(os.path.join(folder, "run.json")) as f:
        run = json.load(f)
    rows = read_rows(os.path.join(folder, "episodes.csv"))
    return {**run, "controllers": summarise(rows)}, rows


def _cell(e: dict | None) -> str:
    if e is None:
        return "not run"
    lo, hi = e["success_ci"]
    k = round(e["success_rate"] * e["episodes"])
    return f"{k}/{e['episodes']} [{100 * lo:.0f}%, {100 * hi:.0f}%]"


def overview_table(docs: dict) -> str:
    """Markdown: successes / episodes [Wilson 95%] of every agent of any run, one column per run."""
    names = list(dict.fromkeys(n for d in docs.values() for n in d["controllers"]))
    head = [f"`{d['suite']}@v{d['suite_version']}` ({d['env_id'].split('/')[-1]})" for d in docs.values()]
    lines = ["| agent | " + " | ".join(head) + " |", "|---" * (len(docs) + 1) + "|"]
    for n in names:
        lines.append(f"| `{n}` | " + " | ".join(_cell(d["controllers"].get(n)) for d in docs.values()) + " |")
    return "\n".join(lines)


def timing_table(runs: dict) -> str:
    """Markdown: each agent's summed episode ``wall_s`` per run (on the vector backend, its chunks' wall time)."""
    names = list(dict.fromkeys(r["controller"] for _, rows in runs.values() for r in rows))
    head = [f"`{d['suite']}@v{d['suite_version']}` ({d['env_id'].split('/')[-1]})" for d, _ in runs.values()]
    lines = ["| agent | " + " | ".join(head) + " |", "|---" * (len(runs) + 1) + "|"]
    for n in names:
        cells = []
        for _, rows in runs.values():
            w = [float(r["wall_s"]) for r in rows if r["controller"] == n]
            cells.append(f"{sum(w):.0f} s ({len(w)})" if w else "not run")
        lines.append(f"| `{n}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _ended(rows, name, kinds) -> np.ndarray:
    return np.array([r["termination"] in kinds for r in sorted((r for r in rows if r["controller"] == name),
                                                                key=lambda r: int(r["episode"]))], bool)


def paired_table(base_rows, other_rows, base: str, other: str, intro: str, names=None) -> str:
    """Markdown: every agent of ``other_rows`` against itself in ``base_rows`` on the episodes both ran (the two runs
    share their episodes: the same suite seeds), with the arm's failures ``joint_limit`` and ``singularity``."""
    names = list(dict.fromkeys(r["controller"] for r in other_rows)) if names is None else names
    lines = [f"{intro} McNemar's exact test, b = episodes where only {other} succeeded (in the paired failure "
             f"column: where only {base} ended on `joint_limit` or `singularity`), c = the reverse.", "",
             f"| agent | episodes | successes {base} / {other} | McNemar b / c, p | joint_limit | singularity | "
             "joint_limit or singularity: paired b / c, p | plans within the joints (`plan_joints_ok`) | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    for n in names:
        plain, changed = f"{n} ({base})", f"{n} ({other})"
        both = {r["episode"] for r in base_rows if r["controller"] == n} & \
            {r["episode"] for r in other_rows if r["controller"] == n}
        if not both:
            continue
        rows = [{**r, "controller": plain} for r in base_rows if r["controller"] == n and r["episode"] in both] + \
               [{**r, "controller": changed} for r in other_rows if r["controller"] == n and r["episode"] in both]
        c = compare_agents(rows, changed, plain)
        s = c["success"]
        count = {k: (int(_ended(rows, plain, (k,)).sum()), int(_ended(rows, changed, (k,)).sum())) for k in ARM_FAILURES}
        fail = mcnemar_exact(~_ended(rows, changed, ARM_FAILURES), ~_ended(rows, plain, ARM_FAILURES))
        ok = [sum(r.get("plan_joints_ok") == "true" for r in rows if r["controller"] == m) for m in (plain, changed)]
        lines.append(f"| `{n}` | {c['episodes']} | {c['successes_b']} / {c['successes_a']} | {s['b']} / {s['c']}, "
                     f"{s['p_value']:.2g} | {count['joint_limit'][0]} / {count['joint_limit'][1]} | "
                     f"{count['singularity'][0]} / {count['singularity'][1]} | {fail['b']} / {fail['c']}, "
                     f"{fail['p_value']:.2g} | {ok[0]} / {ok[1]} | {verdict_text(c, other, base)} |")
    return "\n".join(lines)


def joints_table(arm_rows, joint_rows) -> str:
    """Markdown: every agent of the joint-aware run against itself on arm@v3's very episodes."""
    return paired_table(arm_rows, joint_rows, "as planned", "joint-aware",
                        "Each pair of cells is arm@v3 (the plan as planned) / arm-joints@v3 (joint-aware plan), "
                        "on the same episodes.")


def transfer_table(free_rows, arm_rows) -> str:
    """Markdown: every agent on arm@v3's episodes on the free camera against the same episodes on the arm."""
    return paired_table(free_rows, arm_rows, "free camera", "arm",
                        "Each pair of cells is arm@v3's episodes run on the free camera (`--env vs_env/FreeCamera-v2`: "
                        "the same scenarios and seeds, no arm, so its joint columns are 0) / on the arm (`EyeInHand-v2`).",
                        names=list(dict.fromkeys(r["controller"] for r in arm_rows)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.studies.arm_omni", description=__doc__.splitlines()[0])
    for k, v in RUNS.items():
        ap.add_argument(f"--{k.replace('_', '-')}", dest=k, default=v, help=f"the {k} run's folder (default: {os.path.relpath(v, _ROOT)})")
    ap.add_argument("--page", default=PAGE)
    a = ap.parse_args(argv)
    runs = {k: _load(getattr(a, k)) for k in RUNS}
    blocks = {"overview": overview_table({k: runs[k][0] for k in ("free", "arm", "omni")})}
    for k in ("arm", "omni"):
        doc, rows = runs[k]
        blocks[k] = summary_markdown(doc["controllers"], rows, f"{doc['suite']}@v{doc['suite_version']}", doc["env_id"],
                                     doc["seed"])
    blocks["joints"] = joints_table(runs["arm"][1], runs["joints"][1])
    blocks["transfer"] = transfer_table(runs["arm_free"][1], runs["arm"][1])
    blocks["timing"] = timing_table({k: runs[k] for k in ("arm", "omni", "joints", "arm_free")})
    with open(a.page, encoding="utf-8") as f:
        text = f.read()
    for name, table in blocks.items():
        text = replace_table(text, table, name, kind="arm-omni")
    with open(a.page, "w", encoding="utf-8") as f:
        f.write(text)
    print(f"{a.page}: {len(blocks)} blocks written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
