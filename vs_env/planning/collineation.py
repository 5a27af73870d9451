"""Closed-form collineation paths G(q) of Mezouar & Chaumette, Propositions 1-3.

Each path is a basis of four matrices ``G(q) = sum_k f_k(q) G_k`` (docs/math.md
§Proposition 1-3), built over a leading batch axis B by :func:`general_basis`,
:func:`rotation_basis` and :func:`translation_basis`, with the coefficients of
:func:`basis_coefficients`:

- Prop. 3: ``G_k = K R0 [I, [r], [r]^2, R0^T t0 n*^T] K^-1`` with ``[r] = log(R0^T)``,
  ``f = (1, sin(q th)/th, (1 - cos(q th))/th^2, 1 - q)`` (Rodrigues' formula of
  ``R0 exp(q [r])``; th = |r|);
- Prop. 1: ``G_k = A [I, g, g^2, g^3]``, ``f = (1, sin(q phi)/phi, (1 - cos(q phi))/phi^2, 0)``;
- Prop. 2: ``G_k = (I, Phi, 0, 0)``, ``f = (1, 1 - q, 0, 0)``.

The scalar path classes below are the case B = 1 of the same functions (the batched
planner, :mod:`vs_env.planning.batch`, uses them over B). Each gives ``G(q)`` at exact scale
(so that ``[G x*]_3 = Z/Z* > 0``), ``dG/dq``, the epipole ``e0`` at the scale ``K t0``
(zero without translation), the estimated plane normal ``n*`` and the estimated camera path
``R(q) = R0 exp(q log R0^T)``, ``b(q)/d* = (1 - q) t0``. All are vectorised over q of shape (T,).
"""

from __future__ import annotations

import numpy as np

from vs_env.geometry.se3 import log_so3, project_to_so3, skew

__all__ = [
    "RotationPath",
    "TranslationPath",
    "GeneralPath",
    "PROP1_MARGIN_DEG",
    "MOTION_MODEL_TOL",
    "basis_coefficients",
    "general_basis",
    "rotation_basis",
    "translation_basis",
]

#: Prop. 1 refuses rotations within this many degrees of 180°: there G0 does not
#: determine the path, and near it the path is ill-conditioned like 1/(pi - phi)
#: (docs/math.md §Proposition 1: with 0.1 px noise, 9 px error at 179.4°, 85 px at 179.94°).
PROP1_MARGIN_DEG = 1.0
#: A G0 whose normalised eigenvalues leave the unit circle by more than this is not a pure
#: rotation (Prop. 1): the images then need motion="general". Noise of a few pixels stays far below.
MOTION_MODEL_TOL = 0.05
#: The slot of the basis that carries ``1 - q`` (the off-plane term ``tau_i (1 - q) e0`` rides on it).
ONE_MINUS_Q_SLOT = {"general": 3, "translation": 1, "rotation": None}


def basis_coefficients(motion: str, angle, q, dq=None) -> np.ndarray:
    """(B, T, 4) coefficients f_k(q) of ``G(q) = sum_k f_k G_k``; given dq, those of ``dG/dt = dq dG/dq``.

    ``angle`` (B,) is th (Prop. 3) or phi (Prop. 1), q and dq (B, T). ``sin(q th)/th`` and
    ``(1 - cos(q th))/th^2 = 2 (sin(q th/2)/th)^2`` are formed from the half angle, which
    stays accurate as th -> 0 (below 1e-6 rad their limits q and q^2/2). Derivatives:
    Prop. 3 ``dG/dq = K R0 exp(q[r]) [r] K^-1 - Phi0`` gives ``(0, cos(q th), sin(q th)/th, -1)``;
    Prop. 1 ``dG/dq = A Gamma(q) g`` gives ``(0, 1, sin(q phi)/phi, (1 - cos(q phi))/phi^2)``.
    """
    q = np.asarray(q, float)
    F = np.zeros(q.shape + (4,))
    derivative = dq is not None
    if motion == "translation":
        if derivative:
            F[..., 1] = -dq
        else:
            F[..., 0] = 1.0
            F[..., 1] = 1.0 - q
        return F
    th = np.asarray(angle, float)
    small = th < 1e-6
    inv = 1.0 / np.where(small, 1.0, th)
    x = q * (0.5 * th)[:, None]
    sh, ch = np.sin(x), np.cos(x)
    a = sh * ch
    a *= (2.0 * inv)[:, None]  # sin(q th)/th
    b = sh * inv[:, None]
    b *= b
    b *= 2.0  # (1 - cos(q th))/th^2
    if small.any():  # th -> 0: the limits q and q^2/2
        a[small] = np.broadcast_to(q, a.shape)[small]
        b[small] = 0.5 * np.broadcast_to(q, b.shape)[small] ** 2
    if not derivative:
        F[..., 0] = 1.0
        F[..., 1] = a
        F[..., 2] = b
        if motion == "general":
            F[..., 3] = 1.0 - q
    elif motion == "general":
        F[..., 1] = (1.0 - 2.0 * sh * sh) * dq  # cos(q th)
        F[..., 2] = a * dq
        F[..., 3] = -dq
    else:
        F[..., 1] = dq
        F[..., 2] = a * dq
        F[..., 3] = b * dq
    return F


