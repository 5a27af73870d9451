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


def step_singles(venv, singles, actions, step, ended, ends, gt_keys, obs_keys, restart_check=None):
    """Step every single env with its sub-env's action and compare one vector step's rows with them.

    ``step`` is the vector env's ``(obs, reward, terminated, truncated, info)``; ``ended`` marks the sub-envs
    the vector env restarted in this call (next-step autoreset): their single envs are reset instead (an
    autoreset takes no options), and ``restart_check(i)`` runs first. Terminations and reasons are exact; the
    features, rewards, errors, ground truth (``gt_keys``) and observation entries (``obs_keys``) are close.
    Counts each ended episode in ``ends``; returns ``(restarted, resets)`` for the caller's reset check.
    """
    obs, reward, terminated, truncated, info = step
    restarted, resets, rows, outs = [], [], [], []
    for i, e in enumerate(singles):
        if ended[i]:
            if restart_check is not None:
                restart_check(i)
            restarted.append(i)
            resets.append(e.reset())
            continue
        o, r, te, tr, inf = e.step(actions[i])
        assert (bool(terminated[i]), bool(truncated[i])) == (te, tr)
        assert info["termination"][i] == inf["termination"]
        rows.append(i)
        outs.append((o, r, inf, np.array(e.current_features, float)))
        if te or tr:
            ends[inf["termination"] or "truncated"] += 1
    if rows:
        close_rows(venv.unwrapped.state.s[rows], [x[3] for x in outs], "features", rows)
        close_rows(reward[rows], [x[1] for x in outs], "reward", rows)
        close_rows(info["error_px"][rows], [x[2]["error_px"] for x in outs], "error_px", rows)
        for key in gt_keys:
            close_rows(info["ground_truth"][key][rows], [x[2]["ground_truth"][key] for x in outs], key, rows)
        for key in obs_keys:
            close_rows(obs[key][rows], [x[0][key] for x in outs], key, rows, rtol=1e-6, atol=1e-4, scaled=False)
    return restarted, resets
