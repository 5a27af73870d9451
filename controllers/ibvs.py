"""Classic image-based visual servoing: ``T_c = -lambda L-hat^+ (s - s*)``.

The features are the pixels of N points, the interaction matrix is the pixel
one, ``L_px = K_2x2 L(K^-1 x, Z)`` (docs/math.md §Interaction matrix and control:
the seed's L is for normalised coordinates; using it on pixel errors scales
the gain by about f), taken from the *assumed* camera model, so the same code
serves the pinhole and the unified camera. Where L-hat is evaluated is the
variant (Chaumette & Hutchinson, "Visual servo control I", 2006, Section IV):

=================  ====================================================
``ibvs``           ``L(s, Z-hat)``, current features
``ibvs-desired``   ``L(s*, Z-hat)``, desired features
``ibvs-mean``      ``(L(s, Z-hat) + L(s*, Z-hat)) / 2`` (Malis's mean)
=================  ====================================================

The same section records what they do on pure rolls about the optical axis
(square target at 1 m, lambda = 1): at the current features the camera retreats
4.9 / 11 / 24 m at 160 / 170 / 175° and never converges at 180°; at the
desired features it crashes into the target; the mean converges up to 175°
and stalls at 180°, where the mean matrix loses its roll column.
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import check_choice

from controllers.base import ServoAgent
from controllers.contexts import ContextStack
from controllers.law_inputs import depths, interaction_matrices, pinv, points, take, visibility_groups, visible
from controllers.law_inputs import point_features, visible_mask  # noqa: F401  (their old home, for laws written per sub-env)

__all__ = ["IBVS", "IBVSDesired", "IBVSMean"]

EVALUATIONS = ("current", "desired", "mean")
DEPTHS = ("d_star", "reference")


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
    with no visible point the twist is zero. A batch is one stacked
    pseudo-inverse per visibility pattern (one when every point is seen).
    """

    name = "ibvs"

    def __init__(self, *, evaluation: str = "current", depth: str = "d_star", **kwargs):
        super().__init__(**kwargs)
        self.evaluation = check_choice(evaluation, EVALUATIONS, "interaction-matrix evaluation")
        self.depth = check_choice(depth, DEPTHS, "depth source")

    def twists(self, stack: ContextStack, obs: dict) -> np.ndarray:
        s = points(obs, "features")
        B, n = s.shape[:2]
        s_star = points(obs, "desired", n)
        vis = visible(obs, n)
        # A pinhole assumed camera takes depths Z; a unified one distances |X| (its points may have Z <= 0).
        all_pinhole = stack.all_pinhole
        if self.depth == "reference":
            Z = depths(obs, n) if all_pinhole or stack.pinhole.any() else None
            dist = None if all_pinhole else depths(obs, n, "reference_distance")
        else:  # d-hat* for every point, as a depth or as a distance
            Z = np.broadcast_to(stack.d_star_hat[:, None], (B, n))
            dist = None if all_pinhole else Z
        T = np.zeros((B, 6))  # stays zero where no point is visible
        for rows, cols in visibility_groups(vis):
            sg, sg_star = take(s, rows, cols), take(s_star, rows, cols)
            if sg.shape[1] == 0:
                continue  # nothing visible: zero twist
            Zg, dg = take(Z, rows, cols), take(dist, rows, cols)
            if self.evaluation == "current":
                L = interaction_matrices(stack, rows, sg, Zg, dg)
            elif self.evaluation == "desired":
                L = interaction_matrices(stack, rows, sg_star, Zg, dg)
            else:
                L = 0.5 * (interaction_matrices(stack, rows, sg, Zg, dg) + interaction_matrices(stack, rows, sg_star, Zg, dg))
            e = (sg - sg_star).reshape(len(sg), -1)
            Tg = -self._gains(e) * np.matmul(pinv(L), e[..., None])[..., 0]
            if rows is None:
                return Tg
            T[rows] = Tg
        return T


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
