"""The visual-servoing Gymnasium environment: one class, configured by constructor kwargs.

Composition (after panda-gym): a simulator facade (:class:`~vs_env.sim.pybullet_sim.PyBullet`,
its own DIRECT ``BulletClient``), a robot carrying the camera (xArm6, Panda or a
kinematic free-flying camera), a target (:mod:`vs_env.sim.targets`) and this env,
which samples scenarios, plans the image-space reference at reset and measures
features at every step.

Observation (``Dict`` of float32 ``Box`` es; N points, M lines):

=====================  =======  ==============================================================
key                    shape    content
=====================  =======  ==============================================================
``features``           (2N,)    current pixels ``[u0, v0, u1, v1, ...]`` (last seen value of a feature that is not visible)
``reference``          (2N,)    planned ``s*(t)`` (Mezouar & Chaumette; MATH.md)
``reference_velocity`` (2N,)    ``ds*/dt`` in px/s: ``path.point_velocities(t/T) / T``; 0 once ``t >= T``
``desired``            (2N,)    ``s*(1)``: the desired image
``reference_depth``    (N,)     ``d-hat* rho-hat_i(t)`` (m), the plan's depth estimates
``phase``              (1,)     ``t/T`` clipped to [0, 1]
``visible``            (N,)     1.0 when the feature is measured in this image, else 0.0
``lines`` ...          (3M,)    pinhole line targets: current, ``reference_lines``, ``desired_lines``, ``(a, b, c)`` with a^2 + b^2 = 1
``conics`` ...         (6M,)    unified camera line targets: upper triangle of the unit-Frobenius conic in image-normalised coordinates (and ``reference_conics``, ``desired_conics``)
``reference_distance`` (N,)     unified camera only: ``d-hat* |X_i(t)|/d*`` (m), for its interaction matrix
``achieved_goal``      (2N,)    = ``features`` (goal-conditioned convention of SB3's HER)
``desired_goal``       (2N,)    = ``reference`` (``reward="tracking"``) or ``desired`` (``"goal"``)
=====================  =======  ==============================================================

The planned arrays are computed once per episode at reset (every step of the plan), so a
step only indexes them. A feature that is not visible keeps its last seen value.

Bounds: ``features`` and ``desired`` lie in the image ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``;
``reference`` in the image grown by one image size on each side; ``reference_velocity``
in ``+-max(W, H)/dt`` (a feature crossing the image in one step); depths in
``[0, MAX_DEPTH]`` m (``[-MAX_DEPTH, MAX_DEPTH]`` for the unified camera, which sees points with Z < 0). Values are clipped to the bounds (documented, never silently NaN).

Action: ``Box(-1, 1, (6,))``; the camera twist ``[v; w]`` (camera frame) is
``clip(action, -1, 1) * action_scale`` with ``action_scale = [v_max]*3 + [w_max]*3``
(defaults 0.25 m/s, 1.5 rad/s). NaN or inf actions raise ``ValueError``.

Termination (``info["termination"]``): ``success`` (every feature within
``success_tol_px`` of the desired one for ``settle_time`` s), or a failure:
``feature_lost`` (a feature outside the image or behind the camera),
``joint_limit``, ``singularity``, ``collision`` (the camera housing, a sphere of
``CAMERA_RADIUS``, inside the board, or an arm link touching the table or the
target), ``too_close`` (a feature nearer than ``min_depth``). Truncation at
``max_episode_steps``.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vs_env._checks import as_matrix, check_choice
from vs_env.cameras import PinholeCamera, fov_intrinsics, normalise_lines
from vs_env.envs.scenarios import ScenarioConfig, draw_knobs, initial_from_desired, sample_desired
from vs_env.geometry.se3 import inverse_pose, make_pose
from vs_env.planning import PlanningError, plan_image_path
from vs_env.planning.timing import TIMING_LAWS
from vs_env.sim.robots import ROBOTS, Arm, FreeCamera
from vs_env.sim.targets import BOARD_HALF, BOARD_THICKNESS, FEATURE_HEIGHT, TARGETS, make_target

__all__ = ["VisualServoEnv", "TERMINATIONS", "MAX_DEPTH", "CAMERA_RADIUS"]

# Bare ufunc reductions: ndarray.sum/min/max go through a Python wrapper that costs as much as the work.
_sum, _min, _max = np.add.reduce, np.minimum.reduce, np.maximum.reduce

TERMINATIONS = ("feature_lost", "joint_limit", "singularity", "collision", "too_close", "success")
FAILURES = frozenset(TERMINATIONS[:-1])
#: Upper bound of the depth observations (m).
MAX_DEPTH = 10.0
#: Radius of the camera housing (m), for collisions with the board.
CAMERA_RADIUS = 0.015
#: Where the target sits for the arms: on the table, in front of the base (world frame, m).
ARM_TARGET_POSITION = (0.40, 0.0, BOARD_THICKNESS)
#: Both ends of a sampled scenario keep every joint this far (rad) inside its URDF range.
JOINT_MARGIN = 0.05
#: Margin (px) that every feature keeps from the image border at both ends of a sampled scenario.
VISIBILITY_MARGIN_PX = 20.0
OPTION_KEYS = frozenset(
    {"cdMo", "cMo", "rotation_deg", "axis", "translation", "calibration_error", "depth_error", "noise_px", "motion", "target"}
)


class VisualServoEnv(gym.Env):
    """Eye-in-hand visual servoing toward a desired image along a planned image-space reference.

    Parameters (all keyword; the registered ids set ``robot`` and ``camera``)
    ----------
    robot : "xarm6" (default) | "panda" | "free" (kinematic free-flying camera, the fast backend).
    camera : "pinhole" (default) | "unified" (central catadioptric, needs ``UnifiedCamera``).
    K : (3, 3) true intrinsics; default from ``fov_deg`` and the image size, square pixels, principal
        point at the image centre.
    fov_deg : vertical field of view of the default K: 60° for the pinhole camera, 120° for the
        unified one (a ray at ``fov/2`` from the axis reaches the image border:
        ``f = (H/2) (cos(fov/2) + xi) / sin(fov/2)``, which is ``(H/2)/tan(fov/2)`` for xi = 0).
    width, height : image size, default 640x480.
    xi : mirror parameter of the unified camera (default 0.8).
    target : "square4" (default) | "plane8" | "nonplanar9" | "lines4".
    features : "analytic" (projection + optional noise, default) | "rendered" (TinyRenderer + blob detection;
        pinhole only).
    control : "kinematic" (default) | "dynamic" (velocity motors + stepSimulation; arms only).
    dt : control period (s), default 0.01 (100 Hz).
    plan_duration : T (s) of the planned reference, default 4.0.
    max_episode_steps : the env's own time limit, default ``round(1.5 T / dt)`` (600). Note that
        ``gymnasium.make(id, max_episode_steps=n)`` consumes the name: it wraps the env in a
        ``TimeLimit(n)``, which can only shorten episodes; to lengthen them raise ``plan_duration``
        or ``time_limit``, or construct ``VisualServoEnv(max_episode_steps=n)`` directly.
    time_limit : episode length in seconds (default ``1.5 plan_duration``), used when
        ``max_episode_steps`` is not given; unlike it, it passes through ``gymnasium.make``.
    noise_px : std of Gaussian pixel noise on every measured feature (default 0).
    reward : "tracking" (default: distance to s*(t)) | "goal" (distance to s*(1)).
    reward_scale : reward per pixel of mean feature distance (default 0.01, so reward = -0.01 * mean px).
    success_bonus, failure_penalty : added at success / subtracted at a failure (default 10, 10).
    success_tol_px : default 1 px; settle_time : default 0.1 s.
    motion : planner motion, "general" (default) | "rotation" | "translation"; the sampler draws matching scenarios.
    timing : planner timing law, "min_acceleration" (default) | "min_energy".
    v_max, w_max : action scale, default 0.25 m/s and 1.5 rad/s.
    min_depth : ``too_close`` threshold (m), default 0.1.
    calibration_error, depth_error : defaults of the reset options (0 and 1).
    allow_feature_loss : when True a lost feature does not end the episode (its last value is kept,
        ``visible`` = 0); default False.
    scenario : :class:`~vs_env.envs.scenarios.ScenarioConfig` or dict of its fields.
    max_tries : scenario draws before giving up (default 200).
    render_mode : None | "rgb_array".
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        robot: str = "xarm6",
        camera: str = "pinhole",
        K=None,
        fov_deg: float | None = None,
        width: int = 640,
        height: int = 480,
        xi: float = 0.8,
        target: str = "square4",
        features: str = "analytic",
        control: str = "kinematic",
        dt: float = 0.01,
        plan_duration: float = 4.0,
        max_episode_steps: int | None = None,
        time_limit: float | None = None,
        noise_px: float = 0.0,
        reward: str = "tracking",
        reward_scale: float = 0.01,
        success_bonus: float = 10.0,
        failure_penalty: float = 10.0,
        success_tol_px: float = 1.0,
        settle_time: float = 0.1,
        motion: str = "general",
        timing: str = "min_acceleration",
        v_max: float = 0.25,
        w_max: float = 1.5,
        min_depth: float = 0.1,
        calibration_error=0.0,
        depth_error: float = 1.0,
        allow_feature_loss: bool = False,
        scenario=None,
        max_tries: int = 200,
        render_mode: str | None = None,
    ):
        self._init_kwargs = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        check_choice(robot, ROBOTS, "robot")
        check_choice(camera, ("pinhole", "unified"), "camera")
        check_choice(target, TARGETS, "target")
        check_choice(features, ("analytic", "rendered"), "features")
        check_choice(control, ("kinematic", "dynamic"), "control")
        check_choice(reward, ("tracking", "goal"), "reward")
        check_choice(motion, ("general", "rotation", "translation"), "motion")
        check_choice(timing, tuple(TIMING_LAWS), "timing")
        check_choice(render_mode, (None, "rgb_array"), "render_mode")
        for name, val in (("dt", dt), ("plan_duration", plan_duration), ("v_max", v_max), ("w_max", w_max),
                          ("min_depth", min_depth), ("success_tol_px", success_tol_px)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive finite number, got {val!r}")
        for name, val in (("noise_px", noise_px), ("settle_time", settle_time), ("reward_scale", reward_scale),
                          ("success_bonus", success_bonus), ("failure_penalty", failure_penalty)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {val!r}")
        if robot == "free" and control == "dynamic":
            raise ValueError("control='dynamic' needs an arm; the free-flying camera is kinematic")
        if camera == "unified" and target == "nonplanar9":
            raise ValueError(
                "target='nonplanar9' plans with the 3-point virtual plane (a fundamental matrix), which the "
                "catadioptric planner does not offer; with camera='unified' use square4, plane8 or lines4"
            )
        if camera == "unified" and features == "rendered":
            raise ValueError("features='rendered' needs a pinhole camera: PyBullet renders perspective images only")

        self.dt, self.plan_duration = float(dt), float(plan_duration)
        if time_limit is not None and not (isinstance(time_limit, (int, float)) and math.isfinite(time_limit) and time_limit > 0):
            raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
        if max_episode_steps is None:
            max_episode_steps = int(round((1.5 * plan_duration if time_limit is None else time_limit) / dt))
        self.max_episode_steps = int(max_episode_steps)
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.noise_px, self.reward_type, self.reward_scale = float(noise_px), reward, float(reward_scale)
        self._reward_row = 0 if reward == "tracking" else 1
        self.success_bonus, self.failure_penalty = float(success_bonus), float(failure_penalty)
        self.success_tol_px, self.settle_steps = float(success_tol_px), max(1, int(round(settle_time / dt)))
        self.motion, self.timing, self.min_depth = motion, timing, float(min_depth)
        self.default_calibration_error, self.default_depth_error = calibration_error, float(depth_error)
        self.allow_feature_loss, self.max_tries = bool(allow_feature_loss), int(max_tries)
        self.features_mode, self.render_mode = features, render_mode
        self.scenario_config = scenario if isinstance(scenario, ScenarioConfig) else ScenarioConfig(**(scenario or {}))
        # Instance metadata: render_fps follows dt (the class-level dict is never mutated).
        self.metadata = {**type(self).metadata, "render_fps": int(round(1.0 / self.dt))}

        self.camera = self._make_camera(camera, K, fov_deg, width, height, xi)
        self.is_unified = camera == "unified"
        self.target = make_target(target)
        self.N, self.M = self.target.n_points, self.target.n_lines
        self.action_scale = np.array([v_max] * 3 + [w_max] * 3, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = self._make_observation_space()

        # World: the free camera flies around a target at the origin; the arms see it on a table.
        self.wMo = np.eye(4) if robot == "free" else make_pose(np.eye(3), ARM_TARGET_POSITION)
        self._Xw = self.target.points @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        self._Lw = self.target.line_ends @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        # Two scenes: ``sim`` holds the robot (physics, collisions, the external view);
        # ``camera_sim`` only the static scene the camera sees (target, table), so that the
        # camera image neither pays for rendering the arm's meshes nor sees the free camera's
        # marker. An eye-in-hand camera looking out of the flange does not see its own arm.
        self.sim = self.camera_sim = None
        from vs_env.sim.targets import build_table, build_target_body

        def scene():
            from vs_env.sim.pybullet_sim import PyBullet

            sim = PyBullet(dt=self.dt)
            build_target_body(sim, self.target, self.wMo)
            if robot != "free":
                build_table(sim)
            return sim

        if robot != "free" or render_mode == "rgb_array":
            self.sim = scene()
        if features == "rendered" or (render_mode == "rgb_array" and camera == "pinhole"):
            self.camera_sim = scene()
        self.robot = FreeCamera() if robot == "free" else Arm(self.sim, robot, control)
        self._detector = None
        if features == "rendered":
            from vs_env.perception import ColourFeatureDetector

            self._detector = ColourFeatureDetector(self.target.hues[: self.N], self.target.hues[self.N:])
        # Fast pinhole projection constants.
        self._K2T = np.ascontiguousarray(self.camera.K[:2, :2].T)
        self._c = self.camera.K[:2, 2].copy()
        self._lo = np.array([-0.5, -0.5])
        self._hi = np.array([self.camera.width - 0.5, self.camera.height - 0.5])
        self._mid, self._half = 0.5 * (self._lo + self._hi), 0.5 * (self._hi - self._lo)
        self._all_visible = np.ones(self.N, bool)
        self._all_visible.setflags(write=False)
        self._scale_list = self.action_scale.tolist()
        self._wMo_is_identity = bool(np.array_equal(self.wMo, np.eye(4)))
        self._eye4 = np.eye(4)
        K = self.camera.K
        self._intrinsics_list = [K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2], self.camera.width - 0.5, self.camera.height - 0.5]
        self._Xw_list = self._Xw.tolist()
        self._xi = float(getattr(self.camera, "xi", 0.0))
        self._k = None  # no episode yet
        self._closed = False

    # -- construction helpers ----------------------------------------------------------

    @staticmethod
    def _make_camera(kind, K, fov_deg, width, height, xi):
        width, height = int(width), int(height)
        if K is None:
            fov = (60.0 if kind == "pinhole" else 120.0) if fov_deg is None else float(fov_deg)
            K = fov_intrinsics(fov, width, height)
            if kind == "unified":
                # The unified model images a ray at angle a from the axis at radius f sin a/(cos a + xi).
                half = np.radians(fov) / 2.0
                f = 0.5 * height * (np.cos(half) + xi) / np.sin(half)
                K = K.copy()
                K[0, 0] = K[1, 1] = f
        if kind == "pinhole":
            return PinholeCamera(K, width, height)
        try:
            from vs_env.cameras import UnifiedCamera
        except ImportError:  # pragma: no cover - until the catadioptric camera lands
            raise ValueError("camera='unified' needs vs_env.cameras.UnifiedCamera, which is not available") from None
        return UnifiedCamera(K, xi, width, height)

    def _make_observation_space(self) -> spaces.Dict:
        W, H, N, M = self.camera.width, self.camera.height, self.N, self.M
        f32 = np.float32
        img_lo, img_hi = np.tile([-0.5, -0.5], N), np.tile([W - 0.5, H - 0.5], N)
        ref_lo, ref_hi = np.tile([-W - 0.5, -H - 0.5], N), np.tile([2 * W - 0.5, 2 * H - 0.5], N)
        vmax = max(W, H) / self.dt
        self._bounds = {
            "features": (img_lo, img_hi),
            "reference": (ref_lo, ref_hi),
            "reference_velocity": (np.full(2 * N, -vmax), np.full(2 * N, vmax)),
            "desired": (img_lo, img_hi),
            # A unified camera sees points behind its Z = 0 plane (xi > 0): their depth is negative.
            "reference_depth": (np.full(N, -MAX_DEPTH if self.is_unified else 0.0), np.full(N, MAX_DEPTH)),
            "phase": (np.zeros(1), np.ones(1)),
            "visible": (np.zeros(N), np.ones(N)),
        }
        if M:
            if self.is_unified:
                for key in ("conics", "reference_conics", "desired_conics"):
                    self._bounds[key] = (np.full(6 * M, -1.0), np.full(6 * M, 1.0))
            else:
                C = 3.0 * (W + H)
                lo, hi = np.tile([-1.0, -1.0, -C], M), np.tile([1.0, 1.0, C], M)
                for key in ("lines", "reference_lines", "desired_lines"):
                    self._bounds[key] = (lo, hi)
        if self.is_unified:
            self._bounds["reference_distance"] = (np.zeros(N), np.full(N, MAX_DEPTH))
        self._bounds["achieved_goal"] = self._bounds["features"]
        self._bounds["desired_goal"] = self._bounds["reference" if self.reward_type == "tracking" else "desired"]
        self._bounds32 = {k: (lo.astype(f32), hi.astype(f32)) for k, (lo, hi) in self._bounds.items()}
        return spaces.Dict({k: spaces.Box(lo, hi, dtype=f32) for k, (lo, hi) in self._bounds32.items()})

    # -- geometry ----------------------------------------------------------------------

    def _camera_points(self, wMc):
        """Target points in the camera frame: ``X_c = wRc^T (X_w - t_wc)``."""
        return (self._Xw - wMc[:3, 3]) @ wMc[:3, :3]

    def _project(self, P):
        """(uv, visible) of camera-frame points through the TRUE camera."""
        if self.is_unified:
            return self.camera.project_masked(P)
        Z = P[:, 2]
        front = Z > 1e-9
        uv = (P[:, :2] / np.where(front, Z, 1e-9)[:, None]) @ self._K2T + self._c
        vis = front & ((uv >= self._lo) & (uv <= self._hi)).all(axis=1)
        return uv, vis

    def _line_features(self, wMc, camera=None):
        """Current lines (M, 3) (pinhole) or unit-Frobenius conics (M, 3, 3) (unified), true camera."""
        cam = self.camera if camera is None else camera
        L = (self._Lw - wMc[:3, 3]) @ wMc[:3, :3]
        if self.is_unified:
            C = cam.project_line(L[:, 0], L[:, 1])
            return C / np.linalg.norm(C, axis=(1, 2), keepdims=True)
        return normalise_lines(np.cross(L[:, 0], L[:, 1]) @ cam.K_inv)

    def _conic_obs(self, C) -> np.ndarray:
        """(..., 6) observation of pixel conics: ``S^T C S`` in image-normalised coordinates.

        ``x_px = S x_n`` with ``S = [[s, 0, c_u], [0, s, c_v], [0, 0, 1]]``, ``s = max(W, H)/2``
        and ``c`` the image centre: a fixed similarity (no K), so that the entries are of order 1
        (pixel conics have entries ~1/f^2). Scaled to unit Frobenius norm, upper triangle
        ``[c00, c01, c02, c11, c12, c22]``; the sign is that of eq. (6)'s conic (quadratic in h).
        """
        W, H = self.camera.width, self.camera.height
        S = np.array([[max(W, H) / 2.0, 0.0, (W - 1) / 2.0], [0.0, max(W, H) / 2.0, (H - 1) / 2.0], [0.0, 0.0, 1.0]])
        Cn = S.T @ np.asarray(C, float) @ S
        Cn = Cn / np.linalg.norm(Cn, axis=(-2, -1), keepdims=True)
        return _upper(Cn)

    def _lines_visible(self, wMc) -> np.ndarray:
        L = (self._Lw - wMc[:3, 3]) @ wMc[:3, :3]
        _, vis = self._project(L.reshape(-1, 3))
        return vis.reshape(-1, 2).all(axis=1)

    def _feasible(self, cMo) -> bool:
        """All features in front (beyond 1.5 min_depth) and inside the image with a margin."""
        P = cMo[:3, :3] @ self.target.points.T + cMo[:3, 3:4]
        P = P.T
        dist = np.linalg.norm(P, axis=1) if self.is_unified else P[:, 2]
        if np.any(dist < 1.5 * self.min_depth):
            return False
        pts = [P]
        if self.M:
            E = self.target.line_ends.reshape(-1, 3) @ cMo[:3, :3].T + cMo[:3, 3]
            pts.append(E)
        P = np.concatenate(pts)
        uv, vis = self.camera.project_masked(P)
        m = VISIBILITY_MARGIN_PX
        inside = (uv[:, 0] >= m) & (uv[:, 0] <= self.camera.width - 1 - m) & (uv[:, 1] >= m) & (uv[:, 1] <= self.camera.height - 1 - m)
        if not bool(np.all(vis & inside)):
            return False
        # The camera housing must be clear of the board.
        return not self._housing_hits_board(inverse_pose(cMo)[:3, 3])

    @staticmethod
    def _housing_hits_board(c_o) -> bool:
        x, y, z = float(c_o[0]), float(c_o[1]), float(c_o[2])
        r = CAMERA_RADIUS
        return abs(x) < BOARD_HALF + r and abs(y) < BOARD_HALF + r and -BOARD_THICKNESS - r < z < FEATURE_HEIGHT + r

    # -- measurement -------------------------------------------------------------------

    def _measure(self, wMc, noise_px, P=None):
        """Features (N, 2), visibility (N,), true camera-frame points (N, 3)."""
        P = self._camera_points(wMc) if P is None else P
        uv, vis = self._project(P)
        if self._detector is not None:
            uv, vis = self._detect(wMc)
        if noise_px > 0:
            uv = uv + self.np_random.normal(0.0, noise_px, uv.shape)
            uv = np.minimum(np.maximum(uv, self._lo), self._hi)
        return uv, vis, P

    def _detect(self, wMc):
        from vs_env.sim.rendering import render_camera

        img = render_camera(self.camera_sim, self.camera.K, self.camera.width, self.camera.height, wMc)
        self._last_image = img
        pts, found, lines, lfound = self._detector.detect(img)
        self._detected_lines = (lines, lfound)
        pts = np.where(found[:, None], pts, 0.0)
        return pts, found

    def _measure_lines(self, wMc):
        if self._detector is not None:
            lines, found = self._detected_lines
            if found.all():
                return lines
            return np.where(found[:, None], lines, self._last_lines)
        return self._line_features(wMc)

    # -- Gymnasium API -----------------------------------------------------------------

    def reset(self, *, seed=None, options=None):
        if self._closed:
            raise RuntimeError("the env is closed; make a new one")
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - OPTION_KEYS
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: {sorted(OPTION_KEYS)}")
        if "target" in opts and opts["target"] != self.target.name:
            raise ValueError(
                f"options['target'] = {opts['target']!r} differs from the env's target {self.target.name!r}; "
                "the observation space depends on the target: make another env with target=..."
            )
        motion = check_choice(opts.get("motion", self.motion), ("general", "rotation", "translation"), "motion")
        if motion == "rotation" and np.any(np.asarray(opts.get("translation", 0.0), float) != 0):
            raise ValueError("motion='rotation' plans a pure rotation: the translation option must be 0 (or absent)")
        if motion == "translation" and np.any(np.asarray(opts.get("rotation_deg", 0.0), float) != 0):
            raise ValueError("motion='translation' plans a pure translation: rotation_deg must be 0 (or absent)")
        noise = float(opts.get("noise_px", self.noise_px))
        if not (math.isfinite(noise) and noise >= 0):
            raise ValueError(f"noise_px must be a non-negative finite number, got {noise}")
        K_hat = self._calibrated_K(opts.get("calibration_error", self.default_calibration_error))
        depth_factor = float(opts.get("depth_error", self.default_depth_error))
        if not (math.isfinite(depth_factor) and depth_factor > 0):
            raise ValueError(f"depth_error is the factor d-hat*/d* and must be positive, got {depth_factor}")
        assumed = self.camera.with_intrinsics(K_hat)
        episode = self._sample_episode(opts, motion, noise, assumed, depth_factor)
        self._start_episode(episode)
        return self._observation(), self._reset_info()

    def _calibrated_K(self, err) -> np.ndarray:
        e = np.asarray(err, float)
        if e.ndim == 0:
            e = np.full(4, float(e))
        if e.shape != (4,) or not np.all(np.isfinite(e)):
            raise ValueError(f"calibration_error must be a finite scalar or a 4-vector (fx, fy, cx, cy), got {err!r}")
        if np.any(e <= -1):
            raise ValueError(f"calibration_error must be > -1 (relative error), got {err!r}")
        K = self.camera.K.copy()
        K[0, 0] *= 1 + e[0]
        K[1, 1] *= 1 + e[1]
        K[0, 2] *= 1 + e[2]
        K[1, 2] *= 1 + e[3]
        return K

    def _sample_episode(self, opts, motion, noise, assumed, depth_factor) -> dict:
        explicit = "cdMo" in opts or "cMo" in opts
        rng = self.np_random
        cfg = self.scenario_config
        for attempt in range(1 if explicit and "cdMo" in opts and "cMo" in opts else self.max_tries):
            if "cdMo" in opts:
                cdMo = _pose(opts["cdMo"], "options['cdMo']")
            else:
                cdMo = sample_desired(rng, cfg)
            if "cMo" in opts:
                cMo = _pose(opts["cMo"], "options['cMo']")
            else:
                theta, axis, t = draw_knobs(rng, cfg, motion, opts.get("rotation_deg"), opts.get("axis"), opts.get("translation"))
                cMo = initial_from_desired(cdMo, theta, axis, t, pivot_on_target=motion != "rotation")
            why = self._check_scenario(cdMo, cMo)
            if why is None:
                ep = {"cdMo": cdMo, "cMo": cMo, "noise_px": noise, "assumed": assumed, "depth_factor": depth_factor,
                      "motion": motion}
                why = self._prepare_plan(ep)
                if why is None:
                    return ep
            if explicit and "cdMo" in opts and "cMo" in opts:
                raise ValueError(f"the given poses are not a valid scenario: {why}")
        raise ValueError(
            f"no valid scenario in {self.max_tries} draws (last failure: {why}); reduce rotation_deg/translation "
            "or choose an axis closer to the optical axis"
        )

    def _check_scenario(self, cdMo, cMo):
        if not self._feasible(cdMo):
            return "a feature is not visible from the desired pose"
        if not self._feasible(cMo):
            return "a feature is not visible from the initial pose"
        if isinstance(self.robot, Arm):
            q_star = self.robot.solve_ik(self.wMo @ inverse_pose(cdMo), limit_margin=JOINT_MARGIN)
            if q_star is None:
                return "the desired pose is out of the arm's reach (IK within joint limits)"
            if self.robot.collides():
                return "the arm collides at the desired pose"
            q0 = self.robot.solve_ik(self.wMo @ inverse_pose(cMo), q_seed=q_star, limit_margin=JOINT_MARGIN)
            if q0 is None:
                return "the initial pose is out of the arm's reach (IK within joint limits)"
            if self.robot.collides():
                return "the arm collides at the initial pose"
            self._q_pair = (q0, q_star)
        return None

    def _prepare_plan(self, ep):
        """Images at both ends (with noise), then the plan from those two images only."""
        rng, noise = self.np_random, ep["noise_px"]
        wMc0, wMcd = self.wMo @ inverse_pose(ep["cMo"]), self.wMo @ inverse_pose(ep["cdMo"])
        if self._detector is not None:
            s0, vis0 = self._detect(wMc0)
            l0, lvis0 = self._detected_lines
            sd, visd = self._detect(wMcd)
            ld, lvisd = self._detected_lines
            l0, ld = (l0, ld) if self.M else (None, None)
            if not (vis0.all() and visd.all() and lvis0.all() and lvisd.all()):
                return "a feature is not detected in the rendered initial or desired image"
        else:
            s0, _ = self._project(self._camera_points(wMc0))
            sd, _ = self._project(self._camera_points(wMcd))
            l0 = self._line_features(wMc0) if self.M else None
            ld = self._line_features(wMcd) if self.M else None
        if noise > 0:
            # Measured pixels stay in the image, as at every step.
            s0 = np.clip(s0 + rng.normal(0.0, noise, s0.shape), self._lo, self._hi)
            sd = np.clip(sd + rng.normal(0.0, noise, sd.shape), self._lo, self._hi)
        line_kw = {}
        if self.M:
            line_kw = {"initial_conics": l0, "desired_conics": ld} if self.is_unified else {"initial_lines": l0, "desired_lines": ld}
        try:
            path = plan_image_path(s0, sd, ep["assumed"], on_plane=self.target.on_plane, motion=ep["motion"],
                                   timing=self.timing, **line_kw)
        except (PlanningError, ValueError) as exc:
            return f"no valid plan: {exc}"
        ep.update(path=path, s0=s0, sd=sd, l0=l0, ld=ld)
        if isinstance(self.robot, Arm):
            ep["q0"], ep["q_star"] = self._q_pair
        # Both ends: the true desired plane distance d*, and d-hat*.
        ep["d_star"] = self.target.plane_distance(ep["cdMo"]) if self.target.on_plane.sum() >= 3 else float(ep["cdMo"][2, 3])
        ep["d_star_hat"] = ep["depth_factor"] * ep["d_star"]
        return None

    def _start_episode(self, ep) -> None:
        self._episode = ep
        self._noise = ep["noise_px"]
        # The fast path: inline projection (pinhole or unified), no noise, no rendering.
        self._fast = self._detector is None and self._noise == 0.0
        self._fast_pinhole = self._fast and not self.is_unified and self.M == 0
        path, T, dt = ep["path"], self.plan_duration, self.dt
        n_plan = int(math.ceil(T / dt - 1e-9))
        t = np.minimum(np.arange(n_plan + 1) * dt / T, 1.0)
        f32 = np.float32
        b = self._bounds
        ref = path.points(t)  # (n+1, N, 2)
        vel = path.point_velocities(t) / T
        vel[np.arange(n_plan + 1) * dt >= T - 1e-12] = 0.0
        depth = ep["d_star_hat"] * path.depth_ratios(t)
        self._ref = ref
        # (n+1, 2, N, 2): the reference and the desired image, for the per-step errors in one pass.
        self._targets = np.stack([ref, np.broadcast_to(ep["sd"], ref.shape)], axis=1)
        self._plan = {
            "reference": np.clip(ref.reshape(n_plan + 1, -1), *b["reference"]).astype(f32),
            "reference_velocity": np.clip(vel.reshape(n_plan + 1, -1), *b["reference_velocity"]).astype(f32),
            "reference_depth": np.clip(depth, *b["reference_depth"]).astype(f32),
            "phase": t.astype(f32)[:, None],
        }
        if self.is_unified:
            dist = ep["d_star_hat"] * path.distance_ratios(t)
            self._plan["reference_distance"] = np.clip(dist, *b["reference_distance"]).astype(f32)
        self._desired32 = np.clip(ep["sd"].reshape(-1), *b["desired"]).astype(f32)
        self._desired = ep["sd"].copy()
        if self.M:
            if self.is_unified:
                self._plan["reference_conics"] = self._conic_obs(path.conics(t)).reshape(n_plan + 1, -1).astype(f32)
                self._desired_lines32 = self._conic_obs(ep["ld"]).reshape(-1).astype(f32)
            else:
                self._plan["reference_lines"] = np.clip(path.lines(t).reshape(n_plan + 1, -1), *b["reference_lines"]).astype(f32)
                self._desired_lines32 = np.clip(ep["ld"].reshape(-1), *b["desired_lines"]).astype(f32)
        self._n_plan = n_plan
        self._plan_t = t
        self._ref_rows = ref.reshape(n_plan + 1, -1).tolist()
        self._desired_row = ep["sd"].reshape(-1).tolist()
        self._build_observation_template()
        self._cdMo = _readonly(ep["cdMo"])
        self._d_star = float(ep["d_star"])
        # Put the camera at the initial pose.
        if isinstance(self.robot, Arm):
            self.robot.set_joints(ep["q0"])
        else:
            self.robot.set_pose(self.wMo @ inverse_pose(ep["cMo"]))
        self._k = 0
        self._settle = 0
        self._termination = None
        wMc = self.robot.wMc
        P = self._camera_points(wMc)
        _, vis = self._project(P)
        self._P = P
        self._depths = P[:, 2]
        self._s = ep["s0"].copy()  # the initial image the plan was computed from
        self._vis = vis if self._detector is None else np.ones(self.N, bool)
        if self.M:
            self._last_lines = ep["l0"].copy()
            self._lines = self._last_lines

    @property
    def _lines_key(self):
        return "conics" if self.is_unified else "lines"

    def _build_observation_template(self) -> None:
        """One float32 row per plan instant holding every observation key; the static keys filled.

        A step then copies one row, writes the current features into it and hands out
        views of that fresh buffer (one copy instead of one per key).
        """
        p, n = self._plan, self._n_plan + 1
        static = {
            "desired": np.broadcast_to(self._desired32, (n, 2 * self.N)),
            "visible": np.ones((n, self.N), np.float32),
            "desired_goal": p["reference"] if self._reward_row == 0 else np.broadcast_to(self._desired32, (n, 2 * self.N)),
        }
        if self.M:
            key = self._lines_key
            static["desired_" + key] = np.broadcast_to(self._desired_lines32, (n, len(self._desired_lines32)))
        layout, start = [], 0
        for key, space in self.observation_space.spaces.items():
            size = space.shape[0]
            layout.append((key, start, start + size))
            start += size
        template = np.zeros((n, start), np.float32)
        for key, a, b in layout:
            src = p.get(key, static.get(key))
            if src is not None:
                template[:, a:b] = src
        self._layout = layout
        self._slices = {key: slice(a, b) for key, a, b in layout}
        self._template = template

    def _observation(self) -> dict:
        i = self._k if self._k < self._n_plan else self._n_plan
        buf = self._template[i].copy()
        sl = self._slices
        buf[sl["features"]] = self._s.reshape(-1)
        buf[sl["achieved_goal"]] = buf[sl["features"]]
        if self._vis is not self._all_visible:
            buf[sl["visible"]] = self._vis
        if self.M:
            key = self._lines_key
            if self.is_unified:
                buf[sl[key]] = self._conic_obs(self._lines).reshape(-1)
            else:
                lo, hi = self._bounds["lines"]
                buf[sl[key]] = np.clip(self._lines.reshape(-1), lo, hi)
        return {key: buf[a:b] for key, a, b in self._layout}

    def _ground_truth(self) -> dict:
        wMc = self.robot.wMc
        R = wMc[:3, :3]
        cMw = self._eye4.copy()
        cMw[:3, :3] = R.T
        cMw[:3, 3] = -(wMc[:3, 3] @ R)
        gt = {"wMc": wMc.copy(), "cMo": cMw if self._wMo_is_identity else cMw @ self.wMo, "K": self.camera.K.copy(), "depths": self._depths.copy(),
              "cdMo": self._cdMo.copy(), "d_star": self._d_star}
        if isinstance(self.robot, Arm):
            gt["q"] = self.robot.q.copy()
        return gt

    def _reset_info(self) -> dict:
        ep = self._episode
        info = {
            "assumed_camera": ep["assumed"],
            "d_star_hat": float(ep["d_star_hat"]),
            "action_scale": self.action_scale.copy(),
            "dt": self.dt,
            "plan_duration": self.plan_duration,
            "n_points": self.N,
            "on_plane": self.target.on_plane.copy(),
            "motion": ep["motion"],
            "ground_truth": self._ground_truth(),
        }
        return info

    def step(self, action):
        if self._k is None:
            raise RuntimeError("call reset() before step()" if not self._closed else "the env is closed")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,) (the normalised twist [v; w]), got {np.shape(action)}")
        # Plain floats: six numbers are cheaper to check and clip one by one than through numpy.
        twist = []
        for x, scale in zip(a.tolist(), self._scale_list):
            if not math.isfinite(x):
                raise ValueError(f"action has NaN or inf values: {a.tolist()}; it must be finite (it is clipped to [-1, 1])")
            twist.append((1.0 if x > 1.0 else -1.0 if x < -1.0 else x) * scale)
        reason = self.robot.apply_twist(twist, self.dt)
        self._k += 1
        wMc = self.robot.wMc
        t = wMc[:3, 3]
        i = self._k if self._k < self._n_plan else self._n_plan
        fast = self._pinhole_step(wMc, i) if self._fast_pinhole else None
        if fast is not None:
            self._s, zmin, dd_ref, dd_des = fast
            self._vis, all_in, lines_ok = self._all_visible, True, True
            tracking_px, error_px = math.sqrt(dd_ref), math.sqrt(dd_des)
        else:
            tracking_px, error_px, zmin, all_in, lines_ok = self._general_step(wMc, i)
        return self._finish_step(reason, t, zmin, all_in and lines_ok, tracking_px, error_px)

    def _pinhole_step(self, wMc, i):
        """The common case in plain floats: every point in front and inside the image, no noise.

        For N <= 9 points, a loop over floats beats a dozen numpy calls on (N, 2) arrays. Returns
        ``(features (N, 2), min depth, max squared distance to s*(t), to s*(1))``, or None when a
        point is behind the camera or outside the image (the numpy path handles visibility).
        """
        (r00, r01, r02, tx), (r10, r11, r12, ty), (r20, r21, r22, tz), _ = wMc.tolist()
        fx, sk, cx, fy, cy, u_hi, v_hi = self._intrinsics_list
        ref, des = self._ref_rows[i], self._desired_row
        uv, depths = [], []
        zmin, dd_ref, dd_des, j = math.inf, 0.0, 0.0, 0
        for x, y, z in self._Xw_list:
            dx, dy, dz = x - tx, y - ty, z - tz
            Z = r02 * dx + r12 * dy + r22 * dz
            if Z <= 1e-9:
                return None
            xn, yn = (r00 * dx + r10 * dy + r20 * dz) / Z, (r01 * dx + r11 * dy + r21 * dz) / Z
            u, v = fx * xn + sk * yn + cx, fy * yn + cy
            if not (-0.5 <= u <= u_hi and -0.5 <= v <= v_hi):
                return None
            du, dv = u - ref[j], v - ref[j + 1]
            d2 = du * du + dv * dv
            if d2 > dd_ref:
                dd_ref = d2
            du, dv = u - des[j], v - des[j + 1]
            d2 = du * du + dv * dv
            if d2 > dd_des:
                dd_des = d2
            if Z < zmin:
                zmin = Z
            uv.append(u)
            uv.append(v)
            depths.append(Z)
            j += 2
        self._depths = np.array(depths)
        return np.array(uv).reshape(-1, 2), zmin, dd_ref, dd_des

    def _general_step(self, wMc, i):
        """Measurement with numpy: the unified camera, noise, rendering, lines, invisible features."""
        R, t = wMc[:3, :3], wMc[:3, 3]
        P = (self._Xw - t) @ R  # X_c = wRc^T (X_w - t_wc)
        self._P = P
        self._depths = P[:, 2]
        if self.is_unified:
            # Unified model inline: m = (X, Y) / (Z + xi |X|); too_close measures |X|.
            rho = np.sqrt(_sum(P * P, axis=1))
            Dm = P[:, 2] + self._xi * rho
            zmin = float(_min(rho))
            front = float(_min(Dm - 1e-9 * rho)) > 0.0
        else:
            Dm = P[:, 2:3]
            zmin = float(_min(P[:, 2]))
            front = zmin > 1e-9
        if self._fast and front:
            uv = (P[:, :2] / (Dm[:, None] if self.is_unified else Dm)) @ self._K2T + self._c
            all_in = bool(_max(np.abs(uv - self._mid) - self._half, axis=None) <= 0.0)
            vis = self._all_visible if all_in else self._project(P)[1]
        else:
            uv, vis, _ = self._measure(wMc, self._noise, P)
            all_in = bool(vis.all())
        self._s = uv if all_in else np.where(vis[:, None], uv, self._s)
        self._vis = vis
        lines_ok = True
        if self.M:
            self._lines = self._measure_lines(wMc)
            self._last_lines = self._lines
            lines_ok = bool(self._lines_visible(wMc).all()) if self._detector is None else bool(self._detected_lines[1].all())

        # Squared feature distances to the reference s*(t) (row 0) and to the desired image (row 1).
        D = self._s - self._targets[i]
        D *= D
        dd_max = _max(_sum(D, axis=2), axis=1).tolist()
        return math.sqrt(dd_max[0]), math.sqrt(dd_max[1]), zmin, all_in, lines_ok

    def _finish_step(self, reason, t, zmin, all_visible, tracking_px, error_px):
        if reason is None:
            reason = self._check_failure(t, zmin, all_visible)
        if reason is None:
            if error_px <= self.success_tol_px:
                self._settle += 1
                if self._settle >= self.settle_steps:
                    reason = "success"
            else:
                self._settle = 0
        self._termination = reason
        terminated = reason is not None
        truncated = not terminated and self._k >= self.max_episode_steps

        info = {
            "termination": reason,
            "tracking_error_px": tracking_px,
            "error_px": error_px,
            "is_success": reason == "success",
            "ground_truth": self._ground_truth(),
        }
        obs = self._observation()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def _check_failure(self, t_wc, dmin, all_visible):
        # The camera housing against the board, in the object frame.
        c_o = t_wc if self._wMo_is_identity else (t_wc - self.wMo[:3, 3]) @ self.wMo[:3, :3]
        if self._housing_hits_board(c_o) or self.robot.collides():
            return "collision"
        if dmin < self.min_depth:
            return "too_close"
        if not all_visible and not self.allow_feature_loss:
            return "feature_lost"
        return None

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Vectorised reward ``-reward_scale * mean_i |s_i - g_i|`` over the last axis ``(..., 2N)``.

        The goal-conditioned convention (SB3's HER): ``achieved_goal`` is the
        current features and ``desired_goal`` the reference ``s*(t)``
        (``reward="tracking"``) or the desired image ``s*(1)`` (``"goal"``),
        both in the observation. With ``info`` (a dict, or a sequence of dicts
        with one per row) the success bonus or the failure penalty of
        ``info["termination"]`` is added. :meth:`step` computes its reward with
        this very function on the float32 observation, so the two agree exactly.
        """
        # The per-feature distances are summed in feature order, with plain floats for one row and
        # column by column for a batch: the same IEEE operations in the same order, so a batch row
        # equals the single-row reward bit for bit (SB3's check_env asserts it).
        k = -self.reward_scale / self.N
        if np.ndim(achieved_goal) == 1:
            a, g = np.asarray(achieved_goal).tolist(), np.asarray(desired_goal).tolist()
            if len(a) != 2 * self.N or len(g) != 2 * self.N:
                raise ValueError(f"achieved_goal and desired_goal must hold 2N = {2 * self.N} values")
            total = 0.0
            for i in range(0, 2 * self.N, 2):
                du, dv = a[i] - g[i], a[i + 1] - g[i + 1]
                total += math.sqrt(du * du + dv * dv)
            r = total * k
        else:
            d = np.subtract(achieved_goal, desired_goal, dtype=np.float64)
            d = d.reshape(d.shape[:-1] + (self.N, 2))
            d *= d
            dist = np.sqrt(d[..., 0] + d[..., 1])
            total = dist[..., 0].copy()
            for i in range(1, self.N):
                total += dist[..., i]
            r = total * k
        if info is None:
            return r
        if isinstance(info, dict):
            return r + self._bonus(info.get("termination"))
        bonus = np.array([self._bonus(i.get("termination")) for i in info], dtype=np.float64)
        return r + bonus.reshape(np.shape(r))

    def _bonus(self, termination) -> float:
        if termination is None:
            return 0.0
        return self.success_bonus if termination == "success" else -self.failure_penalty

    # -- read-only views for tests and tools (float64, no copy) ---------------------------

    @property
    def current_features(self) -> np.ndarray:
        """(N, 2) float64 current features (what ``obs["features"]`` rounds to float32)."""
        return self._s

    @property
    def current_reference(self) -> np.ndarray:
        """(N, 2) float64 planned s*(t) at the current step."""
        return self._ref[min(self._k, self._n_plan)]

    @property
    def path(self):
        """The episode's planned :class:`~vs_env.planning.ImagePath`."""
        return self._episode["path"]

    # -- rendering and lifecycle ---------------------------------------------------------

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from vs_env.sim.rendering import annotate, look_at, render_camera

        W, H = self.camera.width, self.camera.height
        wMc = self.robot.wMc
        if self.is_unified:
            cam_img = self._sketch_unified_image(wMc)  # PyBullet cannot render a catadioptric image
        else:
            cam_img = render_camera(self.camera_sim, self.camera.K, W, H, wMc)
        traj = self._ref[:: max(1, self._n_plan // 50)]
        k = min(self._k, self._n_plan)
        img = annotate(cam_img, self._s, self._ref[k], self._desired, traj, self._vis)
        if "camera_marker" not in self.sim.bodies:
            self.sim.create_box("camera_marker", (0.02, 0.015, 0.01), wMc, rgba=(0.1, 0.1, 0.1, 1.0), collision=False)
        else:
            self.sim.set_base_pose("camera_marker", wMc)
        centre = self.wMo[:3, 3]
        eye = centre + np.array([0.9, -0.9, 0.8]) if isinstance(self.robot, Arm) else centre + np.array([0.7, -0.7, 0.9])
        ext_K = np.array([[0.9 * W, 0.0, W / 2 - 0.5], [0.0, 0.9 * W, H / 2 - 0.5], [0.0, 0.0, 1.0]])
        ext = render_camera(self.sim, ext_K, W, H, look_at(eye, centre + np.array([0.0, 0.0, 0.2])))
        return np.concatenate([img, ext], axis=1)

    def _sketch_unified_image(self, wMc) -> np.ndarray:
        """A drawn stand-in for the catadioptric image: the board's outline (sampled, projected with the
        unified model, so straight edges bend), the bars as conic arcs and the discs in their colours."""
        import cv2

        from vs_env.sim.targets import BOARD_HALF

        W, H = self.camera.width, self.camera.height
        img = np.full((H, W, 3), 60, np.uint8)
        s = np.linspace(-1.0, 1.0, 41) * BOARD_HALF
        edges = [np.stack([s, np.full_like(s, y), np.zeros_like(s)], axis=1) for y in (-BOARD_HALF, BOARD_HALF)]
        edges += [np.stack([np.full_like(s, x), s, np.zeros_like(s)], axis=1) for x in (-BOARD_HALF, BOARD_HALF)]
        edges += [A + np.linspace(0.0, 1.0, 21)[:, None] * (B - A) for A, B in self.target.line_ends]
        colours = [(200, 200, 200)] * 4 + [tuple(int(255 * c) for c in rgba[:3]) for rgba in self.target.rgba[self.N:]]
        for pts, colour in zip(edges, colours):
            uv, vis = self.camera.project_masked(self._object_to_camera(wMc, pts))
            for a, b, ok in zip(uv[:-1], uv[1:], vis[:-1] & vis[1:]):
                if ok:
                    cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), colour, 2 if colour != (200, 200, 200) else 1)
        uv, vis = self.camera.project_masked(self._object_to_camera(wMc, self.target.points))
        for (u, v), ok, rgba in zip(uv, vis, self.target.rgba[: self.N]):
            if ok:
                cv2.circle(img, (int(u), int(v)), 3, tuple(int(255 * c) for c in rgba[:3]), -1)
        return img

    def _object_to_camera(self, wMc, X_o) -> np.ndarray:
        X_w = X_o @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        return (X_w - wMc[:3, 3]) @ wMc[:3, :3]

    def close(self):
        """Free the PyBullet client; safe to call twice."""
        for sim in (self.sim, self.camera_sim):
            if sim is not None:
                sim.close()
        self.sim = self.camera_sim = None
        self._closed, self._k = True, None

    # -- pickling: rebuild from the constructor kwargs and replay the episode state ---------

    def __getstate__(self):
        state = {"kwargs": self._init_kwargs, "rng": self.np_random.bit_generator.state if self._np_random is not None else None}
        if self._k is not None:
            ep = {k: v for k, v in self._episode.items() if k != "path"}
            state["episode"] = ep
            state["progress"] = {
                "k": self._k, "settle": self._settle, "termination": self._termination, "s": self._s.copy(),
                "vis": self._vis.copy(), "wMc": self.robot.wMc.copy(),
                "q": self.robot.q.copy() if isinstance(self.robot, Arm) else None,
                "lines": self._lines.copy() if self.M else None,
            }
        return state

    def __setstate__(self, state):
        self.__init__(**state["kwargs"])
        if state["rng"] is not None:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = state["rng"]
            self._np_random = rng
        if "episode" in state:
            ep = dict(state["episode"])
            line_kw = {}
            if self.M:
                line_kw = ({"initial_conics": ep["l0"], "desired_conics": ep["ld"]} if self.is_unified
                           else {"initial_lines": ep["l0"], "desired_lines": ep["ld"]})
            ep["path"] = plan_image_path(ep["s0"], ep["sd"], ep["assumed"], on_plane=self.target.on_plane,
                                         motion=ep["motion"], timing=self.timing, **line_kw)
            self._start_episode(ep)
            pr = state["progress"]
            if isinstance(self.robot, Arm):
                self.robot.set_joints(pr["q"])
            else:
                self.robot.set_pose(pr["wMc"])
            self._k, self._settle, self._termination = pr["k"], pr["settle"], pr["termination"]
            self._s, self._vis = pr["s"], pr["vis"]
            self._P = self._camera_points(self.robot.wMc)
            self._depths = self._P[:, 2]
            if self.M:
                self._lines = self._last_lines = pr["lines"]


def _pose(M, name) -> np.ndarray:
    M = as_matrix(M, (4, 4), name)
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0 or not np.allclose(M[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} must be a rigid transformation (rotation block orthonormal, det +1, last row [0, 0, 0, 1])")
    return M


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _upper(C) -> np.ndarray:
    """(..., 3, 3) symmetric -> (..., 6) upper triangle [c00, c01, c02, c11, c12, c22]."""
    C = np.asarray(C)
    iu = np.triu_indices(3)
    return C[..., iu[0], iu[1]]
