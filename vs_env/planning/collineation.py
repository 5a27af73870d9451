"""Closed-form collineation paths G(q) of Mezouar & Chaumette, Propositions 1-3.

Each path gives ``G(q)`` at exact scale (so that ``[G x*]_3 = Z/Z* > 0``),
``dG/dq``, the epipole ``e0`` at the scale ``K t0`` (zero without translation),
the estimated plane normal ``n*`` and the estimated camera path
``R(q) = R0 exp(q log R0^T)``, ``b(q)/d* = (1 - q) t0``. All are vectorised
over q of shape (T,).
"""

from __future__ import annotations

import numpy as np

from vs_env.geometry.se3 import exp_so3, log_so3, project_to_so3, skew

__all__ = ["RotationPath", "TranslationPath", "GeneralPath", "PROP1_MARGIN_DEG", "MOTION_MODEL_TOL"]

#: Prop. 1 refuses rotations within this many degrees of 180°: there G0 does not
#: determine the path, and near it the path is ill-conditioned like 1/(pi - phi)
#: (docs/math.md §Proposition 1: with 0.1 px noise, 9 px error at 179.4°, 85 px at 179.94°).
PROP1_MARGIN_DEG = 1.0
#: A G0 whose normalised eigenvalues leave the unit circle by more than this is not a pure
#: rotation (Prop. 1): the images then need motion="general". Noise of a few pixels stays far below.
MOTION_MODEL_TOL = 0.05


class _Path:
    K: np.ndarray
    e0: np.ndarray
    n_star: np.ndarray

    def G(self, q: np.ndarray) -> np.ndarray:  # (T, 3, 3)
        raise NotImplementedError

    def dG_dq(self, q: np.ndarray) -> np.ndarray:  # (T, 3, 3)
        raise NotImplementedError

    def camera_path(self, q: np.ndarray):
        """Estimated (R(q), b(q)/d*): rotation (T, 3, 3), scaled translation (T, 3)."""
        raise NotImplementedError


class RotationPath(_Path):
    """Prop. 1, pure rotation: ``G(q) = A Gamma(q)`` with ``A = G0 / cbrt(det G0) = K R0 K^-1``.

    ``Gamma(q) = I + sin(phi q)/phi {g0} + (1 - cos(phi q))/phi^2 {g0}^2`` and
    ``{g0} = K log(R0^T) K^-1``, computed in the robust form of docs/math.md §Proposition 1:
    ``M = (A - A^-1)/2``, ``sin phi = sqrt(-tr(M^2)/2)``, ``cos phi = (tr A - 1)/2``,
    ``{g0} = -(phi / sin phi) M``. The paper's eq. (14) is wrong as printed
    (docs/math.md §Proposition 1 gives ``phi = arccos((D0^(-1/3) T0 - 1)/2)``) and both printed
    forms give nan at phi = 0; ``np.cbrt`` takes the real cube root when
    ``det G0 < 0``. The path needs no K: it is exactly calibration-free.
    """

    motion = "rotation"

    def __init__(self, G0, K_hat, n_star_hint=(0.0, 0.0, 1.0), margin_deg: float = PROP1_MARGIN_DEG):
        G0 = np.asarray(G0, float)
        D0 = np.linalg.det(G0)
        if abs(D0) < 1e-300:
            raise ValueError("G0 is singular; a pure rotation gives an invertible collineation")
        A = G0 / np.cbrt(D0)
        # K R K^-1 has eigenvalues 1, exp(+-i phi): all on the unit circle.
        dev = float(np.abs(np.abs(np.linalg.eigvals(A)) - 1.0).max())
        if dev > MOTION_MODEL_TOL:
            raise ValueError(
                f"the images are not related by a pure rotation (eigenvalues of G0/det^(1/3) are off the unit "
                f"circle by {dev:.3f} > {MOTION_MODEL_TOL}); the camera translated: use motion='general'"
            )
        M = 0.5 * (A - np.linalg.inv(A))
        sin_phi = np.sqrt(max(-0.5 * np.trace(M @ M), 0.0))
        cos_phi = 0.5 * (np.trace(A) - 1.0)
        phi = float(np.arctan2(sin_phi, cos_phi))
        if np.degrees(phi) > 180.0 - margin_deg:
            raise ValueError(
                f"the rotation is {np.degrees(phi):.2f}°, within {margin_deg}° of 180°: there G0 does not "
                "determine the rotation path (Prop. 1 is ill-conditioned like 1/(pi - phi)); "
                "use motion='general', which decomposes G0 with K-hat"
            )
        self.phi = phi
        self.g0 = -M / np.sinc(phi / np.pi)  # phi/sin(phi) -> 1 as phi -> 0
        # A = K R0 K^-1 only for exact images; then A Gamma(1) = I. For noisy ones the path
        # must still end at the desired image, so it starts from Gamma(1)^-1 (= A to rounding
        # on exact data) and the planner checks that this start reproduces the initial image.
        self.A = np.linalg.inv(self._Gamma(np.ones(1))[0])
        self.K = np.asarray(K_hat, float)
        self.e0 = np.zeros(3)
        n = np.asarray(n_star_hint, float)
        self.n_star = n / np.linalg.norm(n)

    def _Gamma(self, q):
        phi, g = self.phi, self.g0
        c1 = q * np.sinc(phi * q / np.pi)  # sin(phi q)/phi
        c2 = 0.5 * q**2 * np.sinc(phi * q / (2.0 * np.pi)) ** 2  # (1 - cos(phi q))/phi^2
        return np.eye(3) + c1[:, None, None] * g + c2[:, None, None] * (g @ g)

    def G(self, q):
        return self.A @ self._Gamma(q)

    def dG_dq(self, q):
        return self.A @ self._Gamma(q) @ self.g0

    def camera_path(self, q):
        Kinv = np.linalg.inv(self.K)
        return project_to_so3(Kinv @ self.G(q) @ self.K), np.zeros((len(q), 3))


