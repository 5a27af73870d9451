"""Input validation shared by the geometry, the planner and the env.

Every public function of vs_env turns bad input into a ``ValueError`` that says
what is wrong and what is needed, instead of a NaN or a crash deep in numpy.
"""

from __future__ import annotations

import numpy as np


def as_points(a, dim: int, name: str, min_count: int = 0) -> np.ndarray:
    """Validate an (N, dim) array of finite floats (a single (dim,) point is promoted)."""
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (N, {dim}) array: {exc}") from None
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1)).tolist()
        raise ValueError(f"{name} has NaN or inf values (rows {bad}); every feature must be measured")
    if len(arr) < min_count:
        raise ValueError(f"{name} needs at least {min_count} rows, got {len(arr)}")
    return arr


def as_matrix(a, shape: tuple, name: str) -> np.ndarray:
    """Validate a finite float array of the given shape (``-1`` matches any length)."""
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape {shape}: {exc}") from None
    if arr.ndim != len(shape) or any(s != -1 and s != d for s, d in zip(shape, arr.shape)):
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has NaN or inf values")
    return arr


def check_choice(value, choices, name: str):
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; valid choices: {', '.join(map(str, choices))}")
    return value
