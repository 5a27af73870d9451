"""The planned reference of an episode: per-step tables of s*(t), ds*/dt, depths, lines or conics.

The plan (an :class:`~vs_env.planning.ImagePath` over normalised time ``t/T``) is
evaluated once per episode at every control instant ``t_k = k dt`` up to
``T`` (``n = ceil(T/dt)`` steps), so that a step only indexes the tables:

* ``points[k]`` = s*(t_k) (N, 2), px;
* ``velocities[k]`` = ``path.point_velocities(t_k/T) / T`` in px/s, 0 from ``t_k >= T`` on
  (the camera is asked to stop there);
* ``depths[k]`` = ``d-hat* rho-hat_i(t_k)`` (m), the plan's depth estimates (Mezouar &
  Chaumette Section 8.1; docs/math.md §Image trajectories of points);
* ``distances[k]`` (unified camera) = ``d-hat* |X_i(t_k)|/d*`` (m);
* ``lines[k]`` (pinhole, M x 3) or ``conics[k]`` (unified, M x 3 x 3).

When the planner refuses the images under the assumed camera and the env's
``plan_failure`` is ``"fallback"``, :meth:`Reference.hold` is the reference
instead: the desired image held constant, velocity 0, every depth ``d-hat*``
(what plain IBVS assumes), flagged ``plan_ok = False``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Reference", "plan_feasibility", "batch_feasibility", "rotation_vectors", "relative_rotation_vectors"]


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors of rotations (..., 3, 3) by less than pi: ``theta u`` with
    ``sin(theta) u = vee(R - R^T)/2`` and ``cos(theta) = (tr R - 1)/2``; stable for the small
    rotations between two control instants, where scipy's general conversion costs 20x more."""
    s = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return _rotation_vectors(s, 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0))


