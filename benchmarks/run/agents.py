"""Which agents a run holds, and under which labels: registered names, policy files, plug-ins, objects.

An item of ``vs-bench --controllers`` (or of :func:`benchmarks.evaluate_all`) is one of

* a registered name (``planned-ibvs``) or a shipped policy's name (``residual-ppo``);
* an SB3 policy file (``runs/ppo_s0/policy.zip``);
* a plug-in: an import path ``pkg.module:Class``, a file ``path/to/agent.py:Class``, or the
  name of an installed package's entry point (group ``vs_env.agents``);
* ``all``: every registered agent and every shipped policy;

optionally prefixed by a label, ``label=item``. Every agent of a run has a unique label,
its ``controller`` column in ``episodes.csv``:

* the registered name, the policy file's name without ``.zip``, the entry point's name, or a
  plug-in class's own ``name`` attribute (else the class name);
* where two file-based agents would share a label (two seeds' ``policy.zip``), or a file
  would take a registered or shipped name (``x/ibvs.zip``), the file-based ones are labelled
  by the end of their paths (``ppo_s0/policy``, ``x/ibvs``);
* a clash that no path can settle (two plug-ins of one name, or two identical labels given)
  is a ValueError asking for ``label=item``.

The same agent given twice (same source, same parameters) runs once.
"""

from __future__ import annotations

import copy
import os
import re
from dataclasses import dataclass, field, replace

__all__ = ["ControllerSpec", "resolve_controllers", "apply_parameters", "check_specs", "agent_spec",
           "describe_agents"]

_LABEL = re.compile(r"([A-Za-z0-9_.@+-]+)=(.+)\Z")


@dataclass(frozen=True)
class ControllerSpec:
    """An agent of a run: what to build (``kind``, ``ref``/``path``/``obj``, ``params``) and its label ``name``.

    ``kind``: ``"registered"`` (``ref``: the registered name, default ``name``), ``"policy"``
    (``path``: an SB3 ``.zip``), ``"plugin"`` (``ref``: ``pkg.module:Attr`` or
    ``/abs/path/agent.py:Attr``), ``"object"`` (``obj``: an agent instance, copied for every
    task, or a class or factory).
    """

    name: str
    kind: str = "registered"
    params: dict = field(default_factory=dict)
    path: str | None = None
    ref: str | None = None
    obj: object = field(default=None, compare=False, repr=False)
    explicit: bool = field(default=False, compare=False, repr=False)  # the label was given (label=item)

    def factory(self):
        """The class or factory this spec builds with its params (None for an agent instance)."""
        if self.kind == "registered":
            from controllers import _cls

            return _cls(self.ref or self.name)
        if self.kind == "policy":
            from controllers.learning.agent import LearnedAgent

            return LearnedAgent
        if self.kind == "plugin":
            from controllers import load_agent

            return load_agent(self.ref)
        return self.obj if callable(self.obj) else None

    def make(self):
        """A fresh agent (a copy of the object for ``kind="object"`` instances: tasks never share state)."""
        from controllers import build_agent

        if self.kind == "policy":
            return self.factory()(self.path, **self.params)
        f = self.factory()
        if f is None:
            if self.params:
                raise ValueError(f"agent {self.name!r} is an object: its parameters are set when you build it")
            return copy.deepcopy(self.obj)
        return build_agent(f, **self.params)

    def parameters(self) -> dict:
        """The agent's keyword parameters with their defaults (what ``--set`` may change)."""
        from controllers import agent_parameters

        f = self.factory()
        return {} if f is None else {k: v for k, v in agent_parameters(f).items() if k != "path"}

    def describe(self) -> dict:
        """The spec as JSON for ``run.json`` (an object by its type's import path)."""
        d = {"name": self.name, "kind": self.kind, "params": dict(self.params), "path": _portable(self.path)}
        ref = self.ref
        if self.kind == "object":
            t = self.obj if callable(self.obj) else type(self.obj)
            ref = f"{t.__module__}:{t.__qualname__}"
        if ref is not None and not (self.kind == "registered" and ref == self.name):
            d["ref"] = ref
        return d


#: The checkout's root: a shipped policy is recorded relative to it, so that a run resumes from any clone.
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _portable(path):
    """``path`` relative to the checkout when it is inside it (the shipped policies), else as given."""
    if not path:
        return path
    full = os.path.abspath(path)
    return os.path.relpath(full, _ROOT) if full.startswith(_ROOT + os.sep) else path


