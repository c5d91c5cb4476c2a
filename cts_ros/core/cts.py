"""Section IV: weighted generalized inverses, task and self motion, indicators, sigma and w1'.

Conventions (documented choices):
- eq. (10) exactly as printed: G2 = N2^-1 J^T (J N2^-1 J^T)^-1 with N2 = diag(w). Then I - G2 J is the projector
  onto null(J) along range(N2^-1 J^T); it is symmetric only for N2 = I (the paper calls Y symmetric, which holds
  for plain gradient projection). For r = 1 this convention is the one eq. (13) and (16) are consistent with.
- The weight that carries the parameter is ``weight_joint`` (0-based; the paper's w1 is joint 0, its footnote
  allows any other); all other weights stay 1.
- The sign of Gamma_s is never taken from Fig. 2's rule alone: w1 is chosen on the side of w1' that the computed
  Gamma_s says gives the requested sign, and the sign is checked (cts-paper.md note 2).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

try:  # the LAPACK inverse np.linalg.inv wraps: the wrapper's checks cost several times the 6 x 6 inverse itself
    from numpy.linalg import _umath_linalg

    _INV = _umath_linalg.inv
except (ImportError, AttributeError):  # another numpy layout: the public function
    _INV = None
# The bare routine warns "invalid value encountered in inv" on a singular matrix; _inv sees its NaN and lets
# np.linalg.inv raise LinAlgError, so that warning (attributed to this module only) says nothing more.
warnings.filterwarnings("ignore", message="invalid value encountered in inv", category=RuntimeWarning,
                        module=r"cts_ros\.core\.cts$")


def _inv(a: np.ndarray) -> np.ndarray:
    """np.linalg.inv(a) for a float64 matrix, bit for bit (same routine). A singular matrix comes back NaN from
    the bare routine: np.linalg.inv then raises its LinAlgError, as before."""
    if _INV is None or a.dtype != np.float64:
        return np.linalg.inv(a)
    out = _INV(a, signature="d->d")
    if out[0, 0] != out[0, 0]:
        return np.linalg.inv(a)
    return out


def weighted_pinv(J: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """G = N^-1 J^T (J N^-1 J^T)^-1 with N = diag(w) (eq. 10).

    Args:
        J: (m, n) task Jacobian of full row rank.
        w: (n,) positive weights; None gives the Moore-Penrose inverse (N = I).

    Returns:
        The (n, m) weighted generalized inverse.

    Raises:
        numpy.linalg.LinAlgError: J N^-1 J^T is singular.
    """
    if w is None:
        return J.T.dot(_inv(J.dot(J.T)))
    Ninv = 1.0 / np.asarray(w, dtype=float)
    JN = J * Ninv  # J N^-1
    return JN.T.dot(_inv(JN.dot(J.T)))


def self_motion_matrix(J: np.ndarray, k: float, w: np.ndarray | None = None) -> np.ndarray:
    """Y = k (I - G2 J), eq. (12).

    Args:
        J: (m, n) task Jacobian.
        k: the self-motion gain (per step).
        w: (n,) the weights of N2 (eq. 10); None: N2 = I.

    Returns:
        The (n, n) matrix Y.
    """
    n = J.shape[1]
    return k * (np.eye(n) - weighted_pinv(J, w) @ J)


_MINORS: dict[int, np.ndarray] = {}


def null_vector(J: np.ndarray) -> np.ndarray:
    """Unit basis vector z of null(J) for redundancy 1 (sign fixed so that its largest entry is positive).

    z_i = (-1)^i det(J without column i) (the generalized cross product): one batched determinant, several
    times cheaper than an SVD, and exact for a full-row-rank J.

    Args:
        J: (n - 1, n) task Jacobian.

    Returns:
        z, (n,), |z| = 1, J z = 0.

    Raises:
        ValueError: J does not have redundancy 1.
    """
    m, n = J.shape
    if n - m != 1:
        raise ValueError("null_vector needs redundancy 1")
    cols = _MINORS.get(n)
    if cols is None:
        cols = _MINORS[n] = np.array([np.r_[0:i, i + 1:n] for i in range(n)])
    z = np.linalg.det(np.transpose(J[:, cols], (1, 0, 2))) * (1.0 - 2.0 * (np.arange(n) % 2))
    z /= np.linalg.norm(z)
    return z if z[np.argmax(np.abs(z))] > 0 else -z


def self_motion(J: np.ndarray, k: float, grad_h: np.ndarray, w: np.ndarray | None = None,
                z: np.ndarray | None = None) -> np.ndarray:
    """Y grad H (eq. 12), the self motion.

    For redundancy 1, (I - G2 J) is the projector z (z^T N2) / (z^T N2 z) onto null(J) along range(N2^-1 J^T),
    so Y grad H = k z (sum w_i z_i g_i) / (sum w_i z_i^2) without any inverse.

    Args:
        J: (m, n) task Jacobian.
        k: the self-motion gain (per step).
        grad_h: (n,) grad H.
        w: (n,) the weights of N2; None: N2 = I.
        z: the unit null vector of J (redundancy 1) if the caller has it; computed otherwise.

    Returns:
        (n,) joint motion in null(J).
    """
    if J.shape[1] - J.shape[0] != 1:
        return self_motion_matrix(J, k, w) @ grad_h
    z = null_vector(J) if z is None else z
    wz = z if w is None else w * z
    return k * z * (float(wz @ grad_h) / float(wz @ z))


_EYE: dict[int, np.ndarray] = {}


def self_motion_one_weight(z: np.ndarray, grad_h: np.ndarray, k: float, w1: float | None = None,
                           joint: int = 0) -> np.ndarray:
    """``self_motion`` for redundancy 1 with N2 = diag(1, .., w1 at ``joint``, .., 1).

    From the unit null vector z: sum_i w_i z_i g_i = z.g + (w1 - 1) z_j g_j and sum_i w_i z_i^2 = 1 + (w1 - 1)
    z_j^2, so no weight vector is built.

    Args:
        z: (n,) the unit null vector of J.
        grad_h: (n,) grad H.
        k: the self-motion gain (per step).
        w1: the weight at ``joint``; None: N2 = I.
        joint: the 0-based joint carrying w1 (``weight_joint``).

    Returns:
        (n,) Y(w1) grad H.
    """
    zg = float(z.dot(grad_h))
    if w1 is None:
        return (k * zg) * z
    zj = float(z[joint])
    return (k * (zg + (w1 - 1.0) * zj * float(grad_h[joint])) / (1.0 + (w1 - 1.0) * zj * zj)) * z


def task_and_null(J: np.ndarray, xdot: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(G1 x_dot, z) from one inverse of J J^T.

    The least-norm task motion (N1 = I) and, for redundancy 1, the unit null vector z (the largest
    column of the projector I - J+ J = z z^T; sign as in ``null_vector``).

    Args:
        J: (m, n) task Jacobian.
        xdot: (m,) task velocity per step.

    Returns:
        (dq_h, z): the (n,) task motion, and z ((n,), or None for redundancy other than 1).

    Raises:
        numpy.linalg.LinAlgError: J J^T is singular.
    """
    m, n = J.shape
    # (6 x 6 inverse: cheaper here than a factorization with 8 right-hand sides; .dot is the same BLAS product as
    # @ on these 2-D operands, without the ufunc dispatch)
    G1 = J.T.dot(_inv(J.dot(J.T)))
    dq_h = G1.dot(xdot)
    if n - m != 1:
        return dq_h, None
    eye = _EYE.get(n)
    if eye is None:
        eye = _EYE[n] = np.eye(n)
    P = eye - G1.dot(J)
    k = int(P.diagonal().argmax())
    z = P[:, k] / math.sqrt(P[k, k])
    # sign: the entry of largest magnitude (the first of equals, as argmax) positive; on plain floats
    return dq_h, (z if max(z.tolist(), key=abs) > 0 else -z)


