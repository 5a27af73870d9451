"""Reset options: validated once per reset, before any draw (``ValueError`` naming the bad one).

Keys (all optional; ``OPTION_KEYS``): ``cdMo``, ``cMo`` (4x4 rigid poses of the object in the
desired/initial camera; both given = one candidate, checked, not redrawn), ``rotation_deg`` (an
angle or a (low, high) range within [0, 180]), ``axis`` (in F*), ``translation`` (a magnitude or a
3-vector in F*, at most ``MAX_TRANSLATION``), ``calibration_error`` (relative errors of
(fx, fy, cx, cy), > -1), ``depth_error`` (the factor d-hat*/d*), ``noise_px`` (at most a quarter of
the image), ``motion`` and ``target`` (must be the env's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vs_env._checks import as_matrix

__all__ = ["ResetRequest", "parse_options", "calibrated_K", "rigid_pose", "check_rotation_option",
           "check_translation_option", "OPTION_KEYS", "MAX_TRANSLATION"]

#: Largest initial translation a reset option may ask for (m): beyond it the target shrinks to a few pixels.
MAX_TRANSLATION = 1.0
OPTION_KEYS = frozenset(
    {"cdMo", "cMo", "rotation_deg", "axis", "translation", "calibration_error", "depth_error", "noise_px", "motion", "target"}
)


def check_rotation_option(rotation_deg) -> np.ndarray:
    """An angle or a (low, high) range, in degrees within [0, 180] (beyond 180 an angle aliases silently)."""
    try:
        r = np.asarray(rotation_deg, float)
    except (TypeError, ValueError):
        r = np.full(3, np.nan)
    ok = r.shape in ((), (2,)) and np.all(np.isfinite(r)) and np.all((r >= 0.0) & (r <= 180.0))
    if not ok or (r.shape == (2,) and r[0] > r[1]):
        raise ValueError(f"rotation_deg must be an angle or a (low, high) range in degrees within [0, 180], got {rotation_deg!r}")
    return r


def check_translation_option(translation) -> np.ndarray:
    """A magnitude (m) or a 3-vector in F*, of norm at most ``MAX_TRANSLATION``."""
    try:
        t = np.asarray(translation, float)
    except (TypeError, ValueError):
        t = np.full(4, np.nan)
    if t.shape not in ((), (3,)) or not np.all(np.isfinite(t)):
        raise ValueError(f"translation must be a finite magnitude (m) or a 3-vector in the desired camera frame, got {translation!r}")
    if (t.ndim == 0 and not 0.0 <= float(t) <= MAX_TRANSLATION) or (t.ndim == 1 and np.linalg.norm(t) > MAX_TRANSLATION):
        raise ValueError(f"translation must be at most MAX_TRANSLATION = {MAX_TRANSLATION:g} m (and a magnitude >= 0), "
                         f"got {translation!r}: farther away the target shrinks to a few pixels")
    return t


@dataclass
class ResetRequest:
    """Reset options, validated once: what a draw may not change, and the knobs it draws from."""

    motion: str
    noise_px: float
    calibration_error: np.ndarray  # (4,) relative errors of (fx, fy, cx, cy)
    depth_factor: float
    cdMo: np.ndarray | None = None
    cMo: np.ndarray | None = None
    rotation_deg: object = None
    axis: object = None
    translation: object = None

    @property
    def explicit(self) -> bool:
        """Both poses given: one candidate, no redraw."""
        return self.cdMo is not None and self.cMo is not None


def parse_options(opts: dict | None, *, target_name: str, motion: str, noise_px: float, calibration_error,
                  depth_error: float, max_noise_px: float) -> ResetRequest:
    """Validate the reset options against the env's defaults (``ValueError`` naming the bad one)."""
    opts = dict(opts or {})
    unknown = set(opts) - OPTION_KEYS
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; valid: {sorted(OPTION_KEYS)}")
    if "target" in opts and opts["target"] != target_name:
        raise ValueError(
            f"options['target'] = {opts['target']!r} differs from the env's target {target_name!r}; "
            "the observation space depends on the target: make another env with target=..."
        )
    motion = opts.get("motion", motion)
    if motion not in ("general", "rotation", "translation"):
        raise ValueError(f"unknown motion {motion!r}; valid choices: general, rotation, translation")
    if motion == "rotation" and np.any(np.asarray(opts.get("translation", 0.0), float) != 0):
        raise ValueError("motion='rotation' plans a pure rotation: the translation option must be 0 (or absent)")
    if motion == "translation" and np.any(np.asarray(opts.get("rotation_deg", 0.0), float) != 0):
        raise ValueError("motion='translation' plans a pure translation: rotation_deg must be 0 (or absent)")
    noise = float(opts.get("noise_px", noise_px))
    if not (math.isfinite(noise) and 0.0 <= noise <= max_noise_px):
        raise ValueError(f"noise_px must be a finite number in [0, {max_noise_px:g}] px (a quarter of the image), got {noise}")
    err = _calibration_error(opts.get("calibration_error", calibration_error))
    depth_factor = float(opts.get("depth_error", depth_error))
    if not (math.isfinite(depth_factor) and depth_factor > 0):
        raise ValueError(f"depth_error is the factor d-hat*/d* and must be positive, got {depth_factor}")
    req = ResetRequest(motion, noise, err, depth_factor)
    for key in ("cdMo", "cMo"):
        if key in opts:
            setattr(req, key, rigid_pose(opts[key], f"options['{key}']"))
    if opts.get("rotation_deg") is not None:
        check_rotation_option(opts["rotation_deg"])
        req.rotation_deg = opts["rotation_deg"]
    if opts.get("translation") is not None:
        check_translation_option(opts["translation"])
        req.translation = opts["translation"]
    req.axis = opts.get("axis")
    return req


def _calibration_error(err) -> np.ndarray:
    e = np.asarray(err, float)
    if e.ndim == 0:
        e = np.full(4, float(e))
    if e.shape != (4,) or not np.all(np.isfinite(e)):
        raise ValueError(f"calibration_error must be a finite scalar or a 4-vector (fx, fy, cx, cy), got {err!r}")
    if np.any(e <= -1):
        raise ValueError(f"calibration_error must be > -1 (relative error), got {err!r}")
    return e


def calibrated_K(K: np.ndarray, err: np.ndarray) -> np.ndarray:
    """K-hat: ``fx, fy, cx, cy`` of the true K scaled by ``1 + err``."""
    K = K.copy()
    K[0, 0] *= 1 + err[0]
    K[1, 1] *= 1 + err[1]
    K[0, 2] *= 1 + err[2]
    K[1, 2] *= 1 + err[3]
    return K


def rigid_pose(M, name) -> np.ndarray:
    M = as_matrix(M, (4, 4), name)
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0 or not np.allclose(M[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} must be a rigid transformation (rotation block orthonormal, det +1, last row [0, 0, 0, 1])")
    return M
