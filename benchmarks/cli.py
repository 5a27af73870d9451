"""Command-line entry points: ``vs-bench`` (the main job), ``vs-perf`` and ``vs-train``.

Bad usage (an unknown suite, controller or backend, an unreadable policy file,
an unwritable output folder) ends with a one-line error naming the valid
choices, exit status 2, and no traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

__all__ = ["bench_main", "perf_main", "train_main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _fail(prog: str, msg: str):
    print(f"{prog}: error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def _writable_dir(path: str) -> str:
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".vs-bench-write-test")
        with open(probe, "w") as f:
            f.write("")
        os.remove(probe)
    except OSError as exc:
        raise ValueError(f"cannot write to output folder {path!r}: {exc.strerror or exc}") from None
    return path


def _controller_params(items) -> dict:
    """``--set NAME:key=value`` (repeatable) -> {NAME: {key: typed value}}."""
    from controllers import CONTROLLERS, parse_parameters

    raw: dict = {}
    for item in items or []:
        name, sep, kv = item.partition(":")
        if not sep:
            raise ValueError(f"--set takes CONTROLLER:key=value, got {item!r}")
        raw.setdefault(name, []).append(kv)
    out = {}
    for name, kvs in raw.items():
        if name not in CONTROLLERS:
            raise ValueError(f"--set names unknown controller {name!r}; valid choices: {', '.join(CONTROLLERS)}")
        out[name] = parse_parameters(name, kvs)
    return out


def bench_main(argv=None):
    from benchmarks.runner import BACKENDS
    from benchmarks.suites import SUITES

    ap = _Parser(prog="vs-bench", description="Benchmark servo agents on a fixed, seeded suite of episodes.")
    ap.add_argument("--suite", default="default", help=f"one of: {', '.join(SUITES)} (default: default)")
    ap.add_argument("--controllers", default="all",
                    help="comma-separated controller names and/or SB3 policy .zip paths (default: all registered + shipped policies)")
    ap.add_argument("--set", action="append", metavar="CONTROLLER:key=value", help="a controller parameter (repeatable)")
    ap.add_argument("--env", default=None, help="env id overriding the suite's (same observation space)")
    ap.add_argument("--episodes", type=int, default=None, help="number of episodes (default: the suite's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="process", help=f"one of: {', '.join(BACKENDS)} (default: process)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    ap.add_argument("--address", default=None, help="Ray cluster address to join (backend ray)")
    ap.add_argument("--out", default="out/bench", help="output folder (default: out/bench)")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    try:
        return _bench(a)
    except ValueError as exc:
        _fail("vs-bench", str(exc).splitlines()[0])


def _bench(a):
    import gymnasium as gym

    import vs_env
    from benchmarks.report import markdown_table, write_figures, write_summary
    from benchmarks.runner import BACKENDS, resolve_controllers, run_benchmark
    from benchmarks.suites import get_suite

    suite = get_suite(a.suite)
    if a.backend not in BACKENDS:
        raise ValueError(f"unknown backend {a.backend!r}; valid choices: {', '.join(BACKENDS)}")
    if a.env is not None and a.env not in gym.registry:
        raise ValueError(f"unknown env {a.env!r}; valid choices: {', '.join(vs_env.ENV_IDS)}")
    if a.workers is not None and a.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {a.workers}")
    if a.episodes is not None and a.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
    specs = resolve_controllers(a.controllers.split(","), _controller_params(a.set))
    out = _writable_dir(a.out)
    env_id = a.env or suite.env_id
    t0 = time.perf_counter()
    rows = run_benchmark(suite, specs, out, a.episodes, a.seed, a.backend, a.workers, env_id, a.address, progress=not a.quiet)
    wall = time.perf_counter() - t0
    doc = write_summary(out, rows, suite.name, env_id, a.seed, extra={"suite_version": suite.version, "wall_s": wall})
    if not a.no_figures:
        write_figures(out, rows, doc["controllers"])
    print(markdown_table(doc["controllers"], suite.name, env_id, a.seed))
    print(f"\n{len(rows)} episodes in {wall:.1f} s; results in {out}/ (summary.json, summary.md, episodes.csv, *.png)")
    return 0


def perf_main(argv=None):
    from benchmarks.panda_venv import PANDA_GYM, venv_dir

    ap = _Parser(prog="vs-perf", description="Speed figures, each next to the same-run baseline it beats.")
    ap.add_argument("--out", default="out/perf.json", help="JSON file to write (default: out/perf.json)")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--panda-venv", action="store_true",
                    help=f"for the PandaReach-v3 baseline, create (once, from PyPI) and reuse a venv with {PANDA_GYM} "
                         f"(versions of constraints.txt) in {venv_dir()}; $VS_PANDA_PYTHON overrides it")
    a = ap.parse_args(argv)
    try:
        _writable_dir(os.path.dirname(os.path.abspath(a.out)))
    except ValueError as exc:
        _fail("vs-perf", str(exc))
    from benchmarks.perf import format_table, run_all

    res = run_all(quick=a.quick, panda_venv=a.panda_venv)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=2)
    print(json.dumps(res, indent=2))
    print()
    print(format_table(res))
    print(f"\nwritten to {a.out}")
    return 0


def train_main(argv=None):
    try:
        from benchmarks.train import main as train
    except ImportError:
        _fail("vs-train", "learning is not available in this build (benchmarks/train.py is missing)")
    return train(argv)