def task_motion(J: np.ndarray, xdot: np.ndarray) -> np.ndarray:
    """G1 x_dot with N1 = I: the least-norm solution J^T (J J^T)^-1 x_dot.

    Args:
        J: (m, n) task Jacobian.
        xdot: (m,) task velocity per step.

    Returns:
        (n,) joint motion.
    """
    return J.T @ np.linalg.solve(J @ J.T, xdot)


def sigma_about(J: np.ndarray, joint: int) -> np.ndarray:
    """sigma relative to column ``joint`` (sigma_joint = 1); ``sigma`` is the joint = 0 case (eq. 13).

    Args:
        J: (n - 1, n) task Jacobian.
        joint: the reference column.

    Returns:
        (n,) sigma.
    """
    Y = self_motion_matrix(J, 1.0)
    return Y[joint] / Y[joint, joint]


def sigma(J: np.ndarray) -> np.ndarray:
    """sigma_i of eq. (13) with N2 = I: column i of Y is sigma_i times column 1 (redundancy 1 only).

    Args:
        J: (n - 1, n) task Jacobian.

    Returns:
        (n,) sigma, sigma_0 = 1.
    """
    return sigma_about(J, 0)


def w1_prime(J: np.ndarray, grad_h: np.ndarray, joint: int = 0) -> float:
    """w1' solving eq. (16): sum_i w_i sigma_i dH_i = 0 with all w_i = 1 except w_joint (redundancy 1).

    Args:
        J: (n - 1, n) task Jacobian.
        grad_h: (n,) grad H.
        joint: the 0-based joint carrying the weight.

    Returns:
        w1', the weight at which Gamma_s changes sign; nan when w_joint has no influence
        (sigma_joint * dH_joint = 0).
    """
    s = sigma_about(J, joint)
    g = np.asarray(grad_h, dtype=float)
    denom = s[joint] * g[joint]
    rest = float(s @ g - denom)
    if abs(denom) < 1e-300:
        return float("nan")
    return -rest / denom


