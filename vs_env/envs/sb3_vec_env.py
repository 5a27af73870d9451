"""A stable-baselines3 ``VecEnv`` over the native vector env, for training on thousands of cameras.

``make_sb3_vec_env("vs_env/FreeCamera-v1", num_envs=256, seed=0)`` gives SB3 what it expects:
same-step resets (the vector env runs with ``autoreset_mode="same_step"``), the ending
observation in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` when
the time limit (not a termination) ended the episode, and ``reset_infos[i]`` (the sub-env's
reset info: assumed camera, d-hat*, ...) refreshed whenever sub-env i restarts, so that the
analytic agents' ``predict`` (``agent.attach(venv)``) sees every new episode.
``env_method("reset", indices=...)`` restarts each indexed sub-env once (one masked reset of the
batch, as SB3's ``DummyVecEnv`` resets each indexed env); any other method of the shared vector env
is called once and its answer given to every index.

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
        """A method of the sub-envs. They are one object, so a method is called ONCE and its answer given to
        every index (not once per index); ``"reset"`` restarts exactly the indexed sub-envs, once each
        (:meth:`_reset_indices`, which a subclass that restarts rows provides; otherwise it is refused)."""
        rows = self._indices(indices)
        if method_name == "reset":
            if not hasattr(self, "_reset_indices"):
                raise ValueError(f"{type(self).__name__} cannot reset single sub-envs through env_method('reset'); "
                                 "call reset() to restart the whole batch")
            return self._reset_indices(rows, *method_args, **method_kwargs)
        value = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [value for _ in rows]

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
        seed = None if seeds[0] is None else list(seeds)  # checked by the vector env (integers, not rounded)
        options = getattr(self, "_options", [{}] * self.num_envs)
        obs, info = self.venv.reset(seed=seed, options={"episodes": [dict(o or {}) for o in options]})
        self._reset_seeds()
        self._reset_options()
        self._store_reset_infos(info, np.ones(self.num_envs, bool))
        return obs

    def _reset_indices(self, rows, seed=None, options=None) -> list:
        """``env_method("reset", indices=rows, seed=..., options=...)``: one masked reset of the vector env that
        restarts each of ``rows`` once, as SB3's ``DummyVecEnv`` calls each sub-env's ``reset(seed, options)``
        (every indexed sub-env gets the same ``seed`` and ``options``). Returns ``[(obs_i, info_i), ...]``; the
        observation SB3 holds from its last ``step``/``reset`` is the caller's to replace, as with ``DummyVecEnv``."""
        mask = np.zeros(self.num_envs, bool)
        mask[rows] = True
        seeds = None if seed is None else [seed if m else None for m in mask]
        obs, info = self.venv.reset(seed=seeds, options={"reset_mask": mask,
                                                         "episodes": [dict(options or {})] * self.num_envs})
        self._store_reset_infos(info, mask)
        return [({k: v[i] for k, v in obs.items()}, dict(self.reset_infos[i])) for i in rows]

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


#: What make_sb3_vec_env fixes for SB3 (a caller may repeat these values, and is refused any other).
_FIXED = {"autoreset_mode": "same_step", "vectorization_mode": "vector_entry_point"}


def make_sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None, **env_kwargs) -> SB3VectorEnv:
    """A stable-baselines3 ``VecEnv`` over ``num_envs`` sub-envs of ``env_id``'s native vector env.

    Sub-env i is seeded with ``seed + i`` at the first reset (as SB3's ``VecEnv.seed`` does); ``seed`` is an
    integer in [0, 2**32). ``autoreset_mode`` and ``vectorization_mode`` are fixed to SB3's convention
    (``"same_step"``, ``"vector_entry_point"``): passing those values is accepted, any other is refused.
    ``ground_truth`` (default False) is passed on, though SB3's infos never carry it.
    """
    import gymnasium as gym

    import vs_env
    from vs_env._checks import as_seed

    if env_id not in vs_env.VECTOR_ENV_IDS:
        raise ValueError(f"{env_id!r} has no native vector env; valid: {', '.join(vs_env.VECTOR_ENV_IDS)}")
    for name, value in _FIXED.items():
        given = env_kwargs.pop(name, value)
        if given != value:
            raise ValueError(f"make_sb3_vec_env runs the vector env with {name}={value!r} (stable-baselines3's "
                             f"convention), got {name}={given!r}; for another {name} use "
                             "gymnasium.make_vec(env_id, vectorization_mode='vector_entry_point', ...)")
    if seed is not None:
        seed = as_seed(seed)
    env_kwargs.setdefault("ground_truth", False)
    venv = gym.make_vec(env_id, num_envs=num_envs, **_FIXED, **env_kwargs)
    out = SB3VectorEnv(venv)
    if seed is not None:
        out.seed(seed)
    return out
