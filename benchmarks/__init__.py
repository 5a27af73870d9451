"""vs-env's benchmark: rooms, one job each, and the command lines on top.

* :mod:`benchmarks.run`: running agents on suites (the agents of a run and their labels, the
  runner and its backends, the results file ``episodes.csv``, the suites, the per-episode metrics);
* :mod:`benchmarks.report`: what a run says (summaries with their intervals, the paired
  statistics, the figures of a run, the full and learning reports);
* :mod:`benchmarks.perf`: every ``vs-perf`` speed figure;
* :mod:`benchmarks.studies`: the calibration and omnidirectional studies and the figures of the docs;
* on top: :mod:`benchmarks.evaluation` (the library API: ``benchmarks.evaluate``, ``benchmarks.evaluate_all``),
  :mod:`benchmarks.cli` (``vs-bench``, ``vs-perf``, ``vs-train``), :mod:`benchmarks.train`
  (``vs-train``) and :mod:`benchmarks.compare_runs` (two runs, episode by episode).

Imports go downward only: ``report`` reads ``run``; ``run`` imports no other room.
``benchmarks.evaluation`` is imported on first use, so ``import benchmarks`` stays cheap.
"""

__all__ = ["evaluate", "evaluate_all"]


def __getattr__(name):
    if name in __all__:
        from benchmarks import evaluation as module

        return getattr(module, name)
    raise AttributeError(f"module 'benchmarks' has no attribute {name!r}")
