"""A stable-baselines3 ``VecEnv`` over the native vector env, for training on thousands of cameras.

``make_sb3_vec_env("vs_env/FreeCamera-v1", num_envs=256, seed=0)`` gives SB3 what it expects:
same-step resets (the vector env runs with ``autoreset_mode="same_step"``), the ending
observation in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` when
the time limit (not a termination) ended the episode, and ``reset_infos[i]`` (the sub-env's
reset info: assumed camera, d-hat*, ...) refreshed whenever sub-env i restarts, so that the
analytic agents' ``predict`` (``agent.attach(venv)``) sees every new episode.

The per-step infos carry ``termination``, ``is_success``, ``error_px`` and ``tracking_error_px``
(SB3's ``Monitor``-free success logging reads ``is_success``); ground truth is left out to keep
the step cheap.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

__all__ = ["SB3VectorEnv", "NativeVecEnv", "make_sb3_vec_env"]

_STEP_KEYS = ("termination", "is_success", "error_px", "tracking_error_px")


class NativeVecEnv(VecEnv):
    """SB3's attribute protocol for a ``VecEnv`` whose sub-envs are one object (``venv``, a native vector env).

    ``get_attr`` reads :meth:`_attr_owner` (the vector env; a wrapper may answer itself), the
    same value for every index; ``set_attr`` is refused, since the sub-envs share their settings.
    """

    def _attr_owner(self):
        return self.venv

    def _indices(self, indices):
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name, indices=None):
        value = getattr(self._attr_owner(), attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        raise ValueError(f"the sub-envs of a native vector env share their settings; cannot set {attr_name!r} per index")

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        method = getattr(self.venv, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]


class SB3VectorEnv(NativeVecEnv):
    """stable-baselines3's ``VecEnv`` interface on a :class:`~vs_env.envs.vector_env.VisualServoVectorEnv`."""

    def __init__(self, venv):
        from gymnasium.vector import AutoresetMode

        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError("SB3VectorEnv needs a vector env built with autoreset_mode='same_step'")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions = None
        self.reset_infos = [{} for _ in range(self.num_envs)]

    def reset(self):
        seeds = getattr(self, "_seeds", [None] * self.num_envs)
        seed = None if seeds[0] is None else [int(s) for s in seeds]
        options = getattr(self, "_options", [{}] * self.num_envs)
        obs, info = self.venv.reset(seed=seed, options={"episodes": [dict(o or {}) for o in options]})
        self._reset_seeds()
        self._reset_options()
        self._store_reset_infos(info, np.ones(self.num_envs, bool))
        return obs

    def _store_reset_infos(self, info, mask) -> None:
        from vs_env.envs.episodes import RESET_KEYS

        for i in np.flatnonzero(mask):
            self.reset_infos[i] = {k: info[k][i] for k in RESET_KEYS if k in info}

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos = [{k: info[k][i] for k in _STEP_KEYS} for i in range(self.num_envs)]
        if dones.any():
            final_obs, final_info = info["final_obs"], info["final_info"]
            for i in np.flatnonzero(dones):
                infos[i] = {k: final_info[k][i] for k in _STEP_KEYS}
                infos[i]["terminal_observation"] = {k: v[i] for k, v in final_obs.items()}
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            self._store_reset_infos(info, dones)
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()


def make_sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None, **env_kwargs) -> SB3VectorEnv:
    """A stable-baselines3 ``VecEnv`` over ``num_envs`` sub-envs of ``env_id``'s native vector env.

    Sub-env i is seeded with ``seed + i`` at the first reset (as SB3's ``VecEnv.seed`` does).
    """
    import gymnasium as gym

    import vs_env

    if env_id not in vs_env.VECTOR_ENV_IDS:
        raise ValueError(f"{env_id!r} has no native vector env; valid: {', '.join(vs_env.VECTOR_ENV_IDS)}")
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode="same_step",
                        ground_truth=False, **env_kwargs)
    out = SB3VectorEnv(venv)
    if seed is not None:
        out.seed(seed)
    return out
