"""Classic image-based visual servoing: ``T_c = -lambda L-hat^+ (s - s*)``.

The features are the pixels of N points, the interaction matrix is the pixel
one, ``L_px = K_2x2 L(K^-1 x, Z)`` (MATH.md, "Interaction matrix and control":
the seed's L is for normalised coordinates; using it on pixel errors scales
the gain by about f), taken from the *assumed* camera model, so the same code
serves the pinhole and the unified camera. Where L-hat is evaluated is the
variant (Chaumette & Hutchinson, "Visual servo control I", 2006, Section IV):

=================  ====================================================
``ibvs``           ``L(s, Z-hat)``, current features
``ibvs-desired``   ``L(s*, Z-hat)``, desired features
``ibvs-mean``      ``(L(s, Z-hat) + L(s*, Z-hat)) / 2`` (Malis's mean)
=================  ====================================================

MATH.md records what they do on pure rolls about the optical axis (square
target at 1 m, lambda = 1): at the current features the camera retreats
4.9 / 11 / 24 m at 160 / 170 / 175° and never converges at 180°; at the
desired features it crashes into the target; the mean converges up to 175°
and stalls at 180°, where the mean matrix loses its roll column.
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import check_choice

from controllers.base import EpisodeContext, ServoAgent

__all__ = ["IBVS", "IBVSDesired", "IBVSMean", "pinv", "point_features", "visible_mask", "interaction_matrix"]

#: Singular values below this fraction of the largest are dropped by :func:`pinv`:
#: a degenerate L-hat (e.g. the mean matrix at a 180° roll, which has a zero
#: column) must not turn noise into an unbounded twist.
PINV_RTOL = 1e-6

EVALUATIONS = ("current", "desired", "mean")
DEPTHS = ("d_star", "reference")


def pinv(L: np.ndarray) -> np.ndarray:
    """Moore-Penrose pseudo-inverse with singular values below ``PINV_RTOL * s_max`` dropped."""
    return np.linalg.pinv(L, rtol=PINV_RTOL)


def point_features(obs: dict, key: str, n: int | None = None) -> np.ndarray:
    """An observation entry ``[u0, v0, u1, v1, ...]`` as (N, 2) float64 pixels, validated."""
    if key not in obs:
        raise ValueError(f"the observation has no {key!r} entry; the controller needs it")
    a = np.asarray(obs[key], dtype=float).reshape(-1)
    if len(a) % 2 or (n is not None and len(a) != 2 * n):
        want = "an even length" if n is None else f"length {2 * n}"
        raise ValueError(f"observation[{key!r}] must be (2N,) pixels with {want}, got length {len(a)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"observation[{key!r}] has NaN or inf values; every feature must be measured")
    return a.reshape(-1, 2)


def visible_mask(obs: dict, n: int) -> np.ndarray:
    """(N,) bool from the observation's ``visible`` entry (all visible when absent)."""
    if "visible" not in obs:
        return np.ones(n, bool)
    vis = np.asarray(obs["visible"], dtype=float).reshape(-1)
    if vis.shape != (n,):
        raise ValueError(f"observation['visible'] must hold one flag per point ({n}), got shape {vis.shape}")
    return vis > 0.5


def reference_depths(obs: dict, n: int, key: str = "reference_depth") -> np.ndarray:
    """(N,) planned depths ``d-hat* rho-hat_i(t)`` (or distances) from the observation, validated."""
    if key not in obs:
        raise ValueError(f"the observation has no {key!r} entry; the controller needs it")
    Z = np.asarray(obs[key], dtype=float).reshape(-1)
    if Z.shape != (n,) or not np.all(np.isfinite(Z)):
        raise ValueError(f"observation[{key!r}] must be {n} finite values, got {Z}")
    return Z


def is_central_catadioptric(camera) -> bool:
    return getattr(camera, "xi", 0.0) != 0.0


