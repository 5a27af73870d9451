"""The episodes of a vector env's sub-envs: drawn, measured, planned in batches, tabulated.

:class:`EpisodeBatch` holds the per-episode tables of every sub-env (the float32 observation
template of each plan instant, the float64 reference s*(t), the desired image, cdMo, d*) and
makes new ones: each sub-env's scenario is drawn and measured from its own generator in the
single env's order (:class:`~vs_env.envs.scenarios.ScenarioSampler`), then every draft of the
same motion is planned in one call of :func:`~vs_env.planning.batch.plan_image_paths_batch` and
tabulated at once (:class:`~vs_env.envs.reference.Reference`). The vector env keeps the dynamic
state (poses, features, step counters).
"""

from __future__ import annotations

import numpy as np

from vs_env.envs.options import calibrated_K, parse_options
from vs_env.envs.reference import Reference, batch_feasibility, plan_feasibility
from vs_env.envs.scenarios import VISIBILITY_MARGIN_PX
from vs_env.geometry.se3 import inverse_pose
from vs_env.planning.batch import plan_image_paths_batch

__all__ = ["EpisodeBatch", "RESET_KEYS"]

#: The reset info keys (one per sub-env, masked to the sub-envs that restarted).
RESET_KEYS = ("assumed_camera", "d_star_hat", "action_scale", "dt", "plan_duration", "n_points", "on_plane", "motion",
              "plan_ok", "plan_error", "plan_feasibility")


