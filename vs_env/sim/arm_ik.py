"""The arm's inverse kinematics, once, batched: damped Newton IK, the reset's ``reach``, IK along a camera path.

Written, like :mod:`vs_env.sim.arm_dls`, against any ``arm`` offering ``camera_pose(q)``,
``camera_jacobian(q)``, ``collides(q)`` and ``q_lower``, ``q_upper``, ``home``, ``n``: the numpy
:class:`~vs_env.sim.arm_model.ArmModel` and the PyBullet-backed :class:`~vs_env.sim.robots.Arm` (B = 1).

IK (docs/math.md, "Arm kinematics in numpy"): from the seed, iterate
``q += clip_0.5(dls(J(q), e(q), lambda))`` on the pose error ``e = [p* - p; log(R* R^T)]`` (world frame),
``lambda = 1e-2`` while ``|e| > 1e-3`` and ``1e-6`` after, the step's norm clipped to 0.5 rad, until
``|e| < tol`` or ``max_iter``. A row is accepted when its position and rotation errors are both below
1e-9 (m, rad) and every joint is ``margin`` inside its URDF range. Rows that converge stop iterating,
so each row's answer is the one it would get alone.
"""

from __future__ import annotations

import numpy as np

from vs_env.sim.kinematics import dls_batch, rotation_error_batch

__all__ = ["REACH_WHY", "pose_error", "solve_ik", "reach", "track_path", "follows", "path_joints_ok"]

#: ``reach``'s codes, indices into this tuple: why a scenario is out of the arm's reach (None: it is not).
REACH_WHY = (
    None,
    "the desired pose is out of the arm's reach (IK within joint limits)",
    "the arm collides at the desired pose",
    "the initial pose is out of the arm's reach (IK within joint limits)",
    "the arm collides at the initial pose",
)


