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
from controllers.law_inputs import interaction_matrices, points, take, visibility_groups, visible

__all__ = ["BroydenIBVS", "JacobianEstimates", "UPDATES", "REFERENCES", "broyden_update", "rls_update", "damped_pinv"]

UPDATES = ("rls", "broyden")
REFERENCES = ("desired", "plan")


def _apply(M, u):
    """``M u`` over leading axes: (..., m, 6) times (..., 6)."""
    return np.matmul(M, u[..., None])[..., 0]


def broyden_update(B, u, ds, alpha: float = 1.0):
    """Jägersand et al.'s rank-one secant update ``B + alpha (ds - B u) u^T / (u^T u)``, over any leading axes."""
    r = ds - _apply(B, u)
    return B + alpha * (r[..., :, None] * u[..., None, :]) / np.sum(u * u, axis=-1)[..., None, None]


def rls_update(B, P, u, ds, beta: float):
    """Hosoda & Asada's RLS step with forgetting factor beta: ``(B, P)`` after the sample ``(u, ds)``, over any leading axes."""
    Pu = _apply(P, u)
    g = Pu / (beta + np.sum(u * Pu, axis=-1))[..., None]
    r = ds - _apply(B, u)
    return B + r[..., :, None] * g[..., None, :], (P - g[..., :, None] * Pu[..., None, :]) / beta


def damped_pinv(B, cond_max: float):
    """Damped least-squares inverse ``V diag(s / (s^2 + mu^2)) U^T`` with ``mu = s_max / cond_max``, over any leading axes."""
    U, s, Vt = np.linalg.svd(B, full_matrices=False)
    mu = s[..., :1] / cond_max
    return (np.swapaxes(Vt, -1, -2) * (s / (s * s + mu * mu))[..., None, :]) @ np.swapaxes(U, -1, -2)