def _combine(F, Gk) -> np.ndarray:
    """(B, T, 3, 3) ``sum_k F[b, t, k] Gk[b, k]``."""
    B, T = F.shape[:2]
    return np.matmul(F, Gk.reshape(B, 4, 9)).reshape(B, T, 3, 3)


def general_basis(R0, t0, n_star, r=None):
    """Prop. 3's Euclidean basis ``[R0, R0 [r], R0 [r]^2, t0 n*^T]`` (B, 4, 3, 3) and th = |r| (B,), ``[r] = log(R0^T)``.

    ``r`` (B, 3), when the caller has it already, saves the logarithm.

    The path of docs/math.md §Proposition 3, ``H(q) = R0 exp(q [r]) + (1 - q) t0 n*^T``;
    its collineation basis is ``K H_k K^-1``.
    """
    r = log_so3(np.swapaxes(R0, 1, 2)) if r is None else r
    W = skew(r)
    R0W = R0 @ W
    Hk = np.stack([R0, R0W, R0W @ W, t0[:, :, None] * n_star[:, None, :]], axis=1)
    return Hk, np.linalg.norm(r, axis=1)


def rotation_refusal(status: int, dev: float, phi: float, margin_deg: float = PROP1_MARGIN_DEG) -> str:
    """The refusal message of :func:`rotation_basis`'s status 1, 2 or 3."""
    if status == 1:
        return "G0 is singular; a pure rotation gives an invertible collineation"
    if status == 2:
        return (f"the images are not related by a pure rotation (eigenvalues of G0/det^(1/3) are off the unit "
                f"circle by {dev:.3f} > {MOTION_MODEL_TOL}); the camera translated: use motion='general'")
    return (f"the rotation is {np.degrees(phi):.2f}°, within {margin_deg}° of 180°: there G0 does not "
            "determine the rotation path (Prop. 1 is ill-conditioned like 1/(pi - phi)); "
            "use motion='general', which decomposes G0 with K-hat")


def rotation_basis(G0, margin_deg: float = PROP1_MARGIN_DEG):
    """Prop. 1 from B collineations G0 (any scale and sign): ``(Gk, phi, g0, status, dev)``.

    ``A0 = G0 / cbrt(det G0)``; ``M = (A0 - A0^-1)/2``, ``sin phi = sqrt(-tr(M^2)/2)``,
    ``cos phi = (tr A0 - 1)/2``, ``{g0} = -(phi / sin phi) M`` (docs/math.md §Proposition 1:
    the paper's eq. (14) is wrong as printed and both printed forms give nan at phi = 0;
    ``np.cbrt`` takes the real cube root when ``det G0 < 0``). ``A0 = K R0 K^-1`` only for
    exact images; for noisy ones the path must still end at the desired image, so it
    starts from ``A = Gamma(1)^-1`` (= A0 to rounding on exact data) and the planner checks
    that this start reproduces the initial image. The basis is ``A [I, g, g^2, g^3]``.
    ``status`` (B,): 0 planned, 1 singular G0, 2 not a pure rotation (eigenvalues of A0 off
    the unit circle by ``dev > MOTION_MODEL_TOL``), 3 within ``margin_deg`` of 180°.
    """
    G0 = np.asarray(G0, float)
    B = len(G0)
    D0 = np.linalg.det(G0)
    singular = ~(np.abs(D0) >= 1e-300)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        A0 = G0 / np.where(singular, 1.0, np.cbrt(D0))[:, None, None]
        A0 = np.where(singular[:, None, None], np.eye(3), A0)
        # K R K^-1 has eigenvalues 1, exp(+-i phi): all on the unit circle.
        dev = np.abs(np.abs(np.linalg.eigvals(A0)) - 1.0).max(axis=1)
        M = 0.5 * (A0 - np.linalg.inv(A0))
    sin_phi = np.sqrt(np.maximum(-0.5 * np.trace(M @ M, axis1=1, axis2=2), 0.0))
    cos_phi = 0.5 * (np.trace(A0, axis1=1, axis2=2) - 1.0)
    phi = np.arctan2(sin_phi, cos_phi)
    status = np.where(singular, 1, np.where(dev > MOTION_MODEL_TOL, 2, np.where(np.degrees(phi) > 180.0 - margin_deg, 3, 0)))
    g = -M / np.sinc(phi / np.pi)[:, None, None]  # phi/sin(phi) -> 1 as phi -> 0
    g2 = g @ g
    F1 = basis_coefficients("rotation", phi, np.ones((B, 1)))[:, 0]
    with np.errstate(invalid="ignore"):
        Gamma1 = np.eye(3) + F1[:, 1, None, None] * g + F1[:, 2, None, None] * g2
        A = np.linalg.inv(np.where((status == 0)[:, None, None], Gamma1, np.eye(3)))
    Ag = A @ g
    Ag2 = Ag @ g
    return np.stack([A, Ag, Ag2, Ag2 @ g], axis=1), phi, g, status, dev


