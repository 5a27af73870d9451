"""IBVS on an image Jacobian estimated online (Jägersand, Fuentes & Nelson 1997; Hosoda & Asada 1994).

The agent does not trust ``L(K-hat, d-hat*)``: it starts from it and corrects
it every step from what it sees. With ``u_k`` the normalised action it sent
(what the env executes: ``T = u * action_scale``) and ``Δs_k = s_{k+1} - s_k``
the measured feature change, the model is ``Δs ≈ B u`` with
``B = L diag(action_scale) dt`` (pixels per step per unit of action; the
normalisation makes the translation and rotation columns commensurate).
Two updates (docs/math.md §Estimated image Jacobian):

* ``"broyden"`` (Jägersand et al.'s secant update, rank one):
  ``B <- B + alpha (Δs - B u) u^T / (u^T u)``;
* ``"rls"`` (Hosoda & Asada's exponentially weighted recursive least squares,
  forgetting factor ``beta``):
  ``g = P u / (beta + u^T P u)``, ``B <- B + (Δs - B u) g^T``,
  ``P <- (P - g u^T P) / beta``.

Safeguards against ill-conditioning and drift:

* no update when ``|u| < min_excitation`` (nothing was excited; under
  forgetting, P would otherwise grow without bound) or when a point is not
  visible (its rows would be updated from a held, stale value);
* ``trace P`` is clipped at ``p_max`` (bounded adaptation gain);
* an update that would make ``cond(B) > cond_max`` is refused;
* the law inverts B by damped least squares, singular values below
  ``s_max / cond_max`` damped (``B^+ = V diag(s / (s^2 + mu^2)) U^T``).

The law: ``u = B^+ (-lambda (s - s_r) + ds_r/dt) dt`` (then the shared saturation and
smooth start of :class:`~controllers.base.ServoAgent`) toward ``s_r`` = the
desired features (``reference="desired"``, classic IBVS), or the env's plan
(``reference="plan"``, its ``reference`` and ``reference_velocity``).
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import check_choice

from controllers.base import EpisodeContext, ServoAgent, _check_positive
from controllers.law_inputs import point_features, visible_mask

__all__ = ["BroydenIBVS", "UPDATES", "REFERENCES", "broyden_update", "rls_update", "damped_pinv"]

UPDATES = ("rls", "broyden")
REFERENCES = ("desired", "plan")


def broyden_update(B, u, ds, alpha: float = 1.0):
    """Jägersand et al.'s rank-one secant update ``B + alpha (ds - B u) u^T / (u^T u)``."""
    return B + alpha * np.outer(ds - B @ u, u) / float(u @ u)


def rls_update(B, P, u, ds, beta: float):
    """Hosoda & Asada's RLS step with forgetting factor beta: ``(B, P)`` after the sample ``(u, ds)``."""
    Pu = P @ u
    g = Pu / (beta + float(u @ Pu))
    return B + np.outer(ds - B @ u, g), (P - np.outer(g, Pu)) / beta


def damped_pinv(B, cond_max: float):
    """Damped least-squares inverse ``V diag(s / (s^2 + mu^2)) U^T`` with ``mu = s_max / cond_max``."""
    U, s, Vt = np.linalg.svd(B, full_matrices=False)
    mu = s[0] / cond_max
    return (Vt.T * (s / (s * s + mu * mu))) @ U.T


