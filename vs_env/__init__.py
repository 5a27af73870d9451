"""vs-env: visual-servoing Gymnasium environments with closed-form planned image-space references.

Importing ``vs_env`` registers the environment ids (``vs_env/EyeInHand-v0``,
``vs_env/FreeCamera-v0``, ``vs_env/OmniEyeInHand-v0``) with Gymnasium. They
differ only in the constructor kwargs of
:class:`vs_env.envs.servo_env.VisualServoEnv`; ``ENV_IDS`` lists them so that
tests parametrise over every id.
"""

__version__ = "0.1.0"

import gymnasium as _gym

#: id -> constructor kwargs of VisualServoEnv.
_ENV_CONFIGS = {
    "vs_env/EyeInHand-v0": {"robot": "xarm6", "camera": "pinhole"},
    "vs_env/FreeCamera-v0": {"robot": "free", "camera": "pinhole"},
    "vs_env/OmniEyeInHand-v0": {"robot": "xarm6", "camera": "unified"},
}

ENV_IDS = tuple(_ENV_CONFIGS)

for _env_id, _kwargs in _ENV_CONFIGS.items():
    if _env_id not in _gym.registry:
        # Truncation is the env's own (max_episode_steps kwarg), so no TimeLimit wrapper here.
        _gym.register(id=_env_id, entry_point="vs_env.envs.servo_env:VisualServoEnv", kwargs=dict(_kwargs))
