"""The env's settings: one frozen dataclass, validated once, shared by the single and the vector env.

Every keyword of :class:`~vs_env.envs.servo_env.VisualServoEnv` is a field of
:class:`EnvConfig`; the registered ids differ only in the values they pass
(``vs_env/__init__.py``). Derived quantities (the episode length in steps, the
settle steps, the action scale) are properties, so that a config never holds
two values that could disagree.

Settings:

robot : "xarm6" (default) | "panda" | "free" (kinematic free-flying camera, the fast backend).
camera : "pinhole" (default) | "unified" (central catadioptric).
K : (3, 3) true intrinsics; default from ``fov_deg`` and the image size (:func:`~vs_env.envs.config.make_camera`).
fov_deg : vertical field of view of the default K: 60° pinhole, 120° unified.
width, height : image size, default 640x480.  xi : mirror parameter of the unified camera (default 0.8).
target : "square4" (default) | "plane8" | "nonplanar9" | "lines4".
features : "analytic" (projection + optional noise, default) | "rendered" (a rendered camera image + blob detection,
    :mod:`vs_env.perception.sensors`; for the unified camera the discs' centres and the bars' great circles are found
    on the sphere).
renderer : what draws the camera's image: "pybullet" (-v0 to -v2 default: TinyRenderer, for the unified camera a cube
    map remapped through the model) | "planar" (-v3: :class:`~vs_env.sim.planar_renderer.PlanarSceneRenderer`, the
    exact ray-plane renderer of the planar scene, batched in the vector env; docs/rendering.md). The external
    ``rgb_array`` view (with the arm) is TinyRenderer's either way.
observation : "features" (default: the ``Dict`` of :mod:`vs_env.envs.observation`) | "pixels" (the same ``Dict``
    with the camera image added: ``"image"`` and ``"desired_image"``, uint8 ``Box(0, 255, (h, w, 3))``, drawn by the
    planar renderer; needs ``renderer="planar"``).
image_size : ``(width, height)`` of the pixel observation's images (default (84, 84)); None: the camera's size.
image_supersample : rays per pixel side of the pixel observation's images (default 2, a box filter; 1 point-samples).
distortion : OpenCV's ``(k1, k2, p1, p2, k3)`` of the TRUE pinhole camera (default None: none; docs/math.md §Ray-plane
    rendering and lens distortion): the features, the rendered images and the measured initial and desired images
    are in distorted pixels.
distortion_hat : the ASSUMED camera's ``(k1, k2, p1, p2, k3)`` (default None: the true ``distortion``, a calibrated
    lens; zeros: the agent ignores the distortion). A wrong estimate is a calibration error, as K-hat is: the plan is
    computed on the images undistorted with it (:mod:`vs_env.envs.episodes`), and the agents undistort with it.
control : "kinematic" (default) | "dynamic" (velocity motors + stepSimulation; arms only).
dt : control period (s), default 0.01.  plan_duration : T (s) of the reference, default 4.
max_episode_steps : the env's own step limit, default ``round(1.5 T / dt)`` (600). ``gymnasium.make(id,
    max_episode_steps=n)`` consumes the name (a ``TimeLimit`` that can only shorten episodes); to lengthen
    them use ``time_limit`` (seconds), which passes through.
noise_px : std of Gaussian pixel noise on every measured feature (default 0).
reward : "tracking" (-v0 default) | "goal" | "progress" (-v1 default); reward_scale (per px; 0.01, -v1 0.1);
    success_bonus, failure_penalty (10, 10): see :mod:`vs_env.envs.task`.
success_tol_px : default 1 px; settle_time : default 0.1 s.
motion : "general" (default) | "rotation" | "translation": the planner's motion, and the sampler draws matching scenarios.
timing : "min_acceleration" (default) | "min_energy".
v_max, w_max : action scale, default 0.25 m/s and 1.5 rad/s.  min_depth : ``too_close`` threshold (m), 0.1.
calibration_error, depth_error : defaults of the reset options (0 and 1).
allow_feature_loss : a lost feature keeps its last value (``visible`` = 0) instead of ending the episode.
scenario : :class:`~vs_env.envs.scenarios.ScenarioConfig` or a dict of its fields.  max_tries : draws (200).
plan_failure : "redraw" (-v0: a scenario the planner refuses under K-hat is replaced by the next draw) |
    "fallback" (-v1: the episode starts anyway, with the held-desired reference and ``info["plan_ok"] = False``).
reference_limits : plan the reference with :func:`~vs_env.planning.constraints.plan_within_limits` (default
    False): every planned point stays ``VISIBILITY_MARGIN_PX`` inside the image (a retreat along the optical axis)
    and the plan's camera twist within ``v_max``/``w_max`` (time-scaling: the episode's ``plan_duration``, in the
    reset info, may then exceed the setting, and without ``time_limit``/``max_episode_steps`` the episode lasts 1.5
    times it). Pinhole camera, point targets.
arm_model : "pybullet" (-v0, -v1 default) | "numpy" (-v2): the arm's kinematics and collisions. "pybullet": PyBullet's
    forward kinematics, Jacobian and contact query (:class:`~vs_env.sim.robots.Arm`). "numpy": the batched numpy
    model (:class:`~vs_env.sim.arm_batch.ArmBatch`: the same URDF kinematics, link capsules against the table
    and the board), one model for the single env (one row) and the vector env; with ``control="dynamic"`` PyBullet's
    motors move the arm and the capsules check it. Ignored by the free camera.
joint_limits : keep the arm's planned path within its joint limits and ``sigma_min >= 2 singular_threshold``
    (default False; ``arm_model="numpy"``): see docs/environment.md, "Joint-aware plans".
render_mode : None | "rgb_array".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from vs_env._checks import as_bool, as_float, as_int, as_matrix, check_choice
from vs_env.cameras import PinholeCamera, UnifiedCamera, fov_intrinsics
from vs_env.geometry.distortion import as_distortion
from vs_env.envs.options import calibration_error_vector
from vs_env.envs.scenarios import ScenarioConfig
from vs_env.planning.timing import TIMING_LAWS
from vs_env.sim.robots import ROBOTS
from vs_env.geometry.se3 import make_pose
from vs_env.sim.targets import BOARD_THICKNESS, TARGETS

__all__ = ["EnvConfig", "REWARDS", "PLAN_FAILURES", "RENDERERS", "OBSERVATIONS", "make_camera", "assumed_distortion", "target_pose", "ARM_TARGET_POSITION"]

#: Reward modes (:mod:`vs_env.envs.task`).
REWARDS = ("tracking", "goal", "progress")
#: What a reset does when the plan fails under the assumed camera (:mod:`vs_env.envs.scenarios`).
PLAN_FAILURES = ("redraw", "fallback")
#: What draws the camera image (``renderer``) and what an observation holds (``observation``).
RENDERERS = ("pybullet", "planar")
OBSERVATIONS = ("features", "pixels")
#: Default vertical fields of view (deg) of the default K.
DEFAULT_FOV_DEG = {"pinhole": 60.0, "unified": 120.0}


@dataclass(frozen=True)
class EnvConfig:
    """Settings of a visual-servoing env (every field documented in ``VisualServoEnv``)."""

    robot: str = "xarm6"
    camera: str = "pinhole"
    K: np.ndarray | None = None
    fov_deg: float | None = None
    width: int = 640
    height: int = 480
    xi: float = 0.8
    target: str = "square4"
    features: str = "analytic"
    control: str = "kinematic"
    dt: float = 0.01
    plan_duration: float = 4.0
    max_episode_steps: int | None = None
    time_limit: float | None = None
    noise_px: float = 0.0
    reward: str = "tracking"
    reward_scale: float = 0.01
    success_bonus: float = 10.0
    failure_penalty: float = 10.0
    success_tol_px: float = 1.0
    settle_time: float = 0.1
    motion: str = "general"
    timing: str = "min_acceleration"
    v_max: float = 0.25
    w_max: float = 1.5
    min_depth: float = 0.1
    calibration_error: object = 0.0
    depth_error: float = 1.0
    allow_feature_loss: bool = False
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    max_tries: int = 200
    plan_failure: str = "redraw"
    reference_limits: bool = False
    arm_model: str = "pybullet"
    joint_limits: bool = False
    renderer: str = "pybullet"
    observation: str = "features"
    image_size: tuple | None = (84, 84)
    image_supersample: int = 2
    distortion: object = None
    distortion_hat: object = None

    @classmethod
    def from_kwargs(cls, **kwargs) -> "EnvConfig":
        """Validate keyword settings; an unknown or bad one is a ``ValueError`` naming it."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ValueError(f"unknown env kwargs {unknown}; valid: {sorted(names)}")
        scenario = kwargs.get("scenario")
        if not isinstance(scenario, ScenarioConfig):
            if scenario is not None and not isinstance(scenario, dict):
                raise ValueError(f"scenario must be a ScenarioConfig or a dict of its fields, got {scenario!r}")
            kwargs["scenario"] = ScenarioConfig.from_dict(scenario or {})
        cfg = cls(**kwargs)
        cfg._validate()
        return cfg

    def _validate(self) -> None:
        """Parse every field with the typed layer (:mod:`vs_env._checks`), store it in its one type, refuse conflicts."""
        def put(name, value):
            object.__setattr__(self, name, value)

        for name, choices in (("robot", ROBOTS), ("camera", ("pinhole", "unified")), ("target", TARGETS),
                              ("features", ("analytic", "rendered")), ("control", ("kinematic", "dynamic")),
                              ("reward", REWARDS), ("motion", ("general", "rotation", "translation")),
                              ("timing", tuple(TIMING_LAWS)), ("plan_failure", PLAN_FAILURES),
                              ("arm_model", ("pybullet", "numpy")), ("renderer", RENDERERS),
                              ("observation", OBSERVATIONS)):
            check_choice(getattr(self, name), choices, name)
        for name in ("width", "height"):
            put(name, as_int(getattr(self, name), name, lo=1))
        if self.K is not None:
            put("K", as_matrix(self.K, (3, 3), "K"))
        if self.fov_deg is not None:
            put("fov_deg", as_float(self.fov_deg, "fov_deg", lo=0.0, hi=180.0, lo_open=True, hi_open=True))
        put("xi", as_float(self.xi, "xi", lo=0.0, hi=1.0))
        for name in ("dt", "plan_duration", "v_max", "w_max", "min_depth", "success_tol_px", "depth_error"):
            put(name, as_float(getattr(self, name), name, lo=0.0, lo_open=True))
        for name in ("noise_px", "settle_time", "reward_scale", "success_bonus", "failure_penalty"):
            put(name, as_float(getattr(self, name), name, lo=0.0))
        for name in ("allow_feature_loss", "reference_limits", "joint_limits"):
            put(name, as_bool(getattr(self, name), name))
        put("max_tries", as_int(self.max_tries, "max_tries", lo=1))
        self._validate_images()
        put("calibration_error", calibration_error_vector(self.calibration_error, "calibration_error"))
        if self.max_episode_steps is not None:
            put("max_episode_steps", as_int(self.max_episode_steps, "max_episode_steps", lo=1))
        if self.time_limit is not None:
            put("time_limit", as_float(self.time_limit, "time_limit", lo=0.0, lo_open=True))
        if self.time_limit is not None and self.max_episode_steps is not None:
            raise ValueError(f"time_limit ({self.time_limit} s) and max_episode_steps ({self.max_episode_steps}) both set "
                             "the episode's length; give one of them")
        if self.plan_duration < 2 * self.dt:
            raise ValueError(f"dt = {self.dt} s must be at most half of plan_duration = {self.plan_duration} s: the "
                             "reference needs at least two steps to be tracked")
        seconds = self.time_limit if self.time_limit is not None else 1.5 * self.plan_duration
        if self.max_episode_steps is None and round(seconds / self.dt) < 1:
            raise ValueError(f"the episode ({seconds} s) must last at least one step of dt = {self.dt} s")
        if self.joint_limits and (self.robot == "free" or self.arm_model != "numpy"):
            raise ValueError("joint_limits=True checks the plan through the numpy arm model's IK: it needs an arm "
                             f"with arm_model='numpy' (the -v2 ids), got robot={self.robot!r}, arm_model={self.arm_model!r}")
        if self.joint_limits and (self.camera != "pinhole" or self.target == "lines4" or self.reference_limits):
            raise ValueError("joint_limits=True chooses among rigid variants of a pinhole plan of points: it takes "
                             "camera='pinhole', a point target (square4, plane8, nonplanar9) and reference_limits=False")
        if self.robot == "free" and self.control == "dynamic":
            raise ValueError("control='dynamic' needs an arm; the free-flying camera is kinematic")
        if self.camera == "unified" and self.target == "nonplanar9":
            raise ValueError(
                "target='nonplanar9' plans with the 3-point virtual plane (a fundamental matrix), which the "
                "catadioptric planner does not offer; with camera='unified' use square4, plane8 or lines4"
            )
        if self.reference_limits and (self.camera != "pinhole" or self.target == "lines4"):
            raise ValueError("reference_limits=True plans with plan_within_limits, which takes a pinhole camera and "
                             "point targets (square4, plane8, nonplanar9)")

    def _validate_images(self) -> None:
        """The renderer, the pixel observation and the lens distortion (their fields and their conflicts)."""
        def put(name, value):
            object.__setattr__(self, name, value)

        if self.image_size is not None:
            size = self.image_size
            if isinstance(size, (str, bytes)) or np.ndim(size) != 1 or len(size) != 2:
                raise ValueError(f"image_size must be (width, height) or None (the camera's size), got {size!r}")
            put("image_size", (as_int(size[0], "image_size[0]", lo=1), as_int(size[1], "image_size[1]", lo=1)))
        put("image_supersample", as_int(self.image_supersample, "image_supersample", lo=1, hi=8))
        put("distortion", as_distortion(self.distortion, "distortion"))
        if self.distortion_hat is not None:
            # Explicit zeros are kept as zeros: "the agent assumes no distortion", unlike None ("the true one").
            d_hat = as_distortion(self.distortion_hat, "distortion_hat")
            put("distortion_hat", np.zeros(5) if d_hat is None else d_hat)
        if self.observation == "pixels" and self.renderer != "planar":
            raise ValueError("observation='pixels' draws its images with the planar renderer: it needs renderer='planar' "
                             "(the -v3 ids)")
        distorted = self.distortion is not None or (self.distortion_hat is not None and self.distortion_hat.any())
        if distorted:
            if self.camera != "pinhole":
                raise ValueError("distortion and distortion_hat are the pinhole camera's radial-tangential model; "
                                 f"camera={self.camera!r} takes none")
            if self.target == "lines4":
                raise ValueError("a distorted camera images lines as curves: distortion needs a point target "
                                 "(square4, plane8, nonplanar9)")
            if self.reference_limits or self.joint_limits:
                raise ValueError("reference_limits and joint_limits plan with the undistorted camera: they take no distortion")
            if self.features == "rendered" and self.renderer != "planar":
                raise ValueError("TinyRenderer draws no lens distortion: rendered features with distortion need "
                                 "renderer='planar'")

    # -- derived ---------------------------------------------------------------------------

    @property
    def episode_steps(self) -> int:
        """The env's own time limit in steps: ``max_episode_steps``, else ``time_limit/dt``
        (default ``1.5 plan_duration/dt``)."""
        if self.max_episode_steps is not None:
            return int(self.max_episode_steps)
        seconds = 1.5 * self.plan_duration if self.time_limit is None else self.time_limit
        steps = int(round(seconds / self.dt))
        if steps < 1:
            raise ValueError(f"the episode must last at least one step of dt = {self.dt} s, got {seconds} s")
        return steps

    @property
    def settle_steps(self) -> int:
        return max(1, int(round(self.settle_time / self.dt)))

    @property
    def plan_steps(self) -> int:
        """Steps of the planned reference: ``ceil(T/dt)`` (the rounding guard keeps T/dt = 400 at 400)."""
        return int(math.ceil(self.plan_duration / self.dt - 1e-9))

    @property
    def action_scale(self) -> np.ndarray:
        return np.array([self.v_max] * 3 + [self.w_max] * 3, dtype=np.float64)

    @property
    def is_unified(self) -> bool:
        return self.camera == "unified"


