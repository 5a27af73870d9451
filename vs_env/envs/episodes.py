"""The reset side of both env shells: draw, measure, plan, tabulate, and the reset info.

:class:`EpisodeMaker` makes the episodes of some rows at once (one row for the single env):

1. each row's scenario is drawn from the TRUE geometry with that row's own generator
   (:class:`~vs_env.envs.scenarios.ScenarioSampler`; the candidates of many rows are checked at once,
   :meth:`EpisodeMaker._candidates`), and its two images are measured
   (:meth:`EpisodeMaker.draft`: the sensor's ``end_images``, then noise from the same generator);
2. :meth:`EpisodeMaker.plan` plans them (with lens distortion, on the images undistorted with the assumed
   model d-hat, and the reference is mapped back through d-hat into the image's pixels): the ONE entry
   point of planning at reset. Settings the batched planner takes (:func:`vs_env.planning.plan_image_paths_batch`) are planned in one call
   per motion, pinhole or unified (its ``xi=`` form); the others (the 3-point virtual plane of
   ``nonplanar9``, ``reference_limits``, ``joint_limits``) row by row with the scalar planner (``plan_image_path``,
   ``plan_within_limits``). A refused plan is redrawn (``plan_failure="redraw"``) or replaced by
   the held-desired reference (``"fallback"``);
3. each episode is tabulated (:class:`~vs_env.envs.reference.Reference`) into
   :class:`EpisodeTables`: padded per-row tables with a per-row end (plans of different durations).

:func:`reset_info` is the reset info of one episode, for both shells (the vector env batches the
same dicts with :func:`batch_infos`).
"""

from __future__ import annotations

import math

import numpy as np

from vs_env.envs.config import assumed_distortion
from vs_env.envs.options import calibrated_K, parse_options
from vs_env.envs.reference import Reference, batch_feasibility, plan_feasibility
from vs_env.envs.scenarios import VISIBILITY_MARGIN_PX, Draw, Episode
from vs_env.geometry.distortion import distorted_pixel_velocities, distorted_pixels, ideal_pixels
from vs_env.geometry.se3 import inverse_pose
from vs_env.planning import PlanningError, plan_image_path
from vs_env.planning.constraints import PlanConstraints, plan_within_limits
from vs_env.sim.kinematics import FLOAT_OPS

__all__ = ["EpisodeMaker", "EpisodeTables", "reset_info", "batch_infos", "RESET_KEYS"]

#: The reset info keys (:func:`reset_info`), besides ``ground_truth``.
RESET_KEYS = ("assumed_camera", "d_star_hat", "action_scale", "dt", "plan_duration", "n_points", "on_plane", "motion",
              "plan_ok", "plan_error", "plan_feasibility")


def reset_info(ep: Episode, cfg, on_plane: np.ndarray) -> dict:
    """The reset info of an episode (without ``ground_truth``, which the shell adds from the state)."""
    values = (ep.assumed, float(ep.d_star_hat), cfg.action_scale, cfg.dt, float(ep.plan_duration), len(on_plane),
              on_plane.copy(), ep.motion, ep.path is not None, ep.plan_error, dict(ep.feasibility))
    return dict(zip(RESET_KEYS, values))


def batch_infos(dicts: list, mask: np.ndarray) -> dict:
    """Per-row dicts (None for rows not in ``mask``) as Gymnasium's dict of arrays with ``_key`` masks.

    A key's array is float64, int64 or bool when its values are Python floats, ints or bools, else object.
    """
    B = len(mask)
    first = next(d for d in dicts if d is not None)
    out = {}
    for key, v0 in first.items():
        kind = {bool: bool, int: np.int64, float: np.float64}.get(type(v0), object)
        values = np.zeros(B, kind) if kind is not object else np.empty(B, object)
        for i in np.flatnonzero(mask):
            values[i] = dicts[i][key]
        out[key], out["_" + key] = values, mask.copy()
    return out


def _lens(ep: Episode):
    """The episode's assumed lens distortion (d-hat), None without one."""
    return getattr(ep.assumed, "distortion", None)


