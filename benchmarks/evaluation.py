"""The library way into the benchmark: ``evaluate`` one agent, ``evaluate_all`` several, ``compare`` two.

    from benchmarks import evaluate
    mine = evaluate(MyAgent(), episodes=20)            # an agent object, class, name, file or import path
    print(mine)                                         # success [Wilson 95%], medians [bootstrap 95%]
    print(mine.compare(evaluate("planned-ibvs", episodes=20)))   # McNemar + Wilcoxon, the verdict at 95%

``vs-bench`` is :func:`evaluate_all` plus the files and figures. The public name is
``benchmarks.evaluate`` (the layers keep ``vs_env`` below ``controllers`` and
``benchmarks``, so the environment package does not re-export it).

An agent is anything :func:`benchmarks.run.agents.agent_spec` takes: an agent object
(copied for every task, so tasks never share state), an agent class or factory, a
registered or shipped name, a policy ``.zip``, ``pkg.module:Class`` or ``path/agent.py:Class``.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from benchmarks.report.stats import compare_paired
from benchmarks.report.summary import NOT_MEASURED, summarise
from benchmarks.run.agents import agent_spec, check_specs, resolve_controllers
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import get_suite

__all__ = ["evaluate", "evaluate_all", "Evaluation", "Comparison", "BenchmarkRun"]

#: The medians an :class:`Evaluation` reports (each with its bootstrap 95% interval).
MEDIANS = ("final_error_px", "max_tracking_error_px", "convergence_time_s", "path_length_ratio")


@dataclass(frozen=True)
class Comparison:
    """The paired comparison of A and B on the episodes both ran (:func:`benchmarks.report.stats.compare_paired`)."""

    a: str
    b: str
    episodes: int
    successes_a: int
    successes_b: int
    tests: dict

    @property
    def verdict(self) -> str:
        """``"A better"``, ``"B better"`` or ``"no detectable difference"`` at 95%."""
        return self.tests["verdict"]

    @property
    def winner(self) -> str | None:
        """The label of the better agent, or None when no difference is detectable."""
        return {"A better": self.a, "B better": self.b}.get(self.verdict)

    def __str__(self) -> str:
        s, f = self.tests["success"], self.tests["final_error_px"]
        head = f"{self.winner} better ({self.tests['decided_by']})" if self.winner else self.verdict
        fe = (f"final error A - B median {f['median_difference']:.3g} px, Wilcoxon p = {f['p_value']:.2g} (n={f['n']})"
              if f["n"] else "no episode both completed")
        return (f"A = {self.a}, B = {self.b}, {self.episodes} paired episodes: {head}; successes {self.successes_a} / "
                f"{self.successes_b} (McNemar exact: A-only {s['b']}, B-only {s['c']}, p = {s['p_value']:.2g}); {fe}")


@dataclass(frozen=True)
class Evaluation:
    """One agent's run on a suite: its per-episode rows and their statistics.

    ``rows`` are episodes.csv's rows of this agent (strings, as the file spells them);
    ``stats`` the entry of :func:`benchmarks.report.summary.summarise`.
    """

    label: str
    suite: str
    env_id: str
    seed: int
    rows: list = field(repr=False)
    stats: dict = field(repr=False)

    @property
    def episodes(self) -> int:
        return self.stats["episodes"]

    @property
    def successes(self) -> int:
        return self.stats["successes"]

    @property
    def success_rate(self) -> float:
        return self.stats["success_rate"]

    @property
    def success_interval(self) -> tuple[float, float]:
        """Wilson score 95% interval of the success rate."""
        return tuple(self.stats["success_ci"])

    @property
    def medians(self) -> dict:
        """``{metric: (median, (low, high))}``: bootstrap 95% intervals, over the measured episodes."""
        out = {}
        for m in MEDIANS:
            e = self.stats[m]
            out[m] = (e["median"] if e["median"] is not None else math.nan,
                      tuple(e["median_ci"]) if e["median_ci"] else (math.nan, math.nan))
        return out

    def compare(self, other: "Evaluation") -> Comparison:
        """Paired verdict of this agent (A) against ``other`` (B), episode by episode (same suite and seed)."""
        if not isinstance(other, Evaluation):
            raise ValueError(f"compare takes another Evaluation, got {type(other).__name__}")
        if (self.suite, self.env_id, self.seed) != (other.suite, other.env_id, other.seed):
            raise ValueError(f"{self.label} ran {self.suite} on {self.env_id} (seed {self.seed}) and {other.label} "
                             f"{other.suite} on {other.env_id} (seed {other.seed}): only the same episodes pair")
        ra = {int(r["episode"]): r for r in self.rows}
        rb = {int(r["episode"]): r for r in other.rows}
        common = sorted(set(ra) & set(rb))
        if not common:
            raise ValueError(f"{self.label} and {other.label} share no episode")

        def col(rs, m):
            return np.array([float(rs[i][m]) if rs[i]["termination"] not in NOT_MEASURED else math.nan for i in common])

        sa = np.array([ra[i]["success"] == "true" for i in common])
        sb = np.array([rb[i]["success"] == "true" for i in common])
        tests = compare_paired(sa, sb, col(ra, "final_error_px"), col(rb, "final_error_px"),
                               col(ra, "max_tracking_error_px"), col(rb, "max_tracking_error_px"))
        return Comparison(self.label, other.label, len(common), int(sa.sum()), int(sb.sum()), tests)

    def __str__(self) -> str:
        lo, hi = self.success_interval
        med = "; ".join(f"{m} {v:.3g} [{a:.3g}, {b:.3g}]" for m, (v, (a, b)) in self.medians.items() if not math.isnan(v))
        return (f"{self.label} on {self.suite} ({self.env_id}, seed {self.seed}): success {self.successes}/{self.episodes}"
                f" = {100 * self.success_rate:.0f}% [{100 * lo:.0f}%, {100 * hi:.0f}%]; medians {med}")


@dataclass(frozen=True)
class BenchmarkRun:
    """Several agents on one suite (what ``vs-bench`` runs): every row, and an :class:`Evaluation` per label."""

    suite: object  # benchmarks.run.suites.Suite
    env_id: str
    seed: int
    specs: list = field(repr=False)
    rows: list = field(repr=False)
    evaluations: dict = field(repr=False)
    out: str | None = None
    wall_s: float = math.nan

    def __getitem__(self, label: str) -> Evaluation:
        return self.evaluations[label]


def evaluate_all(agents, suite: str = "default", episodes: int | None = None, backend: str = "auto", seed: int = 0,
                 *, workers: int | None = None, env_id: str | None = None, params: dict | None = None,
                 out: str | None = None, ray_address: str | None = None, progress: bool = False,
                 repair: bool = False, log=None) -> BenchmarkRun:
    """Run ``agents`` (items or objects, see the module docstring) on ``suite``; every agent on the same episodes.

    ``out``: a folder to write ``run.json`` and ``episodes.csv`` to (and resume from);
    None runs in a temporary folder. ``params``: ``{label: {key: value}}``. Every
    argument is checked (ValueError) before anything runs.
    """
    s = get_suite(suite) if isinstance(suite, str) else suite
    s.episodes(episodes, seed)  # refuses a bad episode count or seed before anything runs
    specs = resolve_controllers(list(agents), params)
    check_specs(specs)
    env = env_id or s.env_id
    t0 = time.perf_counter()
    if out is None:
        with tempfile.TemporaryDirectory(prefix="vs-bench-") as tmp:
            rows = run_benchmark(s, specs, tmp, episodes, seed, backend, workers, env, ray_address, progress, repair, log)
    else:
        rows = run_benchmark(s, specs, out, episodes, seed, backend, workers, env, ray_address, progress, repair, log)
    wall = time.perf_counter() - t0
    stats = summarise(rows)
    evals = {sp.name: Evaluation(sp.name, s.key, env, int(seed), [r for r in rows if r["controller"] == sp.name],
                                 stats[sp.name]) for sp in specs}
    return BenchmarkRun(s, env, int(seed), specs, rows, evals, None if out is None else os.path.abspath(out), wall)


def evaluate(agent, suite: str = "default", episodes: int | None = None, backend: str = "auto", seed: int = 0, *,
             label: str | None = None, **kwargs) -> Evaluation:
    """Run one agent on ``suite`` (all its episodes, or the first ``episodes``) and return its :class:`Evaluation`.

    ``agent``: an agent object, class or factory, or any ``vs-bench --controllers`` item;
    ``label`` names it in the rows (default: its registered name, class ``name`` or class name).
    Other keywords as :func:`evaluate_all`.
    """
    specs = agent_spec(agent, label)
    if len(specs) != 1:
        raise ValueError(f"evaluate runs one agent, {agent!r} names {len(specs)}: use evaluate_all")
    run = evaluate_all(specs, suite, episodes, backend, seed, **kwargs)
    return run.evaluations[run.specs[0].name]
