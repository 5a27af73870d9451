"""Row bookkeeping and input checks shared by the batched planners (pinhole and unified).

A batched plan carries the rows still being planned (:class:`LiveRows`): a row is refused
(``fail``, with the scalar planner's message) or handed to the scalar planner (``defer``)
and drops out of every per-row array at once.
"""

from __future__ import annotations

import numpy as np

from vs_env.planning.image_path import RayPaths

__all__ = ["check_batch_inputs", "BatchPaths", "LiveRows", "as_batch", "as_K", "nan_rows", "OK", "FAIL", "DEFER", "row_status"]

OK, FAIL, DEFER = 0, 1, 2


class LiveRows:
    """The rows still being planned: their original indices and their per-row arrays."""

    def __init__(self, B):
        self.idx = np.arange(B)
        self.errors: list = [None] * B
        self.fallback: list = []
        self.a: dict = {}

    def __getitem__(self, k):
        return self.a[k]

    def __setitem__(self, k, v):
        self.a[k] = v

    def __contains__(self, k):
        return k in self.a

    def _remove(self, mask):
        keep = ~mask
        self.idx = self.idx[keep]
        for k, v in self.a.items():
            self.a[k] = v[keep]

    def fail(self, mask, message, error=ValueError):
        """Rows of ``mask`` are refused; ``message`` is a string or a function of the live row."""
        mask = np.asarray(mask, bool)
        if not mask.any():
            return
        for j in np.flatnonzero(mask):
            self.errors[self.idx[j]] = error(message(j) if callable(message) else message)
        self._remove(mask)

    def defer(self, mask):
        """Rows of ``mask`` go to the scalar planner."""
        mask = np.asarray(mask, bool)
        if mask.any():
            self.fallback.extend(self.idx[mask].tolist())
            self._remove(mask)

    def __len__(self):
        return len(self.idx)

    def copy(self):
        other = LiveRows(0)
        other.idx, other.errors, other.fallback = self.idx.copy(), list(self.errors), list(self.fallback)
        other.a = dict(self.a)
        return other


def row_status(live, B):
    """(B,) OK, FAIL or DEFER of each row after planning ``live``."""
    s = np.full(B, FAIL)
    s[live.idx] = OK
    s[np.asarray(live.fallback, dtype=int)] = DEFER
    return s


def nan_rows(x, name, live):
    """Refuse rows with a NaN or inf feature, in the scalar planner's words."""
    bad = ~np.isfinite(x).all(axis=tuple(range(2, x.ndim)))  # (L, n)
    live.fail(bad.any(axis=1), lambda j: f"{name} has NaN or inf values (rows {np.flatnonzero(bad[j]).tolist()}); "
                                         "every feature must be measured")


def check_batch_inputs(initial, desired, K_hat, on_plane, motion, timing, normal_hint):
    """Validated ``(x0, xs, K, on_plane, hint)`` of a batched planner call, or ValueError naming the parameter.

    (B, N, 2) pixels, (B, 3, 3) K-hat, an (N,) mask shared by the batch (None: every point on
    the plane), the motion and timing choices, a unit normal hint.
    """
    from vs_env._checks import check_choice
    from vs_env.planning.common import MOTIONS
    from vs_env.planning.timing import TIMING_LAWS

    check_choice(motion, MOTIONS, "motion")
    check_choice(timing, tuple(TIMING_LAWS), "timing law")
    x0, xs = as_batch(initial, 2, "initial points"), as_batch(desired, 2, "desired points")
    if x0.shape != xs.shape:
        raise ValueError(f"initial and desired points differ in shape: {x0.shape} vs {xs.shape}")
    B, N = x0.shape[:2]
    if B < 1:
        raise ValueError("the batch is empty: at least one episode (B >= 1) is needed")
    K = as_K(K_hat, B)
    on_plane = np.ones(N, bool) if on_plane is None else np.asarray(on_plane)
    if on_plane.shape != (N,):
        raise ValueError(f"on_plane must be a (N,) bool mask with N = {N} points, got shape {on_plane.shape}")
    hint = np.array(normal_hint, dtype=float)
    if hint.shape != (3,) or not np.all(np.isfinite(hint)) or np.linalg.norm(hint) == 0:
        raise ValueError(f"normal_hint must be a finite non-zero 3-vector, got {normal_hint!r}")
    return x0, xs, K, on_plane.astype(bool), hint / np.linalg.norm(hint)