class EpisodeTables:
    """Per-episode tables of B rows (B = 1 for the single env): padded along the plan instants.

    ``template`` (B, n1, size) float32 observation rows, ``ref`` (B, n1, N, 2) s*(t_k), ``sd`` (B, N, 2),
    ``cdMo`` (B, 4, 4), ``d_star`` (B,), ``n_plan`` (the row's last plan instant), ``max_steps`` (its
    time limit) and ``episodes`` (the :class:`~vs_env.scenarios.Episode` of each row). With
    ``ops = FLOAT_OPS`` (one row) ``n_plan``/``max_steps`` are ints and the look-ups give floats.
    """

    def __init__(self, B: int, N: int, size: int, n1: int, ops):
        self.B, self.N, self.size, self.ops = B, N, size, ops
        self.template = np.zeros((B, n1, size), np.float32)
        self.ref = np.zeros((B, n1, N, 2))
        self.sd = np.zeros((B, N, 2))
        self.cdMo = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
        self.d_star = np.zeros(B)
        self.n_plan_rows, self.max_steps_rows = np.zeros(B, np.int64), np.zeros(B, np.int64)
        # The row's last plan instant and time limit: ints for one row (FLOAT_OPS), else the (B,) arrays.
        self.n_plan, self.max_steps = (0, 0) if ops is FLOAT_OPS else (self.n_plan_rows, self.max_steps_rows)
        self.episodes = [None] * B
        self._row0 = np.arange(B) * n1
        self._des_cols = np.zeros((2, N, B))  # contiguous (B,) columns of the desired image
        #: u and v columns of the desired image (floats for one row, else (B,) views of ``_des_cols``).
        self.desired = (list(self._des_cols[0]), list(self._des_cols[1]))

    @property
    def n1(self) -> int:
        return self.template.shape[1]

    def _grow(self, n1: int) -> None:
        """More plan instants for a longer plan (rows past their own end are never read)."""
        B, old = self.B, self.n1
        t, r = np.zeros((B, n1, self.size), np.float32), np.zeros((B, n1, self.N, 2))
        t[:, :old], r[:, :old] = self.template, self.ref
        self.template, self.ref, self._row0 = t, r, np.arange(B) * n1

    def set_row(self, b: int, ep: Episode, template: np.ndarray, max_steps: int) -> None:
        n1 = len(template)
        if n1 > self.n1:
            self._grow(n1)
        self.template[b, :n1], self.ref[b, :n1] = template, ep.reference.points
        self.sd[b], self.cdMo[b], self.d_star[b] = ep.sd, ep.cdMo, ep.d_star
        self.n_plan_rows[b], self.max_steps_rows[b] = n1 - 1, max_steps
        self.episodes[b] = ep
        self._des_cols[:, :, b] = np.asarray(ep.sd).T
        if self.ops is FLOAT_OPS:
            self.n_plan, self.max_steps = n1 - 1, int(max_steps)
            flat = self.ref[0, :n1].reshape(n1, -1).tolist()
            self._ref = ([r[0::2] for r in flat], [r[1::2] for r in flat])
            d = self.sd[0].reshape(-1).tolist()
            self.desired = (d[0::2], d[1::2])

    # -- the reference look-up: row i = min(k, n_plan) of each row ----------------------------------

    def reference_columns(self, i, ops):
        """u and v columns of s*(t_i) (i: the clipped plan instant of each row)."""
        if ops is FLOAT_OPS:
            return self._ref[0][i], self._ref[1][i]
        R = np.take(self.ref.reshape(-1, self.N * 2), self._row0 + i, axis=0).T.copy()  # contiguous columns
        return list(R[0::2]), list(R[1::2])

    def template_rows(self, i, ops) -> np.ndarray:
        """A fresh copy of the observation template row(s) of plan instant(s) i."""
        if ops is FLOAT_OPS:
            return self.template[0, i].copy()
        return np.take(self.template.reshape(-1, self.size), self._row0 + i, axis=0)


