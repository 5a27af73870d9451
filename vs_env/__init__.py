"""vs-env: visual-servoing Gymnasium environments with closed-form planned image-space references.

Importing ``vs_env`` registers the environment ids with Gymnasium. They differ
only in the keyword settings of :class:`vs_env.envs.servo_env.VisualServoEnv`;
``ENV_IDS`` lists them so that tests parametrise over every id.

* ``-v0``: the first release's behaviour, kept bit for bit: the ``"tracking"`` reward
  (``-0.01`` per px of distance to the reference, which makes quitting pay a learner),
  and scenarios redrawn when the planner refuses the images under K-hat.
* ``-v1``: the ``"progress"`` reward (potential-based shaping on the goal error, which
  quitting cannot beat; :mod:`vs_env.envs.task`), and scenarios drawn from the true
  geometry alone: when the plan fails under K-hat the episode starts anyway with the
  held-desired reference and ``info["plan_ok"] = False`` (``plan_failure="fallback"``).

* ``-v2``: the ``-v1`` settings, and every id has the native vector entry point: the single env and
  the vector env run one set of rules (:mod:`vs_env.envs.core`). ``FreeCamera-v2`` equals ``-v1``
  in results. The arms' ``-v2`` ids run on the numpy arm model (``arm_model="numpy"``: its forward
  kinematics and Jacobian, and link capsules instead of PyBullet's contacts) in both shells, so their
  results differ from ``-v1`` at rounding level and where the capsules and PyBullet's hulls disagree.

* ``-v3``: the ``-v2`` settings with the planar renderer (``renderer="planar"``,
  :class:`vs_env.sim.planar_renderer.PlanarSceneRenderer`): ``features="rendered"`` and ``observation="pixels"``
  draw the camera's planar scene by ray-plane intersection, and the vector env renders its whole batch
  (docs/rendering.md). With analytic features and feature observations ``-v3`` equals ``-v2``.

``gymnasium.make_vec("vs_env/FreeCamera-v2", num_envs=B, vectorization_mode="vector_entry_point")``
(and ``-v0``, ``-v1``) gives the numpy-batched :class:`vs_env.envs.vector_env.VisualServoVectorEnv`.
"""

__version__ = "0.2.0"

import gymnasium as _gym

_ROBOT_CAMERA = {
    "EyeInHand": {"robot": "xarm6", "camera": "pinhole"},
    "FreeCamera": {"robot": "free", "camera": "pinhole"},
    "OmniEyeInHand": {"robot": "xarm6", "camera": "unified"},
}
#: What each id version changes from the env's own defaults.
_VERSIONS = {
    0: {},
    1: {"reward": "progress", "reward_scale": 0.1, "plan_failure": "fallback"},
    # -v2: the -v1 settings, every id with the native vector entry point (one set of rules, vs_env.envs.core).
    # FreeCamera-v2 equals -v1 in results (arm_model means nothing to it); the arms' -v2 run on the numpy arm model
    # (its kinematics and link capsules) in both shells.
    2: {"reward": "progress", "reward_scale": 0.1, "plan_failure": "fallback", "arm_model": "numpy"},
    # -v3: the -v2 settings with the planar renderer (renderer="planar"): rendered features and pixel observations,
    # in the single and the vector env. Analytic features give -v2's results.
    3: {"reward": "progress", "reward_scale": 0.1, "plan_failure": "fallback", "arm_model": "numpy", "renderer": "planar"},
}

#: id -> constructor kwargs of VisualServoEnv.
_ENV_CONFIGS = {
    f"vs_env/{name}-v{v}": {**kwargs, **changes} for v, changes in _VERSIONS.items() for name, kwargs in _ROBOT_CAMERA.items()
}

ENV_IDS = tuple(_ENV_CONFIGS)
#: The ids whose ``vector_entry_point`` runs (FreeCamera every version; every id from -v2 on, the arms on
#: ``vs_env.sim.arm_batch``).
VECTOR_ENV_IDS = tuple(i for i in ENV_IDS if "FreeCamera" in i or int(i.rsplit("-v", 1)[1]) >= 2)
#: The ids registered with a ``vector_entry_point`` (FreeCamera every version; every id from -v2 on).
_VECTOR_ENTRY_IDS = VECTOR_ENV_IDS

for _env_id, _kwargs in _ENV_CONFIGS.items():
    if _env_id not in _gym.registry:
        # Truncation is the env's own (max_episode_steps kwarg), so no TimeLimit wrapper here.
        _gym.register(
            id=_env_id,
            entry_point="vs_env.envs.servo_env:VisualServoEnv",
            vector_entry_point="vs_env.envs.vector_env:VisualServoVectorEnv" if _env_id in _VECTOR_ENTRY_IDS else None,
            kwargs=dict(_kwargs),
        )


def make_sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None, **env_kwargs):
    """A stable-baselines3 ``VecEnv`` over the native vector env (:func:`vs_env.envs.sb3_vec_env.make_sb3_vec_env`)."""
    from vs_env.envs.sb3_vec_env import make_sb3_vec_env as make

    return make(env_id, num_envs, seed=seed, **env_kwargs)
