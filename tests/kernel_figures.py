"""The shipped policies' figures under OpenBLAS's kernels: measure them, record them, check a run against the record.

numpy and scipy run OpenBLAS with the kernels of the CPU they find (``OPENBLAS_CORETYPE`` forces
others), and different kernels round differently. On an exact 180° roll that last bit decides which
way the camera turns, and a from-scratch policy may succeed one way and not the other, so its
figures on the test's episodes depend on the CPU (the measurements are in docs/reproducibility.md,
"Learned policies across BLAS kernels"). The expectation is therefore not one machine's figure but a
record of every kernel's, ``controllers/policies/<stem>.kernels.json``, and a run passes when it lands
within the recorded range widened by the cross-kernel spread (:func:`accepted_range`).

Record (or re-record, after a policy is retrained) from a checkout::

    PYTHONPATH=$PWD python tests/kernel_figures.py                # every shipped policy, every kernel in KERNELS
    PYTHONPATH=$PWD python tests/kernel_figures.py ppo sac        # these policies only

Each kernel runs in its own process (OpenBLAS reads ``OPENBLAS_CORETYPE`` once, when it loads); a
kernel this CPU cannot execute (SIGILL) is recorded as skipped. The record must cover both kernel
families, or the test refuses it.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

from vs_env._json import dump_json, dumps_json

#: Core types recorded by default: the SSE3/AVX/AVX2 families and AVX-512 where the CPU has it.
KERNELS = ("Prescott", "Nehalem", "Sandybridge", "Haswell", "Zen", "SkylakeX")
#: The two rounding families measured (docs/reproducibility.md); a record must hold one run of each.
FAMILIES = {"sse/avx": ("Prescott", "Katmai", "Sandybridge"), "avx2": ("Haswell", "Zen")}
#: What the test runs: the v2 ``default`` suite's first episodes, serial backend, seed 0.
SUITE, EPISODES, SEED, ENV_ID = "default", 10, 0, "vs_env/FreeCamera-v1"
#: Smallest margin on the median final error, relative to it. Kernels that agree to the last bits would
#: otherwise give a margin no other CPU could meet: torch's own float32 kernels (AVX-512 elsewhere,
#: which OPENBLAS_CORETYPE does not change) move a converging policy's final error by float32-sized
#: relative amounts (docs/reproducibility.md: 1.5e-7 measured); 1e-4 is ~700x that, and far below
#: what a different or broken policy changes (tens of percent).
MIN_REL = 1e-4


def loaded_kernel() -> str:
    """The core name numpy's OpenBLAS reports it loaded ('Haswell', ...), or 'unknown' (not Linux, not OpenBLAS)."""
    try:
        maps = open("/proc/self/maps").read().split("\n")
    except OSError:
        return "unknown"
    libs = sorted({ln.split()[-1] for ln in maps if "openblas" in ln.lower() and ln.split()[-1].startswith("/")})
    # numpy's own first (numpy.libs/); scipy's (scipy.libs/) and OpenCV's load the same core type.
    libs.sort(key=lambda p: "numpy" not in p)
    for path in libs:
        lib = ctypes.CDLL(path)
        for sym in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return "unknown"


def family(kernel: str) -> str | None:
    """'sse/avx' or 'avx2' for a loaded core name, None for another."""
    return next((f for f, names in FAMILIES.items() if kernel in names), None)


def run_rows(name: str, out: str, episodes: int = EPISODES, env_id: str | None = None) -> list[dict]:
    """The benchmark runner's rows of one shipped policy on the suite's first ``episodes`` episodes (serial, SEED)."""
    from benchmarks.run.agents import ControllerSpec
    from benchmarks.run.runner import run_benchmark
    from benchmarks.run.suites import get_suite
    from controllers.learning.agent import shipped_policies

    spec = ControllerSpec(name, "policy", {}, shipped_policies()[name])
    return run_benchmark(get_suite(SUITE), [spec], out, episodes, seed=SEED, backend="serial", env_id=env_id,
                         progress=False)


def measure(name: str, episodes: int = EPISODES) -> dict:
    """One shipped policy's figures: the loaded kernel, successes, median final error, per-episode results."""
    with tempfile.TemporaryDirectory() as out:
        rows = run_rows(name, out, episodes)
    final = [float(r["final_error_px"]) for r in rows]
    return {"loaded": loaded_kernel(), "episodes": len(rows), "successes": sum(r["success"] == "true" for r in rows),
            "median_final_error_px": float(np.median(final)), "final_error_px": final,
            "termination": [r["termination"] for r in rows]}


