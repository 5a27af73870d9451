"""Lockstep comparisons of many sub-envs in one numpy call (tests/test_env_lockstep.py, tests/test_arm_lockstep.py).

``numpy.testing.assert_allclose`` on one sub-env's handful of floats costs more than the env step it
checks; the lockstep tests gather a step's rows over the sub-envs and compare them here at once, with
the tolerance each row would get on its own, and hand a failing row to ``assert_allclose`` for its message.
"""

from __future__ import annotations

import numpy as np

#: Floats of the vector env against the single env: 1e-9 relative to the compared scale.
RTOL = 1e-9


def close_rows(a, b, what, rows, rtol=0.0, atol=RTOL, scaled=True):
    """Row j of ``a`` against row j of ``b`` (sub-env ``rows[j]``) as ``assert_allclose(a[j], b[j], rtol, atol_j)``.

    ``atol_j = atol * max(1, max|b_j|)`` if ``scaled`` (the compared scale; 1 where b_j has a NaN, as
    ``max(1.0, float(np.abs(b_j).max()))`` gives), else ``atol``.
    NaN equals NaN and an inf only the same inf, as in ``assert_allclose``.
    """
    a = np.asarray(a, float).reshape(len(rows), -1)
    b = np.asarray(b, float).reshape(len(rows), -1)
    if a.shape != b.shape:
        raise AssertionError(f"{what}: shapes {a.shape} and {b.shape} differ")
    if scaled:
        peak = np.max(np.abs(b), axis=1, initial=0.0) if b.shape[1] else np.zeros(len(rows))
        tol = atol * np.fmax(1.0, peak)
    else:
        tol = np.full(len(rows), float(atol))
    with np.errstate(invalid="ignore"):
        ok = (a == b) | (np.abs(a - b) <= tol[:, None] + rtol * np.abs(b)) | (np.isnan(a) & np.isnan(b))
    bad = np.flatnonzero(~ok.all(axis=1))
    if bad.size:
        j = bad[0]
        np.testing.assert_allclose(a[j], b[j], rtol=rtol, atol=tol[j], err_msg=f"{what}, sub-env {rows[j]}")
        raise AssertionError(f"{what}, sub-env {rows[j]}: {a[j]} != {b[j]}")
