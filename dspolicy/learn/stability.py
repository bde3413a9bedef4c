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
  most ``-(eps/2 + slack) I``, and :func:`strictly_inside`.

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
           "n_chart_params", "tril_from_packed", "triu1_from_packed"]

#: relative round-off tolerance of the test: ``tol(A) = ROUNDOFF (1 + max |A|)``
ROUNDOFF = 1e-9
#: relative threshold of :func:`strictly_inside`
STRICT = 1e-12


def sym(A):
    """Symmetric part ``(A + A^T) / 2`` of (..., d, d) matrices."""
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def skew(A):
    """Skew-symmetric part ``(A - A^T) / 2`` of (..., d, d) matrices."""
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def sym_eig_max(A):
    """``lambda_max(A + A^T)`` of each matrix, (..., d, d) -> (...); NaN where ``A`` is not finite."""
    A = np.asarray(A, float)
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


def component_holds(A, eps):
    """The eigenvalue part of (41) per component, (..., K, d, d) -> bool (..., K).

    ``lambda_max(A_k + A_k^T) <= -eps + tol(A)`` and ``< 0``, with the
    tolerance of the whole model; False where ``A_k`` is not finite.
    """
    lam = sym_eig_max(A)
    tol = tolerance(A)[..., None]
    with np.errstate(invalid="ignore"):
        return (lam <= -float(eps) + tol) & (lam < 0.0)


def holds(A, eps):
    """The eigenvalue part of (41) for every component of each model, (..., K, d, d) -> bool (...)."""
    return np.all(component_holds(A, eps), axis=-1)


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
        Largest eigenvalue of ``A_k + A_k^T`` over all components ``k``.
    max_bias_residual : float
        Largest ``|b_k + A_k x_g|`` over all components.
    eps : float
        Margin required: ``max_sym_eig <= -eps``.
    stable : bool
        Whether both parts of (41) hold (with the margin, up to the
        round-off tolerance :func:`tolerance`).
    """

    max_sym_eig: float
    max_bias_residual: float
    eps: float
    stable: bool

    def as_dict(self):
        return asdict(self)


def report(A, b, goal, eps=0.0):
    """Evaluate both parts of (41) for a model: ``A`` (K, d, d), ``b`` (K, d), ``goal`` (d,)."""
    A = np.asarray(A, float)
    goal = np.asarray(goal, float)
    return StabilityReport(float(np.max(sym_eig_max(A))), bias_residual(A, b, goal), float(eps),
                           bool(holds(A, eps) and bias_tied(A, b, goal)))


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