def _shipped() -> dict:
    try:
        from controllers.learning.agent import shipped_policies
    except ImportError:
        return {}
    return shipped_policies()


def _plugin_label(factory, fallback: str) -> str:
    own = vars(factory).get("name") if isinstance(factory, type) else None
    return own if isinstance(own, str) and own else fallback


def agent_spec(item, label: str | None = None) -> list[ControllerSpec]:
    """The spec(s) of one ``--controllers`` item (``"all"`` gives several), or of an agent object or class."""
    from controllers import CONTROLLERS, load_agent, plugin_agents

    if not isinstance(item, str):
        if isinstance(item, ControllerSpec):
            return [item if label is None else replace(item, name=label, explicit=True)]
        t = item if isinstance(item, type) else type(item)
        name = label or _plugin_label(t, getattr(t, "__name__", "agent"))
        return [ControllerSpec(name, "object", obj=item, explicit=label is not None)]
    raw = item.strip()
    m = _LABEL.match(raw)
    if m and label is None and "/" not in m.group(1):
        label, raw = m.group(1), m.group(2).strip()
    explicit = label is not None
    if raw == "all":
        if explicit:
            raise ValueError("'all' takes no label")
        return [s for n in list(CONTROLLERS) + list(_shipped()) for s in agent_spec(n)]
    shipped = _shipped()
    if raw.endswith(".zip") or (":" not in raw and (os.sep in raw or "/" in raw)):
        if not os.path.isfile(raw) or not os.access(raw, os.R_OK):
            raise ValueError(f"cannot read policy file {raw!r}; give a readable SB3 .zip, a plug-in pkg.module:Class or "
                             f"path/agent.py:Class, or one of: {', '.join(CONTROLLERS)}")
        path = os.path.abspath(raw)
        return [ControllerSpec(label or os.path.splitext(os.path.basename(raw))[0], "policy", path=path,
                               explicit=explicit)]
    if ":" in raw:
        target, _, attr = raw.rpartition(":")
        is_file = target.endswith(".py") or os.sep in target or "/" in target
        ref = f"{os.path.abspath(target)}:{attr}" if is_file else raw
        factory = load_agent(ref)
        return [ControllerSpec(label or _plugin_label(factory, attr), "plugin", path=ref.rpartition(":")[0] if is_file
                               else None, ref=ref, explicit=explicit)]
    if raw in shipped:
        return [ControllerSpec(label or raw, "policy", path=shipped[raw], explicit=explicit)]
    if raw in CONTROLLERS:
        return [ControllerSpec(label or raw, "registered", ref=raw if label else None, explicit=explicit)]
    plugins = plugin_agents()
    if raw in plugins:
        return [ControllerSpec(label or raw, "plugin", ref=plugins[raw], explicit=explicit)]
    valid = list(CONTROLLERS) + list(shipped) + list(plugins) + ["all", "<path/to/policy.zip>", "<pkg.module:Class>",
                                                                 "<path/to/agent.py:Class>"]
    raise ValueError(f"unknown controller {raw!r}; valid choices: {', '.join(valid)}")


def _path_label(path: str, k: int) -> str:
    parts = os.path.normpath(os.path.splitext(path)[0]).split(os.sep)
    return "/".join(parts[-k:])


def _unique_labels(specs: list[ControllerSpec]) -> list[ControllerSpec]:
    from controllers import CONTROLLERS

    reserved = set(CONTROLLERS) | set(_shipped())
    out: list[ControllerSpec] = []
    for s in specs:  # the same agent twice runs once
        if not any(o == s for o in out):
            out.append(s)
    # A file-based agent may not take a registered or shipped name it is not; a shipped policy keeps its own.
    shipped = _shipped()
    movable = [s.path is not None and not s.explicit and not (s.kind == "policy" and s.path == shipped.get(s.name))
               for s in out]
    by_label: dict[str, list[int]] = {}
    for i, s in enumerate(out):
        by_label.setdefault(s.name, []).append(i)
    for label, idx in by_label.items():
        if len(idx) == 1 and not (movable[idx[0]] and label in reserved):
            continue
        if sum(not movable[i] for i in idx) > 1:
            raise ValueError(f"two agents of this run would both be labelled {label!r}: "
                             "name them with label=item (vs-bench --controllers a=...,b=...; evaluate(..., label=...))")
        move = [i for i in idx if movable[i]]
        others = {s.name for j, s in enumerate(out) if j not in move}
        for k in range(2, 64):
            new = [_path_label(out[i].path, k) for i in move]
            if len(set(new)) == len(new) and not (set(new) & others):
                for i, n in zip(move, new):
                    out[i] = replace(out[i], name=n)
                break
        else:
            raise ValueError(f"two agents of this run would both be labelled {label!r} and their paths do not tell "
                             "them apart: name them with label=item")
    return out


