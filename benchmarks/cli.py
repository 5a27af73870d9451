"""Command-line entry points: ``vs-bench`` (the main job), ``vs-bench compare``, ``vs-perf`` and ``vs-train``.

Bad usage (an unknown suite, controller or backend, an unreadable policy file,
an unwritable output folder, a damaged earlier run) ends with a one-line error
naming the valid choices, exit status 2, and no traceback; every input is
checked before anything is written. Ctrl-C ends with one line saying how to
resume (exit status 130).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from benchmarks.out_paths import check_writable_file, check_writable_folder

__all__ = ["bench_main", "compare_main", "compare_folders", "perf_main", "train_main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _fail(prog: str, msg: str):
    print(f"{prog}: error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def _set_items(items) -> dict:
    """``--set LABEL:key=value`` (repeatable) -> {LABEL: ["key=value", ...]}."""
    raw: dict = {}
    for item in items or []:
        name, sep, kv = item.partition(":")
        if not sep or "=" not in kv:
            raise ValueError(f"--set takes CONTROLLER:key=value, got {item!r}")
        raw.setdefault(name, []).append(kv)
    return raw


def _typed_params(specs, raw: dict) -> dict:
    """{label: typed parameters} of this run's agents from ``--set`` strings (ValueError: unknown label or key)."""
    from controllers import parse_parameters

    by_label = {s.name: s for s in specs}
    out = {}
    for label, kvs in raw.items():
        if label not in by_label:
            raise ValueError(f"--set names {label!r}, which is not in this run (controllers: {', '.join(by_label)})")
        f = by_label[label].factory()
        if f is None:
            raise ValueError(f"--set {label}: this agent is an object, its parameters are set when it is built")
        out[label] = parse_parameters(f, kvs)
    return out


