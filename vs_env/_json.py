"""JSON as the standard defines it: a non-finite number is written as ``null``, never as ``NaN``/``Infinity``.

Python's :mod:`json` writes ``NaN`` and ``Infinity`` by default, which RFC 8259 does not allow
(jq, browsers and most other parsers refuse the file). Every JSON file of the project goes
through :func:`dumps_json` or :func:`dump_json`: NaN and +-inf become ``null``, numpy scalars and arrays
their Python values, and ``allow_nan=False`` proves that nothing non-finite is left. Readers
take ``null`` as "undefined" (NaN) where they read a number back.
"""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["finite_or_null", "dumps_json", "dump_json"]


def finite_or_null(obj):
    """``obj`` with every non-finite float replaced by None (recursively through dicts, lists, tuples, arrays)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_null(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)):
        return finite_or_null(obj.tolist())
    return obj


def dumps_json(obj, **kwargs) -> str:
    """:func:`json.dumps` of :func:`finite_or_null` (``obj``), refusing any non-finite number that is left."""
    return json.dumps(finite_or_null(obj), allow_nan=False, **kwargs)


def dump_json(obj, f, **kwargs) -> None:
    """:func:`dumps_json` into the open text file ``f``."""
    f.write(dumps_json(obj, **kwargs))
