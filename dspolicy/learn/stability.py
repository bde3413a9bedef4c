"""The stability condition (41), the stable chart, and the projection onto the stable set.

docs/method.md, sections 2.3 and 2.4.  With ``V(x) = 1/2 |x - x_g|^2`` the
mixture DS ``f(x) = sum_k w_k(x) (A_k x + b_k)`` is globally asymptotically
stable at ``x_g`` if, for every component ``k``,

    b_k = -A_k x_g   and   lambda_max(A_k + A_k^T) <= -eps        (41), margin eps >= 0

(the SEDS condition).  This module is the one place that decides it:

- :func:`sym_eig_max` and :func:`tolerance` -- the test and the round-off
  tolerance ``tol(A) = 1e-9 (1 + max |A|)`` that absorbs floating-point
  error; it is far below any margin in use;
- :func:`holds` (per policy) and :func:`component_holds` (per component) --
  ``lambda_max(A_k + A_k^T) <= -eps + tol`` and ``< 0``;
- :func:`report` -- both parts of (41) for a fitted model;
- :func:`A_from_chart` / :func:`chart_from_A` -- the chart that is stable by
  construction, ``A = -(L L^T + eps/2 I) + (N - N^T)`` with ``L`` lower
  triangular and ``N`` strictly upper triangular, so ``A + A^T = -2 L L^T -
  eps I <= -eps I`` for any ``L`` and ``N``;
- :func:`project` -- the Frobenius-nearest matrix whose symmetric part is at
  most ``-(eps/2 + slack) I``, and :func:`strictly_inside`;
- the learned quadratic Lyapunov function (P-QLF, section 2.11)
  ``V(x) = (x - x_g)^T P (x - x_g)``, ``P = R^T R > 0``: in the coordinates
  ``y = R (x - x_g)`` the field's matrices are ``A~_k = R A_k R^-1``
  (:func:`to_lyapunov`, :func:`from_lyapunov`), and (41) on the ``A~_k`` is
  ``A_k^T P + P A_k <= -eps P``.  Every test above takes ``P`` (None: the
  identity, ``V = 1/2 |x - x_g|^2``, bit for bit as before);
  :func:`lyapunov_from_packed` is the bounded factor the fit searches.

Shapes: ``A`` is (..., K, d, d) where a function reads a whole model, and
(..., d, d) where it reads one matrix.  All NumPy, except
:func:`A_from_chart`, which also runs in JAX (``xp = jax.numpy``) inside the
constrained fit.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["ROUNDOFF", "StabilityReport", "sym", "skew", "sym_eig_max", "tolerance", "holds", "component_holds",
           "bias_residual", "bias_tied", "report", "strictly_inside", "project", "A_from_chart", "chart_from_A",
           "n_chart_params", "tril_from_packed", "triu1_from_packed", "lyapunov_factor", "to_lyapunov",
           "from_lyapunov", "check_lyapunov", "lyapunov_from_packed", "matrix_name", "LYAP_LOG_MAX", "LYAP_M_MAX"]

#: relative round-off tolerance of the test: ``tol(A) = ROUNDOFF (1 + max |A|)``
ROUNDOFF = 1e-9
#: relative threshold of :func:`strictly_inside`
STRICT = 1e-12
#: bounds of the learned Lyapunov factor (:func:`lyapunov_from_packed`): log of its diagonal entries in
#: (-LYAP_LOG_MAX, LYAP_LOG_MAX) before centring, off-diagonal ratios in (-LYAP_M_MAX, LYAP_M_MAX)
LYAP_LOG_MAX = 3.0
LYAP_M_MAX = 3.0


def sym(A):
    """Symmetric part ``(A + A^T) / 2`` of (..., d, d) matrices."""
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def skew(A):
    """Skew-symmetric part ``(A - A^T) / 2`` of (..., d, d) matrices."""
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def sym_eig_max(A, P=None):
    """``lambda_max(A + A^T)`` of each matrix, (..., d, d) -> (...); NaN where ``A`` is not finite.

    With ``P`` (d, d): of ``A~ + A~^T``, ``A~ = R A R^-1`` (:func:`to_lyapunov`), i.e. the largest
    generalised eigenvalue of ``(A^T P + P A, P)``.
    """
    A = to_lyapunov(A, P)
    out = np.full(A.shape[:-2], np.nan)
    ok = np.all(np.isfinite(A), axis=(-2, -1))
    if np.any(ok):
        out[ok] = np.linalg.eigvalsh(2.0 * sym(A[ok]))[..., -1]
    return out


def tolerance(A):
    """Round-off tolerance ``1e-9 (1 + max |A|)`` of a model's matrices, (..., K, d, d) -> (...).

    The maximum is over the finite entries (a non-finite component fails the
    test by itself, without changing the others' tolerance).
    """
    A = np.asarray(A, float)
    return ROUNDOFF * (1.0 + np.max(np.where(np.isfinite(A), np.abs(A), 0.0), axis=(-3, -2, -1)))


def component_holds(A, eps, P=None):
    """The eigenvalue part of (41) per component, (..., K, d, d) -> bool (..., K).

    ``lambda_max(A_k + A_k^T) <= -eps + tol(A)`` and ``< 0``, with the
    tolerance of the whole model; False where ``A_k`` is not finite.  With
    ``P``: the same test on ``A~_k = R A_k R^-1`` (:func:`to_lyapunov`), i.e.
    ``A_k^T P + P A_k <= -eps P``, with the tolerance times ``cond(R)``, the
    factor by which the change of coordinates can amplify round-off.
    """
    At = to_lyapunov(A, P)
    lam = sym_eig_max(At)
    tol = tolerance(At)[..., None]
    if P is not None:
        tol = tol * np.linalg.cond(lyapunov_factor(P))
    with np.errstate(invalid="ignore"):
        return (lam <= -float(eps) + tol) & (lam < 0.0)


def holds(A, eps, P=None):
    """The eigenvalue part of (41) for every component of each model, (..., K, d, d) -> bool (...);
    ``P`` as in :func:`component_holds`."""
    return np.all(component_holds(A, eps, P), axis=-1)


def bias_residual(A, b, goal):
    """``max_k |b_k + A_k x_g|``: A (K, d, d), b (K, d), goal (d,) -> float."""
    A, b = np.asarray(A, float), np.asarray(b, float)
    return float(np.max(np.linalg.norm(b + np.einsum("kij,j->ki", A, np.asarray(goal, float)), axis=1)))


def bias_tied(A, b, goal):
    """The first part of (41), ``b_k = -A_k x_g``, up to ``tol(A) (1 + |x_g|)``."""
    return bias_residual(A, b, goal) <= float(tolerance(A)) * (1.0 + float(np.linalg.norm(np.asarray(goal, float))))


@dataclass(frozen=True)
class StabilityReport:
    """The sufficient condition (41) for global asymptotic stability at ``x_g``.

    Attributes
    ----------
    max_sym_eig : float
        Largest eigenvalue of ``A_k + A_k^T`` over all components ``k``
        (of ``A~_k + A~_k^T``, ``A~_k = R A_k R^-1``, under a learned ``P``).
    max_bias_residual : float
        Largest ``|b_k + A_k x_g|`` over all components.
    eps : float
        Margin required: ``max_sym_eig <= -eps``.
    stable : bool
        Whether both parts of (41) hold (with the margin, up to the
        round-off tolerance :func:`tolerance`).
    lyapunov : {"identity", "learned"}
        The Lyapunov function of the test: ``1/2 |x - x_g|^2`` or the model's
        own ``(x - x_g)^T P (x - x_g)``.
    """

    max_sym_eig: float
    max_bias_residual: float
    eps: float
    stable: bool
    lyapunov: str = "identity"

    def as_dict(self):
        return asdict(self)


def report(A, b, goal, eps=0.0, P=None):
    """Evaluate both parts of (41) for a model: ``A`` (K, d, d), ``b`` (K, d), ``goal`` (d,);
    ``P`` (d, d) or None: the Lyapunov function's matrix (None: the identity)."""
    A = np.asarray(A, float)
    goal = np.asarray(goal, float)
    return StabilityReport(float(np.max(sym_eig_max(A, P))), bias_residual(A, b, goal), float(eps),
                           bool(holds(A, eps, P) and bias_tied(A, b, goal)),
                           "identity" if P is None else "learned")


def strictly_inside(A, eps):
    """Per component, ``lambda_max(A_k + A_k^T) < -eps`` with room to spare, (..., K, d, d) -> bool (..., K).

    That is ``lambda_min(-(sym(A_k) + eps/2 I)) > 1e-12 (1 + max |A|)``, with
    the scale of the whole model: the projection of a search mean leaves such
    components untouched, bit for bit.
    """
    A = np.asarray(A, float)
    M = -(sym(A) + 0.5 * float(eps) * np.eye(A.shape[-1]))
    scale = 1.0 + np.max(np.abs(A), axis=(-3, -2, -1))
    return np.linalg.eigvalsh(M)[..., 0] > STRICT * scale[..., None]


def project(A, eps, slack=1e-9):
    """Frobenius-nearest matrices whose symmetric part is ``<= -(eps/2 + slack) I``.

    The skew-symmetric part is kept; the eigenvalues of the symmetric part
    are clipped at ``-(eps/2 + slack)``.  Shape (..., d, d) in and out.
    """
    A = np.asarray(A, float)
    w, V = np.linalg.eigh(sym(A))
    w = np.minimum(w, -(0.5 * float(eps) + slack))
    return np.einsum("...ij,...j,...kj->...ik", V, w, V) + skew(A)


# --- the chart --------------------------------------------------------------------------------

def n_chart_params(d):
    """Entries of packed ``L`` and ``N``: ``(d (d+1) / 2, d (d-1) / 2)``."""
    return d * (d + 1) // 2, d * (d - 1) // 2


def _gather_index(d, lower):
    """Index into ``[packed entries, 0]`` that unpacks a (strictly upper / lower) triangle."""
    rows, cols = np.tril_indices(d) if lower else np.triu_indices(d, k=1)
    idx = np.full((d, d), len(rows))
    idx[rows, cols] = np.arange(len(rows))
    return idx


def _unpack(v, d, lower, xp):
    pad = xp.concatenate([v, xp.zeros(v.shape[:-1] + (1,), dtype=v.dtype)], axis=-1)
    return pad[..., _gather_index(d, lower)]


def tril_from_packed(v, d, xp=np):
    """Lower-triangular matrices from their packed entries (``np.tril_indices`` order), (..., d(d+1)/2) -> (..., d, d)."""
    return _unpack(v, d, True, xp)


def triu1_from_packed(v, d, xp=np):
    """Strictly upper-triangular matrices from packed entries, (..., d(d-1)/2) -> (..., d, d)."""
    return _unpack(v, d, False, xp)


def A_from_chart(L, N, eps, xp=np):
    """Stable system matrices from chart coordinates.

    Parameters
    ----------
    L : array (..., d(d+1)/2)
        Packed lower-triangular ``L_k``.
    N : array (..., d(d-1)/2)
        Packed strictly upper-triangular ``N_k``.
    eps : float
        Margin: ``A + A^T = -2 L L^T - eps I <= -eps I``.
    xp : module
        ``numpy`` or ``jax.numpy``.

    Returns
    -------
    A : array (..., d, d)
    """
    m = L.shape[-1]
    d = int(round((np.sqrt(8 * m + 1) - 1) / 2))
    Lm = tril_from_packed(L, d, xp)
    Nm = triu1_from_packed(N, d, xp)
    return -(Lm @ xp.swapaxes(Lm, -1, -2) + 0.5 * eps * xp.eye(d)) + (Nm - xp.swapaxes(Nm, -1, -2))


def chart_from_A(A, eps, slack=1e-9):
    """Chart coordinates ``(L, N)`` of (the projection :func:`project` of) ``A`` (..., d, d).

    The inverse of :func:`A_from_chart` on matrices with
    ``sym(A) <= -(eps/2 + slack) I``.

    Returns
    -------
    L : ndarray (..., d(d+1)/2)
    N : ndarray (..., d(d-1)/2)
    """
    A = project(A, eps, slack)
    d = A.shape[-1]
    M = -sym(A) - 0.5 * float(eps) * np.eye(d)
    Lm = np.linalg.cholesky(sym(M))
    rows, cols = np.tril_indices(d)
    urows, ucols = np.triu_indices(d, k=1)
    return Lm[..., rows, cols], skew(A)[..., urows, ucols]


# --- the learned quadratic Lyapunov function (P-QLF), docs/method.md, section 2.11 ---------------

def matrix_name(lyapunov):
    """The name of the matrices a test under ``lyapunov`` ("identity" or "learned") reads: ``A``, or ``A~``
    (``A~ = R A R^-1``, ``R^T R = P``), for labels such as ``max eig(A~+A~^T)``."""
    return "A~" if lyapunov == "learned" else "A"


def check_lyapunov(P, d, what="lyapunov"):
    """``P`` as a symmetric positive definite (d, d) float array, or None; ValueError naming ``what`` otherwise."""
    if P is None:
        return None
    P = np.array(P, float)
    if P.shape != (d, d):
        raise ValueError(f"{what} must be a ({d}, {d}) matrix, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{what} contains NaN or inf")
    if np.max(np.abs(P - P.T)) > 1e-9 * np.max(np.abs(P)):
        raise ValueError(f"{what} must be symmetric (max |P - P^T| = {np.max(np.abs(P - P.T)):.3g})")
    P = sym(P)
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise ValueError(f"{what} must be positive definite (smallest eigenvalue "
                         f"{np.linalg.eigvalsh(P)[0]:.3g})") from None
    return P


def lyapunov_factor(P):
    """The upper-triangular ``R`` with ``R^T R = P`` (d, d), from the Cholesky factor of ``P``.

    Any factor ``R' = Q R`` (``Q`` orthogonal) gives ``A~' = Q A~ Q^T``, with
    the same symmetric eigenvalues: the tests do not depend on the choice.
    """
    return np.linalg.cholesky(np.asarray(P, float)).T


def to_lyapunov(A, P):
    """``A~ = R A R^-1`` (..., d, d): the matrices in the coordinates ``y = R (x - x_g)``, ``R^T R = P``.

    With ``P = None`` (the identity) ``A`` itself, as a float array.  ``A~_k``
    satisfies (41) with margin ``eps`` exactly when
    ``A_k^T P + P A_k <= -eps P``: ``R^-T (A^T P + P A) R^-1 = A~^T + A~``.
    """
    A = np.asarray(A, float)
    if P is None:
        return A
    R = lyapunov_factor(P)
    with np.errstate(all="ignore"):
        return R @ A @ np.linalg.inv(R)


def from_lyapunov(At, P):
    """Inverse of :func:`to_lyapunov`: ``A = R^-1 A~ R`` (..., d, d)."""
    At = np.asarray(At, float)
    if P is None:
        return At
    R = lyapunov_factor(P)
    with np.errstate(all="ignore"):
        return np.linalg.inv(R) @ At @ R


def lyapunov_from_packed(v, d, xp=np):
    """The bounded Lyapunov factor the fit searches: packed (..., d(d+1)/2) -> ``R`` (..., d, d), ``det R = 1``.

    ``R = D (I + M)``, lower triangular: ``D = diag(exp(r_i - mean(r)))``
    with ``r_i = LYAP_LOG_MAX tanh(raw_i / LYAP_LOG_MAX)``, and ``M`` strictly
    lower triangular with entries ``c tanh(m_ij / c)``,
    ``c = LYAP_M_MAX / max(1, d - 1)``.  ``R`` is invertible for any finite
    parameters, so ``P = R^T R`` is positive definite, with ``det P = 1``
    (``V``'s scale is arbitrary) and a condition number bounded for every
    ``d``: ``|(I + M)^-1|`` grows at most like ``(1 + c)^(d-1) <= e^3``;
    ``v = 0`` gives ``R = I``.
    """
    Rm = tril_from_packed(v, d, xp)
    r = LYAP_LOG_MAX * xp.tanh(xp.diagonal(Rm, axis1=-2, axis2=-1) / LYAP_LOG_MAX)
    D = xp.exp(r - xp.mean(r, axis=-1, keepdims=True))
    c = LYAP_M_MAX / max(1, d - 1)
    M = c * xp.tanh(xp.tril(Rm, k=-1) / c)
    return D[..., :, None] * (xp.eye(d) + M)