#: Where the target sits for the arms: on the table, in front of the base (world frame, m).
ARM_TARGET_POSITION = (0.40, 0.0, BOARD_THICKNESS)


def target_pose(cfg: EnvConfig) -> np.ndarray:
    """wMo: the free camera flies around a target at the world origin; the arms see it on the table."""
    return np.eye(4) if cfg.robot == "free" else make_pose(np.eye(3), ARM_TARGET_POSITION)


def make_camera(cfg: EnvConfig):
    """The TRUE camera of the env.

    Default K: square pixels, principal point at the image centre, and the focal
    length that puts a ray at ``fov/2`` from the axis on the image border:
    ``f = (H/2)/tan(fov/2)`` for the pinhole camera and
    ``f = (H/2)(cos(fov/2) + xi)/sin(fov/2)`` for the unified one (a ray at angle a
    images at radius ``f sin a/(cos a + xi)``).
    """
    width, height = cfg.width, cfg.height
    K = cfg.K
    if K is None:
        fov = DEFAULT_FOV_DEG[cfg.camera] if cfg.fov_deg is None else float(cfg.fov_deg)
        K = fov_intrinsics(fov, width, height)
        if cfg.is_unified:
            half = np.radians(fov) / 2.0
            K = K.copy()
            K[0, 0] = K[1, 1] = 0.5 * height * (np.cos(half) + cfg.xi) / np.sin(half)
    if cfg.is_unified:
        return UnifiedCamera(K, cfg.xi, width, height)
    return PinholeCamera(K, width, height, cfg.distortion)


def assumed_distortion(cfg: EnvConfig):
    """The assumed camera's distortion: ``distortion_hat``, or the true one when it is None (None: no distortion)."""
    d = cfg.distortion if cfg.distortion_hat is None else cfg.distortion_hat
    return None if d is None or not np.any(d) else d