def _poses(name, T, lead=None) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.ndim < 3 or T.shape[-2:] != (4, 4) or (lead is not None and T.shape[:-2] != lead):
        want = "(B, 4, 4)" if lead is None else f"{lead + (4, 4)}"
        raise ValueError(f"{name}: expected poses of shape {want}, got {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError(f"{name}: poses must be finite")
    return T


def pose_error(wMc_target, wMc) -> np.ndarray:
    """(B, 6) ``[p* - p; log(R* R^T)]``, world frame."""
    e = np.empty((len(wMc), 6))
    e[:, :3] = wMc_target[:, :3, 3] - wMc[:, :3, 3]
    e[:, 3:] = rotation_error_batch(wMc_target[:, :3, :3], wMc[:, :3, :3])
    return e


def solve_ik(arm, wMc_target, q_seed=None, margin: float = 0.0, max_iter: int = 200, tol: float = 1e-10):
    """Joint angles (B, n) that put the camera at ``wMc_target`` (B, 4, 4), and ``ok`` (B,) (module docstring).

    ``q_seed`` (B, n) or None (the arm's home). Rows that fail keep their last iterate, with ``ok`` False.
    """
    T = _poses("wMc_target", wMc_target)
    B = len(T)
    if q_seed is None:
        q = np.tile(np.asarray(arm.home, float), (B, 1))
    else:
        q = np.array(q_seed, dtype=float)
        if q.shape != (B, arm.n) or not np.isfinite(q).all():
            raise ValueError(f"q_seed: expected finite joint angles of shape {(B, arm.n)}, got {q.shape}")
    idx = slice(None)  # every row, until some converge
    # The numpy model gives the pose and the Jacobian from one forward pass (its kinematics()); the others
    # (PyBullet's arm) a pose here and the Jacobian below.
    fused = hasattr(arm, "frames_kinematics")
    for _ in range(max_iter):
        wMc, J = arm.kinematics(q[idx]) if fused else (arm.camera_pose(q[idx]), None)
        e = pose_error(T[idx], wMc)
        err = np.linalg.norm(e, axis=1)
        going = err >= tol
        if not going.all():
            if not going.any():
                break
            idx = np.arange(B)[idx][going]
            e, err = e[going], err[going]
            J = None if J is None else J[going]
        damping = np.where(err > 1e-3, 1e-2, 1e-6)
        J = arm.camera_jacobian(q[idx]) if J is None else J
        step = dls_batch(J, e, float(damping[0]) if len(err) == 1 else damping)[0]
        nrm = np.linalg.norm(step, axis=1)
        big = nrm > 0.5
        if big.any():
            step[big] *= (0.5 / nrm[big])[:, None]
        q[idx] = q[idx] + step
    e = pose_error(T, arm.camera_pose(q))
    ok = (np.linalg.norm(e[:, :3], axis=1) <= 1e-9) & (np.linalg.norm(e[:, 3:], axis=1) <= 1e-9)
    ok &= np.all((q >= arm.q_lower + margin) & (q <= arm.q_upper - margin), axis=1)
    return q, ok


def reach(arm, wMc_star, wMc0, margin: float):
    """The reset's reach check: IK at the desired pose (from home), then at the initial pose seeded by it, both
    ``margin`` inside the limits and collision-free (``arm.collides``).

    Returns ``(q_star, q0, why)``: ``why`` (B,) int8, ``REACH_WHY[why]`` None where both poses are reachable.
    """
    wMc_star = _poses("wMc_star", wMc_star)
    wMc0 = _poses("wMc0", wMc0, wMc_star.shape[:1])
    q_star, ok = solve_ik(arm, wMc_star, None, margin)
    why = np.where(ok, 0, 1).astype(np.int8)
    live = np.flatnonzero(ok)
    if live.size:
        why[live[arm.collides(q_star[live])]] = 2
    q0 = q_star.copy()
    live = np.flatnonzero(why == 0)
    if live.size:
        q0[live], ok0 = solve_ik(arm, wMc0[live], q_star[live], margin)
        why[live[~ok0]] = 3
        live = live[ok0]
        if live.size:
            why[live[arm.collides(q0[live])]] = 4
    return q_star, q0, why


def track_path(arm, wMc_path, q_seed):
    """IK along camera paths ``wMc_path`` (B, P, 4, 4), each pose seeded by the previous answer (the first by
    ``q_seed`` (B, n)), no margin. Returns ``q_path`` (B, P, n) (NaN from a row's first failure on) and
    ``ok`` (B,): every pose of the row solved."""
    path = _poses("wMc_path", wMc_path)
    if path.ndim != 4:
        raise ValueError(f"wMc_path: expected shape (B, P, 4, 4), got {path.shape}")
    B, P = path.shape[:2]
    q = np.array(q_seed, dtype=float)
    if q.shape != (B, arm.n):
        raise ValueError(f"q_seed: expected shape {(B, arm.n)}, got {q.shape}")
    q_path = np.full((B, P, arm.n), np.nan)
    ok = np.ones(B, bool)
    for p in range(P):
        idx = np.flatnonzero(ok)
        if not idx.size:
            break
        qp, okp = solve_ik(arm, path[idx, p], q[idx])
        ok[idx[~okp]] = False
        idx, qp = idx[okp], qp[okp]
        q[idx] = q_path[idx, p] = qp
    return q_path, ok


def follows(arm, wMc_path, q_seed) -> np.ndarray:
    """(B,) whether IK along each camera path stays within the joint limits (:func:`track_path`)."""
    return track_path(arm, wMc_path, q_seed)[1]


def path_joints_ok(arm, wMc_path, q_seed, singular_threshold: float):
    """The joint-space check of planned camera paths: IK along each (:func:`track_path`) within the joint
    limits, and ``sigma_min(J) >= 2 singular_threshold`` at every pose (a margin of 2 over the threshold at
    which a step ends on ``singularity``).

    Returns ``(ok (B,), q_path (B, P, n), sigma_min (B, P))`` (NaN where IK failed).
    """
    q_path, ok = track_path(arm, wMc_path, q_seed)
    B, P, n = q_path.shape
    sigma = np.full((B, P), np.nan)
    solved = np.isfinite(q_path[..., 0])
    if solved.any():
        J = arm.camera_jacobian(q_path[solved])
        sigma[solved] = np.linalg.svd(J, compute_uv=False)[:, -1]
    ok = ok & np.all(np.where(solved, sigma, 0.0) >= 2.0 * singular_threshold, axis=1)
    return ok, q_path, sigma