def translation_root(G0, H=None):
    """Prop. 2's rank-1 root alpha0 of B collineations: ``(alpha0, edge)`` (docs/math.md §Proposition 2).

    alpha0 is the real root of ``2 a^3 - T0 a^2 + D0 = 0`` (the eigenvalues of its companion
    matrix, as ``np.roots``) that makes ``G0/alpha - I`` rank 1; roots within 1e-4 of it
    (``n*^T b0 = 0``: two roots merge) are averaged. It is then polished: ``|alpha0| =
    sigma_2(H)`` with ``H = K-hat^-1 G0 K-hat`` (``H = alpha0 (I + t n^T)`` for any K-hat, and the
    middle singular value of ``I + t n^T`` is 1, docs/math.md §Scale normalisation), accurate
    to eps where merged roots are found to sqrt(eps) only; kept only when it confirms the root
    to 1e-4. ``edge`` flags rows whose root lies within rounding of the 1e-4 merge threshold.
    """
    G0 = np.asarray(G0, float)
    B = len(G0)
    T0, D0 = np.trace(G0, axis1=1, axis2=2), np.linalg.det(G0)
    C = np.zeros((B, 3, 3))
    C[:, 0, 0], C[:, 0, 2] = T0 / 2.0, -D0 / 2.0
    C[:, 1, 0] = C[:, 2, 1] = 1.0
    roots = np.real(np.linalg.eigvals(C))
    nG = np.linalg.norm(G0, axis=(1, 2))
    score = np.linalg.svd(G0[:, None] - roots[:, :, None, None] * np.eye(3), compute_uv=False)[..., 1] / nG[:, None]
    best = roots[np.arange(B), score.argmin(axis=1)]
    gap = np.abs(roots - best[:, None])
    close = gap <= 1e-4 * np.abs(best)[:, None]
    edge = (np.abs(gap - 1e-4 * np.abs(best)[:, None]) <= 1e-9 * np.abs(best)[:, None]).any(axis=1)
    alpha = (roots * close).sum(axis=1) / close.sum(axis=1)
    if H is None:
        return alpha, edge
    s2 = np.linalg.svd(np.asarray(H, float), compute_uv=False)[:, 1]
    polished = np.copysign(s2, alpha)
    return np.where(np.abs(polished - alpha) <= 1e-4 * np.abs(alpha), polished, alpha), edge


def translation_basis(G0, K, Kinv, m_star_plane):
    """Prop. 2 from B collineations G0 (any scale and sign): ``(Gk, t0, n*, edge)``.

    ``G(q) = q I + (1 - q) G0/alpha0`` (eq. (20)) with alpha0 of :func:`translation_root`;
    ``K^-1 Phi K = t0 n*^T`` (``Phi = G0/alpha0 - I``) is split by its first singular pair with
    |n*| = 1 and the mean of ``n*^T m*`` over the plane points ``m_star_plane`` (B, n, 3)
    positive (plane in front). The path uses the rank-1 part only, ``Phi = K t0 n*^T K^-1``:
    exactly a translation, even from noisy images. Basis ``(I, Phi, 0, 0)``.
    """
    G0 = np.asarray(G0, float)
    B = len(G0)
    alpha0, edge = translation_root(G0, Kinv @ G0 @ K)
    with np.errstate(divide="ignore", invalid="ignore"):
        Phi = G0 / alpha0[:, None, None] - np.eye(3)
    finite = np.isfinite(Phi).all(axis=(1, 2))
    Phi = np.where(finite[:, None, None], Phi, 0.0)
    U, s, Vt = np.linalg.svd(Kinv @ Phi @ K)
    t0, n = U[:, :, 0] * s[:, :1], Vt[:, 0]
    flip = np.einsum("bnj,bj->bn", m_star_plane, n).mean(axis=1) < 0
    t0, n = np.where(flip[:, None], -t0, t0), np.where(flip[:, None], -n, n)
    still = s[:, 0] < 1e-12
    t0 = np.where(still[:, None], 0.0, t0)
    n = np.where(still[:, None], [0.0, 0.0, 1.0], n)
    Gk = np.zeros((B, 4, 3, 3))
    Gk[:, 0] = np.eye(3)
    Gk[:, 1] = K @ (t0[:, :, None] * n[:, None, :]) @ Kinv
    return Gk, t0, n, edge | ~finite