_NO_WEIGHT = "no weight gives the requested sign"


@dataclass
class WeightChoice:
    """Algorithm 1's choice of w1 for one behaviour: the weight and the Gamma_s it gives."""
    w1: float  # the chosen weight (nan if the requested sign is unreachable)
    w1_prime: float
    gamma_s: float  # Gamma_s obtained with w1 (computed, not assumed)
    ok: bool  # the computed Gamma_s has the requested sign
    reason: str = ""  # why not ok: no positive w1 gives the requested sign (not a collision)


def weights_vector(n: int, w1: float, joint: int = 0) -> np.ndarray:
    """The weights of N2 = diag(w): all 1, w1 at ``joint``.

    Args:
        n: the number of joints.
        w1: the weight at ``joint``.
        joint: its 0-based index.

    Returns:
        (n,) weights.
    """
    w = np.ones(n)
    w[joint] = w1
    return w


def gamma_s_of(J: np.ndarray, grad_h: np.ndarray, grad_hstar: np.ndarray, k: float, w1: float,
               joint: int = 0) -> float:
    """Gamma_s = grad H* . Y(w1) grad H, through the matrix Y (any redundancy).

    Args:
        J: (m, n) task Jacobian.
        grad_h: (n,) grad H.
        grad_hstar: (n,) grad H*.
        k: the self-motion gain.
        w1: the weight at ``joint``.
        joint: its 0-based index.

    Returns:
        Gamma_s.
    """
    w = weights_vector(J.shape[1], w1, joint)
    return float(grad_hstar @ (self_motion_matrix(J, k, w) @ grad_h))


