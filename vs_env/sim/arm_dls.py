"""The arm's twist rule, once, batched: DLS joint velocities, velocity-limit scaling, the kinematic step.

Written against any ``arm`` that offers ``camera_pose(q)`` (B, 4, 4), ``camera_jacobian(q)`` (B, 6, n) and the
arrays ``q_lower``, ``q_upper``, ``qd_max``: the numpy :class:`~vs_env.sim.arm_model.ArmModel` (any B) and the
PyBullet-backed :class:`~vs_env.sim.robots.Arm` (B = 1, PyBullet's kinematics). Formulas: docs/math.md,
"Arm kinematics in numpy".

* ``qdot = J^T (J J^T + lambda^2 I)^-1 [wRc v; wRc w]`` by SVD, then scaled by
  ``s = min(1, 1 / max_i |qdot_i| / qd_max_i)``: every joint within its URDF velocity limit and the camera
  keeping its direction of motion, slower (the twist actually commanded is ``s [v; w]``).
* Kinematic step: ``q1 = q + qdot dt``; if ``q1`` is inside the joint ranges, one Newton step toward the
  pose of the constant (scaled) twist ``wMc exp(dt s [v; w]^)``, reusing the step's SVD:
  ``q1 += V diag(gain) U^T e`` with ``e = [p* - p(q1); vee(E - E^T)/2]``, ``E = R* R(q1)^T`` (the residual
  rotation is second order in dt, so half the skew part is its rotation vector to 1e-12).
* A joint outside its range after the step is clamped to it: reason ``joint_limit``.
  ``sigma_min(J) < singular_threshold``: reason ``singularity``, the arm does not move.
"""

from __future__ import annotations

import numpy as np

from vs_env.sim.kinematics import dls_apply, dls_batch, se3_exp_rows

__all__ = ["REASON_NAMES", "NONE", "JOINT_LIMIT", "SINGULARITY", "joint_velocities", "twist_step"]

#: ``twist_step``'s reason codes, indices into this tuple (the env's termination names).
REASON_NAMES = (None, "joint_limit", "singularity")
NONE, JOINT_LIMIT, SINGULARITY = 0, 1, 2
# vee(E - E^T) = (E21 - E12, E02 - E20, E10 - E01)
_VEE_A, _VEE_B = np.array([2, 0, 1]), np.array([1, 2, 0])


def check_step_input(q, wMc, twist_c):
    """ValueError unless ``wMc`` is (B, 4, 4) and ``twist_c`` (B, 6) finite, B = len(q)."""
    B = len(q)
    wMc, twist_c = np.asarray(wMc, float), np.asarray(twist_c, float)
    if wMc.shape != (B, 4, 4) or not np.isfinite(wMc).all():
        raise ValueError(f"wMc: expected finite poses of shape {(B, 4, 4)}, got shape {wMc.shape}")
    if twist_c.shape != (B, 6) or not np.isfinite(twist_c).all():
        raise ValueError(f"twist_c: expected finite twists of shape {(B, 6)}, got shape {twist_c.shape}")
    return wMc, twist_c


def joint_velocities(wMc, J, twist_c, damping: float, qd_max):
    """DLS joint velocities (B, n) of camera-frame twists (B, 6), within the velocity limits.

    Returns ``(qdot, sigma_min (B,), scale (B,), (U, gain, Vt))``: ``scale <= 1`` is the uniform factor the
    velocity limits imposed, and ``(U, gain, Vt)`` the damped inverse of J for reuse.
    """
    R = wMc[:, :3, :3]
    T_w = np.concatenate([(R @ twist_c[:, :3, None])[..., 0], (R @ twist_c[:, 3:, None])[..., 0]], axis=1)
    qdot, S, factors = dls_batch(J, T_w, damping)
    # 1 / max(ratio, 1): exactly 1 within the limits, 1 / ratio beyond.
    scale = 1.0 / np.maximum((np.abs(qdot) / qd_max).max(axis=1), 1.0)
    return qdot * scale[:, None], S[:, -1], scale, factors


def twist_step(arm, q, wMc, twist_c, dt: float, damping: float, singular_threshold: float, J=None,
               return_jacobian: bool = False):
    """One kinematic control step of camera twists ``twist_c`` (B, 6) held for ``dt`` (module docstring).

    Returns ``(q_new (B, n), wMc_new (B, 4, 4), reason (B,) int8)``, ``REASON_NAMES[reason]`` the
    termination (``None``, ``"joint_limit"``, ``"singularity"``). ``J``: the Jacobian at ``q`` if the
    caller has it; ``return_jacobian``: also return the Jacobian at ``q_new`` (an ``arm.kinematics(q)`` that gives
    ``(wMc, J)`` in one pass saves the next step's), as a fourth item. Rows in a singularity keep ``q`` and ``wMc``. The inputs are trusted (the env's state and
    clipped actions); :meth:`vs_env.sim.arm_model.ArmModel.twist_step` checks a caller's.
    """
    if J is None:
        J = arm.camera_jacobian(q)
    qdot, sigma_min, scale, (U, gain, Vt) = joint_velocities(wMc, J, twist_c, damping, arm.qd_max)
    singular = sigma_min < singular_threshold
    wMc_target = wMc @ se3_exp_rows(twist_c * scale[:, None], dt)
    q1 = q + qdot * dt
    lo, hi = arm.q_lower, arm.q_upper
    newton = ((q1 >= lo) & (q1 <= hi)).all(axis=1) & ~singular
    idx = _rows(newton)
    if idx is not None:
        # One Newton step toward the exact pose of the constant twist, with this step's Jacobian: the
        # explicit Euler error (first order in dt) becomes second order.
        W = arm.camera_pose(q1[idx])
        Wt = wMc_target[idx]
        E = (Wt[0, :3, :3] @ W[0, :3, :3].T)[None] if len(W) == 1 else Wt[:, :3, :3] @ np.swapaxes(W[:, :3, :3], 1, 2)
        e = np.empty((len(W), 6))
        e[:, :3] = Wt[:, :3, 3] - W[:, :3, 3]
        e[:, 3:] = 0.5 * (E[:, _VEE_A, _VEE_B] - E[:, _VEE_B, _VEE_A])
        q1[idx] = q1[idx] + dls_apply(U[idx], gain[idx], Vt[idx], e)
    out = ~((q1 >= lo) & (q1 <= hi)).all(axis=1)
    reason = out.astype(np.int8)
    q_new = np.clip(q1, lo, hi) if out.any() else q1
    # The pose at the new joints (and, on request, the next step's Jacobian from the same pass).
    final = arm.kinematics if return_jacobian else arm.camera_pose
    if singular.any():
        reason[singular] = SINGULARITY
        q_new[singular] = q[singular]
        wMc_new, J_new = wMc.copy(), J.copy()
        idx = _rows(~singular)
        if idx is not None:
            res = final(q_new[idx])
            if return_jacobian:
                wMc_new[idx], J_new[idx] = res
            else:
                wMc_new[idx] = res
    elif return_jacobian:
        wMc_new, J_new = final(q_new)
    else:
        wMc_new = final(q_new)
    return (q_new, wMc_new, reason, J_new) if return_jacobian else (q_new, wMc_new, reason)


def _rows(mask):
    """An index of the rows of ``mask``: a full slice when all, None when none."""
    if mask.all():
        return slice(None)
    return np.flatnonzero(mask) if mask.any() else None