class EpisodeBatch:
    """Per-episode tables of B sub-envs, and the batched reset that fills them."""

    def __init__(self, cfg, camera, target, layout, sensor, sampler, B: int):
        self.config, self.camera, self.target, self.layout = cfg, camera, target, layout
        self.sensor, self.sampler = sensor, sampler
        self.N, self.M = target.n_points, target.n_lines
        n1 = cfg.plan_steps + 1
        self.template = np.zeros((B, n1, layout.size), np.float32)
        self.ref = np.zeros((B, n1, self.N, 2))
        self.sd = np.zeros((B, self.N, 2))
        self.cdMo = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
        self.d_star = np.zeros(B)
        self.drafts = [None] * B
        self._assumed_cache = {}

    def draw(self, rows, options, rngs) -> list:
        """Draw, measure and plan the episodes of ``rows`` (each from its own generator), then tabulate them.

        Drawing and measuring run per sub-env (each consumes its own generator in the single env's
        order); the planning and the tables run once for all rows of the same motion.
        """
        cfg = self.config
        reqs, tries, drafts = {}, {}, {}
        for i, opts in zip(rows, options):
            reqs[i] = parse_options(opts, target_name=self.target.name, motion=cfg.motion, noise_px=cfg.noise_px,
                                    calibration_error=cfg.calibration_error, depth_error=cfg.depth_error,
                                    max_noise_px=0.25 * max(self.camera.width, self.camera.height))
            tries[i] = self.sampler.tries(rngs[i], reqs[i])
        pending = list(rows)
        while pending:
            for i in pending:
                drafts[i] = self._draft(rngs[i], next(tries[i]), reqs[i])
            again = []
            for motion in sorted({drafts[i]["req"].motion for i in pending}):
                group = [i for i in pending if drafts[i]["req"].motion == motion]
                for i, error in zip(group, self._plan_group([drafts[i] for i in group], motion)):
                    if error is not None and cfg.plan_failure == "redraw":
                        tries[i].reject(f"no valid plan: {error}")
                        again.append(i)
            pending = again
        for i in rows:
            self._tabulate(i, drafts[i])
        return [drafts[i] for i in rows]

    def _draft(self, rng, draw, req) -> dict:
        """The two measured images of a drawn scenario, noise from sub-env i's generator (the single env's order)."""
        wMc0, wMcd = inverse_pose(draw.cMo), inverse_pose(draw.cdMo)
        s0, sd, l0, ld, _ = self.sensor.end_images(wMc0, wMcd)
        if req.noise_px > 0:
            s0 = self.sensor.add_noise(s0, rng, req.noise_px)
            sd = self.sensor.add_noise(sd, rng, req.noise_px)
        d_star = self.target.plane_distance(draw.cdMo)
        return {"draw": draw, "req": req, "s0": s0, "sd": sd, "l0": l0, "ld": ld, "d_star": d_star,
                "d_star_hat": req.depth_factor * d_star,
                "assumed": self._assumed_camera(req.calibration_error)}

    def _assumed_camera(self, err):
        """The assumed camera of a calibration error, built once per distinct error (cameras are immutable)."""
        key = tuple(np.asarray(err, float).tolist())
        cam = self._assumed_cache.get(key)
        if cam is None:
            cam = self._assumed_cache[key] = self.camera.with_intrinsics(calibrated_K(self.camera.K, err))
        return cam

    def _plan_group(self, drafts, motion) -> list:
        """Plan the drafts of one motion in one batched call and tabulate the planned ones.

        Returns each draft's refusal (None when planned). The tables are those of
        :meth:`Reference.from_path`, computed for the whole group at once.
        """
        cfg = self.config
        S0 = np.stack([d["s0"] for d in drafts])
        SD = np.stack([d["sd"] for d in drafts])
        K_hat = np.stack([d["assumed"].K for d in drafts])
        lines = {}
        if self.M:
            lines = {"initial_lines": np.stack([d["l0"] for d in drafts]), "desired_lines": np.stack([d["ld"] for d in drafts])}
        # agreement_px=inf: no rounding probe; the batch then stays within ~2e-9 px of plan_image_path
        # (the scalar planner's own OpenCV decomposition loses more than that), far inside the 1e-4 px
        # that the vector env promises, at half the planning cost.
        bp = plan_image_paths_batch(S0, SD, K_hat, on_plane=self.target.on_plane, motion=motion, timing=cfg.timing,
                                    agreement_px=float("inf"), **lines)
        T = cfg.plan_duration
        t, stopped = Reference.instants(cfg.plan_steps, cfg.dt, T)
        pts, vel, rho = bp.evaluate(t)
        vel /= T
        vel[:, stopped] = 0.0
        d_hat = np.array([d["d_star_hat"] for d in drafts])
        ref = Reference(t, pts, vel, d_hat[:, None, None] * rho, None, bp.lines(t) if self.M else None)
        feas = batch_feasibility(ref, bp, K_hat, self.camera, VISIBILITY_MARGIN_PX, cfg.dt, d_hat, cfg.v_max, cfg.w_max)
        template = self.layout.template(ref, SD, lines.get("desired_lines"))
        errors = bp.reasons
        for j, d in enumerate(drafts):
            d["plan_error"], d["path"] = errors[j], (None if errors[j] is not None else (bp, j))
            if errors[j] is None:
                d["tables"], d["feasibility"] = (template[j], pts[j]), feas[j]
        return errors

    def _tabulate(self, i, d) -> None:
        cfg = self.config
        if d["path"] is None:
            ref = Reference.hold(d["sd"], d["ld"], cfg.plan_steps, cfg.dt, cfg.plan_duration, d["d_star_hat"], False)
            d["feasibility"] = plan_feasibility(ref, None, self.camera, VISIBILITY_MARGIN_PX, cfg.dt, cfg.plan_duration,
                                                d["d_star_hat"], cfg.v_max, cfg.w_max)
            d["tables"] = (self.layout.template(ref, d["sd"], d["ld"]), ref.points)
        self.template[i], self.ref[i] = d.pop("tables")  # the rows hold them now
        self.sd[i], self.cdMo[i], self.d_star[i] = d["sd"], d["draw"].cdMo, d["d_star"]
        self.drafts[i] = d

    def infos(self, mask, action_scale) -> dict:
        """The reset keys for the sub-envs of ``mask``, as Gymnasium's dict of arrays with ``_key`` masks."""
        B = len(mask)
        info = {}
        for key in RESET_KEYS:
            values = np.empty(B, dtype=object)
            for i in np.flatnonzero(mask):
                values[i] = self._reset_value(key, self.drafts[i], action_scale)
            if key in ("d_star_hat", "dt", "plan_duration"):
                values = np.where(mask, values, 0.0).astype(np.float64)
            elif key == "n_points":
                values = np.where(mask, values, 0).astype(np.int64)
            elif key == "plan_ok":
                values = np.where(mask, values, False).astype(bool)
            info[key] = values
            info["_" + key] = mask.copy()
        return info

    def _reset_value(self, key, d, action_scale):
        if key == "assumed_camera":
            return d["assumed"]
        if key == "d_star_hat":
            return float(d["d_star_hat"])
        if key == "action_scale":
            return action_scale.copy()
        if key == "dt":
            return self.config.dt
        if key == "plan_duration":
            return self.config.plan_duration
        if key == "n_points":
            return self.N
        if key == "on_plane":
            return self.target.on_plane.copy()
        if key == "motion":
            return d["req"].motion
        if key == "plan_ok":
            return d["path"] is not None
        if key == "plan_error":
            return d["plan_error"]
        return dict(d["feasibility"])