def bench_main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["compare"]:
        return compare_main(argv[1:])
    from benchmarks.run.runner import BACKENDS
    from benchmarks.run.suites import MAIN_JOB, SUITES

    ap = _Parser(prog="vs-bench", description="Benchmark servo agents on a fixed, seeded suite of episodes. "
                 "`vs-bench compare A B --out DIR...` compares two agents of finished runs.")
    ap.add_argument("--suite", default=None,
                    help=f"one of: {', '.join(SUITES)} (newest version), or NAME@vN for an older version, e.g. "
                         "default@v1 to reproduce results made with it; default: the main job, "
                         + " and ".join(f"{n} into {os.path.join('OUT', sub) if sub else 'OUT'}/" for n, sub in MAIN_JOB))
    ap.add_argument("--controllers", default="all",
                    help="comma-separated agents: registered names, SB3 policy .zip paths, plug-ins pkg.module:Class or "
                         "path/agent.py:Class or an installed entry point's name, each optionally label=...; "
                         "default: all registered + shipped policies (--list shows every agent)")
    ap.add_argument("--set", action="append", metavar="CONTROLLER:key=value",
                    help="a parameter of an agent of this run, by its label (repeatable)")
    ap.add_argument("--list", action="store_true",
                    help="list every agent (registered, shipped, installed plug-ins, and those of --controllers) with "
                         "its parameters, and exit")
    ap.add_argument("--env", default=None, help="a vs_env id overriding the suite's (same observation space)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="run the suite's first N episodes (a balanced subset); N may not exceed the suite's size "
                         "(default: all of them)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="auto",
                    help=f"one of: {', '.join(BACKENDS)}, or auto: vector where the env has a native vector env, "
                         "else process (default: auto)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    ap.add_argument("--address", default=None, help="Ray cluster address to join (backend ray)")
    ap.add_argument("--out", default="out/bench", help="output folder; rerunning into it resumes (default: out/bench)")
    ap.add_argument("--repair", action="store_true",
                    help="resume from a damaged episodes.csv: keep its valid rows (the original is kept aside), re-run the rest")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    from benchmarks.run.workers import Terminated, terminate_on_sigterm

    terminate_on_sigterm()
    try:
        return _bench(a)
    except ConnectionError as exc:
        _fail("vs-bench", f"connection failed: {str(exc).splitlines()[0]}")
    except (ValueError, RuntimeError) as exc:
        _fail("vs-bench", str(exc).splitlines()[0])
    except (KeyboardInterrupt, Terminated) as exc:
        print(f"vs-bench: {'interrupted' if isinstance(exc, KeyboardInterrupt) else 'terminated'}; the finished episodes "
              f"are saved in {os.path.join(getattr(a, 'running_out', a.out), 'episodes.csv')}: run the same command again "
              "to resume", file=sys.stderr)
        raise SystemExit(130 if isinstance(exc, KeyboardInterrupt) else 143) from None


def _bench(a):
    import vs_env
    from benchmarks.run.agents import describe_agents, resolve_controllers
    from benchmarks.run.runner import BACKENDS
    from benchmarks.run.suites import MAIN_JOB, get_suite

    if a.list:
        given = [] if a.controllers == "all" else [c for c in a.controllers.split(",") if c.strip()]
        print(describe_agents(given))
        return 0
    suites = [(get_suite(a.suite), a.out)] if a.suite is not None else \
        [(get_suite(n), os.path.join(a.out, sub) if sub else a.out) for n, sub in MAIN_JOB]
    if a.backend not in BACKENDS + ("auto",):
        raise ValueError(f"unknown backend {a.backend!r}; valid choices: {', '.join(BACKENDS)}, auto")
    if a.env is not None and a.env not in vs_env.ENV_IDS:
        raise ValueError(f"unknown env {a.env!r}: vs-bench runs vs_env ids only; valid choices: {', '.join(vs_env.ENV_IDS)}")
    if a.workers is not None and a.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {a.workers}")
    if a.address is not None and a.backend != "ray":
        raise ValueError(f"--address {a.address!r} joins a Ray cluster: it needs --backend ray (got --backend {a.backend})")
    if a.backend == "ray":
        from benchmarks.run.workers import check_ray_address

        check_ray_address(a.address)  # before anything is written
    if a.env is not None and a.suite is None:
        raise ValueError(f"--env overrides one suite's env id: give --suite too (the main job runs "
                         f"{' and '.join(n for n, _ in MAIN_JOB)}, each on its own id)")
    for suite, _ in suites:
        suite.episodes(a.episodes, a.seed)  # refuses a bad --episodes or --seed before anything runs
    raw = _set_items(a.set)
    specs = resolve_controllers(a.controllers.split(","))
    params = _typed_params(specs, raw)
    check_writable_folder(a.out)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    for suite, out in suites:
        a.running_out = out
        _bench_suite(a, suite, out, specs, params)
    if len(suites) > 1:
        wall = time.perf_counter() - t0
        _write_main_job(a.out, suites, wall, load0)
        print(f"\nthe main job: {' and '.join(s.key for s, _ in suites)} in {wall:.1f} s")
    return 0


def _write_main_job(out: str, suites, wall: float, load0: float) -> None:
    """``OUT/main_job.json``: the whole main job's wall time (every half, figures included) and the load."""
    from vs_env._json import dump_json

    doc = {"wall_s": wall, "suites": [[s.key, os.path.relpath(o, out)] for s, o in suites], "cpus": os.cpu_count(),
           "load_1min_start": load0, "load_1min_end": os.getloadavg()[0]}
    with open(os.path.join(out, "main_job.json"), "w") as f:
        dump_json(doc, f, indent=2)


def _bench_suite(a, suite, out, specs, params) -> None:
    """One suite's run into ``out`` (resumed if ``out`` holds an earlier run of it): summary, figures, timing."""
    from benchmarks.evaluation import evaluate_all
    from benchmarks.report.summary import write_figures, write_summary
    from benchmarks.run.runner import record_trajectories

    env_id = a.env or suite.env_id
    load0 = os.getloadavg()[0]
    try:
        run = evaluate_all(specs, suite, a.episodes, a.backend, a.seed, workers=a.workers, env_id=env_id, params=params,
                           out=out, ray_address=a.address, progress=not a.quiet, repair=a.repair)
    except ConnectionError:
        raise  # a Ray connection, not the output folder
    except OSError as exc:
        raise ValueError(f"cannot write to output folder {out!r}: {exc.strerror or exc}") from None
    rows, specs, wall = run.rows, run.specs, run.wall_s
    n_eps = len(suite.episodes(a.episodes, a.seed))
    doc = write_summary(out, rows, suite.name, env_id, a.seed, extra={"suite_version": suite.version, "wall_s": wall})
    written = ["summary.json", "summary.md", "episodes.csv", "timing.json"]
    if not a.no_figures:
        from benchmarks.report.summary import representative_episodes

        t1 = time.perf_counter()
        workers = 1 if a.backend == "serial" else (a.workers or os.cpu_count() or 1)
        trajs = record_trajectories(specs, representative_episodes(rows), suite, n_eps, a.seed, env_id, workers)
        paths = write_figures(out, rows, doc["controllers"], trajs, f"suite {suite.key} on {env_id}")
        written += [os.path.basename(p) for p in paths]
        wall_fig = time.perf_counter() - t1
    from benchmarks.report.summary import summary_markdown

    _write_timing(out, rows, wall, None if a.no_figures else wall_fig, load0)
    print(summary_markdown(doc["controllers"], rows, suite.key, env_id, a.seed))
    figs = "" if a.no_figures else f", figures {wall_fig:.1f} s"
    print(f"\n{len(rows)} episodes in {wall:.1f} s{figs}; results in {out}/ ({', '.join(written)})")


def _write_timing(out: str, rows, wall: float, figures_s, load0: float) -> None:
    """``timing.json``: the run's wall time, the figures', each agent's summed episode time and the machine's load.

    The load is the 1-minute load average at the start and at the end, and the number of cores:
    on a shared machine a time means little without them (benchmarks/perf/main_job.py reads this).
    """
    per_agent: dict = {}
    for r in rows:
        per_agent[r["controller"]] = per_agent.get(r["controller"], 0.0) + float(r["wall_s"])
    episodes = {n: sum(r["controller"] == n for r in rows) for n in per_agent}
    doc = {"run_s": wall, "figures_s": figures_s, "episodes": len(rows), "cpus": os.cpu_count(),
           "load_1min_start": load0, "load_1min_end": os.getloadavg()[0],
           "agents": {n: {"episodes": episodes[n], "episode_s_sum": s} for n, s in per_agent.items()}}
    from vs_env._json import dump_json

    with open(os.path.join(out, "timing.json"), "w") as f:
        dump_json(doc, f, indent=2)


def compare_main(argv=None):
    ap = _Parser(prog="vs-bench compare",
                 description="Paired comparison of two agents on the episodes both ran, per suite: McNemar's exact "
                             "test on success, Wilcoxon signed-rank tests on final and tracking errors, a verdict at 95%.")
    ap.add_argument("a", help="controller A")
    ap.add_argument("b", help="controller B")
    ap.add_argument("--out", nargs="+", default=["out/bench"], metavar="DIR",
                    help="finished vs-bench output folders, one per suite (default: out/bench)")
    a = ap.parse_args(argv)
    try:
        print(compare_folders(a.a, a.b, a.out))
    except ValueError as exc:
        _fail("vs-bench compare", str(exc).splitlines()[0])
    return 0


def compare_folders(a: str, b: str, folders) -> str:
    """Markdown: one row per folder (suite) comparing controllers ``a`` and ``b`` of its run."""
    from benchmarks.report.summary import compare_agents, verdict_text
    from benchmarks.run.results_file import load_rows
    from benchmarks.run.suites import get_suite

    lines = [f"A = `{a}`, B = `{b}`: McNemar's exact test on success (b = A succeeded where B failed, c = the reverse), "
             "Wilcoxon signed-rank on the errors of the episodes both completed (median of A - B), verdict at 95%.", "",
             "| suite | episodes | successes A / B | McNemar b / c, p | final error A - B (px), p | "
             "max tracking A - B (px), p | verdict |", "|---|---|---|---|---|---|---|"]
    for d in folders:
        cfg_path, csv_path = os.path.join(d, "run.json"), os.path.join(d, "episodes.csv")
        if not (os.path.isfile(cfg_path) and os.path.isfile(csv_path)):
            raise ValueError(f"{d!r} is not a vs-bench output folder (needs run.json and episodes.csv)")
        with open(cfg_path) as f:
            cfg = json.load(f)
        suite = get_suite(f"{cfg['suite']}@v{cfg['suite_version']}")
        names = [c["name"] for c in cfg["controllers"]]
        for n in (a, b):
            if n not in names:
                raise ValueError(f"controller {n!r} is not in the run in {d!r} ({', '.join(names)})")
        rows, _ = load_rows(csv_path, suite.episodes(cfg["episodes"], cfg["seed"]), names)
        c = compare_agents(rows, a, b)
        s, fe, tr = c["success"], c["final_error_px"], c["max_tracking_error_px"]

        def diff(t):
            return f"{t['median_difference']:.3g}, {t['p_value']:.2g} (n={t['n']})" if t["n"] else "-"

        verdict = verdict_text(c, a, b)
        lines.append(f"| `{suite.key}` | {c['episodes']} | {c['successes_a']} / {c['successes_b']} | "
                     f"{s['b']} / {s['c']}, {s['p_value']:.2g} | {diff(fe)} | {diff(tr)} | {verdict} |")
    return "\n".join(lines)


def perf_main(argv=None):
    from benchmarks.perf.panda_venv import PANDA_GYM, venv_dir

    ap = _Parser(prog="vs-perf", description="Speed figures, each next to the same-run baseline it beats.")
    ap.add_argument("--out", default="out/perf.json", help="JSON file to write (default: out/perf.json)")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--panda-venv", action="store_true",
                    help=f"for the PandaReach-v3 baseline, create (once, from PyPI) and reuse a venv with {PANDA_GYM} "
                         f"(versions of constraints.txt) in {venv_dir()}; $VS_PANDA_PYTHON overrides it")
    a = ap.parse_args(argv)
    try:
        check_writable_file(a.out, "--out")  # before the measurements, which take minutes
    except ValueError as exc:
        _fail("vs-perf", str(exc))
    from benchmarks.perf.main import format_table, run_all
    from vs_env._json import dump_json, dumps_json

    res = run_all(quick=a.quick, panda_venv=a.panda_venv)
    with open(a.out, "w") as f:
        dump_json(res, f, indent=2)
    print(dumps_json(res, indent=2))
    print()
    print(format_table(res))
    print(f"\nwritten to {a.out}")
    return 0


def train_main(argv=None):
    from benchmarks.train import main as train

    return train(argv)


if __name__ == "__main__":  # python -m benchmarks.cli ... runs vs-bench
    raise SystemExit(bench_main())