def choose_w1(J: np.ndarray, grad_h: np.ndarray, grad_hstar: np.ndarray, k: float, sign: int,
              factor: float = 4.0, joint: int = 0, grid: np.ndarray | None = None,
              prefer_identity: bool = True, z: np.ndarray | None = None) -> WeightChoice:
    """Choose w1 > 0 so that Gamma_s = grad H* . Y(w1) grad H has the requested sign (Algorithm 1's weight choice:
    +1 for behaviour 1, -1 for behaviour 2).

    Redundancy 1 (the paper): Gamma_s(w1) = k (grad H*. z) z_j g_j (w1 - w1') / (w1 z_j^2 + Q), so its sign
    flips exactly at w1' (eq. 16). w1 = w1' * factor or w1' / factor, on the side where the computed Gamma_s has
    the requested sign. If w1' <= 0 only one side exists among positive weights: w1 = factor there, or nothing.
    If w1 has no influence (z_j g_j = 0, w1' = nan), Gamma_s is the same for all w1: w1 = 1 if its sign fits.
    With ``prefer_identity`` and sign +1, w1 = 1 (plain gradient projection, N2 = I) is taken whenever its
    computed Gamma_s is positive: behaviour (1) is what gradient projection intends.

    Redundancy > 1 (no rule in the paper; our generalization): the same single weight, chosen on a log grid of
    w1 in [1e-4, 1e4] as the value with the requested sign and the largest |Gamma_s|; w1' is reported as the
    sign change nearest 1 (nan if none).

    Args:
        J: (m, n) task Jacobian.
        grad_h: (n,) grad H.
        grad_hstar: (n,) grad H*.
        k: the self-motion gain.
        sign: +1 (behaviour 1) or -1 (behaviour 2).
        factor: w1 is this factor away from w1' (``w1_factor``).
        joint: the 0-based joint carrying the weight (``weight_joint``).
        grid: the w1 grid for redundancy > 1 (default: 81 values, log-spaced over [1e-4, 1e4]).
        prefer_identity: take w1 = 1 for behaviour (1) whenever it gives Gamma_s > 0.
        z: the unit null vector of J when the caller has it already (redundancy 1); computed otherwise.

    Returns:
        The choice; not ``ok`` (w1 = nan, ``reason`` set) when no positive w1 gives the requested sign.

    Raises:
        ValueError: ``sign`` is not +1 or -1.
    """
    if sign not in (1, -1):
        raise ValueError("sign must be +1 or -1")
    n = J.shape[1]
    r = n - J.shape[0]
    if r == 1:
        # closed forms with the null vector z: Gamma_s(w1) = k (g*. z) (w1 z_j g_j + S) / (w1 z_j^2 + Q)
        z = null_vector(J) if z is None else z
        # plain floats from here: scalar numpy arithmetic rounds the same and costs several times more
        zj, gj = float(z[joint]), float(grad_h[joint])
        zgj, zzj = zj * gj, zj * zj
        S, Q = float(z.dot(grad_h)) - zgj, 1.0 - zzj  # |z| = 1
        gz = k * float(grad_hstar.dot(z))

        def gamma(w1: float) -> float:
            return gz * (w1 * zgj + S) / (w1 * zzj + Q)

        wp = -S / zgj if abs(zgj) > 1e-300 else float("nan")
        if prefer_identity and sign == 1:
            g1 = gamma(1.0)
            if g1 > 0:
                return WeightChoice(1.0, wp, g1, True)
        if not math.isfinite(wp):  # w1 has no influence: Gamma_s is the same for every w1, w1 = 1 if its sign fits
            g1 = gamma(1.0)
            if (g1 > 0) - (g1 < 0) == sign:
                return WeightChoice(1.0, wp, g1, True)
            return WeightChoice(float("nan"), wp, 0.0, False, _NO_WEIGHT + " (w1 has no influence on Gamma_s)")
        candidates = [wp * factor, wp / factor] if wp > 0 else [max(factor, 1.0)]
        for w1 in candidates:
            gs = gamma(w1)
            if (gs > 0) - (gs < 0) == sign:  # np.sign(gs) == sign, NaN never matching
                return WeightChoice(float(w1), wp, gs, True)
        return WeightChoice(float("nan"), wp, 0.0, False, _NO_WEIGHT + f" (w1' = {wp:.3g})")
    if prefer_identity and sign == 1:
        gs1 = gamma_s_of(J, grad_h, grad_hstar, k, 1.0, joint)
        if gs1 > 0:
            return WeightChoice(1.0, float("nan"), gs1, True)
    grid = np.logspace(-4, 4, 81) if grid is None else grid
    gs = np.array([gamma_s_of(J, grad_h, grad_hstar, k, w, joint) for w in grid])
    change = np.nonzero(np.sign(gs[:-1]) != np.sign(gs[1:]))[0]
    wp = float(np.sqrt(grid[change] * grid[change + 1])[np.argmin(np.abs(np.log(grid[change])))]) \
        if len(change) else float("nan")
    good = np.nonzero(np.sign(gs) == sign)[0]
    if len(good) == 0:
        return WeightChoice(float("nan"), wp, 0.0, False, _NO_WEIGHT + " (none on the w1 grid)")
    best = good[np.argmax(np.abs(gs[good]))]
    return WeightChoice(float(grid[best]), wp, float(gs[best]), True)
