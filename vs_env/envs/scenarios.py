"""Scenario sampling: the desired and the initial camera poses of an episode.

The desired pose faces the target: the camera looks along the board's inward
normal from a distance ``D ~ U(depth_range)`` (0.5 m by default), with a random
roll about its optical axis, a small tilt (``tilt_deg``) and a small lateral
offset of the aimed point. The initial pose is the desired one moved by the
scenario knobs, expressed in the desired camera frame F*:

    c*Mc = [ R_rel   p - R_rel p + t ]      R_rel = exp(theta a)

* ``rotation_deg`` (theta, in [0, 180]) about the unit ``axis`` a (random if not
  given; ``axis=(0, 0, 1)`` is a pure roll about the optical axis);
* the pivot p: the target centre for ``motion="general"`` (the camera orbits the
  target, so it stays in view), the camera centre for ``motion="rotation"``
  (a pure rotation, as Prop. 1 assumes);
* ``translation`` t: a 3-vector in F* (m), or a magnitude with a random direction,
  at most ``MAX_TRANSLATION`` m; forced to 0 for ``motion="rotation"``, and the
  rotation to 0 for ``motion="translation"``.

A candidate is kept when the TRUE geometry allows it (:meth:`ScenarioSampler.feasible`):
every feature in front of the camera beyond 1.5 ``min_depth``, inside the image with
``VISIBILITY_MARGIN_PX``, features at least ``MIN_FEATURE_SPACING_PX`` apart, the camera
housing clear of the board and in front of its face (``-v1``), and, on an arm, both poses reachable by IK within the
joint limits and free of collisions. Everything random comes from the env's
``np_random``; a rejected candidate is replaced by the next draw, so the same seed
always gives the same scenario.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, fields

import numpy as np

from vs_env.envs.options import MAX_TRANSLATION, ResetRequest, check_rotation_option, check_translation_option
from vs_env.geometry.se3 import exp_so3, inverse_pose, make_pose
from vs_env.sim.targets import FEATURE_HEIGHT, camera_housing_hits_board_batch

__all__ = [
    "ScenarioConfig", "ScenarioSampler", "Tries", "Draw", "Episode", "sample_desired", "initial_from_desired", "draw_knobs",
    "MIN_FEATURE_SPACING_PX", "VISIBILITY_MARGIN_PX", "JOINT_MARGIN",
]

#: Both ends of a scenario keep every pair of features this far apart (px), so that they stay distinct.
MIN_FEATURE_SPACING_PX = 4.0
#: Margin (px) that every feature keeps from the image border at both ends of a sampled scenario.
VISIBILITY_MARGIN_PX = 20.0
#: Both ends of a sampled scenario keep every joint this far (rad) inside its URDF range.
JOINT_MARGIN = 0.05

@dataclass
class ScenarioConfig:
    """Default ranges of the scenario sampler (all documented defaults).

    depth_range : distance of the desired camera to the target centre (m).
    tilt_deg : maximal tilt of the desired optical axis from the board normal.
    offset : maximal lateral offset (m) of the aimed point from the target centre.
    rotation_range_deg : range of theta when ``rotation_deg`` is not given, within [0, 180].
    translation_range : range of |t| (m) when ``translation`` is not given, within [0, MAX_TRANSLATION].
    """

    depth_range: tuple = (0.45, 0.55)
    tilt_deg: float = 5.0
    offset: float = 0.01
    rotation_range_deg: tuple = (0.0, 60.0)
    translation_range: tuple = (0.0, 0.1)

    @classmethod
    def from_dict(cls, d: dict) -> "ScenarioConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown scenario fields {unknown}; valid: {sorted(names)}")
        return cls(**d)

    def __post_init__(self):
        _check_range("depth_range", self.depth_range, 0.0, math.inf, open_low=True)
        _check_range("rotation_range_deg", self.rotation_range_deg, 0.0, 180.0)
        _check_range("translation_range", self.translation_range, 0.0, MAX_TRANSLATION)
        for name, hi in (("tilt_deg", 90.0), ("offset", 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= hi):
                raise ValueError(f"scenario {name} must be a number in [0, {hi:g}], got {v!r}")


def _check_range(name, r, lo, hi, open_low=False) -> None:
    try:
        a = np.asarray(r, float)
    except (TypeError, ValueError):
        a = None
    low_ok = a is not None and a.shape == (2,) and np.all(np.isfinite(a)) and (a[0] > lo if open_low else a[0] >= lo)
    if not (low_ok and a[0] <= a[1] <= hi):
        bracket = "(" if open_low else "["
        raise ValueError(f"{name} must be a (low, high) pair with low <= high inside {bracket}{lo:g}, {hi:g}], got {r!r}")


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def sample_desired(rng, cfg: ScenarioConfig, centre=np.zeros(3)) -> np.ndarray:
    """cdMo of a camera facing the target (object frame: board in z = 0, facing +z)."""
    D = rng.uniform(*cfg.depth_range)
    roll = rng.uniform(-np.pi, np.pi)
    phi = rng.uniform(0.0, 2.0 * np.pi)
    tilt = np.radians(cfg.tilt_deg) * np.sqrt(rng.uniform())
    aim = np.asarray(centre, float) + np.array([*rng.uniform(-cfg.offset, cfg.offset, size=2), 0.0])
    # Camera axes in o: z_c = -z_o (looking at the front face), then roll and tilt.
    oRc = exp_so3([0.0, 0.0, roll]) @ np.diag([1.0, -1.0, -1.0]) @ exp_so3(tilt * np.array([np.cos(phi), np.sin(phi), 0.0]))
    o_c = aim - oRc @ np.array([0.0, 0.0, D])
    return inverse_pose(make_pose(oRc, o_c))


def draw_knobs(rng, cfg: ScenarioConfig, motion: str, rotation_deg=None, axis=None, translation=None):
    """(theta_rad, axis (3,), t (3,)) from the options, random where not given (ValueError on bad knobs)."""
    if rotation_deg is None:
        rotation_deg = rng.uniform(*cfg.rotation_range_deg)
    else:
        r = check_rotation_option(rotation_deg)
        rotation_deg = rng.uniform(r[0], r[1]) if r.shape == (2,) else float(r)
    if axis is None:
        a = _unit(rng)
    else:
        a = np.asarray(axis, float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
            raise ValueError(f"axis must be a finite non-zero 3-vector (in the desired camera frame), got {axis!r}")
        a = a / np.linalg.norm(a)
    if translation is None:
        translation = rng.uniform(*cfg.translation_range)
    t = check_translation_option(translation)
    if t.ndim == 0:
        t = float(t) * _unit(rng)
    theta = np.radians(float(rotation_deg))
    if motion == "rotation":
        t = np.zeros(3)
    elif motion == "translation":
        theta = 0.0
    return theta, a, t


def initial_from_desired(cdMo: np.ndarray, theta: float, axis, t, pivot_on_target: bool) -> np.ndarray:
    """cMo of the initial camera: ``c*Mc = [R_rel, p - R_rel p + t]``, ``cMo = (c*Mc)^-1 cdMo``."""
    R_rel = exp_so3(theta * np.asarray(axis, float))
    p = cdMo[:3, 3] if pivot_on_target else np.zeros(3)
    cdMc = make_pose(R_rel, p - R_rel @ p + np.asarray(t, float))
    return inverse_pose(cdMc) @ cdMo


# -- the sampler ----------------------------------------------------------------------------


@dataclass
class Episode:
    """What a reset decided: the poses, the two measured images, the plan (None when it failed), d* and d-hat*."""

    cdMo: np.ndarray
    cMo: np.ndarray
    robot_state: dict
    noise_px: float
    assumed: object  # the assumed camera (K-hat)
    depth_factor: float
    motion: str
    s0: np.ndarray
    sd: np.ndarray
    l0: np.ndarray | None
    ld: np.ndarray | None
    path: object | None
    plan_error: str | None
    d_star: float
    d_star_hat: float
    plan_duration: float = 4.0
    feasibility: dict | None = None
    reference: object | None = None  # the Reference tables (vs_env.envs.reference), once tabulated


@dataclass
class Draw:
    """A scenario that the TRUE geometry allows; ``robot_state`` is what the robot needs to start there."""

    cdMo: np.ndarray
    cMo: np.ndarray
    robot_state: dict


class ScenarioSampler:
    """Draws scenarios from the TRUE geometry: camera, target, robot reach; never from the agent's model.

    ``sample(rng, request, realise)`` draws candidates until one passes :meth:`feasible` at both
    ends and the robot's reach check, then hands it to ``realise`` (the env's measurement and
    planning), which returns an episode or a reason to draw again.
    """

    def __init__(self, camera, target, wMo, robot, cfg: ScenarioConfig, min_depth: float, max_tries: int, unified: bool,
                 board_side: bool = True):
        self.camera, self.target, self.wMo, self.robot = camera, target, wMo, robot
        # The features are marks on the board's front face: a camera behind the board plane cannot see them.
        # (Off for -v0, whose planner refused those draws instead, after their noise was drawn.)
        self.board_side = bool(board_side)
        self.cfg, self.min_depth, self.max_tries = cfg, float(min_depth), int(max_tries)
        # A unified camera sees points behind its Z = 0 plane: its depth test is on |X|.
        self._unified = bool(unified)
        self._ends = target.line_ends.reshape(-1, 3)
        self._pairs = np.triu_indices(target.n_points, 1)

    def feasible(self, cMo) -> str | None:
        """None when every feature is in front (beyond 1.5 min_depth), inside the image with the margin,
        distinct (``MIN_FEATURE_SPACING_PX``), and the camera housing is clear of the board; else why not
        (:meth:`feasible_many` of one pose)."""
        return self.feasible_many(np.asarray(cMo, float)[None])[0]

    def feasible_many(self, cMo: np.ndarray) -> list:
        """:meth:`feasible` of K poses cMo (K, 4, 4) at once: a list of K reasons (None: feasible), each the
        first check in :meth:`feasible`'s order that its pose fails. Every product is the one the pose alone
        would make (a stacked matmul of the same 2-D shapes), so a row's answer does not depend on K."""
        R, t = cMo[:, :3, :3], cMo[:, :3, 3]
        P = np.swapaxes(R @ self.target.points.T + t[:, :, None], 1, 2)  # (K, N, 3)
        dist = np.linalg.norm(P, axis=2) if self._unified else P[..., 2]
        close = np.any(dist < 1.5 * self.min_depth, axis=1)
        if len(self._ends):
            P = np.concatenate([P, self._ends @ np.swapaxes(R, 1, 2) + t[:, None, :]], axis=1)
        K, n_all = P.shape[:2]
        uv, vis = self.camera.project_masked(P.reshape(-1, 3))
        uv, vis = uv.reshape(K, n_all, 2), vis.reshape(K, n_all)
        m, W, H = VISIBILITY_MARGIN_PX, self.camera.width, self.camera.height
        inside = (uv[..., 0] >= m) & (uv[..., 0] <= W - 1 - m) & (uv[..., 1] >= m) & (uv[..., 1] <= H - 1 - m)
        hidden = ~np.all(vis & inside, axis=1)
        pts = uv[:, : self.target.n_points]
        gaps = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=3)[:, self._pairs[0], self._pairs[1]]
        crowded = gaps.min(axis=1) < MIN_FEATURE_SPACING_PX if gaps.shape[1] else np.zeros(K, bool)
        c_o = -np.swapaxes(R, 1, 2) @ t[:, :, None]  # the camera centre in the object frame, as inverse_pose
        c_o = c_o[..., 0]
        behind = (c_o[:, 2] <= FEATURE_HEIGHT) if self.board_side else np.zeros(K, bool)
        hits = camera_housing_hits_board_batch(c_o)
        out = [None] * K
        for k in np.flatnonzero(close | hidden | crowded | behind | hits):
            out[k] = ("too close to the target" if close[k] else "a feature is not visible" if hidden[k]
                      else f"two features are closer than {MIN_FEATURE_SPACING_PX:g} px (the target is too far away)"
                      if crowded[k] else "the camera is behind the board" if behind[k]
                      else "the camera housing hits the board")
        return out

    def propose(self, rng, req: ResetRequest) -> tuple:
        """``(cdMo, cMo)`` of one candidate, consuming ``rng`` in a fixed order: desired pose, then knobs."""
        cdMo = req.cdMo if req.cdMo is not None else sample_desired(rng, self.cfg)
        if req.cMo is not None:
            return cdMo, req.cMo
        theta, axis, t = draw_knobs(rng, self.cfg, req.motion, req.rotation_deg, req.axis, req.translation)
        return cdMo, initial_from_desired(cdMo, theta, axis, t, pivot_on_target=req.motion != "rotation")

    def check_many(self, cdMo: np.ndarray, cMo: np.ndarray) -> list:
        """Why each of K candidates (cdMo, cMo) (K, 4, 4) fails the geometry (the desired pose first), None
        where it passes: :meth:`feasible_many` of both ends."""
        at_star, at_0 = self.feasible_many(cdMo), self.feasible_many(cMo)
        return [None if a is None and b is None else
                f"at the desired pose: {a}" if a is not None else f"at the initial pose: {b}" for a, b in zip(at_star, at_0)]

    def draw(self, rng, req: ResetRequest, reach: bool = True) -> tuple[Draw | None, str | None]:
        """One candidate (:meth:`propose`), checked (:meth:`check_many`). ``reach=False``: the geometric
        checks only, ``robot_state`` None (the caller checks the reach of many draws at once,
        :meth:`reach_many`; the reach consumes no random numbers, so the draws are the same)."""
        cdMo, cMo = self.propose(rng, req)
        why = self.check_many(np.asarray(cdMo, float)[None], np.asarray(cMo, float)[None])[0]
        if why is not None:
            return None, why
        if not reach:
            return Draw(cdMo, cMo, None), None
        state, why = self.robot.reach(self.wMo @ inverse_pose(cdMo), self.wMo @ inverse_pose(cMo), JOINT_MARGIN)
        if why is not None:
            return None, why
        return Draw(cdMo, cMo, state), None

    def reach_many(self, draws: list) -> list:
        """``(state, why)`` of the robot's reach at each draw's two poses, in one batch where the robot
        offers ``reach_many`` (the numpy arm), else draw by draw."""
        star = [self.wMo @ inverse_pose(d.cdMo) for d in draws]
        init = [self.wMo @ inverse_pose(d.cMo) for d in draws]
        if hasattr(self.robot, "reach_many"):
            return self.robot.reach_many(np.stack(star), np.stack(init), JOINT_MARGIN)
        return [self.robot.reach(a, b, JOINT_MARGIN) for a, b in zip(star, init)]

    def sample(self, rng, req: ResetRequest, realise):
        """The first candidate that the geometry allows and ``realise`` accepts (it returns (episode, why))."""
        tries = self.tries(rng, req)
        for draw in tries:
            episode, why = realise(draw)
            if episode is not None:
                return episode
            tries.reject(why)

    def tries(self, rng, req: ResetRequest) -> "Tries":
        """An iterator over the feasible candidates of one reset; it raises the ``ValueError`` that names the
        most common failure once ``max_tries`` candidates are spent (one when both poses are given)."""
        return Tries(self, rng, req)