class EpisodeMaker:
    """Draws, measures, plans and tabulates episodes (see the module docstring).

    ``batched``: plan with the batched planner where it takes the setting (the vector env); the
    single env plans with the scalar planner. ``robot``: the arm whose IK checks the plan
    (``plan_feasibility``'s ``joints_ok``), None for the free camera.
    """

    def __init__(self, cfg, camera, target, wMo, sensor, sampler, layout, batched: bool, robot=None):
        self.config, self.camera, self.target, self.wMo = cfg, camera, target, wMo
        self.sensor, self.sampler, self.layout, self.robot = sensor, sampler, layout, robot
        self.N, self.M = target.n_points, target.n_lines
        self.unified = cfg.is_unified
        #: The assumed lens distortion (d-hat; None: none): the plan is computed on the images undistorted with it.
        self.distortion_hat = None if self.unified else assumed_distortion(cfg)
        # The batched planners (pinhole, and the unified camera's catadioptric one) take features on one
        # plane and the nominal timing; the time-scaled and joint-aware plans go row by row.
        self.batched = (bool(batched) and not cfg.reference_limits and not cfg.joint_limits
                        and bool(target.on_plane.all()))
        self._assumed = {}

    def request(self, options):
        cfg = self.config
        return parse_options(options, target_name=self.target.name, motion=cfg.motion, noise_px=cfg.noise_px,
                             calibration_error=cfg.calibration_error, depth_error=cfg.depth_error,
                             max_noise_px=0.25 * max(self.camera.width, self.camera.height))

    def assumed_camera(self, err, distortion_hat=None):
        """The assumed camera (K-hat, and d-hat: ``distortion_hat``, None for the env's) of a calibration error,
        built once per distinct pair."""
        if distortion_hat is not None and self.unified:
            raise ValueError("options['distortion_hat'] is the pinhole camera's lens model; the unified camera takes none")
        d_hat = self.distortion_hat if distortion_hat is None else (distortion_hat if np.any(distortion_hat) else None)
        key = (tuple(np.asarray(err, float).tolist()), None if d_hat is None else tuple(d_hat.tolist()))
        cam = self._assumed.get(key)
        if cam is None:
            cam = self.camera.with_intrinsics(calibrated_K(self.camera.K, err))
            if not self.unified:  # the assumed lens: d-hat, not the true camera's distortion
                cam = cam.with_distortion(d_hat)
            self._assumed[key] = cam
        return cam

    # -- the reset of some rows --------------------------------------------------------------------

    def make(self, reqs: list, rngs: list) -> list:
        """One episode per (request, generator), each drawn from its own generator in a fixed order:
        candidates, their images and noise; a candidate the planner refuses (``"redraw"``) is replaced."""
        tries = [self.sampler.tries(rng, req) for rng, req in zip(rngs, reqs)]
        eps = [None] * len(reqs)
        pending = list(range(len(reqs)))
        while pending:
            draws = self._candidates(tries, pending) if len(pending) > 1 else {}  # the vector env's rows
            for j in pending:
                while True:
                    draw = draws.pop(j, None) or next(tries[j])
                    ep, why = self.draft(draw, reqs[j], rngs[j])
                    if ep is not None:
                        break
                    tries[j].reject(why)
                eps[j] = ep
            errors = self.plan([eps[j] for j in pending])
            again = []
            for j, error in zip(pending, errors):
                if error is not None and self.config.plan_failure == "redraw":
                    tries[j].reject(f"no valid plan: {error}")
                    again.append(j)
            pending = again
        for ep in eps:
            self.tabulate(ep)
        return eps

    def _candidates(self, tries: list, rows: list) -> dict:
        """The next draw of each row that the geometry allows and the robot reaches: the draws
        :meth:`Tries.__next__` gives row by row, checked for all rows at once per round (the geometry in one
        :meth:`ScenarioSampler.check_many`, the reach in one :meth:`ScenarioSampler.reach_many`; rows whose
        draw fails draw again). Neither check consumes random numbers, so each row's draws are its own."""
        out, rows = {}, list(rows)
        while rows:
            proposals = [tries[j].propose() for j in rows]
            whys = self.sampler.check_many(np.stack([np.asarray(p[0], float) for p in proposals]),
                                           np.stack([np.asarray(p[1], float) for p in proposals]))
            again, passed = [], []
            for j, (cdMo, cMo), why in zip(rows, proposals, whys):
                if why is None:
                    passed.append((j, Draw(cdMo, cMo, None)))
                else:
                    tries[j].reject(why)
                    again.append(j)
            if passed:
                for (j, draw), (state, why) in zip(passed, self.sampler.reach_many([d for _, d in passed])):
                    if why is None:
                        draw.robot_state = state
                        out[j] = draw
                    else:
                        tries[j].reject(why)
                        again.append(j)
            rows = sorted(again)
        return out

    def draft(self, draw, req, rng):
        """The two measured images of a drawn scenario: ``(episode, None)``, or ``(None, why)`` when the
        rendered sensor misses a feature. Noise comes from the row's generator, initial image first."""
        wMc0, wMcd = self.wMo @ inverse_pose(draw.cMo), self.wMo @ inverse_pose(draw.cdMo)
        s0, sd, l0, ld, why = self.sensor.end_images(wMc0, wMcd)
        if why is not None:
            return None, why
        if req.noise_px > 0:
            s0 = self.sensor.add_noise(s0, rng, req.noise_px)
            sd = self.sensor.add_noise(sd, rng, req.noise_px)
        # The true desired plane distance d*, and d-hat*.
        d_star = self.target.plane_distance(draw.cdMo) if self.target.on_plane.sum() >= 3 else float(draw.cdMo[2, 3])
        return Episode(draw.cdMo, draw.cMo, draw.robot_state, req.noise_px, self.assumed_camera(req.calibration_error, req.distortion_hat),
                       req.depth_factor, req.motion, s0, sd, l0, ld, None, None, d_star, req.depth_factor * d_star,
                       plan_duration=self.config.plan_duration), None

    def plan(self, eps: list) -> list:
        """Plan every episode (sets ``path``, ``plan_error``, ``plan_duration``); returns each refusal or None.

        The one planning entry point of both shells: the batched planner for the settings it takes,
        the scalar planner row by row for the others (the module docstring).
        """
        # An assumed lens distortion is planned row by row, on the images undistorted with it (:meth:`_plan_one`).
        lens = [_lens(ep) is not None for ep in eps]
        if self.batched:
            for motion in sorted({ep.motion for ep, d in zip(eps, lens) if not d}):
                self._plan_batch([ep for ep, d in zip(eps, lens) if not d and ep.motion == motion], motion)
        for ep, d in zip(eps, lens):
            if d or not self.batched:
                self._plan_one(ep)
        return [ep.plan_error for ep in eps]

    def _lines(self, l0, ld) -> dict:
        if not self.M:
            return {}
        return {"initial_conics": l0, "desired_conics": ld} if self.unified else {"initial_lines": l0, "desired_lines": ld}

    def _plan_one(self, ep: Episode) -> None:
        cfg = self.config
        try:
            if cfg.reference_limits:
                limits = PlanConstraints(image_margin_px=VISIBILITY_MARGIN_PX, v_max=cfg.v_max, w_max=cfg.w_max,
                                         duration=cfg.plan_duration)
                ep.path = plan_within_limits(ep.s0, ep.sd, ep.assumed, self.target.on_plane, ep.motion, cfg.timing,
                                             constraints=limits, d_star_hat=ep.d_star_hat)
                ep.plan_duration = float(ep.path.duration)
            elif _lens(ep) is not None:  # plan on the images undistorted with d-hat, with the ideal K-hat
                K_hat, d_hat = ep.assumed.K, _lens(ep)
                s0, ok0 = ideal_pixels(ep.s0, K_hat, d_hat)
                sd, okd = ideal_pixels(ep.sd, K_hat, d_hat)
                if not (ok0.all() and okd.all()):
                    raise ValueError("a measured point lies beyond the assumed distortion model's fold: it cannot be "
                                     "undistorted")
                ep.path = plan_image_path(s0, sd, ep.assumed.with_distortion(None), on_plane=self.target.on_plane,
                                          motion=ep.motion, timing=cfg.timing)
            else:
                ep.path = plan_image_path(ep.s0, ep.sd, ep.assumed, on_plane=self.target.on_plane, motion=ep.motion,
                                          timing=cfg.timing, **self._lines(ep.l0, ep.ld))
                if cfg.joint_limits:  # the variant of the plan the arm's IK follows (vs_env.envs.joint_plans)
                    from vs_env.envs.joint_plans import joint_aware_path

                    ep.path, ep.joint_retreat = joint_aware_path(
                        ep.path, ep.sd, self.robot, self.wMo @ inverse_pose(ep.cdMo), ep.robot_state["q0"],
                        ep.d_star_hat, cfg.dt, VISIBILITY_MARGIN_PX, self.camera, duration=cfg.plan_duration)
        except (PlanningError, ValueError) as exc:
            ep.path, ep.plan_error = None, str(exc)

    def _plan_batch(self, group: list, motion: str) -> None:
        from vs_env.planning import plan_image_paths_batch

        cfg = self.config
        K_hat = np.stack([ep.assumed.K for ep in group])
        lines = self._lines(np.stack([ep.l0 for ep in group]), np.stack([ep.ld for ep in group])) if self.M else {}
        if self.unified:
            lines["xi"] = float(group[0].assumed.xi)
        # agreement_px=inf: no rounding probe; the batch then stays within ~2e-9 px of plan_image_path.
        bp = plan_image_paths_batch(np.stack([ep.s0 for ep in group]), np.stack([ep.sd for ep in group]), K_hat,
                                    on_plane=self.target.on_plane, motion=motion, timing=cfg.timing,
                                    agreement_px=float("inf"), **lines)
        d_hat = np.array([ep.d_star_hat for ep in group])
        ref = Reference.from_path(bp, cfg.plan_steps, cfg.dt, cfg.plan_duration, d_hat[:, None, None], self.unified,
                                  self.M > 0)
        arm = {}
        if self.robot is not None and hasattr(self.robot, "plans_joints_ok"):  # the numpy arm: one IK batch
            arm = {"robot": self.robot, "wMc_star": np.stack([self.wMo @ inverse_pose(ep.cdMo) for ep in group]),
                   "q_seed": np.stack([ep.robot_state["q0"] for ep in group])}
        feas = batch_feasibility(ref, bp, K_hat, self.camera, VISIBILITY_MARGIN_PX, cfg.dt, d_hat, cfg.v_max, cfg.w_max,
                                 **arm)
        for j, (ep, error) in enumerate(zip(group, bp.reasons)):
            ep.plan_error = error
            ep.path = None if error is not None else (bp, j)
            if error is None:
                ep.reference, ep.feasibility = ref.row(j), feas[j]

    def tabulate(self, ep: Episode) -> None:
        """The reference tables of a planned episode (or the held-desired fallback), and its feasibility."""
        if ep.reference is not None:
            return
        cfg, T = self.config, ep.plan_duration
        steps = cfg.plan_steps if T == cfg.plan_duration else int(math.ceil(T / cfg.dt - 1e-9))
        if ep.path is not None:
            ep.reference = Reference.from_path(ep.path, steps, cfg.dt, T, ep.d_star_hat, self.unified, self.M > 0)
            if _lens(ep) is not None:  # the plan of the ideal image, seen in the image: through d-hat
                ref, K_hat, d_hat = ep.reference, ep.assumed.K, _lens(ep)
                ref.velocities = distorted_pixel_velocities(ref.points, ref.velocities, K_hat, d_hat)
                ref.points = distorted_pixels(ref.points, K_hat, d_hat)
        else:
            ep.reference = Reference.hold(ep.sd, ep.ld, steps, cfg.dt, T, ep.d_star_hat, self.unified)
        if ep.feasibility is None:
            wMc_star = self.wMo @ inverse_pose(ep.cdMo)
            seed = ep.robot_state["q0"] if hasattr(self.robot, "plans_joints_ok") else None  # the numpy arm
            ep.feasibility = plan_feasibility(ep.reference, ep.path, self.camera, VISIBILITY_MARGIN_PX, cfg.dt, T,
                                              ep.d_star_hat, cfg.v_max, cfg.w_max, self.robot, wMc_star, q_seed=seed)

    def max_steps(self, ep: Episode) -> int:
        """The episode's time limit: the setting's, or 1.5 plan durations of a time-scaled plan (reference_limits)."""
        cfg = self.config
        if cfg.reference_limits and cfg.max_episode_steps is None and cfg.time_limit is None:
            return max(cfg.episode_steps, int(round(1.5 * ep.plan_duration / cfg.dt)))
        return cfg.episode_steps

    def store(self, tables: EpisodeTables, rows, eps: list) -> None:
        """Write the episodes into the tables' rows."""
        for b, ep in zip(rows, eps):
            ref = ep.reference
            tables.set_row(b, ep, self.layout.template(ref, ep.sd, ep.ld), self.max_steps(ep))
