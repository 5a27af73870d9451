"""Random planner scenes for the benchmark scripts (the same generator the tests use as oracle)."""

from __future__ import annotations

import importlib.util
import os

_here = os.path.dirname(os.path.abspath(__file__))
_path = os.path.join(os.path.dirname(_here), "tests", "scenes.py")


def _load():
    spec = importlib.util.spec_from_file_location("_vs_scenes", _path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_mod = _load() if os.path.exists(_path) else None
if _mod is None:  # installed without the tests folder
    raise ImportError("benchmarks.scenes needs the repository's tests/scenes.py")
Scene, random_scene, random_K, random_rotation, q_of = _mod.Scene, _mod.random_scene, _mod.random_K, _mod.random_rotation, _mod.q_of
