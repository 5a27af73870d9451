"""What an agent was reset on: the observation layout that every ``act`` is checked against.

An agent's episode context (assumed camera, d-hat*, planned depths of N points) holds for the
observations of the episode it was reset on. :class:`InputLayout` records, at ``reset``, the
observation's keys and their shapes with the batch axis (so the batch size, the number of points
``N = len(features) / 2`` and of lines, and the camera model, which shows in the keys: a unified
camera's observation has ``reference_distance``, its line targets ``conics`` rather than
``lines``). ``act`` then compares shapes only (one dict comprehension and one dict comparison per
step, no copy, no arithmetic), and an observation of another episode layout is refused with what
changed, e.g. "reset on 4 points, act got 8".
"""

from __future__ import annotations

__all__ = ["InputLayout"]

_LINE_KEYS = (("lines", 3), ("conics", 6))


def _shapes(obs: dict) -> dict:
    return {k: v.shape for k, v in obs.items()}


def _points(shapes: dict) -> int | None:
    s = shapes.get("features")
    return None if s is None else s[-1] // 2


def _camera(shapes: dict) -> str:
    return "unified" if "reference_distance" in shapes or "conics" in shapes else "pinhole"


class InputLayout:
    """The keys and shapes ``(B, ...)`` of the observation an agent was reset on (float64 batch dict)."""

    __slots__ = ("shapes",)

    def __init__(self, obs: dict):
        self.shapes = _shapes(obs)

    @property
    def batch_size(self) -> int:
        return self.shapes["features"][0]

    def check(self, obs: dict, when: str = "act") -> None:
        """Raise ValueError naming what changed if ``obs`` (float64 batch dict) has another layout."""
        if _shapes(obs) != self.shapes:
            raise ValueError(self.difference(obs, when))

    def difference(self, obs: dict, when: str = "act") -> str:
        """What differs between the recorded layout and ``obs``'s, in words."""
        old, new = self.shapes, _shapes(obs)
        what = []
        if old["features"][0] != new["features"][0]:
            what.append(f"reset on a batch of {old['features'][0]}, {when} got {new['features'][0]}")
        if new["features"][-1] % 2:
            what.append(f"{when} got features of odd length {new['features'][-1]} (two pixel coordinates per point)")
        elif _points(old) != _points(new):
            what.append(f"reset on {_points(old)} points, {when} got {_points(new)}")
        for key, width in _LINE_KEYS:
            m_old, m_new = (s[key][-1] // width if key in s else 0 for s in (old, new))
            if m_old != m_new:
                what.append(f"reset on {m_old} {key}, {when} got {m_new}")
        if _camera(old) != _camera(new):
            what.append(f"reset on a {_camera(old)} camera's observation, {when} got a {_camera(new)} camera's")
        added, missing = sorted(set(new) - set(old)), sorted(set(old) - set(new))
        if added:
            what.append(f"keys added: {', '.join(added)}")
        if missing:
            what.append(f"keys missing: {', '.join(missing)}")
        changed = [f"{k} {old[k][1:]} -> {new[k][1:]}" for k in old if k in new and old[k][1:] != new[k][1:]]
        if changed and _points(old) == _points(new):  # a new point count explains the other shapes
            what.append(f"shapes: {', '.join(changed)}")
        return ("the observation does not match the one the agent was reset on (" + "; ".join(what)
                + "): call reset(observation, info) at the start of every episode")