def relative_rotation_vectors(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """:func:`rotation_vectors` of ``Ra Rb^T`` (..., 3, 3), from the five dot products of rows that it reads
    (``(Ra Rb^T)_ij = Ra_i . Rb_j``) rather than the nine of the whole product."""
    def e(i, j):
        return Ra[..., i, 0] * Rb[..., j, 0] + Ra[..., i, 1] * Rb[..., j, 1] + Ra[..., i, 2] * Rb[..., j, 2]

    s = 0.5 * np.stack([e(2, 1) - e(1, 2), e(0, 2) - e(2, 0), e(1, 0) - e(0, 1)], axis=-1)
    return _rotation_vectors(s, 0.5 * (e(0, 0) + e(1, 1) + e(2, 2) - 1.0))


def _rotation_vectors(s: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """``theta u`` from ``s = sin(theta) u`` and ``cos(theta)``."""
    sin = np.linalg.norm(s, axis=-1)
    theta = np.arctan2(sin, cos)
    # theta/sin(theta) -> 1 as theta -> 0.
    scale = np.where(sin > 1e-12, theta / np.where(sin > 1e-12, sin, 1.0), 1.0)
    return s * scale[..., None]


@dataclass
class Reference:
    """Per-step reference tables (float64); row k is control instant k, the last row is t >= T."""

    phase: np.ndarray  # (n+1,) t_k/T clipped to 1
    points: np.ndarray  # (n+1, N, 2)
    velocities: np.ndarray  # (n+1, N, 2) px/s
    depths: np.ndarray  # (n+1, N)
    distances: np.ndarray | None  # (n+1, N), unified camera only
    lines: np.ndarray | None  # (n+1, M, 3) pinhole lines or (n+1, M, 3, 3) conics
    plan_ok: bool = True

    def row(self, b: int) -> "Reference":
        """Row b of batched tables."""
        pick = lambda a: None if a is None else a[b]  # noqa: E731
        return Reference(self.phase, self.points[b], self.velocities[b], self.depths[b], pick(self.distances),
                         pick(self.lines), self.plan_ok)

    @property
    def n_steps(self) -> int:
        return len(self.phase) - 1

    @staticmethod
    def instants(plan_steps: int, dt: float, plan_duration: float):
        """The plan's phases ``t_k/T`` clipped to 1 (k = 0..plan_steps), and which instants are at or past T
        (where the reference velocity is 0: the camera is asked to stop)."""
        k = np.arange(plan_steps + 1) * dt
        return np.minimum(k / plan_duration, 1.0), k >= plan_duration - 1e-12

    @classmethod
    def from_path(cls, path, plan_steps: int, dt: float, plan_duration: float, d_star_hat: float,
                  unified: bool, with_lines: bool) -> "Reference":
        """The tables of a plan (``ImagePath``), or of a batch of plans (``BatchImagePath``: leading axis B,
        ``d_star_hat`` (B, 1, 1)), at the control instants."""
        T = plan_duration
        t, stopped = cls.instants(plan_steps, dt, T)
        if hasattr(path, "evaluate"):  # a batch: the three in one pass
            points, velocities, rho = path.evaluate(t)
        else:
            points, velocities, rho = path.points(t), path.point_velocities(t), path.depth_ratios(t)
        velocities /= T
        velocities[..., stopped, :, :] = 0.0
        depths = d_star_hat * rho
        distances = d_star_hat * path.distance_ratios(t) if unified else None
        lines = (path.conics(t) if unified else path.lines(t)) if with_lines else None
        return cls(t, points, velocities, depths, distances, lines)

    @classmethod
    def hold(cls, s_star, lines_star, plan_steps: int, dt: float, plan_duration: float, d_star_hat: float,
             unified: bool) -> "Reference":
        """The fallback: s*(t) = s*(1), ds*/dt = 0, depths (and distances) d-hat*."""
        n = plan_steps + 1
        t, _ = cls.instants(plan_steps, dt, plan_duration)
        N = len(s_star)
        points = np.broadcast_to(np.asarray(s_star, float), (n, N, 2)).copy()
        depths = np.full((n, N), float(d_star_hat))
        lines = None if lines_star is None else np.broadcast_to(lines_star, (n,) + np.shape(lines_star)).copy()
        return cls(t, points, np.zeros((n, N, 2)), depths, depths.copy() if unified else None, lines, plan_ok=False)


def _in_image(P, camera, margin_px: float):
    """Every planned point (..., T, N, 2) inside the image with ``margin_px``: (...,) bool."""
    W, H = camera.width, camera.height
    return np.all((P[..., 0] >= margin_px) & (P[..., 0] <= W - 1 - margin_px)
                  & (P[..., 1] >= margin_px) & (P[..., 1] <= H - 1 - margin_px), axis=(-2, -1))


def _camera_speeds(R, b, d_star_hat, dt: float):
    """The camera twists between consecutive instants of a planned camera path (X = R X* + b, b in units
    of d*), over any leading axes: ``(v, w, Rt, c)`` with ``c*Mc(t) = [R^T, -R^T d-hat* b/d*]``,
    ``v = R_k (c_{k+1} - c_k)/dt`` and ``w`` the rotation vector of ``R_k R_{k+1}^T`` over dt."""
    Rt = np.swapaxes(R, -1, -2)
    c = -np.einsum("...ij,...j->...i", Rt, np.asarray(d_star_hat, float)[..., None, None] * b)
    v = np.einsum("...ij,...j->...i", R[..., :-1, :, :], c[..., 1:, :] - c[..., :-1, :]) / dt
    w = relative_rotation_vectors(R[..., :-1, :, :], R[..., 1:, :, :]) / dt
    return v, w, Rt, c


def plan_poses(Rt, c, wMc_star, n_ik: int) -> np.ndarray:
    """(..., n_ik, 4, 4) world camera poses ``wMc* c*Mc(t_k)`` at ``n_ik`` evenly spread instants of a planned
    camera path (``c*Mc = [Rt | c]`` of :func:`_camera_speeds`, (..., T, 3, 3) and (..., T, 3)), anchored at the
    desired pose ``wMc_star`` (..., 4, 4): what the arm's IK checks."""
    idx = np.linspace(0, Rt.shape[-3] - 1, n_ik).round().astype(int)
    cdMc = np.zeros(Rt.shape[:-3] + (n_ik, 4, 4))
    cdMc[..., :3, :3], cdMc[..., :3, 3], cdMc[..., 3, 3] = Rt[..., idx, :, :], c[..., idx, :], 1.0
    return np.asarray(wMc_star, float)[..., None, :, :] @ cdMc


def plan_feasibility(ref: Reference, path, camera, margin_px: float, dt: float, plan_duration: float,
                     d_star_hat: float, v_max: float, w_max: float, robot=None, wMc_star=None, n_ik: int = 11,
                     q_seed=None) -> dict:
    """What the plan asks, at its nominal duration: data for the benchmark, never a reason to redraw.

    * ``in_image``: every planned point stays inside the image with ``margin_px``;
    * ``max_v_ratio``, ``max_w_ratio``: the largest camera speed along any axis between two
      control instants, from the plan's estimated camera path ``(R(t), b(t)/d*)`` (X = R X* + b)
      scaled by d-hat*, over ``v_max`` and ``w_max``;
    * ``joints_ok``: on an arm, whether IK along ``n_ik`` poses of that path (anchored at the
      desired pose ``wMc_star``) stays within the joint limits; None for the free camera. With ``q_seed``
      (the numpy arm model, ``arm_model="numpy"``) IK starts there and the check also asks
      ``sigma_min >= 2 singular_threshold`` at every pose (``robot.plans_joints_ok``).
    """
    out = {"in_image": bool(_in_image(ref.points, camera, margin_px)), "max_v_ratio": float("nan"),
           "max_w_ratio": float("nan"), "joints_ok": None}
    if path is None:
        return out
    R, b = path.camera_path(ref.phase)
    v, w, Rt, c = _camera_speeds(R, b, d_star_hat, dt)
    out["max_v_ratio"] = float(np.max(np.abs(v)) / v_max) if len(v) else 0.0
    out["max_w_ratio"] = float(np.max(np.abs(w)) / w_max) if len(w) else 0.0
    if robot is not None and wMc_star is not None:
        if q_seed is not None:
            out["joints_ok"] = bool(robot.plans_joints_ok(plan_poses(Rt, c, wMc_star, n_ik)[None],
                                                          np.asarray(q_seed, float)[None])[0])
        else:  # PyBullet's arm (-v0, -v1), as released: IK from its current joints, limits only
            idx = np.linspace(0, len(R) - 1, n_ik).round().astype(int)
            poses = []
            for k in idx:
                cdMc = np.eye(4)
                cdMc[:3, :3], cdMc[:3, 3] = Rt[k], c[k]
                poses.append(wMc_star @ cdMc)
            out["joints_ok"] = robot.follows(poses)
    return out


def batch_feasibility(ref: Reference, bp, K_hat, camera, margin_px: float, dt: float, d_star_hat, v_max: float,
                      w_max: float, robot=None, wMc_star=None, q_seed=None, n_ik: int = 11) -> list[dict]:
    """:func:`plan_feasibility` of a batch of plans (``joints_ok`` None for the free camera; on the numpy arm
    ``robot.plans_joints_ok`` of every row at once, ``wMc_star`` (B, 4, 4), ``q_seed`` (B, n)). Only the camera path
    comes from elsewhere, the batch's Euclidean path: ``H(t) = R(t) + (1 - q) t0 n*^T`` with ``t0 = K^-1 e0``, so
    ``R = H - (1 - q) t0 n*^T`` and ``b/d* = (1 - q) t0`` (docs/math.md §Conventions), the scalar path's
    ``camera_path`` to rounding. (H itself, not ``K^-1 G(t) K`` of the collineation ``G = K H K^-1``: four stacked
    3x3 products per instant fewer, half this function's time at B = 1,024.)"""
    from vs_env.planning.timing import timing_law

    in_image = _in_image(ref.points, camera, margin_px)
    q, _ = timing_law(bp.timing)(ref.phase)
    Kinv = np.linalg.inv(K_hat)
    Hq = bp.euclidean(ref.phase)
    B = len(ref.points)
    t0 = np.einsum("bij,bj->bi", Kinv, np.nan_to_num(bp.e0)) if bp.motion != "rotation" else np.zeros((B, 3))
    b = (1.0 - q)[None, :, None] * t0[:, None, :]
    R = Hq - b[..., :, None] * bp.n_star[:, None, None, :]
    v, w, Rt, c = _camera_speeds(R, b, d_star_hat, dt)
    vmax, wmax = np.abs(v).max(axis=(1, 2)) / v_max, np.abs(w).max(axis=(1, 2)) / w_max
    joints = [None] * B
    if robot is not None and q_seed is not None:
        joints = robot.plans_joints_ok(plan_poses(Rt, c, wMc_star, n_ik), q_seed).tolist()
    return [{"in_image": bool(in_image[j]), "max_v_ratio": float(vmax[j]), "max_w_ratio": float(wmax[j]),
             "joints_ok": joints[j]} for j in range(B)]
