"""The Gymnasium environment, composed of named parts (see :mod:`vs_env.envs.servo_env`)."""

from vs_env.envs.config import EnvConfig
from vs_env.envs.scenarios import ScenarioConfig
from vs_env.envs.servo_env import TERMINATIONS, VisualServoEnv

__all__ = ["VisualServoEnv", "EnvConfig", "ScenarioConfig", "TERMINATIONS"]