class Tries:
    """The draws of one reset: yields feasible candidates; ``reject(why)`` records a later refusal (a plan)."""

    def __init__(self, sampler: ScenarioSampler, rng, req: ResetRequest):
        self.sampler, self.rng, self.req = sampler, rng, req
        self.budget = 1 if req.explicit else sampler.max_tries
        self.reasons, self.last = collections.Counter(), None

    def __iter__(self):
        return self

    def __next__(self) -> Draw:
        return self.candidate()

    def candidate(self, reach: bool = True) -> Draw:
        """The next feasible draw (``reach=False``: its reach left to the caller, who rejects it if it fails)."""
        while self.budget > 0:
            self.budget -= 1
            draw, why = self.sampler.draw(self.rng, self.req, reach)
            if draw is not None:
                return draw
            self.reject(why)
        self._give_up()

    def propose(self) -> tuple:
        """The next candidate ``(cdMo, cMo)``, unchecked (the caller checks many rows' at once and rejects
        those that fail): one try of the budget, as :meth:`candidate` spends it."""
        if self.budget <= 0:
            self._give_up()
        self.budget -= 1
        return self.sampler.propose(self.rng, self.req)

    def reject(self, why: str) -> None:
        self.reasons[why] += 1
        self.last = why

    def _give_up(self):
        req, n = self.req, self.sampler.max_tries
        if req.explicit:
            raise ValueError(f"the given poses are not a valid scenario: {self.last}")
        common, count = self.reasons.most_common(1)[0]
        fixed = [k for k in ("cdMo", "cMo") if getattr(req, k) is not None]
        if fixed:
            hint = (f"the given {' and '.join(fixed)} {'fail' if len(fixed) > 1 else 'fails'} in every draw: "
                    f"check {'them' if len(fixed) > 1 else 'it'}")
        elif common.startswith("no valid plan"):
            hint = "the planner refuses these images; reduce rotation_deg/translation or the calibration error"
        else:
            hint = "reduce rotation_deg/translation or choose an axis closer to the optical axis"
        raise ValueError(f"no valid scenario in {n} draws (most common failure, {count} times: {common}); {hint}")
