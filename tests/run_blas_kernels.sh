#!/usr/bin/env bash
# Run the test suite under several OpenBLAS kernels.
#
# numpy and scipy ship OpenBLAS built with DYNAMIC_ARCH: at import it picks the kernels for the
# CPU it finds, and OPENBLAS_CORETYPE forces another set. Their rounding differs, so an expectation
# that only holds for the kernels of the machine CI runs on fails for users on other CPUs: a
# tolerance, or a closed-loop figure such as a learned policy's (docs/reproducibility.md).
# This script runs the tests under each requested kernel on one machine.
#
#   tests/run_blas_kernels.sh                      # the whole suite under Prescott Nehalem Sandybridge Haswell Zen SkylakeX
#   tests/run_blas_kernels.sh Haswell Zen          # only these
#   tests/run_blas_kernels.sh other-family         # the kernel family this CPU does not pick (what .ci/run uses)
#   tests/run_blas_kernels.sh --numeric            # only the numeric test files (geometry, cameras, planners, sim, laws)
#   tests/run_blas_kernels.sh --numeric others     # those, under every kernel but this CPU's own and other-family's
#   PYTHON=.venv/bin/python tests/run_blas_kernels.sh
#
# "other-family" is Sandybridge if this CPU's own kernel is Haswell or Zen (the AVX2 family), else
# Haswell: the two groups whose rounding differs (on an AVX-512 CPU SkylakeX rounds like Sandybridge).
# "others" is the six core types less those whose kernel is this CPU's own or other-family's (by the kernel
# OpenBLAS loads: Zen loads Haswell's): what .ci/run uses after its two whole-suite runs, which already ran
# every test file under those two kernels.
#
# For each core type it reports:
#   PASS     the tests ran under that kernel and passed;
#   FAIL     the tests ran and some failed (the script then exits 1);
#   SKIPPED  this CPU cannot execute that kernel: the probe or pytest crashed (e.g. SIGILL for
#            AVX-512 code on a CPU without it) or exited without a pytest summary. Loud, never a pass.
#   COVERED  ("others" only) that kernel is this CPU's own or other-family's: not run again, never a pass.
# It also prints which kernel OpenBLAS really loaded ("requested Zen -> OpenBLAS Haswell"): an
# unknown name silently falls back to the CPU's own kernel, and some names share kernels.
# Exit status: 0 if every runnable kernel passed, 1 if one failed, 2 if no kernel could run.
set -uo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python}
FILES=()
if [ "${1:-}" = "--numeric" ]; then
  shift
  # The tests whose results go through BLAS/LAPACK most directly (matrix products, inv, solve, SVD).
  FILES=(tests/test_geometry.py tests/test_pinhole_camera.py tests/test_unified_camera.py tests/test_planner.py
         tests/test_catadioptric_planner.py tests/test_planner_batch.py tests/test_sim.py tests/test_controllers.py
         tests/test_arm_model.py tests/test_arm_collision.py tests/test_distortion.py tests/test_planner_batch_catadioptric.py)
