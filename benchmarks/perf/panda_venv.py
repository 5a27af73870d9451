"""The interpreter that runs panda-gym's ``PandaReach-v3``, vs-perf's speed baseline.

panda-gym is kept out of vs-env's own environment (it is no dependency of vs-env, and vs-perf
must not change what it measures). ``vs-perf --panda-venv`` creates a virtual environment for it
once, with ``pip`` from PyPI, under the versions of the repository's ``constraints.txt`` when
there is one (so PandaReach-v3 runs on the same gymnasium, pybullet and numpy as vs-env), in

    ``$XDG_CACHE_HOME/vs-env/panda-gym-<version>-py<major.minor>/``  (default ``~/.cache/vs-env/...``)

and reuses it afterwards (with or without the flag). A venv is complete only once panda-gym
imports in it and ``complete.json`` (its ``pip freeze`` and the constraints' hash) is written, so
an interrupted install, or one made under other constraints, is rebuilt rather than used. ``$VS_PANDA_PYTHON`` overrides all of this with an interpreter
of your own.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import venv

from vs_env._json import dump_json

__all__ = ["PANDA_GYM", "clean_env", "panda_python", "venv_dir"]

PANDA_GYM = "panda-gym==3.0.7"  # the version vs-perf's published PandaReach-v3 figure was timed with
_STAMP = "complete.json"
_CONSTRAINTS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "constraints.txt")


def _constraints_sha() -> str | None:
    if not os.path.exists(_CONSTRAINTS):
        return None
    with open(_CONSTRAINTS, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _complete(d: str) -> bool:
    try:
        with open(os.path.join(d, _STAMP)) as f:
            stamp = json.load(f)
    except (OSError, ValueError):
        return False
    return os.path.exists(_python_of(d)) and stamp.get("requirement") == PANDA_GYM and stamp.get("constraints_sha256") == _constraints_sha()


def venv_dir(cache_home: str | None = None) -> str:
    """Where the cached venv lives for this Python version and panda-gym pin."""
    cache_home = cache_home or os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    version = PANDA_GYM.split("==")[1]
    return os.path.join(cache_home, "vs-env", f"panda-gym-{version}-py{sys.version_info[0]}.{sys.version_info[1]}")


def _python_of(d: str) -> str:
    return os.path.join(d, "Scripts" if os.name == "nt" else "bin", "python")


def clean_env() -> dict:
    """The environment for the panda-gym interpreter: without PYTHONPATH, which would let vs-env's packages in."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, env=clean_env())
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
        raise RuntimeError(f"{' '.join(cmd[:4])} ... failed: {tail[0]}")


def _create(d: str, log) -> None:
    log(f"vs-perf: creating the panda-gym venv in {d} (once: {PANDA_GYM} from PyPI, under constraints.txt)")
    venv.EnvBuilder(with_pip=True, clear=True).create(d)
    py = _python_of(d)
    lock = ["-c", _CONSTRAINTS] if os.path.exists(_CONSTRAINTS) else []
    _run([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", *lock, PANDA_GYM])
    _run([py, "-c", "import panda_gym, gymnasium; gymnasium.make('PandaReach-v3').close()"])
    freeze = subprocess.run([py, "-m", "pip", "freeze"], capture_output=True, text=True, check=True, env=clean_env()).stdout.split()
    with open(os.path.join(d, _STAMP), "w") as f:
        dump_json({"requirement": PANDA_GYM, "constraints_sha256": _constraints_sha(), "packages": freeze}, f, indent=1)


def panda_python(create: bool = False, cache_home: str | None = None, log=None, creator=_create) -> tuple[str | None, str]:
    """``(interpreter, where it comes from)``, or ``(None, why not)``.

    Order: ``$VS_PANDA_PYTHON``; else the cached venv if complete; else, with ``create=True``,
    a new cached venv (network to PyPI, a minute or two); else None with the flag to use.
    ``creator(directory, log)`` builds the venv (replaceable, so the logic is testable offline).
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    own = os.environ.get("VS_PANDA_PYTHON")
    if own:
        if not os.path.exists(own):
            return None, f"VS_PANDA_PYTHON={own} does not exist"
        return own, f"VS_PANDA_PYTHON={own}"
    d = venv_dir(cache_home)
    if _complete(d):
        return _python_of(d), f"cached venv {d}"
    if not create:
        state = "is incomplete or out of date" if os.path.exists(d) else "does not exist yet"
        return None, f"the panda-gym venv {d} {state}: run `vs-perf --panda-venv` (creates and caches it) or set VS_PANDA_PYTHON"
    try:
        if os.path.exists(d):  # an interrupted or broken install: start over
            shutil.rmtree(d)
        creator(d, log)
    except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
        return None, f"could not create the panda-gym venv in {d}: {exc}"
    return _python_of(d), f"new cached venv {d}"
