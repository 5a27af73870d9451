"""Moved: the reset side of both shells is :mod:`vs_env.envs.episodes` (this name stays for old imports)."""

from vs_env.envs.episodes import RESET_KEYS

__all__ = ["RESET_KEYS"]