class JacobianEstimates:
    """The estimator's state for b sub-envs, as arrays: ``B`` (b, 2N, 6), ``P`` (b, 6, 6), the previous
    features and visibility, the last executed action ``u`` and the counts of updates made and refused."""

    def __init__(self, b: int, n: int):
        self.B, self.P = np.zeros((b, 2 * n, 6)), np.zeros((b, 6, 6))
        self.s_prev, self.vis_prev = np.zeros((b, n, 2)), np.ones(b, bool)
        self.u, self.has_u = np.zeros((b, 6)), np.zeros(b, bool)
        self.updates, self.refused = np.zeros(b, int), np.zeros(b, int)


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
        est = getattr(self._stack, "jacobians", None)
        if est is not None:
            return est.B[index] / (ctx.action_scale * ctx.dt)
        if ctx is None or "estimate" not in ctx.memory:
            return None
        return ctx.memory["estimate"].B[0] / (ctx.action_scale * ctx.dt)

    def observe(self, ctx: EpisodeContext, s: np.ndarray, vis: np.ndarray, Z_hat) -> None:
        """One sub-env's estimator step (:meth:`observe_rows` on a batch of one, its state in ``ctx.memory``).

        The first call initialises B from ``L(K-hat, Z_hat)``; later ones update it from
        ``ctx.memory["u"]`` (the last executed action) and ``s``.
        """
        est = ctx.memory.get("estimate")
        start = est is None
        if start:
            est = ctx.memory["estimate"] = JacobianEstimates(1, len(s))
        if ctx.memory.get("u") is not None:
            est.u[0], est.has_u[0] = ctx.memory["u"], True
        L0 = ctx.camera.interaction_matrix(s, Z_hat)[None] if start else None
        self.observe_rows(est, np.array([start]), L0, (ctx.action_scale * ctx.dt)[None], np.asarray(s, float)[None],
                          np.asarray(vis, bool)[None])

    def observe_rows(self, est: JacobianEstimates, start, L0, scale_dt, s, vis) -> None:
        """The estimator's step on b sub-envs: rows ``start`` (b,) begin at ``B = L0 diag(action_scale dt)``
        (L0 their (k, 2N, 6) interaction matrices), the others are updated from ``est.u`` and s (b, N, 2)."""
        if start.any():
            est.B[start] = L0 * scale_dt[start][:, None, :]
            est.P[start] = self.p0 * np.eye(6)
            est.updates[start] = est.refused[start] = 0
            est.has_u[start] = False
        # No update without excitation, nor from a feature that is (or was) not visible: its value is held.
        seen = vis.all(axis=1)
        rows = np.flatnonzero(~start & est.has_u & seen & est.vis_prev)
        rows = rows[np.linalg.norm(est.u[rows], axis=1) >= self.min_excitation]
        if len(rows):
            u, ds = est.u[rows], (s[rows] - est.s_prev[rows]).reshape(len(rows), -1)
            B, P = est.B[rows], est.P[rows]
            if self.update == "broyden":
                B_new, P_new = broyden_update(B, u, ds, self.alpha), P
            else:
                B_new, P_new = rls_update(B, P, u, ds, self.forgetting)
                tr = np.trace(P_new, axis1=1, axis2=2)
                P_new = np.where((tr > self.p_max)[:, None, None], P_new * (self.p_max / tr)[:, None, None], P_new)
            sv = np.linalg.svd(B_new, compute_uv=False)
            ok = np.isfinite(sv).all(axis=1) & (sv[:, -1] * self.cond_max >= sv[:, 0])
            est.B[rows[ok]], est.P[rows[ok]] = B_new[ok], P_new[ok]
            est.updates[rows] += ok
            est.refused[rows] += ~ok
        est.s_prev, est.vis_prev = s.copy(), seen

    def twists(self, stack, obs: dict) -> np.ndarray:
        s = points(obs, "features")
        b, n = s.shape[:2]
        vis = visible(obs, n)
        if self.reference == "plan":
            s_ref, ds_ref = points(obs, "reference", n), points(obs, "reference_velocity", n)
        else:
            s_ref, ds_ref = points(obs, "desired", n), np.zeros((b, n, 2))
        est = getattr(stack, "jacobians", None)
        if est is None or est.B.shape[:2] != (b, 2 * n):
            est = stack.jacobians = JacobianEstimates(b, n)
            start = np.ones(b, bool)
        else:
            start = stack.steps == 0  # a new episode: its estimate starts again from L(K-hat, d-hat*)
        scale_dt = stack.action_scale * stack.dt[:, None]
        L0 = None
        if start.any():
            rows = np.flatnonzero(start)
            L0 = interaction_matrices(stack, rows, s[rows], np.repeat(stack.d_star_hat[rows, None], n, axis=1))
        self.observe_rows(est, start, L0, scale_dt, s, vis)
        T = np.zeros((b, 6))  # stays zero where no point is visible
        for rows, cols in visibility_groups(vis):
            sg, sg_ref = take(s, rows, cols), take(s_ref, rows, cols)
            m = sg.shape[1]
            if m == 0:
                continue
            Bg = est.B if rows is None else est.B[rows][:, np.repeat(cols, 2)]
            e = (sg - sg_ref).reshape(len(sg), 2 * m)
            v = -self._gains(e) * e + take(ds_ref, rows, cols).reshape(len(sg), 2 * m)
            dt = stack.dt if rows is None else stack.dt[rows]
            u = _apply(damped_pinv(Bg, self.cond_max), v * dt[:, None])
            Tg = u * (stack.action_scale if rows is None else stack.action_scale[rows])
            if rows is None:
                return Tg
            T[rows] = Tg
        return T

    def _act_batch(self, obs: dict) -> np.ndarray:
        # The update needs the action the env executes: after the base's smooth start and saturation,
        # and act()'s cast to float32.
        actions = super()._act_batch(obs)
        est = self._stack.jacobians
        est.u, est.has_u[:] = actions.astype(np.float32).astype(float), True
        return actions