class _Path:
    """A path of one episode: the basis ``Gk`` (4, 3, 3) and its angle, evaluated by :func:`basis_coefficients`."""

    motion: str
    basis: str  # the form of Gk: a GeneralPath relabelled "rotation" by the catadioptric planner keeps Prop. 3's
    K: np.ndarray
    e0: np.ndarray
    n_star: np.ndarray
    Gk: np.ndarray
    angle: float

    def G(self, q: np.ndarray) -> np.ndarray:  # (T, 3, 3)
        F = basis_coefficients(self.basis, np.array([self.angle]), np.asarray(q, float)[None])
        return _combine(F, self.Gk[None])[0]

    def dG_dq(self, q: np.ndarray) -> np.ndarray:  # (T, 3, 3)
        q = np.asarray(q, float)[None]
        return _combine(basis_coefficients(self.basis, np.array([self.angle]), q, np.ones_like(q)), self.Gk[None])[0]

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

    motion = basis = "rotation"

    def __init__(self, G0, K_hat, n_star_hint=(0.0, 0.0, 1.0), margin_deg: float = PROP1_MARGIN_DEG):
        Gk, phi, g, status, dev = rotation_basis(np.asarray(G0, float)[None], margin_deg)
        if status[0]:
            raise ValueError(rotation_refusal(int(status[0]), float(dev[0]), float(phi[0]), margin_deg))
        self.Gk, self.angle = Gk[0], float(phi[0])
        self.phi, self.g0, self.A = self.angle, g[0], Gk[0, 0]
        self.K = np.asarray(K_hat, float)
        self.e0 = np.zeros(3)
        n = np.asarray(n_star_hint, float)
        self.n_star = n / np.linalg.norm(n)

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

    motion = basis = "translation"

    def __init__(self, G0, K_hat, m_star_plane):
        G0 = np.asarray(G0, float)
        self.K = K = np.asarray(K_hat, float)
        Kinv = np.linalg.inv(K)
        Gk, t0, n, _ = translation_basis(G0[None], K[None], Kinv[None], np.asarray(m_star_plane, float)[None])
        self.Gk, self.angle = Gk[0], 0.0
        self.t0, self.n_star = t0[0], n[0]
        self.Phi = Gk[0, 1]
        self.e0 = K @ self.t0

    @staticmethod
    def root(G0) -> float:
        """The rank-1 root alpha0 (docs/math.md §Proposition 2), without the sigma_2 polish."""
        G0 = np.asarray(G0, float)
        return float(translation_root(G0[None])[0][0])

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

    motion = basis = "general"

    def __init__(self, R0, t0, n_star, K_hat):
        self.R0 = np.asarray(R0, float)
        self.t0 = np.asarray(t0, float)
        self.n_star = np.asarray(n_star, float)
        self.K = np.asarray(K_hat, float)
        self.Kinv = np.linalg.inv(self.K)
        self.r0 = log_so3(self.R0.T)
        self.W = skew(self.r0)
        self.e0 = self.K @ self.t0
        Hk, th = general_basis(self.R0[None], self.t0[None], self.n_star[None], self.r0[None])
        self.Hk, self.angle = Hk[0], float(th[0])
        self.Gk = self.K @ self.Hk @ self.Kinv

    def H(self, q):
        """The Euclidean path ``H(q) = K^-1 G(q) K`` (T, 3, 3)."""
        F = basis_coefficients("general", np.array([self.angle]), np.asarray(q, float)[None])
        return _combine(F, self.Hk[None])[0]

    def _R(self, q):
        F = basis_coefficients("general", np.array([self.angle]), np.asarray(q, float)[None])[0, :, :3]
        return np.einsum("tk,kij->tij", F, self.Hk[:3])

    def camera_path(self, q):
        return self._R(q), (1.0 - q)[:, None] * self.t0