def policy_file(name: str) -> str:
    from controllers.learning.agent import POLICY_DIR, SHIPPED

    return os.path.join(POLICY_DIR, SHIPPED[name])


def record_path(name: str) -> str:
    return policy_file(name)[: -len(".zip")] + ".kernels.json"


def sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def load_record(name: str) -> dict:
    """The policy's record; a ValueError if it is missing, of another policy file, or covers one kernel family only."""
    path = record_path(name)
    redo = f"re-record: PYTHONPATH=$PWD python tests/kernel_figures.py {name}"
    if not os.path.isfile(path):
        raise ValueError(f"{name}: no record {path}; {redo}")
    rec = json.load(open(path))
    if rec["policy_sha256"] != sha256(policy_file(name)):
        raise ValueError(f"{name}: {path} records another policy file than the shipped one; {redo}")
    covered = {family(k["loaded"]) for k in rec["kernels"].values() if "loaded" in k}
    if not set(FAMILIES) <= covered:
        raise ValueError(f"{name}: {path} covers the kernel families {sorted(covered - {None})} only; {redo}")
    if (rec["suite"], rec["episodes"], rec["seed"]) != (SUITE, EPISODES, SEED):
        raise ValueError(f"{name}: {path} was measured on another run than the test's; {redo}")
    return rec


def accepted_range(record: dict, key: str) -> tuple[float, float]:
    """[min - w, max + w] of ``key`` over the recorded kernels, w = max - min (the cross-kernel spread).

    A CPU not in the record (other BLAS kernels, torch's AVX-512 paths) is assumed to land no farther
    outside the recorded range than the recorded kernels lie apart. For the median final error
    w >= MIN_REL * max; successes stay within [0, episodes].
    """
    vals = [k[key] for k in record["kernels"].values() if key in k]
    lo, hi = min(vals), max(vals)
    w = hi - lo
    if key == "successes":
        return max(0, lo - w), min(record["episodes"], hi + w)
    w = max(w, MIN_REL * hi)
    return lo - w, hi + w


def record(names, kernels=KERNELS) -> None:
    """Measure ``names`` under each of ``kernels`` (a process each) and write their records."""
    from controllers.learning.agent import shipped_policies

    names = list(names) or sorted(shipped_policies())
    from benchmarks.report.summary import versions

    per_kernel = {}
    for ct in kernels:
        env = dict(os.environ, OPENBLAS_CORETYPE=ct)
        p = subprocess.run([sys.executable, __file__, "--measure", *names], env=env, capture_output=True, text=True)
        if p.returncode != 0:
            why = f"signal {-p.returncode}" if p.returncode < 0 else f"exit {p.returncode}"
            print(f"SKIPPED {ct}: this CPU cannot run it ({why}): {p.stderr.strip()[-200:]}")
            per_kernel[ct] = {n: {"skipped": why} for n in names}
            continue
        per_kernel[ct] = json.loads(p.stdout.strip().split("\n")[-1])
        for n in names:
            f = per_kernel[ct][n]
            print(f"{ct:12s} -> {f['loaded']:12s} {n:14s} {f['successes']}/{f['episodes']} "
                  f"median {f['median_final_error_px']:.6g} px")
    for n in names:
        rec = {"policy": os.path.basename(policy_file(n)), "policy_sha256": sha256(policy_file(n)),
               "suite": SUITE, "episodes": EPISODES, "seed": SEED, "backend": "serial", "env_id": ENV_ID,
               "command": f"PYTHONPATH=$PWD python tests/kernel_figures.py {n}",
               "cpu": _cpu_model(), "versions": versions(),
               "kernels": {ct: per_kernel[ct][n] for ct in kernels}}
        with open(record_path(n), "w") as f:
            dump_json(rec, f, indent=1)
            f.write("\n")
        print(f"wrote {record_path(n)}")


def _cpu_model() -> str:
    try:
        return next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown"


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if sys.argv[1:2] == ["--measure"]:
        print(dumps_json({n: measure(n) for n in sys.argv[2:]}))
    else:
        record(sys.argv[1:])
