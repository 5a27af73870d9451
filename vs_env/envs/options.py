"""Reset options: validated once per reset, before any draw (``ValueError`` naming the bad one).

Keys (all optional; ``OPTION_KEYS``): ``cdMo``, ``cMo`` (4x4 rigid poses of the object in the
desired/initial camera; both given = one candidate, checked, not redrawn), ``rotation_deg`` (an
angle or a (low, high) range within [0, 180]), ``axis`` (in F*), ``translation`` (a magnitude or a
3-vector in F*, at most ``MAX_TRANSLATION``), ``calibration_error`` (relative errors of
(fx, fy, cx, cy), > -1), ``depth_error`` (the factor d-hat*/d*), ``noise_px`` (at most a quarter of
the image), ``distortion_hat`` (the assumed lens's ``(k1, k2, p1, p2, k3)`` for this episode, pinhole camera;
zeros: assumed distortion-free; absent: the env's ``distortion_hat``), ``motion`` and ``target`` (must be the env's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vs_env._checks import as_float, as_matrix, as_vector, check_choice

__all__ = ["ResetRequest", "parse_options", "calibrated_K", "calibration_error_vector", "rigid_pose", "check_rotation_option",
           "check_translation_option", "OPTION_KEYS", "MAX_TRANSLATION"]

#: Largest initial translation a reset option may ask for (m): beyond it the target shrinks to a few pixels.
MAX_TRANSLATION = 1.0
#: Largest relative calibration error (+1,000%): beyond it K-hat is a different camera, not a miscalibrated one.
MAX_CALIBRATION_ERROR = 10.0
OPTION_KEYS = frozenset(
    {"cdMo", "cMo", "rotation_deg", "axis", "translation", "calibration_error", "depth_error", "noise_px", "motion", "target",
     "distortion_hat"}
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
    distortion_hat: np.ndarray | None = None  # (5,) the episode's assumed lens (zeros: none); None: the env's

    @property
    def explicit(self) -> bool:
        """Both poses given: one candidate, no redraw."""
        return self.cdMo is not None and self.cMo is not None


def parse_options(opts: dict | None, *, target_name: str, motion: str, noise_px: float, calibration_error,
                  depth_error: float, max_noise_px: float) -> ResetRequest:
    """Validate the reset options against the env's defaults (``ValueError`` naming the bad one)."""
    if opts is None:
        opts = {}
    if not isinstance(opts, dict):
        raise ValueError(f"reset options must be a dict (or None), got {type(opts).__name__} {opts!r:.60}")
    opts = dict(opts)
    unknown = set(opts) - OPTION_KEYS
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown, key=str)}; valid: {sorted(OPTION_KEYS)}")
    if "target" in opts and opts["target"] != target_name:
        raise ValueError(
            f"options['target'] = {opts['target']!r} differs from the env's target {target_name!r}; "
            "the observation space depends on the target: make another env with target=..."
        )
    motion = check_choice(opts.get("motion", motion), ("general", "rotation", "translation"), "options['motion']")
    if "translation" in opts and opts["translation"] is not None:
        check_translation_option(opts["translation"])
    if "rotation_deg" in opts and opts["rotation_deg"] is not None:
        check_rotation_option(opts["rotation_deg"])
    if motion == "rotation" and opts.get("translation") is not None and np.any(np.asarray(opts["translation"], float) != 0):
        raise ValueError("motion='rotation' plans a pure rotation: the translation option must be 0 (or absent)")
    if motion == "translation" and opts.get("rotation_deg") is not None and np.any(np.asarray(opts["rotation_deg"], float) != 0):
        raise ValueError("motion='translation' plans a pure translation: rotation_deg must be 0 (or absent)")
    noise = as_float(opts.get("noise_px", noise_px), "options['noise_px']", lo=0.0, hi=max_noise_px)
    err = calibration_error_vector(opts.get("calibration_error", calibration_error), "options['calibration_error']")
    depth_factor = as_float(opts.get("depth_error", depth_error), "options['depth_error'] (the factor d-hat*/d*)",
                            lo=0.0, lo_open=True)
    req = ResetRequest(motion, noise, err, depth_factor)
    for key in ("cdMo", "cMo"):
        if key in opts:
            setattr(req, key, rigid_pose(opts[key], f"options['{key}']"))
    req.rotation_deg, req.translation = opts.get("rotation_deg"), opts.get("translation")
    if opts.get("distortion_hat") is not None:
        from vs_env.geometry.distortion import as_distortion

        d_hat = as_distortion(opts["distortion_hat"], "options['distortion_hat']")
        req.distortion_hat = np.zeros(5) if d_hat is None else d_hat
    if opts.get("axis") is not None:
        axis = as_vector(opts["axis"], "options['axis']", (3,))
        if not np.any(axis):
            raise ValueError("options['axis'] must be a non-zero 3-vector (in the desired camera frame), got [0, 0, 0]")
        req.axis = opts["axis"]
    return req


def calibration_error_vector(err, name: str = "calibration_error") -> np.ndarray:
    """Relative errors of (fx, fy, cx, cy): a scalar (all four) or a 4-vector, each in (-1, MAX_CALIBRATION_ERROR]."""
    e = as_vector(err, name + " (relative errors of fx, fy, cx, cy)", (0, 4), lo=-1.0, lo_open=True,
                  hi=MAX_CALIBRATION_ERROR)
    return np.full(4, float(e)) if e.ndim == 0 else e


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
