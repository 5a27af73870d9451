"""Per-episode metrics, computed from a recorded episode (ground truth is used here only).

The recorder keeps, per step k = 0..K: the current and planned features, the
errors the env reports, the camera pose (from ``info["ground_truth"]``), the
true depths, visibility, the normalised action and, for arms, the joints.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from vs_env.geometry.se3 import inverse_pose

__all__ = ["EpisodeRecorder", "episode_metrics", "METRICS", "COUNTS", "planned_camera_centres", "camera_centres",
           "squared_norms"]

#: Metric columns of episodes.csv, in order (plus the identity columns of the runner).
METRICS = (
    "success",
    "termination",
    "final_error_px",
    "max_tracking_error_px",
    "mean_tracking_error_px",
    "convergence_time_s",
    "path_length_m",
    "path_length_ratio",
    "max_retreat_m",
    "min_depth_m",
    "visibility_loss_steps",
    "joint_limit_hits",
    "control_effort",
    "steps",
)

#: Below this planned camera-centre path length (m) the path-length ratio is not reported (NaN).
MIN_PLANNED_LENGTH = 0.01
#: A joint within this fraction of its range from a limit counts as a limit hit for the step.
JOINT_LIMIT_MARGIN = 0.01


class EpisodeRecorder:
    """Accumulates what the metrics and the figures need, step by step."""

    def __init__(self, env, obs, info, keep_trajectory: bool):
        u = env.unwrapped
        self.dt = float(info["dt"])
        self.tol = float(u.config.success_tol_px)
        gt = info["ground_truth"]
        self.cdMo = np.array(gt["cdMo"], float)
        self.cMo0 = np.array(gt["cMo"], float)
        # Computed once: the path-length ratio and the camera-path figure both use it.
        self.planned_centres = planned_camera_centres(self.cMo0, self.cdMo)
        self.q_lower = getattr(getattr(u, "robot", None), "q_lower", None)
        self.q_upper = getattr(getattr(u, "robot", None), "q_upper", None)
        self.keep = keep_trajectory
        self.err, self.trk, self.zmin, self.effort, self.vis_loss, self.jl = [], [], [], 0.0, 0, 0
        self.centres = [self._centre(gt)]
        s, r = np.asarray(obs["features"], float), np.asarray(obs["reference"], float)
        d = np.asarray(obs["desired"], float)
        self.err.append(_max_point_dist(s, d))
        self.trk.append(_max_point_dist(s, r))
        self.zmin.append(float(np.min(gt["depths"])))
        self.features = [s] if keep_trajectory else None
        self.reference = [r] if keep_trajectory else None
        self.desired = d
        self.termination = None
        self.steps = 0

    def _centre(self, gt) -> np.ndarray:
        return camera_centres(self.cdMo, np.asarray(gt["cMo"], float))

    def step(self, action, obs, info):
        gt = info["ground_truth"]
        self.steps += 1
        a = np.asarray(action, float)
        self.effort += float(squared_norms(a)) * self.dt
        self.err.append(float(info["error_px"]))
        self.trk.append(float(info["tracking_error_px"]))
        self.zmin.append(float(np.min(gt["depths"])))
        self.centres.append(self._centre(gt))
        if float(np.min(obs["visible"])) < 1.0:
            self.vis_loss += 1
        if self.q_lower is not None and "q" in gt:
            q = np.asarray(gt["q"], float)
            span = self.q_upper - self.q_lower
            near = (q - self.q_lower < JOINT_LIMIT_MARGIN * span) | (self.q_upper - q < JOINT_LIMIT_MARGIN * span)
            self.jl += int(bool(np.any(near)))
        if self.keep:
            self.features.append(np.asarray(obs["features"], float))
            self.reference.append(np.asarray(obs["reference"], float))
        self.termination = info.get("termination")

    def trajectory(self) -> dict | None:
        if not self.keep:
            return None
        return {
            "features": np.array(self.features),
            "reference": np.array(self.reference),
            "desired": self.desired,
            "error_px": np.array(self.err),
            "tracking_error_px": np.array(self.trk),
            "centres": np.array(self.centres),
            "planned_centres": self.planned_centres,
            "dt": self.dt,
        }


def _max_point_dist(a, b) -> float:
    d = (np.asarray(a, float) - np.asarray(b, float)).reshape(-1, 2)
    return float(np.sqrt((d * d).sum(axis=1)).max())


def _dot3(a, b):
    # Written out, element by element: the same bits for one pose and for any batch of them
    # (a BLAS dot or a batched matmul may sum in another order), so the serial and vector
    # backends measure the same path from the same poses.
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def camera_centres(cdMo, cMo) -> np.ndarray:
    """Camera centres in the desired frame F*, (..., 3): the translation of ``c*Mc = c*Mo (cMo)^-1``.

    With ``cMo = (R, t)``, ``(cMo)^-1 = (R^T, -R^T t)``, so the centre is ``c*R_o (-R^T t) + c*t_o``.
    ``cdMo`` (4, 4) or (..., 4, 4), ``cMo`` (..., 4, 4).
    """
    cdMo, cMo = np.asarray(cdMo, float), np.asarray(cMo, float)
    R, t = cMo[..., :3, :3], cMo[..., :3, 3]
    o = -np.stack([_dot3(R[..., :, j], t) for j in range(3)], axis=-1)  # -R^T t: the centre in the target frame
    A = cdMo[..., :3, :3]
    return np.stack([_dot3(A[..., i, :], o) for i in range(3)], axis=-1) + cdMo[..., :3, 3]


def squared_norms(a) -> np.ndarray:
    """``sum_k a_k^2`` over the last axis, summed left to right (the same bits for one action and a batch)."""
    a = np.asarray(a, float)
    out = a[..., 0] * a[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * a[..., k]
    return out


def planned_camera_centres(cMo0, cdMo, n: int = 201) -> np.ndarray:
    """Camera centres in F* along the planner's pose path between the true end poses.

    (R0, b0) = pose of F* in F at t = 0, ``cMc* = cMo (c*Mo)^-1``; the path is
    ``R(q) = R0 exp(q log R0^T)``, ``b(q) = (1 - q) b0`` and the centre in F* is
    ``-R^T b`` (docs/math.md §Conventions). The timing law does not change the curve.
    """
    M0 = np.asarray(cMo0, float) @ inverse_pose(np.asarray(cdMo, float))
    R0, b0 = M0[:3, :3], M0[:3, 3]
    q = np.linspace(0.0, 1.0, n)
    r = Rotation.from_matrix(R0.T).as_rotvec()
    R = R0 @ Rotation.from_rotvec(q[:, None] * r).as_matrix()
    b = (1.0 - q)[:, None] * b0
    return -np.einsum("tji,tj->ti", R, b)


def _polyline_length(P) -> float:
    P = np.asarray(P, float)
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum()) if len(P) > 1 else 0.0


#: Metrics that are counts; the other numeric metrics are NaN when the episode never stepped.
COUNTS = ("visibility_loss_steps", "joint_limit_hits", "steps")


def episode_metrics(rec: EpisodeRecorder) -> dict:
    """The METRICS of a recorded episode.

    An episode that never stepped (the agent raised on its first action) measured
    nothing: its errors, lengths, ratios and effort are NaN, not the zeros of the
    initial state (which a table would read as perfect tracking).
    """
    if rec.steps == 0:
        out = {k: math.nan for k in METRICS}
        out.update({k: 0 for k in COUNTS}, success=False, termination=rec.termination or "time_limit")
        return out
    err = np.asarray(rec.err)
    success = rec.termination == "success"
    # Convergence: the first step from which the error stays within tolerance.
    above = np.flatnonzero(err > rec.tol)
    if success:
        k = 0 if len(above) == 0 else int(above[-1]) + 1
        conv = k * rec.dt
    else:
        conv = math.nan
    centres = np.asarray(rec.centres)
    length = _polyline_length(centres)
    planned = _polyline_length(rec.planned_centres)
    back = -centres[:, 2]  # F*'s optical axis points at the target: retreat is -z
    retreat = max(0.0, float(back.max()) - max(0.0, float(back[0])))
    return {
        "success": bool(success),
        "termination": rec.termination or "time_limit",
        "final_error_px": float(err[-1]),
        "max_tracking_error_px": float(np.max(rec.trk)),
        "mean_tracking_error_px": float(np.mean(rec.trk)),
        "convergence_time_s": conv,
        "path_length_m": length,
        # A pure roll barely moves the camera centre: a ratio to a ~0 planned length means nothing.
        "path_length_ratio": length / planned if planned > MIN_PLANNED_LENGTH else math.nan,
        "max_retreat_m": retreat,
        "min_depth_m": float(np.min(rec.zmin)),
        "visibility_loss_steps": int(rec.vis_loss),
        "joint_limit_hits": int(rec.jl),
        "control_effort": float(rec.effort),
        "steps": int(rec.steps),
    }


def plan_columns(info: dict) -> dict:
    """The reset info's plan feasibility, read with .get: an env that does not report it gives empty/NaN."""
    pf = info.get("plan_feasibility") or {}

    def flag(v):
        return "" if v is None else bool(v)

    def ratio(v):
        return math.nan if v is None else float(v)

    return {
        "plan_ok": flag(info.get("plan_ok")),
        "plan_in_image": flag(pf.get("in_image")),
        "plan_max_v_ratio": ratio(pf.get("max_v_ratio")),
        "plan_max_w_ratio": ratio(pf.get("max_w_ratio")),
        "plan_joints_ok": flag(pf.get("joints_ok")),
    }
