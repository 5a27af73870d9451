"""Agents for vs-env: classic IBVS variants, planned-trajectory IBVS and PBVS.

Every agent has ``reset(observation, info)``, ``act(observation)`` and SB3's
``predict`` (see :mod:`controllers.base`). They are registered by name::

    from controllers import CONTROLLERS, make_controller, controller_parameters
    agent = make_controller("planned-ibvs", gain=2.0)
    controller_parameters("ibvs")      # {"evaluation": "current", "depth": "d_star", "gain": 1.0, ...}
    make_controller("ibvs", **parse_parameters("ibvs", ["gain=2", "saturate=false"]))  # CLI strings

========================  ==========================================================
``ibvs``                  ``-lambda L^+(s - s*)``, L at the current features, Z = d-hat*
``ibvs-desired``          same, L at the desired features
``ibvs-mean``             same, L the mean of the current and desired matrices
``planned-ibvs``          ``-lambda L^+(s - s*(t)) + L^+ ds*/dt``, L at the plan (seed Sec. 8.1)
``planned-ibvs-replan``   planned-ibvs on its own plans, re-planned from the current image
``planned-ibvs-replan-limits``  same, plans kept inside the image and under the speed limits
``pbvs``                  ``(c*t_c, theta u)`` from the homography decomposed with K-hat
``ibvs-broyden``          IBVS on an image Jacobian estimated online (RLS or Broyden) from L(K-hat, d-hat*)
``planned-ibvs-selfcal``  calibrates K and d* from commanded rotations, then planned-ibvs-replan-limits
========================  ==========================================================
"""

from __future__ import annotations

import inspect

from controllers.base import Agent, ServoAgent, adaptive_gain
from controllers.broyden import BroydenIBVS
from controllers.ibvs import IBVS, IBVSDesired, IBVSMean
from controllers.pbvs import PBVS
from controllers.planned_ibvs import PlannedIBVS
from controllers.replanning import ConstrainedReplanningPlannedIBVS, ReplanningPlannedIBVS
from controllers.selfcal import SelfCalibratingPlannedIBVS

__all__ = [
    "Agent",
    "ServoAgent",
    "IBVS",
    "IBVSDesired",
    "IBVSMean",
    "PlannedIBVS",
    "ReplanningPlannedIBVS",
    "ConstrainedReplanningPlannedIBVS",
    "PBVS",
    "BroydenIBVS",
    "SelfCalibratingPlannedIBVS",
    "CONTROLLERS",
    "make_controller",
    "controller_parameters",
    "parse_parameters",
    "adaptive_gain",
]

#: Registered agents by name; the CLIs iterate over this.
CONTROLLERS: dict[str, type[Agent]] = {
    cls.name: cls
    for cls in (IBVS, IBVSDesired, IBVSMean, PlannedIBVS, ReplanningPlannedIBVS, ConstrainedReplanningPlannedIBVS, PBVS,
                BroydenIBVS, SelfCalibratingPlannedIBVS)
}


def _cls(name: str) -> type[Agent]:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; registered: {', '.join(CONTROLLERS)}") from None


def controller_parameters(name: str) -> dict:
    """Keyword parameters of a controller with their defaults (documented in its class docstring).

    ``camera`` and ``d_star_hat`` (overrides of the reset info) are left out:
    they are not CLI settings.
    """
    cls = _cls(name)
    params: dict = {}
    # Walk the MRO so that **kwargs forwarded to ServoAgent are listed too.
    for klass in reversed(cls.__mro__):
        if "__init__" not in vars(klass) or klass is object:
            continue
        for p in inspect.signature(klass.__init__).parameters.values():
            if p.kind is p.KEYWORD_ONLY and p.name not in ("camera", "d_star_hat"):
                params[p.name] = p.default
    return params


def make_controller(name: str, **params) -> Agent:
    """Build the registered controller ``name`` with keyword parameters (ValueError if unknown)."""
    cls = _cls(name)
    known = set(controller_parameters(name)) | {"camera", "d_star_hat"}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(
            f"controller {name!r} has no parameter {', '.join(unknown)}; valid: {', '.join(sorted(known))}"
        )
    # Strings (from a CLI or a config file) are converted to the parameter's type: bool("false") is True.
    defaults = controller_parameters(name)
    params = {
        k: _convert(k, v, defaults[k]) if isinstance(v, str) and k in defaults and not isinstance(defaults[k], str) else v
        for k, v in params.items()
    }
    return cls(**params)


def parse_parameters(name: str, items) -> dict:
    """CLI ``key=value`` strings -> typed keyword parameters of controller ``name``.

    Values are converted to the type of the parameter's default: numbers,
    ``true``/``false`` for booleans, ``none`` for an unset optional number.
    """
    defaults = controller_parameters(name)
    out = {}
    for item in items:
        key, sep, raw = str(item).partition("=")
        key = key.strip().replace("-", "_")
        if not sep:
            raise ValueError(f"controller parameter {item!r} must be written key=value")
        if key not in defaults:
            raise ValueError(f"controller {name!r} has no parameter {key!r}; valid: {', '.join(sorted(defaults))}")
        out[key] = _convert(key, raw.strip(), defaults[key])
    return out


def _convert(key: str, raw: str, default):
    low = raw.lower()
    if isinstance(default, bool):
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"parameter {key!r} is a boolean: write true or false, got {raw!r}")
    if default is None or isinstance(default, (int, float)):
        if default is None and low in ("none", ""):
            return None
        try:
            return float(raw)
        except ValueError:
            raise ValueError(f"parameter {key!r} must be a number, got {raw!r}") from None
    return raw