class TranslationPath(_Path):
    """Prop. 2, pure translation: ``G(q) = q I + (1 - q) G0/alpha0`` (eq. (20)).

    alpha0 is the real root of ``2 a^3 - T0 a^2 + D0 = 0`` that makes
    ``G0/alpha - I`` rank 1 (a double eigenvalue of G0): docs/math.md §Proposition 2 shows that the
    largest or the smallest positive root is wrong in most cases. When
    ``n*^T b0 = 0`` two roots merge and are averaged. ``G0/alpha0 = K(I + t0 n*^T)K^-1``
    at exact scale and sign, so the path is exactly calibration-free; K-hat
    only splits ``Phi = G0/alpha0 - I`` into the epipole ``e0 = K t0`` and n*.
    """

    motion = "translation"

    def __init__(self, G0, K_hat, m_star_plane):
        G0 = np.asarray(G0, float)
        self.K = K = np.asarray(K_hat, float)
        Kinv = np.linalg.inv(K)
        self.alpha0 = self.polish_root(self.root(G0), Kinv @ G0 @ K)
        self.Phi = G0 / self.alpha0 - np.eye(3)
        # K^-1 Phi K = t0 n*^T: rank 1, split with |n*| = 1 and n*^T m* > 0 (plane in front).
        U, s, Vt = np.linalg.svd(Kinv @ self.Phi @ K)
        if s[0] < 1e-12:
            t0, n = np.zeros(3), np.array([0.0, 0.0, 1.0])
        else:
            t0, n = U[:, 0] * s[0], Vt[0]
            if np.mean(np.asarray(m_star_plane, float) @ n) < 0:
                t0, n = -t0, -n
        self.t0, self.n_star = t0, n
        # The path uses the rank-1 part only: exactly a translation, even from noisy images
        # (the planner then checks that it still reproduces the initial image).
        self.Phi = K @ np.outer(t0, n) @ Kinv
        self.e0 = K @ t0

    @staticmethod
    def root(G0) -> float:
        """The rank-1 root alpha0 (docs/math.md §Proposition 2)."""
        T0, D0 = np.trace(G0), np.linalg.det(G0)
        roots = np.real(np.roots([2.0, -T0, 0.0, D0]))
        nG = np.linalg.norm(G0)
        score = [np.linalg.svd(G0 - a * np.eye(3), compute_uv=False)[1] / nG for a in roots]
        best = int(np.argmin(score))
        close = [a for a in roots if abs(a - roots[best]) <= 1e-4 * abs(roots[best])]
        return float(np.mean(close))

    @staticmethod
    def polish_root(alpha, H) -> float:
        """alpha0 to rounding accuracy: ``|alpha0| = sigma_2(H)`` with ``H = K-hat^-1 G0 K-hat``.

        Where two roots of the cubic merge (``n*^T b0 -> 0``, which includes small
        translations) ``np.roots`` finds them to only sqrt(eps), 1e-8, and the rank-1
        split then misses the initial image by that fraction. ``H = alpha0 (I + t n^T)``
        for any K-hat, and the middle singular value of ``I + t n^T`` is 1 (as for a
        Euclidean homography, docs/math.md §Scale normalisation), so ``sigma_2(H)`` is
        ``|alpha0|``, and singular values are accurate to eps ``|H|`` whatever their
        multiplicity. Kept only when it confirms the root (1e-4), e.g. not on noisy images
        far from a translation, which the planner refuses anyway.
        """
        s2 = np.linalg.svd(np.asarray(H, float), compute_uv=False)[1]
        polished = float(np.copysign(s2, alpha))
        return polished if abs(polished - alpha) <= 1e-4 * abs(alpha) else float(alpha)

    def G(self, q):
        return np.eye(3) + (1.0 - q)[:, None, None] * self.Phi

    def dG_dq(self, q):
        return np.broadcast_to(-self.Phi, (len(q), 3, 3)).copy()

    def camera_path(self, q):
        return np.broadcast_to(np.eye(3), (len(q), 3, 3)).copy(), (1.0 - q)[:, None] * self.t0