class BroydenIBVS(ServoAgent):
    """IBVS on a Broyden/RLS-estimated image Jacobian (module docstring).

    Parameters
    ----------
    update : {"rls", "broyden"}, default "rls"
    forgetting : float, default 0.98
        beta of the RLS update, in (0, 1] (1: no forgetting).
    alpha : float, default 0.5
        Step of the Broyden update, in (0, 1].
    p0 : float, default 10.0
        Initial ``P = p0 I`` of the RLS update (per unit of normalised action squared).
    p_max : float, default 1e3
        Bound on ``trace P``.
    min_excitation : float, default 1e-3
        No update below this norm of the normalised action.
    cond_max : float, default 1e3
        Largest condition number of B accepted by an update, and the damping of its inverse.
    reference : {"desired", "plan"}, default "plan"
        What the law servoes to: the desired features, or the env's planned reference.
    gain, gain_zero, gain_slope, saturate, smooth_start, camera, d_star_hat :
        see :class:`~controllers.base.ServoAgent`. The update uses the action as the agent outputs
        it, after the smooth start and the saturation.
    """

    name = "ibvs-broyden"

    def __init__(
        self,
        *,
        update: str = "rls",
        forgetting: float = 0.98,
        alpha: float = 0.5,
        p0: float = 10.0,
        p_max: float = 1e3,
        min_excitation: float = 1e-3,
        cond_max: float = 1e3,
        reference: str = "plan",
        gain: float = 2.0,
        **kwargs,
    ):
        super().__init__(gain=gain, **kwargs)
        self.update = check_choice(update, UPDATES, "Jacobian update")
        self.reference = check_choice(reference, REFERENCES, "reference")
        self.forgetting = _check_positive("forgetting", forgetting)
        if self.forgetting > 1:
            raise ValueError(f"forgetting must lie in (0, 1], got {forgetting!r}")
        self.alpha = _check_positive("alpha", alpha)
        if self.alpha > 1:
            raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
        self.p0 = _check_positive("p0", p0)
        self.p_max = _check_positive("p_max", p_max)
        self.min_excitation = _check_positive("min_excitation", min_excitation, allow_zero=True)
        self.cond_max = _check_positive("cond_max", cond_max)
        if self.cond_max <= 1:
            raise ValueError(f"cond_max must exceed 1, got {cond_max!r}")

    def jacobian(self, index: int = 0):
        """Sub-env ``index``'s current estimate of the pixel Jacobian L (2N, 6) (None before the first act)."""
        ctx = self._contexts[index] if index < len(self._contexts) else None
        if ctx is None or "B" not in ctx.memory:
            return None
        return ctx.memory["B"] / (ctx.action_scale * ctx.dt)

    def observe(self, ctx: EpisodeContext, s: np.ndarray, vis: np.ndarray, Z_hat) -> None:
        """The estimator's step: initialise B at the first call, else update it from the last action and ``s``."""
        mem = ctx.memory
        if "B" not in mem:
            L = ctx.camera.interaction_matrix(s, Z_hat)
            mem["B"] = L * (ctx.action_scale * ctx.dt)
            mem["P"] = self.p0 * np.eye(6)
            mem["updates"] = mem["refused"] = 0
        elif mem.get("u") is not None and vis.all() and mem.get("vis_prev", True):
            u = mem["u"]
            if float(np.linalg.norm(u)) >= self.min_excitation:
                ds = (s - mem["s_prev"]).reshape(-1)
                B, P = mem["B"], mem["P"]
                if self.update == "broyden":
                    B_new, P_new = broyden_update(B, u, ds, self.alpha), P
                else:
                    B_new, P_new = rls_update(B, P, u, ds, self.forgetting)
                    tr = float(np.trace(P_new))
                    if tr > self.p_max:
                        P_new = P_new * (self.p_max / tr)
                sv = np.linalg.svd(B_new, compute_uv=False)
                if np.isfinite(sv).all() and sv[-1] * self.cond_max >= sv[0]:
                    mem["B"], mem["P"] = B_new, P_new
                    mem["updates"] += 1
                else:
                    mem["refused"] += 1
        mem["s_prev"], mem["vis_prev"] = s.copy(), bool(vis.all())

    def twist(self, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        s = point_features(obs, "features")
        n = len(s)
        vis = visible_mask(obs, n)
        if self.reference == "plan":
            s_ref = point_features(obs, "reference", n)
            ds_ref = point_features(obs, "reference_velocity", n)
        else:
            s_ref, ds_ref = point_features(obs, "desired", n), np.zeros((n, 2))
        self.observe(ctx, s, vis, np.full(n, ctx.d_star_hat))
        mem = ctx.memory
        scale, dt = ctx.action_scale, ctx.dt
        if not vis.any():
            return np.zeros(6)
        rows = np.repeat(vis, 2)
        e = (s - s_ref)[vis].reshape(-1)
        v = -self.lam(float(np.abs(e).max())) * e + ds_ref[vis].reshape(-1)
        u = damped_pinv(mem["B"][rows], self.cond_max) @ (v * dt)
        return u * scale

    def _act_batch(self, obs: dict) -> np.ndarray:
        # The update needs the action the env executes: after the base's smooth start and saturation,
        # and act()'s cast to float32.
        actions = super()._act_batch(obs)
        for ctx, a in zip(self._contexts, actions):
            ctx.memory["u"] = a.astype(np.float32).astype(float)
        return actions
