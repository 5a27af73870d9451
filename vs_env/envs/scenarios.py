"""Scenario sampling: the desired and the initial camera poses of an episode.

The desired pose faces the target: the camera looks along the board's inward
normal from a distance ``D ~ U(depth_range)`` (0.5 m by default), with a random
roll about its optical axis, a small tilt (``tilt_deg``) and a small lateral
offset of the aimed point. The initial pose is the desired one moved by the
scenario knobs, expressed in the desired camera frame F*:

    c*Mc = [ R_rel   p - R_rel p + t ]      R_rel = exp(theta a)

* ``rotation_deg`` (theta) about the unit ``axis`` a (random if not given;
  ``axis=(0, 0, 1)`` is a pure roll about the optical axis);
* the pivot p: the target centre for ``motion="general"`` (the camera orbits the
  target, so it stays in view), the camera centre for ``motion="rotation"``
  (a pure rotation, as Prop. 1 assumes);
* ``translation`` t: a 3-vector in F* (m), or a magnitude with a random direction;
  forced to 0 for ``motion="rotation"``, and the rotation to 0 for
  ``motion="translation"``.

Everything random comes from the env's ``np_random``; a candidate that fails a
check (visibility at both ends, reachability, a valid plan) is replaced by the
next draw, so the same seed always gives the same scenario.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vs_env.geometry.se3 import exp_so3, inverse_pose, make_pose

__all__ = ["ScenarioConfig", "sample_desired", "initial_from_desired", "draw_knobs"]


@dataclass
class ScenarioConfig:
    """Default ranges of the scenario sampler (all documented defaults).

    depth_range : distance of the desired camera to the target centre (m).
    tilt_deg : maximal tilt of the desired optical axis from the board normal.
    offset : maximal lateral offset (m) of the aimed point from the target centre.
    rotation_range_deg : range of theta when ``rotation_deg`` is not given.
    translation_range : range of |t| (m) when ``translation`` is not given.
    """

    depth_range: tuple = (0.45, 0.55)
    tilt_deg: float = 5.0
    offset: float = 0.01
    rotation_range_deg: tuple = (0.0, 60.0)
    translation_range: tuple = (0.0, 0.1)


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def sample_desired(rng, cfg: ScenarioConfig, centre=np.zeros(3)) -> np.ndarray:
    """cdMo of a camera facing the target (object frame: board in z = 0, facing +z)."""
    D = rng.uniform(*cfg.depth_range)
    roll = rng.uniform(-np.pi, np.pi)
    phi = rng.uniform(0.0, 2.0 * np.pi)
    tilt = np.radians(cfg.tilt_deg) * np.sqrt(rng.uniform())
    aim = np.asarray(centre, float) + np.array([*rng.uniform(-cfg.offset, cfg.offset, size=2), 0.0])
    # Camera axes in o: z_c = -z_o (looking at the front face), then roll and tilt.
    oRc = exp_so3([0.0, 0.0, roll]) @ np.diag([1.0, -1.0, -1.0]) @ exp_so3(tilt * np.array([np.cos(phi), np.sin(phi), 0.0]))
    o_c = aim - oRc @ np.array([0.0, 0.0, D])
    return inverse_pose(make_pose(oRc, o_c))


def draw_knobs(rng, cfg: ScenarioConfig, motion: str, rotation_deg=None, axis=None, translation=None):
    """(theta_rad, axis (3,), t (3,)) from the options, random where not given (ValueError on bad knobs)."""
    if rotation_deg is None:
        rotation_deg = rng.uniform(*cfg.rotation_range_deg)
    else:
        r = np.asarray(rotation_deg, float)
        if not np.all(np.isfinite(r)) or r.shape not in ((), (2,)):
            raise ValueError(f"rotation_deg must be a finite angle or a (low, high) range in degrees, got {rotation_deg!r}")
        rotation_deg = rng.uniform(r[0], r[1]) if r.shape == (2,) else float(r)
    if axis is None:
        a = _unit(rng)
    else:
        a = np.asarray(axis, float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
            raise ValueError(f"axis must be a finite non-zero 3-vector (in the desired camera frame), got {axis!r}")
        a = a / np.linalg.norm(a)
    if translation is None:
        translation = rng.uniform(*cfg.translation_range)
    t = np.asarray(translation, float)
    if t.shape not in ((), (3,)) or not np.all(np.isfinite(t)):
        raise ValueError(f"translation must be a finite magnitude (m) or a 3-vector in the desired camera frame, got {translation!r}")
    if t.ndim == 0:
        t = float(t) * _unit(rng)
    theta = np.radians(float(rotation_deg))
    if motion == "rotation":
        t = np.zeros(3)
    elif motion == "translation":
        theta = 0.0
    return theta, a, t


def initial_from_desired(cdMo: np.ndarray, theta: float, axis, t, pivot_on_target: bool) -> np.ndarray:
    """cMo of the initial camera: ``c*Mc = [R_rel, p - R_rel p + t]``, ``cMo = (c*Mc)^-1 cdMo``."""
    R_rel = exp_so3(theta * np.asarray(axis, float))
    p = cdMo[:3, 3] if pivot_on_target else np.zeros(3)
    cdMc = make_pose(R_rel, p - R_rel @ p + np.asarray(t, float))
    return inverse_pose(cdMc) @ cdMo
