"""The main job's time: its wall time, each half's figures and every agent's seconds per 200 episodes, with the load.

    vs-bench --out OUT                          # the main job writes OUT/main_job.json and a timing.json per half
    python -m benchmarks.perf.main_job OUT      # the Markdown tables of docs/performance.md, both halves
    python -m benchmarks.perf.main_job OUT/arm  # one half (any vs-bench --out folder with a timing.json)

An agent's time is the sum of its episodes' ``wall_s``: on the vector backend a chunk's wall
time (env creation, reset and every step) shared by its episodes, on the others each episode's
own. With two workers, two agents run at a time, so each one's time includes the other's
competition for the cores; the run's wall time is what a user waits. ``main_job.json`` holds
the whole main job's wall time (both halves, figures included), which the halves do not add up
to exactly (summaries, the second half's start).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

__all__ = ["timing_table", "main_job_tables", "main"]


def timing_table(doc: dict, per: int = 200) -> str:
    """Markdown: the agents slowest first (seconds per ``per`` episodes), then the run and its figures."""
    lines = [f"| agent | episodes | seconds | seconds per {per} episodes |", "|---|---|---|---|"]
    agents = sorted(doc["agents"].items(), key=lambda kv: -kv[1]["episode_s_sum"] / max(kv[1]["episodes"], 1))
    for name, a in agents:
        s, n = a["episode_s_sum"], a["episodes"]
        lines.append(f"| `{name}` | {n} | {s:.1f} | {per * s / max(n, 1):.1f} |")
    fig = doc.get("figures_s")
    total = doc["run_s"] + (fig or 0.0)
    lines += ["", f"{doc['episodes']} episodes in {doc['run_s']:.1f} s"
              + (f", figures {fig:.1f} s, {total:.1f} s in all" if fig is not None else " (no figures)")
              + f"; {doc['cpus']} cores, 1-minute load average {doc['load_1min_start']:.1f} at the start and "
                f"{doc['load_1min_end']:.1f} at the end."]
    return "\n".join(lines)


def _read(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None


def main_job_tables(out: str, per: int = 200) -> str:
    """Markdown for a main-job folder: one table per half (``main_job.json``'s suites), then the whole wall time."""
    job = _read(os.path.join(out, "main_job.json"))
    parts = []
    for key, sub in job["suites"]:
        parts += [f"**{key}** (`{os.path.join('OUT', sub) if sub != '.' else 'OUT'}/`)", "",
                  timing_table(_read(os.path.join(out, sub, "timing.json")), per), ""]
    parts.append(f"The main job ({' and '.join(k for k, _ in job['suites'])}, figures included): {job['wall_s']:.1f} s; "
                 f"{job['cpus']} cores, 1-minute load average {job['load_1min_start']:.1f} at the start and "
                 f"{job['load_1min_end']:.1f} at the end.")
    return "\n".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.perf.main_job", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="a vs-bench --out folder: the main job's (with main_job.json) or one suite's (timing.json)")
    a = ap.parse_args(argv)
    try:
        if os.path.exists(os.path.join(a.out, "main_job.json")):
            print(main_job_tables(a.out))
        else:
            print(timing_table(_read(os.path.join(a.out, "timing.json"))))
    except (ValueError, KeyError) as exc:
        print(f"main_job: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
