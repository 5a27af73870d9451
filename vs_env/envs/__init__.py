"""The Gymnasium environment and its scenario sampler."""

from vs_env.envs.scenarios import ScenarioConfig
from vs_env.envs.servo_env import TERMINATIONS, VisualServoEnv

__all__ = ["VisualServoEnv", "ScenarioConfig", "TERMINATIONS"]
