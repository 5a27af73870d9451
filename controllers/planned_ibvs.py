"""Tracking the planned image trajectories with IBVS (Mezouar & Chaumette, Section 8.1).

The task ``e = L-hat^+ (s(t) - s*(t))`` (eq. 28) decays exponentially,
``e' = -lambda e``, when the camera twist is

    T_c = -lambda L-hat^+ (s - s*(t)) + L-hat^+ ds*/dt,

with ``L-hat = L(s*(t), Z-hat*(t))`` and ``Z-hat*(t) = d-hat* rho-hat*(t)``
(Section 8.1, with the corrected depth ratios of docs/math.md §Image
trajectories of points). The env's observation carries everything:
``reference`` is s*(t), ``reference_velocity`` is ds*/dt in pixels per second
(the plan's ``(1/T) ds*/d(t/T)``, docs/math.md §Interaction matrix and
control), and ``reference_depth`` is ``d-hat* rho-hat_i(t)``. The feed-forward term moves the
camera along the plan; the feedback term corrects the drift caused by a wrong
K-hat or d-hat*.

The interaction matrix comes from the assumed camera model
(``camera.interaction_matrix``), so the law is the same for the pinhole and the
unified (catadioptric) camera. For the latter the planned points may pass
behind the camera plane (Z <= 0), where a depth does not fix the point; the
env's ``reference_distance`` (``d-hat* |X_i(t)|/d*``) does, and is used when
present.

A batch of sub-envs is one stacked L-hat and one stacked pseudo-inverse per
visibility pattern (one when every point is seen), with no loop over the
sub-envs for pinhole assumed cameras.
"""

from __future__ import annotations

import numpy as np

from controllers.base import ServoAgent
from controllers.contexts import ContextStack
from controllers.law_inputs import depths, interaction_matrices, pinv, points, take, visibility_groups, visible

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

    def twists(self, stack: ContextStack, obs: dict) -> np.ndarray:
        s = points(obs, "features")
        B, n = s.shape[:2]
        s_ref = points(obs, "reference", n)
        ds_ref = points(obs, "reference_velocity", n)
        Z_ref = depths(obs, n)
        vis = visible(obs, n)
        dist = None
        if not stack.all_pinhole and "reference_distance" in obs:
            dist = depths(obs, n, "reference_distance")
        T = np.zeros((B, 6))  # stays zero where no point is visible
        for rows, cols in visibility_groups(vis):
            sg, sg_ref = take(s, rows, cols), take(s_ref, rows, cols)
            b, m = sg.shape[:2]
            if m == 0:
                continue  # nothing visible: zero twist
            L_pinv = pinv(interaction_matrices(stack, rows, sg_ref, take(Z_ref, rows, cols), take(dist, rows, cols)))
            e = (sg - sg_ref).reshape(b, 2 * m)
            Tg = -self._gains(e) * np.matmul(L_pinv, e[..., None])[..., 0]
            if self.feedforward:
                Tg = Tg + np.matmul(L_pinv, take(ds_ref, rows, cols).reshape(b, 2 * m, 1))[..., 0]
            if rows is None:
                return Tg
            T[rows] = Tg
        return T
