"""Summaries (JSON, Markdown) and figures (PNG) of a benchmark run, with their uncertainty.

Every success rate carries a Wilson 95% interval and every median a bootstrap
95% interval (:mod:`benchmarks.report.stats`). Episodes whose metrics were never
measured (``controller_error``, ``scenario_error``) count as failures in the
success rate and are left out of every metric's statistics. ``summary.md`` adds
success split by plan feasibility (when the env reports it) and paired
comparisons of every agent against a reference agent (``planned-ibvs``).
"""

from __future__ import annotations

import math
import os
import platform
import subprocess

import numpy as np

from benchmarks.run.metrics import METRICS
from benchmarks.report.stats import compare_paired, median_interval, wilson_interval
from vs_env._json import dump_json

__all__ = ["summarise", "write_summary", "markdown_table", "write_figures", "versions", "compare_agents",
           "comparison_table", "feasibility_table", "verdict_text", "representative_episodes", "controller_colour", "REFERENCE"]

#: Metrics summarised as {median, median_ci, mean, max, n} (the non-numeric ones are left out).
NUMERIC = tuple(m for m in METRICS if m not in ("success", "termination")) + ("wall_s",)
#: Columns of the Markdown table: (metric, statistic, header).
TABLE = (
    ("final_error_px", "median", "final error (px, median [95% CI])"),
    ("max_tracking_error_px", "median", "max tracking error (px, median [95% CI])"),
    ("max_retreat_m", "max", "max retreat (m)"),
    ("path_length_ratio", "median", "path / planned (median)"),
    ("convergence_time_s", "median", "convergence (s, median)"),
)
#: Terminations whose metrics were never measured (the runner's FAILED_RUNS).
NOT_MEASURED = ("controller_error", "scenario_error")
#: The agent every other one is compared with in summary.md.
REFERENCE = "planned-ibvs"


def _float(v) -> float:
    if isinstance(v, (bool, np.bool_)):
        return 1.0 if v else 0.0
    if isinstance(v, (int, float)):
        return float(v)
    s = str(v).strip().lower()
    if s in ("true", "false"):
        return 1.0 if s == "true" else 0.0
    try:
        return float(s)
    except ValueError:
        return math.nan


def _is_true(v) -> bool:
    return v is True or str(v).strip().lower() == "true"


def _measured(r) -> bool:
    return r["termination"] not in NOT_MEASURED


def _stats(values) -> dict:
    a = np.array([_float(v) for v in values], float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0, "median": None, "median_ci": None, "mean": None, "max": None}
    lo, hi = median_interval(a)
    ci = None if math.isnan(lo) else [lo, hi]
    return {"n": int(a.size), "median": float(np.median(a)), "median_ci": ci, "mean": float(np.mean(a)),
            "max": float(np.max(a))}


def _rate(successes: int, n: int) -> dict:
    lo, hi = wilson_interval(successes, n)
    return {"episodes": n, "successes": successes, "success_rate": successes / n if n else None,
            "success_ci": None if n == 0 else [lo, hi]}


def plan_feasible(r) -> bool | None:
    """Whether the episode's plan was feasible (None: the env did not report it).

    Feasible = planned under K-hat (``plan_ok``), inside the image, within the
    speed limits at its nominal duration (both ratios <= 1) and, on the arm,
    within the joint limits.
    """
    if r.get("plan_ok", "") in ("", None):
        return None
    ok = _is_true(r["plan_ok"]) and r.get("plan_in_image", "") != "false" and r.get("plan_joints_ok", "") != "false"
    for k in ("plan_max_v_ratio", "plan_max_w_ratio"):
        v = _float(r.get(k, "nan"))
        ok = ok and not (math.isfinite(v) and v > 1.0)
    return bool(ok)


def summarise(rows: list[dict]) -> dict:
    """Per controller: episodes, success rate with its Wilson interval, terminations, never-measured
    episodes, each metric's {n, median, median_ci, mean, max} and success by plan feasibility."""
    out: dict = {}
    for name in dict.fromkeys(r["controller"] for r in rows):
        rs = [r for r in rows if r["controller"] == name]
        k = sum(_is_true(r["success"]) for r in rs)
        entry = _rate(k, len(rs))
        terms: dict = {}
        for r in rs:
            terms[r["termination"]] = terms.get(r["termination"], 0) + 1
        entry["terminations"] = dict(sorted(terms.items()))
        entry["not_measured"] = sum(not _measured(r) for r in rs)
        ms = [r for r in rs if _measured(r)]
        for m in NUMERIC:
            entry[m] = _stats(r.get(m, "nan") for r in ms)
        split = {"feasible": [], "infeasible": [], "unknown": []}
        for r in rs:
            f = plan_feasible(r)
            split["unknown" if f is None else "feasible" if f else "infeasible"].append(_is_true(r["success"]))
        entry["by_plan"] = {key: _rate(sum(v), len(v)) for key, v in split.items()}
        out[name] = entry
    return out