class GeneralPath(_Path):
    """Prop. 3, general motion, corrected (docs/math.md §Proposition 3): ``G(q) = K H(q) K^-1`` with

        H(q) = R0 exp(q [r0]) + (1 - q) t0 n*^T,    [r0] = log(R0^T),

    i.e. ``G(q) = (1 - q) Phi0 + (G0 - Phi0) Gamma(q)``, ``Phi0 = K t0 n*^T K^-1``,
    ``Gamma(q) = K exp(q [r0]) K^-1``. The paper's eq. (22) prints ``(G0 + Phi0)``,
    which is wrong, and so is its Section 8.1 derivative; the correct one is
    ``dG/dq = -Phi0 + (G0 - Phi0) Gamma(q) {g0}``, ``{g0} = K [r0] K^-1``.
    (R0, t0, n*) come from decomposing G0 with K-hat, so this path depends on
    K-hat: its end points do not, its middle does (docs/math.md §Proposition 3).
    """

    motion = "general"

    def __init__(self, R0, t0, n_star, K_hat):
        self.R0 = np.asarray(R0, float)
        self.t0 = np.asarray(t0, float)
        self.n_star = np.asarray(n_star, float)
        self.K = np.asarray(K_hat, float)
        self.Kinv = np.linalg.inv(self.K)
        self.r0 = log_so3(self.R0.T)
        self.W = skew(self.r0)
        self.e0 = self.K @ self.t0

    def _R(self, q):
        return self.R0 @ exp_so3(q[:, None] * self.r0)

    def H(self, q):
        return self._R(q) + (1.0 - q)[:, None, None] * np.outer(self.t0, self.n_star)

    def G(self, q):
        return self.K @ self.H(q) @ self.Kinv

    def dG_dq(self, q):
        dH = self._R(q) @ self.W - np.outer(self.t0, self.n_star)
        return self.K @ dH @ self.Kinv

    def camera_path(self, q):
        return self._R(q), (1.0 - q)[:, None] * self.t0
