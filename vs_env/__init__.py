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

``gymnasium.make_vec("vs_env/FreeCamera-v1", num_envs=B, vectorization_mode="vector_entry_point")``
(and ``-v0``) gives the numpy-batched :class:`vs_env.envs.vector_env.VisualServoVectorEnv`.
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
}

#: id -> constructor kwargs of VisualServoEnv.
_ENV_CONFIGS = {
    f"vs_env/{name}-v{v}": {**kwargs, **changes} for v, changes in _VERSIONS.items() for name, kwargs in _ROBOT_CAMERA.items()
}

ENV_IDS = tuple(_ENV_CONFIGS)
#: The ids with a native vector env (``vectorization_mode="vector_entry_point"``).
VECTOR_ENV_IDS = tuple(i for i in ENV_IDS if "FreeCamera" in i)

for _env_id, _kwargs in _ENV_CONFIGS.items():
    if _env_id not in _gym.registry:
        # Truncation is the env's own (max_episode_steps kwarg), so no TimeLimit wrapper here.
        _gym.register(
            id=_env_id,
            entry_point="vs_env.envs.servo_env:VisualServoEnv",
            vector_entry_point="vs_env.envs.vector_env:VisualServoVectorEnv" if _env_id in VECTOR_ENV_IDS else None,
            kwargs=dict(_kwargs),
        )


def make_sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None, **env_kwargs):
    """A stable-baselines3 ``VecEnv`` over the native vector env (:func:`vs_env.envs.sb3_vec_env.make_sb3_vec_env`)."""
    from vs_env.envs.sb3_vec_env import make_sb3_vec_env as make

    return make(env_id, num_envs, seed=seed, **env_kwargs)