def compare_agents(rows: list[dict], a: str, b: str) -> dict:
    """Paired tests of controller ``a`` against ``b`` over the episodes both ran (see benchmarks.report.stats)."""
    ra = {int(r["episode"]): r for r in rows if r["controller"] == a}
    rb = {int(r["episode"]): r for r in rows if r["controller"] == b}
    common = sorted(set(ra) & set(rb))
    if not common:
        raise ValueError(f"controllers {a!r} and {b!r} share no episode in these rows")

    def col(rs, m):
        return np.array([_float(rs[i][m]) if _measured(rs[i]) else math.nan for i in common], float)

    sa = np.array([_is_true(ra[i]["success"]) for i in common], bool)
    sb = np.array([_is_true(rb[i]["success"]) for i in common], bool)
    out = compare_paired(sa, sb, col(ra, "final_error_px"), col(rb, "final_error_px"),
                         col(ra, "max_tracking_error_px"), col(rb, "max_tracking_error_px"))
    out.update(a=a, b=b, episodes=len(common), successes_a=int(sa.sum()), successes_b=int(sb.sum()))
    return out


def versions() -> dict:
    import importlib.metadata as md

    v = {"python": platform.python_version()}
    for pkg in ("vs-env", "numpy", "scipy", "opencv-python-headless", "gymnasium", "pybullet", "stable-baselines3", "torch"):
        try:
            v[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            v[pkg] = None
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        v["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True).stdout.strip()
        v["git_dirty"] = bool(dirty)
    except (OSError, subprocess.CalledProcessError):
        v["git_commit"] = None
    return v


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _rate_cell(e: dict) -> str:
    if not e["episodes"]:
        return "-"
    lo, hi = e["success_ci"]
    return f"{_pct(e['success_rate'])} [{_pct(lo)}, {_pct(hi)}]"


def _g(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def markdown_table(summary: dict, suite: str, env_id: str, seed: int) -> str:
    head = ["controller", "episodes", "success [95% CI]"] + [h for _, _, h in TABLE] + ["not measured"]
    lines = [f"Suite `{suite}` on `{env_id}`, seed {seed}. Success rates with Wilson 95% intervals, medians with "
             "bootstrap 95% intervals; episodes an agent could not run (`controller_error`) count as failures "
             "and are left out of the medians.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, e in summary.items():
        cells = [f"`{name}`", str(e["episodes"]), _rate_cell(e)]
        for m, stat, _ in TABLE:
            v = e[m][stat]
            if stat == "median" and m in ("final_error_px", "max_tracking_error_px") and e[m]["median_ci"]:
                lo, hi = e[m]["median_ci"]
                cells.append(f"{_g(v)} [{_g(lo)}, {_g(hi)}]")
            else:
                cells.append(_g(v))
        cells.append(str(e["not_measured"]))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Terminations: " + "; ".join(
        f"`{n}`: " + ", ".join(f"{k} {c}" for k, c in e["terminations"].items()) for n, e in summary.items()
    ))
    return "\n".join(lines)


def feasibility_table(summary: dict) -> str:
    """Success split by feasible / infeasible plans (see :func:`plan_feasible`)."""
    if all(e["by_plan"]["unknown"]["episodes"] == e["episodes"] for e in summary.values()):
        return "Plan feasibility: not reported by this env version (no `plan_ok` in the reset info)."
    lines = ["Success by plan feasibility (feasible: planned under K-hat, inside the image, within v_max/w_max at "
             "the nominal duration and, on the arm, within the joint limits):", "",
             "| controller | feasible plans: success [95% CI] | infeasible plans: success [95% CI] |",
             "|---|---|---|"]
    for name, e in summary.items():
        f, i = e["by_plan"]["feasible"], e["by_plan"]["infeasible"]
        lines.append(f"| `{name}` | {f['successes']}/{f['episodes']} {_rate_cell(f)} | "
                     f"{i['successes']}/{i['episodes']} {_rate_cell(i)} |")
    return "\n".join(lines)


def comparison_table(rows: list[dict], names, reference: str = REFERENCE) -> str:
    """Paired comparisons of every controller against ``reference`` (McNemar, Wilcoxon, verdict)."""
    names = list(names)
    if reference not in names:
        reference = names[0]
    others = [n for n in names if n != reference]
    if not others:
        return ""
    lines = [f"Paired comparisons against `{reference}` on the same episodes (A = the row's controller, "
             f"B = `{reference}`): McNemar's exact test on success (b = A succeeded where B failed, c = the "
             "reverse), Wilcoxon signed-rank tests on the errors of the episodes both completed "
             "(median of A - B), verdict at 95% (success first, then final error).", "",
             "| A | episodes | successes A / B | McNemar b / c, p | final error A - B (px), p | "
             "max tracking A - B (px), p | verdict |", "|---|---|---|---|---|---|---|"]
    for n in others:
        c = compare_agents(rows, n, reference)
        s, f, t = c["success"], c["final_error_px"], c["max_tracking_error_px"]
        lines.append(
            f"| `{n}` | {c['episodes']} | {c['successes_a']} / {c['successes_b']} | {s['b']} / {s['c']}, {s['p_value']:.2g} | "
            f"{_g(f['median_difference'] if f['n'] else None)}, {f['p_value']:.2g} (n={f['n']}) | "
            f"{_g(t['median_difference'] if t['n'] else None)}, {t['p_value']:.2g} (n={t['n']}) | "
            f"{verdict_text(c, n, reference)} |")
    return "\n".join(lines)


def verdict_text(c: dict, a: str, b: str) -> str:
    """The headline verdict in words, with the endpoint that decided it."""
    v = c["verdict"]
    if v == "A better" or v == "B better":
        return f"**{a if v == 'A better' else b} better** ({c['decided_by']})"
    return v


def summary_markdown(summary: dict, rows: list[dict], suite: str, env_id: str, seed: int) -> str:
    parts = [markdown_table(summary, suite, env_id, seed), "", feasibility_table(summary)]
    cmp = comparison_table(rows, list(summary))
    if cmp:
        parts += ["", cmp]
    return "\n".join(parts)


def write_summary(out_dir: str, rows: list[dict], suite: str, env_id: str, seed: int, extra: dict | None = None) -> dict:
    summary = summarise(rows)
    doc = {"suite": suite, "env_id": env_id, "seed": seed, "versions": versions(), "controllers": summary}
    names = list(summary)
    ref = REFERENCE if REFERENCE in names else (names[0] if names else None)
    if ref is not None:
        doc["comparisons"] = {n: compare_agents(rows, n, ref) for n in names if n != ref}
    if extra:
        doc.update(extra)
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        dump_json(doc, f, indent=2)
    label = f"{suite}@v{doc['suite_version']}" if "suite_version" in doc else suite
    with open(os.path.join(out_dir, "summary.md"), "w") as f:
        f.write(summary_markdown(summary, rows, label, env_id, seed) + "\n")
    return doc


# -- figures -------------------------------------------------------------------------------


def controller_colour(name: str):
    """One colour per controller name, the same in every run and every figure."""
    from benchmarks.report.figures.benchmark import controller_colour as c

    return c(name)


def representative_episodes(rows: list[dict]) -> dict:
    """{controller: [median episode, worst episode]} by final error over the measured episodes.

    The median episode is the one at the lower median of the final errors, the
    worst the one with the largest (ties: the lower index). A controller with no
    measured episode shows its first one (and the figure says why it failed).
    """
    out = {}
    for name in dict.fromkeys(r["controller"] for r in rows):
        rs = [r for r in rows if r["controller"] == name]
        ms = sorted(((_float(r["final_error_px"]), int(r["episode"])) for r in rs
                     if _measured(r) and math.isfinite(_float(r["final_error_px"]))))
        if not ms:
            out[name] = [int(rs[0]["episode"])]
            continue
        median = ms[(len(ms) - 1) // 2][1]
        worst = max(ms, key=lambda t: (t[0], -t[1]))[1]
        out[name] = [median] if worst == median else [median, worst]
    return out


def write_figures(out_dir: str, rows: list[dict], summary: dict, trajectories: dict | None = None,
                  title: str = "") -> list[str]:
    """The run's PNG figures (see :mod:`benchmarks.report.figures.benchmark`); returns their paths."""
    from benchmarks.report.figures.benchmark import write_all

    return write_all(out_dir, rows, summary, trajectories or {}, representative_episodes(rows), title)