def as_batch(a, dim, name):
    """(B, N, dim) float array, or ValueError naming the parameter."""
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (B, N, {dim}) array: {exc}") from None
    if arr.ndim != 3 or arr.shape[2] != dim:
        raise ValueError(f"{name} must have shape (B, N, {dim}), got {arr.shape}")
    return arr


def as_K(K_hat, B):
    """(B, 3, 3) intrinsics from (3, 3) or (B, 3, 3), checked: finite, last row [0, 0, 1], regular."""
    try:
        K = np.array(K_hat, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"K_hat must be a numeric (3, 3) or (B, 3, 3) array: {exc}") from None
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (B, 3, 3))
    if K.shape != (B, 3, 3):
        raise ValueError(f"K_hat must have shape (3, 3) or (B, 3, 3) with B = {B}, got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K_hat must be finite (no NaN or inf)")
    if not np.allclose(K[:, 2], [0.0, 0.0, 1.0], atol=1e-12):
        bad = np.flatnonzero(~np.isclose(K[:, 2], [0.0, 0.0, 1.0], atol=1e-12).all(axis=1)).tolist()
        raise ValueError(f"K_hat's last row must be [0, 0, 1] (rows {bad[:10]})")
    singular = (np.abs(np.linalg.det(K)) < 1e-12) | (np.linalg.cond(K) > 1e12)
    if singular.any():
        raise ValueError(f"K_hat is singular (rows {np.flatnonzero(singular)[:10].tolist()}): fx and fy must be non-zero")
    return np.ascontiguousarray(K)


class BatchPaths(RayPaths):
    """What the batched pinhole and unified paths share: the rows' plans, refusals and fallback rows.

    ``ok`` (B,), ``errors`` (the scalar planner's refusal of each row not ok) and ``reasons``,
    ``fallback_rows`` (planned by the scalar planner), and per row the ray basis of
    :class:`~vs_env.planning.image_path.RayPaths` with ``tau``, ``n_star``, ``depth_fallback``
    and the off-plane direction (``e0`` of the pinhole batch, ``t0`` of the unified one).
    """

    _origin: str  # "e0" or "t0"

    def _from_rows(self, B, N, rows, errors) -> None:
        nan = lambda *s: np.full((B,) + s, np.nan)  # noqa: E731
        self.Hk, self.angle, self.tau, self.n_star, self.scale = nan(4, 3, 3), nan(), nan(N), nan(3), nan(N)
        origin = nan(3)
        self.depth_fallback = np.zeros((B, N), bool)
        r = rows.idx
        if len(r):
            self.Hk[r], self.angle[r], origin[r], self.n_star[r] = rows["Hk"], rows["angle"], rows[self._origin], rows["n_star"]
            self.tau[r], self.scale[r], self.depth_fallback[r] = rows["tau"], rows["scale"], rows["depth_fallback"]
        setattr(self, self._origin, origin)
        self.ok = np.zeros(B, bool)
        self.ok[r] = True
        self.errors, self.fallback_rows = list(errors), np.zeros(0, int)

    @property
    def reasons(self) -> list:
        """The refusal message of each row not ok, None for the rows that have a plan."""
        return [None if e is None else str(e) for e in self.errors]

    def _refuse(self, rows) -> None:
        rows = np.asarray(rows, bool)
        self.ok = self.ok & ~rows
        for name in ("Hk", "tau", self._origin, "n_star", "scale", "angle", "_P"):
            getattr(self, name)[rows] = np.nan

    def _set_row(self, b, p) -> None:
        """Row b from the scalar plan p: its own ray basis (the same evaluator)."""
        one = p._rays_one
        self.Hk[b], self.angle[b], self._P[b], self.scale[b] = one.Hk[0], one.angle[0], one._P[0], one.scale[0]
        getattr(self, self._origin)[b] = getattr(p, self._origin)
        self.n_star[b], self.tau[b], self.depth_fallback[b] = p.n_star, p.tau, p.depth_fallback
        self.ok[b] = True

    def points(self, t):
        """Planned pixels (B, T, N, 2)."""
        return self.evaluate(t, velocities=False, depths=False)[0]

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time, (B, T, N, 2)."""
        return self.evaluate(t, depths=False)[1]

    def depth_ratios(self, t):
        """Estimated ``rho_i(t) = Z_i(t)/d*``, (B, T, N)."""
        return self.evaluate(t, velocities=False)[2]

    def collineation(self, t):
        """G(t) = K H(t) K^-1 at exact scale, (B, T, 3, 3)."""
        return self.K[:, None] @ self.euclidean(t) @ np.linalg.inv(self.K)[:, None]
