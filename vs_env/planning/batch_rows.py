"""Row bookkeeping and input checks shared by the batched planners (pinhole and unified).

A batched plan carries the rows still being planned (:class:`LiveRows`): a row is refused
(``fail``, with the scalar planner's message) or handed to the scalar planner (``defer``)
and drops out of every per-row array at once.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LiveRows", "as_batch", "as_K", "nan_rows", "OK", "FAIL", "DEFER", "row_status"]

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
