"""The main job's time: its wall time, its figures' and every agent's seconds per 200 episodes, with the load.

    vs-bench --out OUT                          # the main job writes OUT/timing.json
    python -m benchmarks.perf.main_job OUT      # the Markdown table of docs/performance.md

An agent's time is the sum of its episodes' ``wall_s``: on the vector backend a chunk's wall
time (env creation, reset and every step) shared by its episodes, on the others each episode's
own. With two workers, two agents run at a time, so each one's time includes the other's
competition for the cores; the run's wall time is what a user waits.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

__all__ = ["timing_table", "main"]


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.perf.main_job", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="a vs-bench --out folder (with timing.json)")
    a = ap.parse_args(argv)
    path = os.path.join(a.out, "timing.json")
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError) as exc:
        print(f"main_job: error: cannot read {path}: {exc}", file=sys.stderr)
        return 2
    print(timing_table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
