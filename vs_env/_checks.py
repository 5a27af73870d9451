"""Input validation shared by the geometry, the planner and the env.

Every public function of vs_env turns bad input into a ``ValueError`` that says
what is wrong and what is needed, instead of a NaN or a crash deep in numpy.
"""

from __future__ import annotations

import math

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
    """One of ``choices``, exactly (an enumeration's error lists its choices)."""
    try:
        known = value in choices
    except TypeError:  # an unhashable value against a set or dict of choices
        known = False
    if not known:
        raise ValueError(f"unknown {name} {_shown(value)}; valid choices: {', '.join(map(str, choices))}")
    return value


# -- typed parameters ----------------------------------------------------------------------------
#
# One typed layer for every env kwarg, reset option, agent parameter and CLI value: each parser
# takes the value and the parameter's name, returns the value in its one accepted type, and
# refuses anything else with a ValueError naming the parameter, the value and what is accepted.
# Nothing is coerced silently: 640.7 is not an integer, "false" is a boolean only as the text
# true/false, a complex number is not a real one.

_TRUE, _FALSE = ("true",), ("false",)


def _shown(value) -> str:
    text = repr(value)
    return (text[:60] + "...") if len(text) > 63 else text


def _refuse(name: str, value, accepted: str):
    raise ValueError(f"{name} must be {accepted}, got {_shown(value)} ({type(value).__name__})")


def as_bool(value, name: str) -> bool:
    """``True``/``False`` (or numpy booleans), or the text ``true``/``false`` (any case)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        return value.strip().lower() in _TRUE
    _refuse(name, value, "a boolean (True/False, or the text true/false)")


def _real(value, name: str, accepted: str, text: bool) -> float:
    if isinstance(value, str) and text:
        try:
            value = float(value)
        except ValueError:
            _refuse(name, value, accepted)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        _refuse(name, value, accepted)
    return value


def as_int(value, name: str, *, lo: int | None = None, hi: int | None = None, text: bool = False) -> int:
    """An integer in ``[lo, hi]``; an integral float (``640.0``) is accepted, ``640.7`` is refused.

    ``text=True`` (CLI values) also accepts the text of such a number.
    """
    bounds = "" if lo is None and hi is None else f" in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
    accepted = f"an integer{bounds}"
    x = _real(value, name, accepted, text)
    if isinstance(x, (float, np.floating)):
        if not (math.isfinite(x) and float(x).is_integer()):
            _refuse(name, value, accepted + " (a non-integral number is not rounded)")
    x = int(x)
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        _refuse(name, value, accepted)
    return x


def as_float(value, name: str, *, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False,
             hi_open: bool = False, text: bool = False) -> float:
    """A finite real number in the interval ``lo..hi`` (open or closed at each end)."""
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"
    accepted = "a finite real number" + ("" if lo == -math.inf and hi == math.inf else f" in {left}{lo:g}, {hi:g}{right}")
    x = float(_real(value, name, accepted, text))
    ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    if not ok:
        _refuse(name, value, accepted)
    return x


def as_vector(value, name: str, lengths: tuple, *, lo: float = -math.inf, hi: float = math.inf,
              lo_open: bool = False) -> np.ndarray:
    """A float array of shape ``()`` or ``(n,)`` for the allowed ``lengths`` (0 = a scalar), finite, within bounds."""
    shapes = tuple(() if n == 0 else (n,) for n in lengths)
    what = " or ".join("a number" if s == () else f"{s[0]} numbers" for s in shapes)
    if isinstance(value, (str, bytes, dict)) or value is None:
        _refuse(name, value, what)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        _refuse(name, value, what)
    if arr.dtype == object or arr.dtype.kind not in "biuf" or arr.dtype.kind == "b" or arr.shape not in shapes:
        _refuse(name, value, what)
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr < lo) or np.any(arr > hi) or (lo_open and np.any(arr <= lo)):
        bounds = f" in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        _refuse(name, value, f"{what}, finite{bounds if (lo, hi) != (-math.inf, math.inf) else ''}")
    return arr


def as_seed(value, name: str = "seed") -> int:
    """A seed: an integer in ``[0, 2**32)``."""
    return as_int(value, name, lo=0, hi=2**32 - 1)

