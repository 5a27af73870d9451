"""Tracking the planned image trajectories with IBVS (Mezouar & Chaumette, Section 8.1).

The task ``e = L-hat^+ (s(t) - s*(t))`` (eq. 28) decays exponentially,
``e' = -lambda e``, when the camera twist is

    T_c = -lambda L-hat^+ (s - s*(t)) + L-hat^+ ds*/dt,

with ``L-hat = L(s*(t), Z-hat*(t))`` and ``Z-hat*(t) = d-hat* rho-hat*(t)``
(Section 8.1, with MATH.md's corrected depth ratios). The env's observation
carries everything: ``reference`` is s*(t), ``reference_velocity`` is ds*/dt in
pixels per second (the plan's ``(1/T) ds*/d(t/T)``, MATH.md), and
``reference_depth`` is ``d-hat* rho-hat_i(t)``. The feed-forward term moves the
camera along the plan; the feedback term corrects the drift caused by a wrong
K-hat or d-hat*.

The interaction matrix comes from the assumed camera model
(``camera.interaction_matrix``), so the law is the same for the pinhole and the
unified (catadioptric) camera. For the latter the planned points may pass
behind the camera plane (Z <= 0), where a depth does not fix the point; the
env's ``reference_distance`` (``d-hat* |X_i(t)|/d*``) does, and is used when
present.
"""

from __future__ import annotations

import numpy as np

from controllers.base import EpisodeContext, ServoAgent
from controllers.ibvs import interaction_matrix, is_central_catadioptric, pinv, point_features, reference_depths, visible_mask

__all__ = ["PlannedIBVS"]


class PlannedIBVS(ServoAgent):
    """The seed's tracking law ``T_c = -lambda L-hat^+ (s - s*(t)) + L-hat^+ ds*/dt``.

    Parameters
    ----------
    feedforward : bool, default True
        Include the ``L-hat^+ ds*/dt`` term. Without it the law lags the plan
        by about ``|ds*/dt| / lambda`` pixels (useful only to show why the term
        is there).
    gain, gain_zero, gain_slope, saturate, smooth_start, camera, d_star_hat :
        see :class:`~controllers.base.ServoAgent`. The gain acts on the
        tracking error ``s - s*(t)``.

    After the plan's end the reference stays at the desired features with zero
    velocity, and the law is IBVS with L-hat at the desired features and the
    planned final depths. Points whose ``visible`` flag is 0 are left out.
    """

    name = "planned-ibvs"

    def __init__(self, *, feedforward: bool = True, **kwargs):
        super().__init__(**kwargs)
        self.feedforward = bool(feedforward)

    def twist(self, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        s = point_features(obs, "features")
        n = len(s)
        s_ref = point_features(obs, "reference", n)
        ds_ref = point_features(obs, "reference_velocity", n)
        Z_ref = reference_depths(obs, n)
        vis = visible_mask(obs, n)
        if not vis.any():
            return np.zeros(6)
        if is_central_catadioptric(ctx.camera) and "reference_distance" in obs:
            dist = reference_depths(obs, n, "reference_distance")
            L = interaction_matrix(ctx.camera, s_ref[vis], distance=dist[vis])
        else:
            L = interaction_matrix(ctx.camera, s_ref[vis], Z_ref[vis])
        L_pinv = pinv(L)
        e = (s[vis] - s_ref[vis]).reshape(-1)
        T = -self.lam(float(np.max(np.abs(e)))) * (L_pinv @ e)
        if self.feedforward:
            T = T + L_pinv @ ds_ref[vis].reshape(-1)
        return T
