"""The arm residuals against planned-ibvs (and the free-camera residual, unchanged) on arm@v3.

    PYTHONPATH=$PWD python docs/results/learning/residual-arm_eval-arm-v3/evaluate.py OUT AGENT,AGENT,... [EPISODES]

vs-bench's summary (success with Wilson intervals, medians, terminations, paired verdicts against
planned-ibvs) plus the arm failures (joint_limit, singularity) with Wilson intervals and McNemar's
exact test on avoiding them, episode by episode. OUT resumes like vs-bench's --out.
"""
import json, os, sys, time
import numpy as np
from benchmarks.evaluation import evaluate_all
from benchmarks.report.stats import mcnemar_exact, wilson_interval
from benchmarks.report.summary import summary_markdown, write_summary
from benchmarks.run.suites import SUITE_VERSIONS, Suite, get_suite


def ends(ev, eps):
    d = {int(r["episode"]): r["termination"] for r in ev.rows}
    return np.array([d[i] for i in eps])


def main():
    out = sys.argv[1]
    agents = sys.argv[2].split(",")
    episodes = int(sys.argv[3]) if len(sys.argv) > 3 else None
    if "arm@v3" in SUITE_VERSIONS:
        suite, how = get_suite("arm@v3"), "benchmarks.run.suites"
    else:  # armsuite's definition, before it is merged: the same name and version give the same episode seeds
        suite = Suite("arm", 3, "vs_env/EyeInHand-v2", "the xArm6 eye-in-hand (numpy arm model): rolls and general motions",
                      get_suite("arm@v2").scenarios, default_episodes=200)
        how = "armsuite's definition (not yet merged)"
    os.makedirs(out, exist_ok=True)
    load0 = os.getloadavg()
    run = evaluate_all(agents, suite, episodes, "auto", 0, out=out)
    write_summary(out, run.rows, suite.name, run.env_id, 0, extra={"suite_version": suite.version, "wall_s": run.wall_s,
                  "suite_from": how, "load_1min": [load0[0], os.getloadavg()[0]]})
    lines = [summary_markdown(json.load(open(os.path.join(out, "summary.json")))["controllers"], run.rows, suite.key, run.env_id, 0), ""]
    ref = run["planned-ibvs"]
    ARM = ("joint_limit", "singularity")
    lines += ["Arm failures (joint_limit or singularity) with Wilson 95% intervals, and McNemar's exact test on "
              "'no arm failure' against planned-ibvs (b = A avoided one where planned-ibvs failed, c = the reverse):", "",
              "| agent | joint_limit | singularity | arm failures [95% CI] | b / c, p | verdict (paired, success then final error) |",
              "|---|---|---|---|---|---|"]
    eps = sorted(int(r["episode"]) for r in ref.rows)
    for name, ev in run.evaluations.items():
        t = ends(ev, eps)
        k, n = int(np.isin(t, ARM).sum()), len(t)
        lo, hi = wilson_interval(k, n)
        row = f"| `{name}` | {int((t == 'joint_limit').sum())} | {int((t == 'singularity').sum())} | {k}/{n} = {100*k/n:.1f}% [{100*lo:.1f}%, {100*hi:.1f}%] |"
        if name == "planned-ibvs":
            row += " | |"
        else:
            m = mcnemar_exact(~np.isin(t, ARM), ~np.isin(ends(ref, eps), ARM))
            c = ev.compare(ref)
            verdict = f"{c.winner} better ({c.tests['decided_by']})" if c.winner else c.verdict
            row += f" {m['b']} / {m['c']}, {m['p_value']:.2g} | {verdict} |"
        lines.append(row)
    lines += ["", f"{len(run.rows)} episodes in {run.wall_s:.0f} s, 1-min load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; suite from {how}."]
    open(os.path.join(out, "summary.md"), "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