def interaction_matrix(camera, uv, Z=None, distance=None) -> np.ndarray:
    """The assumed camera's pixel interaction matrix at depths Z, or at distances |X| (unified camera).

    A catadioptric camera sees points with Z <= 0, where a depth does not fix
    the point (``Z = 0`` on the camera plane, and the sign of Z must match the
    ray); the distance ``|X|`` always does, so it is preferred when given.
    """
    if distance is not None and is_central_catadioptric(camera):
        return camera.interaction_matrix(uv, distance=distance)
    return camera.interaction_matrix(uv, Z)


class IBVS(ServoAgent):
    """Classic IBVS, ``T_c = -lambda L-hat^+ (s - s*)``, L-hat at the current features.

    Parameters
    ----------
    evaluation : {"current", "desired", "mean"}, default "current"
        Where L-hat is evaluated (the registered names ``ibvs``,
        ``ibvs-desired``, ``ibvs-mean`` fix it).
    depth : {"d_star", "reference"}, default "d_star"
        Point depths in L-hat: ``"d_star"`` takes d-hat* for every point, the
        usual choice when nothing else is known; ``"reference"`` takes the
        observation's planned depths ``d-hat* rho-hat_i(t)`` (at the desired
        features from the plan's end, i.e. estimated ``Z*_i``). With a unified
        (catadioptric) assumed camera, the distances ``|X_i|`` take the place
        of the depths: d-hat*, or the observation's ``reference_distance``.
    gain, gain_zero, gain_slope, saturate, smooth_start, camera, d_star_hat :
        see :class:`~controllers.base.ServoAgent`.

    Points whose ``visible`` flag is 0 are left out of the error and of L-hat;
    with no visible point the twist is zero.
    """

    name = "ibvs"

    def __init__(self, *, evaluation: str = "current", depth: str = "d_star", **kwargs):
        super().__init__(**kwargs)
        self.evaluation = check_choice(evaluation, EVALUATIONS, "interaction-matrix evaluation")
        self.depth = check_choice(depth, DEPTHS, "depth source")

    def _L(self, ctx: EpisodeContext, obs: dict, uv: np.ndarray, vis: np.ndarray) -> np.ndarray:
        n = len(vis)
        if is_central_catadioptric(ctx.camera):
            # The unified camera's points may lie at Z <= 0: give it distances |X| (d-hat* when unknown).
            dist = reference_depths(obs, n, "reference_distance") if self.depth == "reference" else np.full(n, ctx.d_star_hat)
            return interaction_matrix(ctx.camera, uv, distance=dist[vis])
        Z = reference_depths(obs, n) if self.depth == "reference" else np.full(n, ctx.d_star_hat)
        return interaction_matrix(ctx.camera, uv, Z[vis])

    def twist(self, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        s = point_features(obs, "features")
        n = len(s)
        s_star = point_features(obs, "desired", n)
        vis = visible_mask(obs, n)
        if not vis.any():
            return np.zeros(6)
        s, s_star = s[vis], s_star[vis]
        if self.evaluation == "current":
            L = self._L(ctx, obs, s, vis)
        elif self.evaluation == "desired":
            L = self._L(ctx, obs, s_star, vis)
        else:
            L = 0.5 * (self._L(ctx, obs, s, vis) + self._L(ctx, obs, s_star, vis))
        e = (s - s_star).reshape(-1)
        return -self.lam(float(np.max(np.abs(e)))) * (pinv(L) @ e)


class IBVSDesired(IBVS):
    """IBVS with L-hat at the desired features (``ibvs-desired``); see :class:`IBVS`."""

    name = "ibvs-desired"

    def __init__(self, *, evaluation: str = "desired", **kwargs):
        super().__init__(evaluation=evaluation, **kwargs)


class IBVSMean(IBVS):
    """IBVS with the mean of the current and desired L-hat (``ibvs-mean``); see :class:`IBVS`."""

    name = "ibvs-mean"

    def __init__(self, *, evaluation: str = "mean", **kwargs):
        super().__init__(evaluation=evaluation, **kwargs)
