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

Agents from elsewhere (docs/agents.md): :func:`load_agent` resolves ``pkg.module:Class`` or
``path/to/agent.py:Class``; :func:`plugin_agents` lists what installed packages offer through the
``vs_env.agents`` entry points; :func:`agent_parameters` and :func:`build_agent` do for any agent
class or factory what :func:`controller_parameters` and :func:`make_controller` do for the registered ones.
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
    "agent_parameters",
    "build_agent",
    "load_agent",
    "plugin_agents",
    "ENTRY_POINT_GROUP",
    "adaptive_gain",
]

#: Registered agents by name; the CLIs iterate over this.
CONTROLLERS: dict[str, type[Agent]] = {
    cls.name: cls
    for cls in (IBVS, IBVSDesired, IBVSMean, PlannedIBVS, ReplanningPlannedIBVS, ConstrainedReplanningPlannedIBVS, PBVS,
                BroydenIBVS, SelfCalibratingPlannedIBVS)
}


#: The entry-point group through which an installed package offers agents (``name = "pkg.module:Class"``).
ENTRY_POINT_GROUP = "vs_env.agents"


def _cls(name: str) -> type[Agent]:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; registered: {', '.join(CONTROLLERS)}") from None


def _factory(agent):
    """A registered name, or an agent class or factory, as the callable that builds the agent."""
    return _cls(agent) if isinstance(agent, str) else agent


def plugin_agents() -> dict[str, str]:
    """Agents that installed packages offer through the ``vs_env.agents`` entry points: ``{name: "module:attr"}``.

    Nothing is imported: an entry point is loaded only when its agent is built (:func:`load_agent`).
    """
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_agent(ref: str):
    """The agent class (or factory) that ``ref`` names: ``pkg.module:Attr`` or ``path/to/agent.py:Attr``.

    A file is loaded as a module of its own (its folder is not put on ``sys.path``);
    ValueError says what is missing: the ``:Attr`` part, the module, the file, or the attribute.
    """
    import importlib
    import importlib.util
    import os
    import sys

    target, sep, attr = str(ref).rpartition(":")
    if not sep or not target or not attr.isidentifier():
        raise ValueError(f"agent {ref!r}: write pkg.module:Class or path/to/agent.py:Class")
    if target.endswith(".py") or os.sep in target or "/" in target:
        path = os.path.abspath(target)
        if not os.path.isfile(path):
            raise ValueError(f"agent {ref!r}: no file {target!r}")
        # One module per file, named after its path, so loading it twice gives the same classes.
        mod_name = "vs_env_agent_" + "".join(c if c.isalnum() else "_" for c in path)
        module = sys.modules.get(mod_name)
        if module is None:
            spec = importlib.util.spec_from_file_location(mod_name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[mod_name]
                raise
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as exc:
            raise ValueError(f"agent {ref!r}: cannot import {target!r} ({exc})") from None
    try:
        factory = getattr(module, attr)
    except AttributeError:
        raise ValueError(f"agent {ref!r}: {target!r} has no attribute {attr!r}") from None
    if not callable(factory):
        raise ValueError(f"agent {ref!r}: {attr!r} is not a class or a function that builds an agent")
    return factory


def agent_parameters(agent) -> dict:
    """Keyword parameters, with their defaults, of a registered name or any agent class or factory.

    For a class, every ``__init__`` of its MRO is read, so that ``**kwargs``
    forwarded to a base (e.g. :class:`ServoAgent`'s gains) are listed too.
    ``camera`` and ``d_star_hat`` (overrides of the reset info) are left out:
    they are not CLI settings. A parameter without a default has ``inspect.Parameter.empty``.
    """
    factory = _factory(agent)
    params: dict = {}
    if inspect.isclass(factory):
        inits = [vars(k)["__init__"] for k in reversed(factory.__mro__) if "__init__" in vars(k) and k is not object]
    else:
        inits = [factory]
    for fn in inits:
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            continue
        for p in sig.parameters.values():
            if p.name in ("self", "camera", "d_star_hat") or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            params[p.name] = p.default
    return params


def controller_parameters(name: str) -> dict:
    """Keyword parameters of a registered controller with their defaults (documented in its class docstring)."""
    _cls(name)
    return agent_parameters(name)


def build_agent(agent, **params):
    """Build a registered name, or an agent class or factory, with keyword parameters.

    An unknown parameter is a ValueError naming the valid ones; strings (from a CLI
    or a config file) are converted to the type of the parameter's default.
    """
    factory = _factory(agent)
    label = agent if isinstance(agent, str) else getattr(factory, "__name__", repr(factory))
    defaults = agent_parameters(factory)
    known = set(defaults) | ({"camera", "d_star_hat"} if isinstance(agent, str) or _takes_overrides(factory) else set())
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"agent {label!r} has no parameter {', '.join(unknown)}; valid: {', '.join(sorted(known)) or '-'}")
    # bool("false") is True: convert to the default's type.
    params = {
        k: _convert(k, v, defaults[k]) if isinstance(v, str) and k in defaults and not isinstance(defaults[k], str) else v
        for k, v in params.items()
    }
    return factory(**params)


def _takes_overrides(factory) -> bool:
    return inspect.isclass(factory) and issubclass(factory, Agent)


def make_controller(name: str, **params) -> Agent:
    """Build the registered controller ``name`` with keyword parameters (ValueError if unknown)."""
    _cls(name)
    return build_agent(name, **params)


def parse_parameters(agent, items) -> dict:
    """CLI ``key=value`` strings -> typed keyword parameters of ``agent`` (a registered name, or a class or factory).

    Values are converted to the type of the parameter's default: numbers,
    ``true``/``false`` for booleans, ``none`` for an unset optional number; a
    parameter without a default keeps the string.
    """
    defaults = agent_parameters(agent)
    label = agent if isinstance(agent, str) else getattr(agent, "__name__", repr(agent))
    out = {}
    for item in items:
        key, sep, raw = str(item).partition("=")
        key = key.strip().replace("-", "_")
        if not sep:
            raise ValueError(f"agent parameter {item!r} must be written key=value")
        if key not in defaults:
            raise ValueError(f"agent {label!r} has no parameter {key!r}; valid: {', '.join(sorted(defaults)) or '-'}")
        d = defaults[key]
        out[key] = raw.strip() if d is inspect.Parameter.empty else _convert(key, raw.strip(), d)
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
