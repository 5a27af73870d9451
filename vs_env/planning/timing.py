"""Timing laws q(t) on normalised time t in [0, 1], with q(0) = 0 and q(1) = 1.

Mezouar & Chaumette, Section 4: the minimum-acceleration path has
``q(t) = 3t^2 - 2t^3`` (zero velocity at both ends); the minimum-energy path
has ``q(t) = t``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TIMING_LAWS", "timing_law", "check_instants"]


def _min_acc(t):
    return 3.0 * t**2 - 2.0 * t**3, 6.0 * t - 6.0 * t**2


def _min_energy(t):
    return np.array(t, dtype=float), np.ones_like(t, dtype=float)


TIMING_LAWS = {"min_acceleration": _min_acc, "min_energy": _min_energy}


def timing_law(name: str):
    """The function ``t -> (q, dq/dt)`` of a named law."""
    try:
        return TIMING_LAWS[name]
    except KeyError:
        raise ValueError(f"unknown timing law {name!r}; valid choices: {', '.join(TIMING_LAWS)}") from None


def check_instants(t) -> tuple[np.ndarray, bool]:
    """Validate instants: returns (1-D float array, was_scalar). t must be finite and in [0, 1]."""
    arr = np.asarray(t, dtype=float)
    scalar = arr.ndim == 0
    arr = arr.reshape(-1) if not scalar else arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f"t must be a scalar or a 1-D array, got shape {np.shape(t)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("t has NaN or inf values")
    if np.any(arr < -1e-12) or np.any(arr > 1.0 + 1e-12):
        raise ValueError(f"normalised time t must lie in [0, 1], got range [{arr.min()}, {arr.max()}]")
    return np.clip(arr, 0.0, 1.0), scalar
