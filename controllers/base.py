"""The agent protocol shared by every controller, and the plumbing of analytic servo laws.

An agent offers

* ``reset(observation, info)``: start an episode; it reads only the reset
  ``info``'s *assumed* quantities (``assumed_camera`` = K-hat, ``d_star_hat``,
  ``action_scale``, ``dt``, ``on_plane``), never ``info["ground_truth"]``;
* ``act(observation) -> action``: the normalised action ``twist / action_scale``
  in the env's ``Box(-1, 1, (6,))``;
* ``predict(observation, state=None, episode_start=None, deterministic=True)``:
  stable-baselines3's signature, so ``evaluate_policy`` serves every agent.

Batches. An observation whose ``features`` has a leading axis, ``(B, 2N)``, is
a batch from a vector env; the action is then ``(B, 6)``. The agent keeps one
episode context per sub-env. ``reset`` accepts three forms of ``info``:

* one dict (single env);
* a gymnasium vector env's dict of arrays (``info["assumed_camera"][i]``); a
  ``"_assumed_camera"`` mask, as gymnasium writes after an autoreset, selects
  which sub-envs start a new episode: the others keep their context, so
  calling ``reset(obs, infos)`` after every vector step is safe;
* a list of dicts, one per sub-env (stable-baselines3's ``VecEnv.reset_infos``).

SB3's ``VecEnv.reset()`` returns observations only. :meth:`Agent.attach` gives the
agent the VecEnv, whose ``reset_infos[i]`` it reads at every ``episode_start[i]``
in :meth:`Agent.predict`. Without ``attach`` (or an explicit ``camera=`` and
``d_star_hat=``), ``predict`` keeps the previous episode's assumed camera.
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras import Camera

from controllers.contexts import ContextStack, EpisodeContext, check_info_batch, split_infos
from controllers.input_layout import InputLayout
from controllers.law_inputs import undistorted

__all__ = ["Agent", "ServoAgent", "EpisodeContext", "ContextStack", "adaptive_gain", "saturate", "split_infos",
           "is_batched", "row_of", "RowByRowAgent"]


def adaptive_gain(err_inf, gain_zero: float, gain_inf: float, slope_zero: float):
    """ViSP's adaptive gain ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf``.

    ``x`` is the infinity norm of the task error (a float, or an array of
    them, one per sub-env); ``l0 = lambda(0)``, ``linf = lambda(inf)`` and
    ``l0' = -lambda'(0)`` (ViSP, ``vpAdaptiveGain``). A large gain near
    convergence removes the slow exponential tail without producing huge
    velocities when the error is large.
    """
    if np.ndim(err_inf):
        if gain_zero == gain_inf:
            return np.full(np.shape(err_inf), float(gain_inf))
        return (gain_zero - gain_inf) * np.exp(-slope_zero * np.asarray(err_inf) / (gain_zero - gain_inf)) + gain_inf
    if gain_zero == gain_inf:
        return float(gain_inf)
    return float((gain_zero - gain_inf) * np.exp(-slope_zero * err_inf / (gain_zero - gain_inf)) + gain_inf)


def saturate(a: np.ndarray) -> np.ndarray:
    """Normalised twists (..., 6) scaled into the action box ``[-1, 1]^6``, each keeping its direction.

    A twist whose largest component ``p = max_k |a_k|`` exceeds 1 becomes
    ``a / p`` (the env would otherwise clip each component, turning the
    direction); the others are divided by 1, exactly themselves. No clip is
    needed after: ``|a_j| <= p`` gives ``|a_j| / p <= 1`` in floating point
    too. The one saturation of the analytic laws and of the residual composition.
    """
    return a / np.fmax(np.abs(a).max(axis=-1, keepdims=True), 1.0)


def _clip_unit(a: np.ndarray) -> np.ndarray:
    # np.clip(a, -1, 1) without its argument handling (several times the cost of the arithmetic for 6 numbers).
    return np.minimum(np.maximum(a, -1.0), 1.0)


def _check_positive(name: str, value, allow_zero: bool = False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        need = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {need}, got {value!r}")
    return v


class Agent:
    """Base of every agent: batching, episode contexts, SB3's ``predict``.

    Subclasses implement :meth:`_act_one` (one sub-env, float64 observation
    dict without batch axis -> normalised (6,) action), or override
    :meth:`_act_batch` to act on the whole batch at once as the servo laws do.
    """

    #: Registry name (set by each controller class).
    name = "agent"
    #: ``act`` takes a batch ``(B, 2N)`` and returns ``(B, 6)`` (see :func:`is_batched`).
    batched = True
    #: The observation layout of the last reset, which every act must match (:mod:`controllers.input_layout`).
    _layout: InputLayout | None = None

    def __init__(self, *, camera: Camera | None = None, d_star_hat: float | None = None):
        if camera is not None and not isinstance(camera, Camera):
            raise ValueError(f"camera must be a vs_env Camera (the assumed K-hat), got {type(camera).__name__}")
        self._override_camera = camera
        self._override_d_star = None if d_star_hat is None else _check_positive("d_star_hat", d_star_hat)
        self._contexts: list[EpisodeContext] = []
        self._stack: ContextStack | None = None
        self._vec_env = None

    # -- protocol ------------------------------------------------------------------

    def reset(self, observation, info) -> None:
        """Start an episode (or, batched, the sub-envs whose info says they restarted).

        The observation's layout is recorded for :meth:`act` to check; sub-envs that keep their
        episode (a vector info's mask) keep its layout, so a partial reset must match it.
        """
        obs, batched = self._as_batch(observation)
        n = len(obs["features"])
        infos = split_infos(info, n)
        if len(self._contexts) != n or self._layout is None or all(inf is not None for inf in infos):
            self._layout = InputLayout(obs)
        else:
            self._layout.check(obs, "reset")
        self._ensure_contexts(n)
        for i, inf in enumerate(infos):
            if inf is not None:
                self._set_context(i, self.context_from_info(inf))

    def act(self, observation) -> np.ndarray:
        """Normalised action(s): (6,) for one observation, (B, 6) for a batch, float32."""
        obs, batched = self._as_batch(observation)
        n = len(obs["features"])
        if len(self._contexts) != n:
            raise ValueError(
                f"the agent holds {len(self._contexts)} episode contexts but got a batch of {n} observations; "
                "call reset(observation, info) (or attach(vec_env) and use predict) first"
            )
        if self._layout is not None:
            self._layout.check(obs)
        actions = self._act_batch(undistorted(obs, self._contexts)).astype(np.float32)
        return actions if batched else actions[0]

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3's policy signature: returns ``(actions, state)``.

        At ``episode_start[i]`` the context of sub-env i restarts: with an
        attached VecEnv (:meth:`attach`) it is rebuilt from ``reset_infos[i]``,
        otherwise the assumed camera of the previous episode (or of the
        constructor) is kept and only the step counter and memory restart.
        The agents are deterministic, so ``deterministic`` is ignored; ``state``
        is passed through (they are not recurrent).
        """
        obs, batched = self._as_batch(observation)
        n = len(obs["features"])
        fresh = len(self._contexts) != n
        self._ensure_contexts(n)
        if episode_start is None:
            starts = np.full(n, fresh)
        else:
            starts = np.asarray(episode_start, bool).reshape(-1)
        if len(starts) != n:
            raise ValueError(f"episode_start has {len(starts)} entries for a batch of {n} observations")
        if fresh or starts.all():
            self._layout = InputLayout(obs)
        infos = getattr(self._vec_env, "reset_infos", None)
        for i in np.flatnonzero(starts):
            if infos is not None and i < len(infos) and infos[i]:
                self._set_context(i, self.context_from_info(infos[i]))
            elif self._contexts[i].camera is not None:
                self._set_context(i, self._restart(self._contexts[i]))
        return self.act(observation), state

    def attach(self, vec_env):
        """Read each sub-env's reset info from ``vec_env.reset_infos`` at episode starts (SB3 VecEnv)."""
        if not hasattr(vec_env, "reset_infos"):
            raise ValueError("attach needs a stable-baselines3 VecEnv (it has reset_infos)")
        self._vec_env = vec_env
        return self

    def context_from_info(self, info: dict) -> EpisodeContext:
        """One sub-env's episode context from its reset info: the assumed values only, validated.

        The constructor's ``camera=`` and ``d_star_hat=`` take precedence over
        the info's ``assumed_camera`` and ``d_star_hat``. Agents that keep more
        of the info (e.g. the plan duration) extend :meth:`_context_from_info`.
        """
        return self._context_from_info(info)

    # -- subclass hooks --------------------------------------------------------------

    def _context_from_info(self, info: dict) -> EpisodeContext:
        camera = self._override_camera if self._override_camera is not None else info.get("assumed_camera")
        if camera is None:
            raise ValueError("the reset info has no 'assumed_camera' and the agent was built without camera=")
        if not isinstance(camera, Camera):
            raise ValueError(f"info['assumed_camera'] must be a vs_env Camera, got {type(camera).__name__}")
        d_star = self._override_d_star if self._override_d_star is not None else info.get("d_star_hat")
        if d_star is None:
            raise ValueError("the reset info has no 'd_star_hat' and the agent was built without d_star_hat=")
        if "action_scale" not in info:
            raise ValueError("the reset info has no 'action_scale': the agent cannot normalise its twist")
        scale = np.asarray(info["action_scale"], dtype=float).reshape(-1)
        if scale.shape != (6,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"info['action_scale'] must be 6 positive finite numbers, got {scale}")
        on_plane = info.get("on_plane")
        return EpisodeContext(
            camera=camera,
            d_star_hat=_check_positive("d_star_hat", d_star),
            action_scale=scale,
            dt=_check_positive("dt", info.get("dt", 0.01)),
            on_plane=None if on_plane is None else np.asarray(on_plane, bool).reshape(-1),
        )

    def _act_one(self, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        raise NotImplementedError

    def _act_batch(self, obs: dict) -> np.ndarray:
        """(B, 6) actions of a batch; by default one :meth:`_act_one` per sub-env."""
        n = len(obs["features"])
        actions = np.empty((n, 6))
        for i in range(n):
            ctx = self._contexts[i]
            actions[i] = self._act_one(ctx, {k: v[i] for k, v in obs.items()})
            ctx.steps += 1
        return actions

    # -- internals -------------------------------------------------------------------

    def _set_context(self, i: int, ctx: EpisodeContext) -> None:
        if self._stack is not None:
            self._stack.set(i, ctx)  # also stores ctx in self._contexts, the stack's own list
        else:
            self._contexts[i] = ctx

    def _context_stack(self) -> ContextStack:
        if self._stack is None:
            self._stack = ContextStack(self._contexts)
        return self._stack

    def _ensure_contexts(self, n: int) -> None:
        if len(self._contexts) != n:
            self._contexts = [self._default_context() for _ in range(n)]
            self._stack = None

    def _default_context(self) -> EpisodeContext:
        return EpisodeContext(camera=self._override_camera, d_star_hat=self._override_d_star)

    def _restart(self, ctx: EpisodeContext) -> EpisodeContext:
        return EpisodeContext(
            camera=ctx.camera, d_star_hat=ctx.d_star_hat, action_scale=ctx.action_scale, dt=ctx.dt, on_plane=ctx.on_plane,
            distortion=ctx.distortion,
        )

    @staticmethod
    def _as_batch(observation) -> tuple[dict, bool]:
        if not isinstance(observation, dict) or "features" not in observation:
            raise ValueError("observation must be the env's Dict observation (with a 'features' entry)")
        feats = np.asarray(observation["features"])
        if feats.ndim not in (1, 2):
            raise ValueError(f"observation['features'] must be (2N,) or (B, 2N), got shape {feats.shape}")
        batched = feats.ndim == 2
        obs = {}
        for k, v in observation.items():
            a = np.asarray(v, dtype=float)
            obs[k] = a if batched else a[None]
        return obs, batched


def is_batched(agent) -> bool:
    """Whether ``agent.act`` takes a batch of observations: its ``batched`` attribute (True for every :class:`Agent`)."""
    return bool(getattr(agent, "batched", False))


def row_of(tree, i: int):
    """Sub-env i's entry of a Gymnasium vector observation or info (nested dicts of arrays); ``_mask`` keys left out."""
    return {k: (row_of(v, i) if isinstance(v, dict) else v[i]) for k, v in tree.items() if not k.startswith("_")}


class RowByRowAgent:
    """A batch of single-episode agents: what runs an agent without a batched ``act`` on a vector env.

    ``make()`` builds one agent per sub-env at the first ``reset``; each gets its own
    row of the observations and of the reset info (all of it, not only the assumed
    values) and acts on its own. The same actions as the agent gives in a single env,
    one Python call per sub-env and step: slower than a batched ``act``.
    """

    batched = True

    def __init__(self, make):
        self._make = make
        self.agents: list = []

    def reset(self, observation, info) -> None:
        n = len(np.asarray(observation["features"]))
        check_info_batch(info, n)
        if len(self.agents) != n:
            self.agents = [self._make() for _ in range(n)]
        started = np.asarray(info.get("_assumed_camera", np.ones(n, bool)), bool).reshape(-1)
        for i in np.flatnonzero(started):
            self.agents[i].reset(row_of(observation, i), row_of(info, i))

    def act(self, observation) -> np.ndarray:
        n = len(np.asarray(observation["features"]))
        if n != len(self.agents):
            raise ValueError(f"reset on a batch of {len(self.agents)}, act got {n}: call reset(observation, info) first")
        return np.stack([np.asarray(a.act(row_of(observation, i)), np.float32) for i, a in enumerate(self.agents)])


class ServoAgent(Agent):
    """Shared gain, saturation and smooth start of the analytic servo laws, over the whole batch at once.

    Parameters
    ----------
    gain : float, default 1.0
        lambda (1/s), the proportional gain. With ``gain_zero`` set it is the
        adaptive gain's value at large errors, ``lambda(inf)``.
    gain_zero : float or None, default None
        ``lambda(0)``: set it to switch on ViSP's adaptive gain
        :func:`adaptive_gain` on the infinity norm of the task error.
    gain_slope : float, default 0.1
        ``-lambda'(0)`` of the adaptive gain, per unit of error (px for IBVS).
    saturate : bool, default True
        Scale the whole twist down so that no normalised component exceeds 1
        (keeps its direction; the env would otherwise clip each component):
        :func:`saturate`.
    smooth_start : float, default 0.0
        mu (1/s) of ViSP's smooth start ``T(t) = T_raw(t) - exp(-mu t) T_raw(0)``,
        which starts the motion from zero velocity; 0 switches it off.
    camera, d_star_hat : optional overrides of the reset info's assumed values.

    A law implements :meth:`twists`: the (B, 6) twists of a batch from the
    stacked contexts, with no loop over the sub-envs where the math allows.
    """

    def __init__(
        self,
        *,
        gain: float = 1.0,
        gain_zero: float | None = None,
        gain_slope: float = 0.1,
        saturate: bool = True,
        smooth_start: float = 0.0,
        camera: Camera | None = None,
        d_star_hat: float | None = None,
    ):
        super().__init__(camera=camera, d_star_hat=d_star_hat)
        self.gain = _check_positive("gain", gain)
        self.gain_zero = None if gain_zero is None else _check_positive("gain_zero", gain_zero)
        self.gain_slope = _check_positive("gain_slope", gain_slope, allow_zero=True)
        self.saturate = bool(saturate)
        self.smooth_start = _check_positive("smooth_start", smooth_start, allow_zero=True)

    def lam(self, err_inf):
        """The gain for a task error of infinity norm ``err_inf`` (a float, or (B,) of them)."""
        if self.gain_zero is None:
            return np.full(np.shape(err_inf), self.gain) if np.ndim(err_inf) else self.gain
        return adaptive_gain(err_inf, self.gain_zero, self.gain, self.gain_slope)

    def _gains(self, e: np.ndarray):
        """lambda per sub-env as a (B, 1) column for the (B, 2N) task errors e (the fixed gain: a float)."""
        if self.gain_zero is None:
            return self.gain
        return adaptive_gain(np.abs(e).max(axis=1), self.gain_zero, self.gain, self.gain_slope)[:, None]

    #: Run the law sub-env by sub-env (set for each subclass below).
    _per_sub_env = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # A law written per sub-env (its most derived definition is twist, not twists) is run
        # sub-env by sub-env, even when it inherits a stacked twists from its base law.
        cls._per_sub_env = next(name == "twist" for k in cls.__mro__ for name in ("twists", "twist") if name in vars(k))

    def twists(self, stack: ContextStack, obs: dict) -> np.ndarray:
        """The camera twists ``[v; w]`` (B, 6) (m/s, rad/s, camera frame) before normalisation.

        ``obs`` holds float64 arrays with a leading batch axis (B, ...). A law
        implements this stacked form, or :meth:`twist` for one sub-env, which
        this default then calls sub-env by sub-env.
        """
        if type(self).twist is ServoAgent.twist:
            raise NotImplementedError(f"{type(self).__name__} implements neither twists nor twist")
        return self._twists_one_by_one(stack, obs)

    def twist(self, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        """One sub-env's twist (6,) from its context and unbatched observation (the law on a batch of one)."""
        return self.twist_by(type(self).twists, ctx, obs)

    def twist_by(self, twists, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        """One sub-env's twist (6,) by the stacked law ``twists`` (an unbound method, e.g. ``PlannedIBVS.twists``:
        a subclass's per-sub-env law may fall back on a base law without being dispatched back to its own)."""
        one = {k: np.asarray(v, dtype=float)[None] for k, v in obs.items()}
        stack = ContextStack([ctx])
        stack.steps[0] = ctx.steps  # the episode's acts so far: a stacked law reads its clock from the stack
        return twists(self, stack, one)[0]

    def _twists_one_by_one(self, stack: ContextStack, obs: dict) -> np.ndarray:
        T = np.empty((len(stack), 6))
        for i, ctx in enumerate(stack.contexts):
            ctx.steps = int(stack.steps[i])  # what a per-sub-env law reads as this episode's acts so far
            T[i] = self.twist(ctx, {k: v[i] for k, v in obs.items()})
        return T

    def _act_batch(self, obs: dict) -> np.ndarray:
        stack = self._context_stack()
        if not stack.all_ready:
            raise ValueError(
                "the agent has no episode context (assumed camera, d_star_hat, action_scale): "
                "call reset(observation, info) first, or attach(vec_env) before predict"
            )
        T = self._twists_one_by_one(stack, obs) if self._per_sub_env else self.twists(stack, obs)
        if self.smooth_start > 0.0:
            new = ~stack.has_first
            stack.first_twist[new] = T[new]
            stack.has_first[new] = True
            T = T - np.exp(-self.smooth_start * stack.steps * stack.dt)[:, None] * stack.first_twist
        stack.steps += 1
        a = T / stack.action_scale
        return saturate(a) if self.saturate else _clip_unit(a)
