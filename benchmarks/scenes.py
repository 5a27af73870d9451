"""Random planner scenes for the benchmark scripts: the very generators the tests use as oracles.

They live in ``tests/`` (plain modules, not part of the installed package), so the
benchmark scripts need the repository checkout.
"""

from __future__ import annotations

import importlib.util
import os

__all__ = ["load_test_module", "Scene", "random_scene", "random_K", "random_rotation", "q_of"]

_TESTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests")


def load_test_module(filename: str):
    """Import ``tests/<filename>`` by path (ImportError without the repository's tests folder)."""
    path = os.path.join(_TESTS, filename)
    if not os.path.exists(path):
        raise ImportError(f"the benchmark scripts need the repository's tests/{filename}")
    spec = importlib.util.spec_from_file_location(f"_vs_{os.path.splitext(filename)[0]}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_mod = load_test_module("scenes.py")
Scene, random_scene, random_K, random_rotation, q_of = _mod.Scene, _mod.random_scene, _mod.random_K, _mod.random_rotation, _mod.q_of
