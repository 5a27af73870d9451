"""What an agent knows about each sub-env's episode: one context per sub-env, and their stacked arrays.

:class:`EpisodeContext` holds one sub-env's assumed values (K-hat, d-hat*,
action scale, dt, on-plane mask) and the memory of agents that act per
sub-env. :class:`ContextStack` lays the contexts of a batch out as arrays
(B, ...), so that a servo law computes every sub-env's twist in one stacked
numpy call; it also holds the per-sub-env step counters and the smooth
start's first twist. :func:`split_infos` reads the three forms of reset info
(one dict, a gymnasium vector env's dict of arrays, SB3's list of dicts).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vs_env.cameras import Camera

__all__ = ["ASSUMED_KEYS", "EpisodeContext", "ContextStack", "split_infos", "info_batch_size", "check_info_batch"]

#: Keys of the reset info an agent may read. ``ground_truth`` is deliberately absent.
ASSUMED_KEYS = ("assumed_camera", "d_star_hat", "action_scale", "dt", "plan_duration", "on_plane")


@dataclass
class EpisodeContext:
    """What one sub-env's agent knows for the current episode (assumed values only)."""

    camera: Camera | None = None
    d_star_hat: float | None = None
    action_scale: np.ndarray | None = None
    dt: float = 0.01
    on_plane: np.ndarray | None = None
    #: Acts so far in this episode, for agents that act sub-env by sub-env (the
    #: servo laws, which act on the whole batch at once, count in ContextStack.steps).
    steps: int = 0
    #: Agent-specific memory (e.g. PBVS's previous plane normal, a policy's held output).
    memory: dict = field(default_factory=dict)
    #: The assumed lens distortion ``(k1, k2, p1, p2, k3)`` (None: none). A distorted assumed camera is split at
    #: construction: ``camera`` becomes its undistorted twin (K-hat alone), and the agent works on the ideal
    #: pixels :func:`controllers.law_inputs.undistorted` makes of each observation with this model.
    distortion: np.ndarray | None = None

    def __post_init__(self):
        d = getattr(self.camera, "distortion", None)
        if d is not None:
            self.distortion, self.camera = d, self.camera.with_distortion(None)

    @property
    def ready(self) -> bool:
        """The context holds the assumed values a servo law needs."""
        return self.camera is not None and self.d_star_hat is not None and self.action_scale is not None


class ContextStack:
    """The contexts of B sub-envs as arrays, rebuilt row by row when a sub-env starts an episode.

    Attributes (row i is sub-env i): ``K``, ``K_inv`` (B, 3, 3) of the assumed
    camera; ``xi`` (B,) its mirror parameter (0 for a pinhole camera);
    ``pinhole`` (B,) bool, True where the assumed camera is a pinhole one
    (xi = 0); ``d_star_hat`` (B,); ``action_scale`` (B, 6); ``dt`` (B,); ``ready`` (B,) bool; ``steps``
    (B,) acts since the episode start; ``first_twist`` (B, 6) and
    ``has_first`` (B,) for the smooth start. ``contexts`` is the list itself.
    """

    def __init__(self, contexts: list[EpisodeContext]):
        n = len(contexts)
        self.contexts = contexts
        self.K = np.zeros((n, 3, 3))
        self.K_inv = np.zeros((n, 3, 3))
        self.pinhole = np.zeros(n, bool)
        self.xi = np.zeros(n)
        self.d_star_hat = np.ones(n)
        self.action_scale = np.ones((n, 6))
        self.dt = np.zeros(n)
        self.ready = np.zeros(n, bool)
        self.steps = np.zeros(n, np.int64)
        self.first_twist = np.zeros((n, 6))
        self.has_first = np.zeros(n, bool)
        #: Rows whose assumed camera has lens distortion (their observations are undistorted first).
        self.distorted = np.zeros(n, bool)
        self._all = None
        for i, ctx in enumerate(contexts):
            self.set(i, ctx)

    def __len__(self) -> int:
        return len(self.contexts)

    @property
    def all_ready(self) -> bool:
        """Every sub-env has the assumed values a servo law needs (cached until a row changes)."""
        if self._all is None:
            self._all = (bool(self.ready.all()), bool(self.pinhole.all()))
        return self._all[0]

    @property
    def all_pinhole(self) -> bool:
        """Every sub-env's assumed camera is a pinhole one (cached until a row changes)."""
        self.all_ready  # noqa: B018  (fills the cache)
        return self._all[1]

    def set(self, i: int, ctx: EpisodeContext) -> None:
        """Sub-env i starts an episode with context ``ctx``: its row is rewritten and its counters restart."""
        self.contexts[i] = ctx
        self._all = None
        self.ready[i] = ctx.ready
        if ctx.camera is not None:
            self.K[i], self.K_inv[i] = ctx.camera.K, ctx.camera.K_inv
            self.xi[i] = getattr(ctx.camera, "xi", 0.0)
            self.pinhole[i] = self.xi[i] == 0.0
        if ctx.d_star_hat is not None:
            self.d_star_hat[i] = ctx.d_star_hat
        if ctx.action_scale is not None:
            self.action_scale[i] = ctx.action_scale
        self.dt[i] = ctx.dt
        self.distorted[i] = ctx.distortion is not None
        self.steps[i] = 0
        self.has_first[i] = False
        self.first_twist[i] = 0.0


