"""Planned IBVS that calibrates its camera first, from rotations it commands itself.

The episode starts with a short identification phase (docs/math.md
§Self-calibration from commanded rotations):

1. **Rotations.** The camera turns by ``id_angle_deg`` about its x axis, then
   about its y axis, at ``id_speed`` rad/s, its centre fixed. The sign of
   each leg moves the image away from the nearer image border. An
   eye-in-hand agent knows the rotations it commanded (the free camera
   executes the twist exponential exactly, the arm approximately), and every
   frame of the phase is related to the first by ``K M_k K^-1``, whatever the
   scene. K comes from ``H_k K = K M_k`` with the homographies of OpenCV's
   ``findHomography`` (linear), refined by maximum likelihood on the
   reprojection error (:mod:`controllers.self_calibration`).
2. **Translation** (``id_translation`` > 0). The camera then translates by
   ``id_translation`` times d-hat* parallel to the target's plane, whose normal the
   homography to the desired image gives with the K just estimated (the most
   lateral such direction, toward the side with more image room); with the estimated K the
   parallax gives each point's depth, the plane through them its current
   distance, and the homography to the desired image d* (``d* = d / det H``).
3. **Plan and track.** The estimated camera and d* replace K-hat and d-hat*
   in the episode context, and the agent becomes
   :class:`~controllers.replanning.ConstrainedReplanningPlannedIBVS`: a plan
   from the current image with the estimated model (kept in the image and
   under the speed limits), tracked and re-planned. Its plan gets the env's
   plan duration from the end of the identification.

Safeguards: an estimate is kept only if its focal lengths and principal point
are finite and positive, its principal point inside the image, and the fit's
rms reprojection error at most ``max_rms_px``; otherwise, or when a feature
leaves the view during the phase, the agent keeps K-hat (and d-hat*) and
plans with them; when only the depth estimate fails, it keeps the rotations' K and d-hat* (``selfcal_report`` says what happened). When no plan can be made from the image
after the identification, the agent tracks the env's plan with the plain planned-IBVS law and
tries again at every step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from controllers.base import EpisodeContext
from controllers.law_inputs import point_features, visible_mask
from controllers.planned_ibvs import PlannedIBVS
from controllers.replanning import ConstrainedReplanningPlannedIBVS, _non_negative
from controllers.self_calibration import (
    depths_from_translation,
    desired_plane_distance,
    intrinsics_from_images,
    plane_from_points,
    plane_normal_candidates,
    refine_intrinsics,
    rotation_reprojection,
    translation_along_plane,
)
from vs_env.cameras import PinholeCamera

__all__ = ["SelfCalibratingPlannedIBVS"]


class SelfCalibratingPlannedIBVS(ConstrainedReplanningPlannedIBVS):
    """Identification by commanded rotations (and a translation), then re-planned planned IBVS.

    Parameters
    ----------
    id_angle_deg : float, default 6.0
        Rotation of each identification leg (about x, then y), degrees.
    id_speed : float, default 0.6
        Angular speed of the legs (rad/s); must not exceed the action scale.
    id_translation : float, default 0.08
        Translation leg, in units of d-hat* (0 switches the depth estimate off
        and keeps d-hat*).
    id_translation_speed : float, default 0.1
        Its speed (m/s).
    refine : bool, default True
        Refine the linear K by maximum likelihood (reprojection error).
    max_rms_px : float, default 5.0
        Largest rms reprojection error of an accepted calibration.
    All other parameters: :class:`~controllers.replanning.ConstrainedReplanningPlannedIBVS`.
    """

    name = "planned-ibvs-selfcal"

    def __init__(
        self,
        *,
        id_angle_deg: float = 6.0,
        id_speed: float = 0.6,
        id_translation: float = 0.08,
        id_translation_speed: float = 0.1,
        refine: bool = True,
        max_rms_px: float = 5.0,
        **kwargs,
    ):
        super().__init__(**kwargs)
        if self.smooth_start:
            raise ValueError("smooth_start must be 0: the identification needs the commanded twist executed as commanded")
        self.id_angle = math.radians(_non_negative("id_angle_deg", id_angle_deg))
        if not 0 < self.id_angle <= math.radians(30):
            raise ValueError(f"id_angle_deg must lie in (0, 30], got {id_angle_deg!r}")
        self.id_speed = _non_negative("id_speed", id_speed)
        if self.id_speed == 0:
            raise ValueError("id_speed must be > 0 rad/s")
        self.id_translation = _non_negative("id_translation", id_translation)
        self.id_translation_speed = _non_negative("id_translation_speed", id_translation_speed)
        if self.id_translation > 0 and self.id_translation_speed == 0:
            raise ValueError("id_translation_speed must be > 0 m/s when id_translation is")
        self.refine = bool(refine)
        self.max_rms_px = _non_negative("max_rms_px", max_rms_px)

    # -- context --------------------------------------------------------------------------------

    def _context_from_info(self, info: dict) -> EpisodeContext:
        ctx = super()._context_from_info(info)
        ctx.memory["assumed"] = (ctx.camera, ctx.d_star_hat)
        return ctx

    def _restart(self, ctx: EpisodeContext) -> EpisodeContext:
        camera, d_star = ctx.memory.get("assumed", (ctx.camera, ctx.d_star_hat))
        ctx = EpisodeContext(camera=camera, d_star_hat=d_star, action_scale=ctx.action_scale, dt=ctx.dt,
                             on_plane=ctx.on_plane, memory={"plan_duration": ctx.memory.get("plan_duration", 4.0)})
        ctx.memory["assumed"] = (camera, d_star)
        return ctx

    def selfcal_report(self, index: int = 0) -> dict | None:
        """What sub-env ``index``'s identification did (None before it ends).

        Keys: ``status``, ``steps``, ``seconds``, ``K_assumed``, ``d_star_assumed``; after a successful
        rotation phase ``K``, ``rms_px``, ``K_covariance_unit``, ``d_star`` (None when not estimated) and
        ``translation`` (the leg's executed displacement, camera frame); ``image_motion_px`` (largest net
        feature displacement) and ``image_path_px`` (largest feature path length) over the phase.
        """
        return self._contexts[index].memory.get("selfcal") if index < len(self._contexts) else None

    # -- the law -------------------------------------------------------------------------------------

    def twists(self, stack, obs: dict) -> np.ndarray:
        """The identification's twists for the sub-envs still in it, the re-planned law for the others.

        The identification is sub-env by sub-env (a schedule look-up per step, the estimates once per
        episode); the references and the law of the sub-envs past it are stacked
        (:meth:`~controllers.replanning.ReplanningPlannedIBVS.references`).
        """
        self.replan_state(stack, obs)
        B = len(stack)
        T = np.zeros((B, 6))
        identifying = np.zeros(B, bool)
        for i, ctx in enumerate(stack.contexts):
            if "selfcal" in ctx.memory:
                continue
            ctx.steps = int(stack.steps[i])  # the identification's clock
            Ti = self._identify(ctx, {k: v[i] for k, v in obs.items()})
            if Ti is not None:
                T[i], identifying[i] = Ti, True
            else:  # the identification ended: the stack takes the estimated camera and d*
                steps = stack.steps[i]
                stack.set(i, ctx)
                stack.steps[i] = steps
        rows = np.flatnonzero(~identifying)
        if not len(rows):
            return T
        sub = {k: v[rows] for k, v in obs.items()}
        s_ref, ds_ref, Z, dist, errors = self.references(stack, sub, rows)
        mine = self.with_references(sub, s_ref, ds_ref, Z, dist)
        for j, exc in errors.items():
            # No plan from here (e.g. the translation leg took the camera past a plane seen edge-on):
            # track the env's plan with the plain law, and try again at the next step.
            stack.contexts[rows[j]].memory["selfcal"].setdefault("plan_failures", []).append(str(exc))
            for k in ("reference", "reference_velocity", "reference_depth", "reference_distance"):
                if k in sub:
                    mine[k][j] = sub[k][j]
        # The law on the whole stack, the identifying rows given their own features as a reference (ignored).
        full = {k: np.array(v, dtype=float) for k, v in obs.items()}
        for k in ("reference", "reference_velocity", "reference_depth", "reference_distance"):
            if k in mine:
                full.setdefault(k, np.zeros((B,) + mine[k].shape[1:]))
                full[k][rows] = mine[k]
        full["reference"][identifying] = full["features"][identifying]
        T_law = PlannedIBVS.twists(self, stack, full)
        T[rows] = T_law[rows]
        return T

    def _schedule(self, ctx, s):
        """The rotation legs' twists, one per step: (n_rot, 6) executed twists, about x then about y."""
        cam, scale, dt = ctx.camera, ctx.action_scale, ctx.dt
        if not isinstance(cam, PinholeCamera):
            raise ValueError("planned-ibvs-selfcal calibrates a pinhole camera (xi = 0); the assumed camera is not one")
        if self.id_speed > scale[3:5].min():
            raise ValueError(f"id_speed ({self.id_speed} rad/s) exceeds the action scale ({scale[3:5].min()} rad/s)")
        lo, hi = s.min(axis=0), s.max(axis=0)
        size = np.array([cam.width, cam.height], float)
        # A rotation +w_x moves points toward +v, +w_y toward -u (docs/math.md): move away from the nearer border.
        sign_v = 1.0 if lo[1] > size[1] - hi[1] else -1.0  # room at the top: move up (-v)
        sign_u = 1.0 if lo[0] > size[0] - hi[0] else -1.0
        legs = [np.array([0, 0, 0, -sign_v, 0, 0.0]), np.array([0, 0, 0, 0, sign_u, 0.0])]
        n_rot = max(2, int(math.ceil(self.id_angle / (self.id_speed * dt) - 1e-9)))
        rows = [leg * (self.id_angle / (n_rot * dt)) for leg in legs for _ in range(n_rot)]
        return _executed(np.array(rows), scale), 2 * n_rot

    def _translation_leg(self, ctx, K, s, x_star):
        """The translation leg's twists (n_tr, 6): along the target's plane, toward the side with more room.

        The direction is :func:`~controllers.self_calibration.translation_along_plane` of the plane normals
        that the homography to the desired image gives with the estimated K; so the leg does not approach
        the plane, which a fixed axis did when the target was seen edge-on (docs/results/calibration_free.md).
        Of ``+b`` and ``-b``, the one whose image motion ``-(fx b_x, fy b_y)`` leaves the features farther
        from the image border goes.
        """
        cam, scale, dt = ctx.camera, ctx.action_scale, ctx.dt
        try:
            direction = translation_along_plane(plane_normal_candidates(K, s, x_star))
        except ValueError:
            direction = np.array([1.0, 0.0, 0.0])  # no homography to the desired image: the x axis
        size = np.array([cam.width, cam.height], float)
        flow = -direction[:2] * np.array([K[0, 0], K[1, 1]])
        if np.linalg.norm(flow) > 0 and _room(s, -flow, size) > _room(s, flow, size):
            direction = -direction
        dist = self.id_translation * ctx.d_star_hat
        n_tr = max(2, int(math.ceil(dist / (self.id_translation_speed * dt) - 1e-9)))
        v = direction * (dist / (n_tr * dt))
        peak = float(np.max(np.abs(v) / scale[:3]))
        if peak > 1:  # keep the direction, slow down to the action scale
            v = v / peak
        return _executed(np.tile(np.concatenate([v, np.zeros(3)]), (n_tr, 1)), scale)

    def _identify(self, ctx: EpisodeContext, obs: dict):
        mem = ctx.memory
        s = point_features(obs, "features")
        vis = visible_mask(obs, len(s))
        idm = mem.get("identification")
        if idm is None:
            T, n_rot = self._schedule(ctx, s)
            idm = mem["identification"] = {"twists": T, "n_rot": n_rot, "n_tr": 0, "images": [], "k": 0}
        k = idm["k"]
        x_star = point_features(obs, "desired", len(s))  # validated now, not only when the phase ends
        if not vis.all():
            return self._finish(ctx, obs, "feature lost during identification")
        idm["images"].append(s.copy())
        if k == idm["n_rot"] and "K" not in idm:  # the rotations are done: K, then the translation leg
            camera = mem["assumed"][0]
            try:
                idm["K"], idm["rms"], idm["C"] = self._estimate_K(ctx, idm, camera)
            except ValueError as exc:
                return self._finish(ctx, obs, f"estimate failed: {exc}")
            K = idm["K"]
            pp_ok = 0 <= K[0, 2] <= camera.width and 0 <= K[1, 2] <= camera.height
            if not (idm["rms"] <= self.max_rms_px and pp_ok):
                return self._finish(ctx, obs, f"rejected (rms {idm['rms']:.3g} px, principal point inside the "
                                              f"image: {pp_ok})")
            if self.id_translation > 0:
                leg = self._translation_leg(ctx, K, s, x_star)
                idm["twists"] = np.vstack([idm["twists"], leg])
                idm["n_tr"] = len(leg)
        if k == len(idm["twists"]):
            return self._finish(ctx, obs, None)
        idm["k"] = k + 1
        return idm["twists"][k]

    def _finish(self, ctx, obs, failure):
        mem = ctx.memory
        idm = mem.pop("identification")
        camera, d_star = mem["assumed"]
        t_id = ctx.steps * ctx.dt
        report = {"status": failure or "ok", "steps": ctx.steps, "seconds": t_id,
                  "K_assumed": camera.K.copy(), "d_star_assumed": d_star}
        if failure is None:
            K = idm["K"]
            report.update(K=K, rms_px=idm["rms"], K_covariance_unit=idm["C"], d_star=None)
            ctx.camera = camera.with_intrinsics(K)
            if idm["n_tr"]:
                T, n_rot = idm["twists"], idm["n_rot"]
                report["translation"] = T[n_rot:, :3].sum(axis=0) * ctx.dt
                try:
                    report["d_star"] = self._estimate_d_star(ctx, idm, obs)
                except ValueError as exc:  # keep the rotations' K, and d-hat*
                    report["status"] = f"K only (depth estimate failed: {exc})"
            ctx.d_star_hat = report["d_star"] if report["d_star"] is not None else d_star
        images = idm["images"]
        report["image_motion_px"] = float(np.max(np.linalg.norm(images[-1] - images[0], axis=1))) if images else 0.0
        report["image_path_px"] = (float(np.max(np.linalg.norm(np.diff(images, axis=0), axis=2).sum(axis=0)))
                                   if len(images) > 1 else 0.0)
        mem["selfcal"] = report
        # The plan gets the env's whole plan duration from now on.
        mem["plan_duration"] = mem.get("plan_duration", 4.0) + t_id
        return None

    def _estimate_K(self, ctx, idm, camera):
        """(K, rms_px, C) from the rotation frames: linear, then maximum likelihood."""
        images = np.array(idm["images"])
        T, n_rot = idm["twists"], idm["n_rot"]
        # M_k = R_0k^T with R_0k the product of the executed rotations: X_k = M_k X_0.
        R = np.eye(3)
        Ms = []
        for w in T[:n_rot, 3:]:
            R = R @ Rotation.from_rotvec(w * ctx.dt).as_matrix()
            Ms.append(R.T)
        Ms = np.array(Ms)
        x0, frames = images[0], images[1:n_rot + 1]
        skew = float(camera.K[0, 1])
        try:
            K = intrinsics_from_images(x0, frames, Ms, skew)
        except ValueError:
            # Under noise the four-point homographies can give a linear solution that is not a camera
            # (measured at 2 px on noise@v2); the likelihood is then refined from K-hat instead.
            if not self.refine:
                raise
            K = camera.K
        C = None
        if self.refine:
            K, C = refine_intrinsics(K, x0, frames, Ms, skew)
        if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError("the estimated K is not a camera")
        rms = float(np.sqrt(np.mean((rotation_reprojection(K, x0, Ms) - frames) ** 2)))
        return K, rms, C

    def _estimate_d_star(self, ctx, idm, obs):
        """d* from the translation leg's parallax (docs/math.md §Self-calibration from commanded rotations)."""
        images, K = idm["images"], idm["K"]
        T, n_rot, n_tr = idm["twists"], idm["n_rot"], idm["n_tr"]
        b = T[n_rot:n_rot + n_tr, :3].sum(axis=0) * ctx.dt  # pure translation: the steps add up
        xa, xb = images[n_rot], images[n_rot + n_tr]
        Z = depths_from_translation(K, xa, xb, b)
        if not np.all(Z > 0):
            raise ValueError("a point's estimated depth is not positive")
        plane = np.ones(len(Z), bool) if ctx.on_plane is None else ctx.on_plane
        m = np.column_stack([xa, np.ones(len(xa))]) @ np.linalg.inv(K).T
        n, d_a = plane_from_points((Z[:, None] * m)[plane])
        d_now = d_a - float(n @ b)  # X_b = X_a - b
        x_star = point_features(obs, "desired", len(Z))
        return desired_plane_distance(K, d_now, x_star[plane], xb[plane])


def _executed(T, scale):
    """What the env executes of twists T: the float32 action times the scale (act() casts to float32)."""
    return (T / scale).astype(np.float32).astype(float) * scale


def _room(s, flow, size):
    """How far (in units of |flow|) the points s (N, 2) can move along ``flow`` before one leaves the image."""
    with np.errstate(divide="ignore"):
        t = np.where(flow > 0, (size - s) / flow, np.where(flow < 0, -s / flow, np.inf))
    return float(t.min())