fi
if [ $# -gt 0 ]; then CORES=("$@"); else CORES=(Prescott Nehalem Sandybridge Haswell Zen SkylakeX); fi
LOGDIR=$(mktemp -d "${TMPDIR:-/tmp}/vs-env-blas-kernels.XXXXXX")
# A pytest result line, e.g. "176 passed in 20.1s" or "== 1 failed, 175 passed, 2 warnings in 20.1s ==".
SUMMARY_RE='^(=+ )?[0-9]+ (passed|failed|errors?|skipped|xfailed|xpassed|deselected|warnings?)(, [0-9]+ [a-z]+)* in [0-9.]+s( \([0-9:]+\))?( =+)?$'
PROBE='import numpy as np, scipy.linalg as sl
A = np.arange(16.0).reshape(4, 4) + 4 * np.eye(4)
np.linalg.svd(A); np.linalg.inv(A) @ A; sl.lu_factor(A)'

signal_name() {  # exit status 128+N -> SIGNAME
  local rc=$1
  if [ "$rc" -gt 128 ]; then echo "signal $(kill -l $((rc - 128)) 2>/dev/null || echo $((rc - 128)))"; else echo "exit $rc"; fi
}

loaded_cores() {  # "Core: X" lines that OPENBLAS_VERBOSE=2 prints, one per OpenBLAS library, deduplicated
  grep -o 'Core: [A-Za-z0-9_]*' "$1" | sed 's/Core: //' | sort -u | paste -sd, -
}

native_log="$LOGDIR/native.probe"
env -u OPENBLAS_CORETYPE OPENBLAS_VERBOSE=2 "$PY" -c "$PROBE" >"$native_log" 2>&1
native=$(loaded_cores "$native_log")
echo "OpenBLAS kernels of this CPU: ${native:-unknown (numpy is not on a DYNAMIC_ARCH OpenBLAS: OPENBLAS_CORETYPE has no effect)}"
if [[ ",$native," == *,Haswell,* || ",$native," == *,Zen,* ]]; then other=Sandybridge; else other=Haswell; fi
covered=""  # with "others": the kernels not to run again (this CPU's own and other-family's)
expanded=()
for ct in "${CORES[@]}"; do
  if [ "$ct" = other-family ]; then
    expanded+=("$other")
    echo "other-family: $other"
  elif [ "$ct" = others ]; then
    expanded+=(Prescott Nehalem Sandybridge Haswell Zen SkylakeX)
    covered=",$native,$other,"
    echo "others: every core type whose kernel is neither ${native:-unknown} (this CPU's own) nor $other"
  else
    expanded+=("$ct")
  fi
done
CORES=("${expanded[@]}")
if [ ${#FILES[@]} -gt 0 ]; then echo "tests: ${FILES[*]}"; else echo "tests: the whole suite"; fi
echo "logs:  $LOGDIR"

declare -a RESULTS
n_pass=0 n_fail=0 n_skip=0 n_covered=0
for ct in "${CORES[@]}"; do
  probe_log="$LOGDIR/$ct.probe" test_log="$LOGDIR/$ct.log"
  OPENBLAS_CORETYPE=$ct OPENBLAS_VERBOSE=2 "$PY" -c "$PROBE" >"$probe_log" 2>&1
  rc=$?
  loaded=$(loaded_cores "$probe_log")
  if [ $rc -ne 0 ]; then
    echo "!!! SKIPPED $ct: this CPU cannot run it (numpy probe: $(signal_name $rc)); last lines:"
    tail -n 3 "$probe_log" | sed 's/^/!!!   /'
    RESULTS+=("SKIPPED  $ct  (probe $(signal_name $rc))"); n_skip=$((n_skip + 1)); continue
  fi
  if [ -n "$covered" ] && [ -n "$loaded" ] && [[ "$covered" == *",$loaded,"* ]]; then
    echo "--- $ct: requested OPENBLAS_CORETYPE=$ct -> OpenBLAS $loaded: COVERED (this CPU's own or other-family's kernel)"
    RESULTS+=("COVERED  $ct -> $loaded  (run under that kernel already)"); n_covered=$((n_covered + 1)); continue
  fi
  note=""
  if [ -n "$native" ] && [ "$loaded" = "$native" ] && [ "$ct" != "$native" ]; then
    note=" (the CPU's own kernel: an alias or an unknown name)"
  fi
  echo "--- $ct: requested OPENBLAS_CORETYPE=$ct -> OpenBLAS ${loaded:-?}$note"
  start=$SECONDS
  OPENBLAS_CORETYPE=$ct "$PY" -m pytest -q -p no:cacheprovider "${FILES[@]}" >"$test_log" 2>&1
  rc=$?
  took="$((SECONDS - start)) s"
  summary=$(grep -E "$SUMMARY_RE" "$test_log" | tail -n 1)
  if [ -z "$summary" ] || [ $rc -gt 128 ]; then
    echo "!!! SKIPPED $ct: pytest $(signal_name $rc) without a test summary: this CPU cannot run these kernels; last lines:"
    tail -n 5 "$test_log" | sed 's/^/!!!   /'
    RESULTS+=("SKIPPED  $ct -> ${loaded:-?}  (pytest $(signal_name $rc), no summary)"); n_skip=$((n_skip + 1))
  elif [ $rc -eq 0 ]; then
    echo "    $summary ($took)"
    RESULTS+=("PASS     $ct -> ${loaded:-?}  $summary"); n_pass=$((n_pass + 1))
  else
    sed -n '/^=* FAILURES =*$/,$p' "$test_log" | head -n 150 | sed 's/^/  | /'  # the tracebacks, for a CI log
    grep -E '^(FAILED|ERROR) ' "$test_log" | sed 's/^/    /'
    echo "    $summary ($took); the whole log: $test_log"
    RESULTS+=("FAIL     $ct -> ${loaded:-?}  $summary"); n_fail=$((n_fail + 1))
  fi
done

echo
covered_note=""
if [ $n_covered -gt 0 ]; then covered_note=", $n_covered covered"; fi
echo "BLAS kernels: $n_pass passed, $n_fail failed, $n_skip skipped$covered_note"
printf '  %s\n' "${RESULTS[@]}"
if [ $n_fail -gt 0 ]; then exit 1; fi
if [ $n_pass -eq 0 ]; then echo "no kernel could run: nothing was checked"; exit 2; fi
if [ $n_skip -gt 0 ]; then echo "WARNING: $n_skip core type(s) SKIPPED: not checked on this machine"; fi
exit 0
