"""The observation layout: the ``Dict`` space, its bounds, and the per-episode float32 template.

Keys (float32 ``Box`` es; N points, M lines):

=====================  =======  ==============================================================
key                    shape    content
=====================  =======  ==============================================================
``features``           (2N,)    current pixels ``[u0, v0, u1, v1, ...]`` (last seen value of a feature that is not visible)
``reference``          (2N,)    planned ``s*(t)`` (Mezouar & Chaumette; docs/math.md §Image trajectories of points)
``reference_velocity`` (2N,)    ``ds*/dt`` in px/s: ``path.point_velocities(t/T) / T``; 0 once ``t >= T``
``desired``            (2N,)    ``s*(1)``: the desired image
``reference_depth``    (N,)     ``d-hat* rho-hat_i(t)`` (m), the plan's depth estimates
``phase``              (1,)     ``t/T`` clipped to [0, 1]
``visible``            (N,)     1.0 when the feature is measured in this image, else 0.0
``lines`` ...          (3M,)    pinhole line targets: current, ``reference_lines``, ``desired_lines``, ``(a, b, c)`` with a^2 + b^2 = 1
``conics`` ...         (6M,)    unified camera line targets: upper triangle of the unit-Frobenius conic in image-normalised coordinates (and ``reference_conics``, ``desired_conics``)
``reference_distance`` (N,)     unified camera only: ``d-hat* |X_i(t)|/d*`` (m), for its interaction matrix
``achieved_goal``      (2N,)    = ``features`` (goal-conditioned convention of SB3's HER)
``desired_goal``       (2N,)    = ``reference`` (``reward="tracking"``) or ``desired`` (``"goal"``, ``"progress"``)
=====================  =======  ==============================================================

Bounds: ``features`` and ``desired`` lie in the image ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``;
``reference`` in the image grown by one image size on each side; ``reference_velocity``
in ``+-max(W, H)/dt`` (a feature crossing the image in one step); depths in
``[0, MAX_DEPTH]`` m (``[-MAX_DEPTH, MAX_DEPTH]`` for the unified camera, which sees points
with Z < 0). Values are clipped to the bounds (documented, never silently NaN).

One float32 row per plan instant holds every key, the static ones filled at reset; a
step copies one row, writes the current features into it and hands out views of that
fresh buffer (one copy instead of one per key).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["ObservationLayout", "MAX_DEPTH", "conic_observation"]

#: Upper bound of the depth observations (m).
MAX_DEPTH = 10.0


def conic_observation(C, width: int, height: int) -> np.ndarray:
    """(..., 6) observation of pixel conics: ``S^T C S`` in image-normalised coordinates.

    ``x_px = S x_n`` with ``S = [[s, 0, c_u], [0, s, c_v], [0, 0, 1]]``, ``s = max(W, H)/2``
    and ``c`` the image centre: a fixed similarity (no K), so that the entries are of order 1
    (pixel conics have entries ~1/f^2). Scaled to unit Frobenius norm, upper triangle
    ``[c00, c01, c02, c11, c12, c22]``; the sign is that of eq. (6)'s conic (quadratic in h).
    """
    s = max(width, height) / 2.0
    S = np.array([[s, 0.0, (width - 1) / 2.0], [0.0, s, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    Cn = S.T @ np.asarray(C, float) @ S
    Cn = Cn / np.linalg.norm(Cn, axis=(-2, -1), keepdims=True)
    iu = np.triu_indices(3)
    return Cn[..., iu[0], iu[1]]


class ObservationLayout:
    """The ``Dict`` observation space of an env and the float32 rows that fill it."""

    def __init__(self, width: int, height: int, n_points: int, n_lines: int, dt: float, unified: bool, goal: str):
        self.W, self.H, self.N, self.M = int(width), int(height), int(n_points), int(n_lines)
        self.unified, self.goal = bool(unified), goal
        self.lines_key = "conics" if unified else "lines"
        W, H, N, M = self.W, self.H, self.N, self.M
        img_lo, img_hi = np.tile([-0.5, -0.5], N), np.tile([W - 0.5, H - 0.5], N)
        ref_lo, ref_hi = np.tile([-W - 0.5, -H - 0.5], N), np.tile([2 * W - 0.5, 2 * H - 0.5], N)
        vmax = max(W, H) / dt
        b = {
            "features": (img_lo, img_hi),
            "reference": (ref_lo, ref_hi),
            "reference_velocity": (np.full(2 * N, -vmax), np.full(2 * N, vmax)),
            "desired": (img_lo, img_hi),
            # A unified camera sees points behind its Z = 0 plane (xi > 0): their depth is negative.
            "reference_depth": (np.full(N, -MAX_DEPTH if unified else 0.0), np.full(N, MAX_DEPTH)),
            "phase": (np.zeros(1), np.ones(1)),
            "visible": (np.zeros(N), np.ones(N)),
        }
        if M:
            if unified:
                for key in ("conics", "reference_conics", "desired_conics"):
                    b[key] = (np.full(6 * M, -1.0), np.full(6 * M, 1.0))
            else:
                C = 3.0 * (W + H)
                lo, hi = np.tile([-1.0, -1.0, -C], M), np.tile([1.0, 1.0, C], M)
                for key in ("lines", "reference_lines", "desired_lines"):
                    b[key] = (lo, hi)
        if unified:
            b["reference_distance"] = (np.zeros(N), np.full(N, MAX_DEPTH))
        b["achieved_goal"] = b["features"]
        b["desired_goal"] = b["reference" if goal == "reference" else "desired"]
        self.bounds = b
        f32 = np.float32
        bounds32 = {k: (lo.astype(f32), hi.astype(f32)) for k, (lo, hi) in b.items()}
        self.space = spaces.Dict({k: spaces.Box(lo, hi, dtype=f32) for k, (lo, hi) in bounds32.items()})
        self.layout, start = [], 0
        for key, space in self.space.spaces.items():
            self.layout.append((key, start, start + space.shape[0]))
            start += space.shape[0]
        self.size = start
        self.slices = {key: slice(a, c) for key, a, c in self.layout}

    def _clip32(self, key, a) -> np.ndarray:
        return np.clip(a, *self.bounds[key]).astype(np.float32)

    def line_values(self, lines) -> np.ndarray:
        """Flat observation of lines (..., M, 3) (clipped) or conics (..., M, 3, 3) (normalised,
        :func:`conic_observation`), over any leading axes."""
        lines = np.asarray(lines)
        if self.unified:
            c = conic_observation(lines, self.W, self.H)
            return c.reshape(c.shape[:-2] + (-1,))
        lo, hi = self.bounds["lines"]
        return np.clip(lines.reshape(lines.shape[:-2] + (-1,)), lo, hi)

    def template(self, ref, s_star, lines_star) -> np.ndarray:
        """(n+1, size) float32: every key of every plan instant, the current-feature keys left 0.

        Batched: a reference with a leading batch axis (``points`` (B, n+1, N, 2)), ``s_star``
        (B, N, 2) and ``lines_star`` (B, M, ...) give (B, n+1, size), row for row the same values.
        """
        lead = ref.points.shape[:-2]  # (n+1,) or (B, n+1)
        N = self.N

        def flat(a, tail=0):
            return np.asarray(a).reshape(np.shape(a)[: a.ndim - tail] + (-1,))

        rows = {
            "reference": self._clip32("reference", flat(ref.points, 2)),
            "reference_velocity": self._clip32("reference_velocity", flat(ref.velocities, 2)),
            "reference_depth": self._clip32("reference_depth", ref.depths),
            "phase": np.broadcast_to(ref.phase.astype(np.float32)[..., None], lead + (1,)),
        }
        if self.unified:
            rows["reference_distance"] = self._clip32("reference_distance", ref.distances)
        # The per-episode constants get a plan-instant axis to broadcast along.
        desired32 = self._clip32("desired", flat(s_star, 2))[..., None, :]
        rows["desired"] = np.broadcast_to(desired32, lead + (2 * N,))
        rows["visible"] = np.ones(lead + (N,), np.float32)
        rows["desired_goal"] = rows["reference"] if self.goal == "reference" else rows["desired"]
        if self.M:
            if self.unified:
                rows["reference_conics"] = flat(conic_observation(ref.lines, self.W, self.H), 2).astype(np.float32)
                star = flat(conic_observation(lines_star, self.W, self.H), 2).astype(np.float32)
                rows["desired_conics"] = np.broadcast_to(star[..., None, :], lead + (6 * self.M,))
            else:
                rows["reference_lines"] = self._clip32("reference_lines", flat(ref.lines, 2))
                star = self._clip32("desired_lines", flat(lines_star, 2))
                rows["desired_lines"] = np.broadcast_to(star[..., None, :], lead + (3 * self.M,))
        template = np.zeros(lead + (self.size,), np.float32)
        for key, a, c in self.layout:
            src = rows.get(key)
            if src is not None:
                template[..., a:c] = src
        return template

    def fill(self, buf: np.ndarray, s, visible, lines=None, all_visible: bool = False) -> dict:
        """The observation dict: fresh template row(s) ``buf`` ((size,) or (B, size)) with the current
        features (..., N, 2), visibility (..., N) (the template holds ones: ``all_visible`` skips the
        write) and lines written in; the keys are views of ``buf``."""
        sl = self.slices
        if buf.ndim == 1:
            f = s.reshape(-1)
            buf[sl["features"]] = f
            buf[sl["achieved_goal"]] = f
            if not all_visible:
                buf[sl["visible"]] = visible
            if self.M:
                buf[sl[self.lines_key]] = self.line_values(lines)
            return {key: buf[a:c] for key, a, c in self.layout}
        f = s.reshape(len(buf), -1)
        buf[:, sl["features"]] = f
        buf[:, sl["achieved_goal"]] = f
        if not all_visible:
            buf[:, sl["visible"]] = visible
        if self.M:
            buf[:, sl[self.lines_key]] = self.line_values(lines)
        return {key: buf[:, a:c] for key, a, c in self.layout}