def resolve_controllers(items, params: dict | None = None) -> list[ControllerSpec]:
    """Specs with unique labels from ``--controllers`` items (or agent objects); ValueError names the choices.

    ``params`` maps a label to keyword parameters (strings are converted, see :func:`apply_parameters`).
    """
    specs: list[ControllerSpec] = []
    for item in items:
        if isinstance(item, str) and not item.strip():
            continue
        specs.extend(agent_spec(item))
    if not specs:
        raise ValueError("no controller given")
    specs = _unique_labels(specs)
    return apply_parameters(specs, params or {})


def apply_parameters(specs: list[ControllerSpec], params: dict) -> list[ControllerSpec]:
    """Give each labelled spec its parameters ``{label: {key: value or "string"}}`` (ValueError: an unknown label or key)."""
    labels = [s.name for s in specs]
    for label in params:
        if label not in labels:
            raise ValueError(f"--set names {label!r}, which is not in this run (controllers: {', '.join(labels)})")
    out = []
    for s in specs:
        p = params.get(s.name)
        if not p:
            out.append(s)
            continue
        known = s.parameters()
        unknown = sorted(set(p) - set(known))
        if unknown:
            raise ValueError(f"agent {s.name!r} has no parameter {', '.join(unknown)}; valid: "
                             f"{', '.join(sorted(known)) or '-'}")
        out.append(replace(s, params={**s.params, **p}))
    return out


def check_specs(specs: list[ControllerSpec]) -> None:
    """Build every user-given agent once, so a bad parameter or a rejected policy file fails before any output.

    Shipped policies are the project's own, tested files: loading them here would only add
    torch's import time to every run, so they are checked by their workers.
    """
    shipped = set(_shipped().values())
    for s in specs:
        if s.kind == "policy" and s.path in shipped:
            continue
        try:
            s.make()
        except (ValueError, TypeError) as exc:
            msg = " ".join(str(exc).split())
            if s.kind == "policy" and os.path.basename(s.path) not in msg:
                msg = f"policy {s.path!r} rejected: {msg}"
            elif s.name not in msg:
                msg = f"agent {s.name!r}: {msg}"
            raise ValueError(msg) from None


def describe_agents(extra=()) -> str:
    """Every agent ``vs-bench`` can run (registered, shipped, plug-ins of installed packages, and ``extra``
    items) with its parameters and defaults: what ``vs-bench --list`` prints."""
    from controllers import CONTROLLERS, ENTRY_POINT_GROUP, plugin_agents

    lines = []
    groups = [("registered", list(CONTROLLERS)), ("shipped policies", list(_shipped())),
              (f"plug-ins (entry points {ENTRY_POINT_GROUP})", list(plugin_agents())), ("given", list(extra))]
    for title, items in groups:
        if not items:
            continue
        lines.append(f"{title}:")
        for item in items:
            try:
                specs = agent_spec(item)
            except (ValueError, ImportError) as exc:  # a broken plug-in must not hide the others
                lines.append(f"  {item}: cannot be loaded ({' '.join(str(exc).split())})")
                continue
            for s in specs:
                try:
                    ps = s.parameters()
                except (ValueError, ImportError) as exc:
                    lines.append(f"  {s.name}: cannot be loaded ({' '.join(str(exc).split())})")
                    continue
                src = s.ref or s.path or s.name
                lines.append(f"  {s.name}" + (f"  ({src})" if src != s.name else ""))
                lines.append("      " + (", ".join(f"{k}={_show(v)}" for k, v in ps.items()) or "(no parameters)"))
    return "\n".join(lines)


def _show(v) -> str:
    import inspect

    return "<required>" if v is inspect.Parameter.empty else repr(v)
