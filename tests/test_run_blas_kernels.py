"""tests/run_blas_kernels.sh classifies each core type as PASS, FAIL or SKIPPED, and never counts a crash as a pass.

The script is driven with a stand-in interpreter (PYTHON=...) that behaves like numpy under a
given OPENBLAS_CORETYPE: it prints OpenBLAS's "Core: X" line, or dies with SIGILL as a kernel
the CPU cannot execute does, and answers `-m pytest` with a pass, a failure, or a crash, echoing
the test files it was given.
"""

import os
import re
import stat
import subprocess

import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "run_blas_kernels.sh")

# CORETYPE -> behaviour. The CPU's own kernel is $FAKE_NATIVE (default "SkylakeX"); "Zen" loads the Haswell kernels, as OpenBLAS does.
FAKE_PYTHON = r"""#!/usr/bin/env bash
ct=${OPENBLAS_CORETYPE:-${FAKE_NATIVE:-SkylakeX}}
case "$ct" in Zen) core=Haswell ;; Bogus) core=${FAKE_NATIVE:-SkylakeX} ;; *) core=$ct ;; esac
if [ "$1" = "-c" ]; then                      # the numpy probe
  [ "$ct" = ProbeCrash ] && kill -ILL $$
  [ -n "${OPENBLAS_VERBOSE:-}" ] && { echo "Core: $core"; echo "Core: $core"; }
  exit 0
fi
case "$ct" in                                 # -m pytest ...
  Fail)   echo "FAILED tests/test_x.py::test_y - AssertionError"; echo "1 failed, 3 passed in 0.10s"; exit 1 ;;
  Dies)   echo "Fatal Python error: Illegal instruction"; kill -ILL $$ ;;
  Silent) echo "something went wrong before any test ran"; exit 3 ;;
  *)      shift 5; echo "pytest files: [$*]"; echo "...."; echo "4 passed in 0.10s"; exit 0 ;;
esac
"""


def _logdir(out):
    return re.search(r"^logs: +(\S+)$", out, re.M).group(1)


@pytest.fixture
def run(tmp_path):
    fake = tmp_path / "python"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    env.update(PYTHON=str(fake), TMPDIR=str(tmp_path))

    def _run(*cores, native="SkylakeX"):
        p = subprocess.run(["bash", SCRIPT, *cores], env=dict(env, FAKE_NATIVE=native), capture_output=True,
                           text=True, timeout=60)
        return p.returncode, p.stdout + p.stderr

    return _run


def test_all_runnable_kernels_pass_and_the_loaded_kernel_is_named(run):
    rc, out = run("Haswell", "Zen", "SkylakeX")
    assert rc == 0, out
    assert "OpenBLAS kernels of this CPU: SkylakeX" in out
    assert "requested OPENBLAS_CORETYPE=Zen -> OpenBLAS Haswell" in out
    assert "BLAS kernels: 3 passed, 0 failed, 0 skipped" in out
    assert "tests: the whole suite" in out
    for ct in ("Haswell", "Zen", "SkylakeX"):  # no file arguments: pytest collects all of tests/
        assert "pytest files: []" in open(os.path.join(_logdir(out), f"{ct}.log")).read()


def test_numeric_runs_only_the_numeric_files(run):
    rc, out = run("--numeric", "Haswell")
    assert rc == 0, out
    log = open(os.path.join(_logdir(out), "Haswell.log")).read()
    assert "pytest files: [tests/test_geometry.py " in log and "tests/test_planner_batch_catadioptric.py]" in log


@pytest.mark.parametrize("native, other", [("Haswell", "Sandybridge"), ("Zen", "Sandybridge"),
                                           ("SkylakeX", "Haswell"), ("Sandybridge", "Haswell")])
def test_other_family_is_the_kernel_group_this_cpu_does_not_pick(run, native, other):
    rc, out = run("other-family", native=native)
    assert rc == 0, out
    assert f"other-family: {other}" in out and f"requested OPENBLAS_CORETYPE={other} -> OpenBLAS {other}" in out


def test_a_kernel_the_cpu_cannot_execute_is_skipped_loudly_not_passed(run):
    rc, out = run("Haswell", "ProbeCrash", "Dies", "Silent")
    assert rc == 0, out  # the one runnable kernel passed
    assert "!!! SKIPPED ProbeCrash: this CPU cannot run it (numpy probe: signal ILL)" in out
    assert "!!! SKIPPED Dies: pytest signal ILL without a test summary" in out
    assert "!!! SKIPPED Silent: pytest exit 3 without a test summary" in out
    assert "BLAS kernels: 1 passed, 0 failed, 3 skipped" in out
    assert "WARNING: 3 core type(s) SKIPPED" in out


def test_a_failing_kernel_fails_the_run(run):
    rc, out = run("Haswell", "Fail", "ProbeCrash")
    assert rc == 1, out
    assert "FAILED tests/test_x.py::test_y" in out
    assert "FAIL     Fail -> Fail  1 failed, 3 passed in 0.10s" in out
    assert "the whole log: " in out


def test_nothing_runnable_is_not_a_success(run):
    rc, out = run("ProbeCrash", "Dies")
    assert rc == 2, out
    assert "no kernel could run: nothing was checked" in out


def test_an_unknown_name_is_reported_as_the_cpus_own_kernel(run):
    rc, out = run("Bogus")
    assert rc == 0, out
    assert "requested OPENBLAS_CORETYPE=Bogus -> OpenBLAS SkylakeX (the CPU's own kernel: an alias or an unknown name)" in out


def test_others_runs_every_kernel_but_the_cpus_own_and_the_other_familys(run):
    """What .ci/run asks after its two whole-suite runs: Zen loads Haswell's kernel, so on a Haswell CPU it is covered."""
    rc, out = run("--numeric", "others", native="Haswell")
    assert rc == 0, out
    assert "BLAS kernels: 3 passed, 0 failed, 0 skipped, 3 covered" in out
    for ct, loaded in (("Sandybridge", "Sandybridge"), ("Haswell", "Haswell"), ("Zen", "Haswell")):
        assert f"COVERED  {ct} -> {loaded}" in out
        assert not os.path.exists(os.path.join(_logdir(out), f"{ct}.log"))
    for ct in ("Prescott", "Nehalem", "SkylakeX"):
        assert f"PASS     {ct} -> {ct}" in out