def split_infos(info, n: int) -> list[dict | None]:
    """Per-sub-env reset infos from any of the three forms (see :mod:`controllers.base`).

    Entry i is None when sub-env i does not start a new episode.
    """
    if isinstance(info, (list, tuple)):
        if len(info) != n:
            raise ValueError(f"got {len(info)} infos for a batch of {n} observations")
        return [dict(i) if i is not None else None for i in info]
    if not isinstance(info, dict):
        raise ValueError(f"info must be a dict or a list of dicts, got {type(info).__name__}")
    if n == 0:
        return []
    batched = n > 1 or _looks_batched(info)
    if not batched:
        return [info]
    if "assumed_camera" in info and not _looks_batched(info):
        raise ValueError(
            f"a batch of {n} observations needs one reset info per sub-env: a vector env's dict of arrays "
            "or a list of dicts, not a single env's info"
        )
    check_info_batch(info, n)
    out: list[dict | None] = []
    started = np.asarray(info.get("_assumed_camera", np.ones(n, bool)), bool).reshape(-1)
    for i in range(n):
        if not started[i]:
            out.append(None)
            continue
        out.append({k: info[k][i] for k in ASSUMED_KEYS if k in info})
    return out


def info_batch_size(info) -> int | None:
    """The number of sub-envs a reset info describes: a list's length, a vector env info's array length, else None.

    A vector env's info (``assumed_camera`` an object array) has one row per sub-env in every
    assumed entry and in the ``_assumed_camera`` mask; entries of differing lengths are refused.
    """
    if isinstance(info, (list, tuple)):
        return len(info)
    if not isinstance(info, dict) or not _looks_batched(info):
        return None
    sizes = {k: len(info[k]) for k in (*ASSUMED_KEYS, "_assumed_camera") if k in info and np.ndim(info[k]) > 0}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"the vector reset info's entries have different lengths: {sizes}")
    return sizes["assumed_camera"]


def check_info_batch(info, n: int) -> None:
    """Refuse a reset info that describes another number of sub-envs than the observation batch ``n``."""
    m = info_batch_size(info)
    if m is not None and m != n:
        raise ValueError(f"the reset info is a vector env's info for {m} sub-envs, but the observation is a batch of {n} "
                         "(a single env's observation counts as a batch of 1): pass the info of the same reset")


def _looks_batched(info: dict) -> bool:
    cam = info.get("assumed_camera")
    return isinstance(cam, np.ndarray) and cam.dtype == object
