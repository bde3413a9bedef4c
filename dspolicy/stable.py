"""The Lyapunov-constrained GMR fit, paper (41)-(44): :class:`StableDS`.

With ``V(x) = 1/2 |x - x_g|^2``, the DS ``f(x) = sum_k w_k(x) (A_k x + b_k)``
is globally asymptotically stable at ``x_g`` if, for every ``k``,

    b_k = -A_k x_g   and   A_k + A_k^T <= -eps I            (41)

(the SEDS condition of Khansari-Zadeh and Billard, 2011).  The fit searches
a *chart* that is stable by construction, so every iterate of an
unconstrained optimiser is feasible (NOTES.md):

    A_k      = -(L_k L_k^T + eps/2 I) + (N_k - N_k^T)      L_k lower, N_k strictly upper
    mu_k^xd  = A_k (mu_k^x - x_g)                           so b_k = -A_k x_g
    S_k^xdx  = A_k S_k^xx
    S_k^xdxd = A_k S_k^xx A_k^T + Q_k                       Q_k = R_k R_k^T > 0

The joint covariance is positive definite for any parameter values (its
Schur complement is ``Q_k``), and the priors come from a softmax.  Under this
chart the conditional ``p(xdot | x, k)`` is ``N(A_k (x - x_g), Q_k)``, so the
joint log-likelihood needs no 2d x 2d matrices.

Two objectives: ``"mse"``, the mean squared velocity error (the SEDS default
and the objective behind the published LASA figures), and ``"likelihood"``,
the joint log-likelihood of (44).  Gradients are exact (JAX autodiff) and the
optimiser is L-BFGS.  Fitting happens in goal-centred coordinates scaled by
the data's RMS radius ``s``: ``z = (x - x_g) / s``.  A uniform scaling leaves
every ``A_k`` unchanged, so the margin ``eps`` (in 1/s) means the same thing
in both.
"""

from __future__ import annotations

import logging
import time
from functools import partial

import numpy as np
import scipy.optimize

from . import gmr
from ._jax import jax, jnp
from .ds import MixtureDS, as_fit_data, precision_factors, resolve_n_components
from .gmm import GMM

logger = logging.getLogger(__name__)

OBJECTIVES = ("mse", "likelihood")

#: floor on the diagonal of the Cholesky factors of S_k^xx and Q_k, in the
#: scaled coordinates (a fraction of the data's RMS radius)
CHOL_FLOOR = 1e-3


# --- the stable chart ---------------------------------------------------------

def _tril_to_matrix(v, d):
    """Lower-triangular matrices from their packed entries, (..., d(d+1)/2) -> (..., d, d)."""
    rows, cols = np.tril_indices(d)
    out = jnp.zeros(v.shape[:-1] + (d, d), dtype=v.dtype)
    return out.at[..., rows, cols].set(v)


def _triu1_to_matrix(v, d):
    """Strictly upper-triangular matrices from packed entries, (..., d(d-1)/2) -> (..., d, d)."""
    rows, cols = np.triu_indices(d, k=1)
    out = jnp.zeros(v.shape[:-1] + (d, d), dtype=v.dtype)
    return out.at[..., rows, cols].set(v)


def A_from_chart(L, N, eps):
    """Stable system matrices from chart coordinates.

    Parameters
    ----------
    L : array, shape (K, d(d+1)/2)
        Packed lower-triangular ``L_k``.
    N : array, shape (K, d(d-1)/2)
        Packed strictly upper-triangular ``N_k``.
    eps : float
        Margin: ``A_k + A_k^T = -2 L_k L_k^T - eps I <= -eps I``.

    Returns
    -------
    A : array, shape (K, d, d)
    """
    L = jnp.asarray(L)
    m = L.shape[-1]
    d = int(round((np.sqrt(8 * m + 1) - 1) / 2))
    Lm = _tril_to_matrix(L, d)
    Nm = _triu1_to_matrix(jnp.asarray(N), d)
    return -(Lm @ jnp.swapaxes(Lm, -1, -2) + 0.5 * eps * jnp.eye(d)) + (Nm - jnp.swapaxes(Nm, -1, -2))


def project_stable(A, eps, slack=1e-9):
    """Nearest matrices (Frobenius) whose symmetric part is ``<= -(eps/2 + slack) I``.

    The skew-symmetric part is kept; the symmetric part's eigenvalues are
    clipped.  Shape (K, d, d) in and out.
    """
    A = np.asarray(A, float)
    sym = 0.5 * (A + np.swapaxes(A, -1, -2))
    skew = 0.5 * (A - np.swapaxes(A, -1, -2))
    w, V = np.linalg.eigh(sym)
    w = np.minimum(w, -(0.5 * eps + slack))
    return np.einsum("...ij,...j,...kj->...ik", V, w, V) + skew


def chart_from_A(A, eps, slack=1e-9):
    """Chart coordinates ``(L, N)`` of (the stable projection of) ``A`` (K, d, d).

    The inverse of :func:`A_from_chart` on stable matrices.
    """
    A = project_stable(A, eps, slack)
    d = A.shape[-1]
    sym = 0.5 * (A + np.swapaxes(A, -1, -2))
    skew = 0.5 * (A - np.swapaxes(A, -1, -2))
    M = -sym - 0.5 * eps * np.eye(d)
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    Lm = np.linalg.cholesky(M)
    rows, cols = np.tril_indices(d)
    urows, ucols = np.triu_indices(d, k=1)
    return Lm[..., rows, cols], skew[..., urows, ucols]


def _prec_from_packed(v, d):
    """Precision factors ``P`` (lower triangular) with diagonal ``1 / (CHOL_FLOOR + exp(raw))``.

    ``S = (P^T P)^-1``; the floor keeps every standard deviation of ``S``
    above about ``CHOL_FLOOR``, so components cannot collapse onto a point.
    """
    Pm = _tril_to_matrix(v, d)
    diag = 1.0 / (CHOL_FLOOR + jnp.exp(jnp.diagonal(Pm, axis1=-2, axis2=-1)))
    eye = jnp.eye(d, dtype=bool)
    return jnp.where(eye, diag[..., None, :] * jnp.eye(d), Pm)


def _packed_from_cov(S):
    """Inverse of :func:`_prec_from_packed` for covariances ``S`` (K, d, d)."""
    d = S.shape[-1]
    P = np.array(precision_factors(S))
    idx = np.arange(d)
    P[..., idx, idx] = np.log(np.maximum(1.0 / P[..., idx, idx] - CHOL_FLOOR, 1e-12))
    rows, cols = np.tril_indices(d)
    return P[..., rows, cols]


def unpack(params, d, eps):
    """Model arrays from a parameter tree (scaled, goal-centred coordinates).

    ``params`` is a dict with ``logits`` (K,), ``mu`` (K, d), ``P`` and ``R``
    (K, d(d+1)/2: packed precision factors of S^xx and of Q), ``L``
    (K, d(d+1)/2) and ``N`` (K, d(d-1)/2).  Returns
    ``log_priors, mu, prec_S, A, prec_Q`` (``prec_Q`` is None without ``R``).
    """
    log_priors = jax.nn.log_softmax(params["logits"])
    prec_S = _prec_from_packed(params["P"], d)
    A = A_from_chart(params["L"], params["N"], eps)
    prec_Q = _prec_from_packed(params["R"], d) if "R" in params else None
    return log_priors, params["mu"], prec_S, A, prec_Q


_unpack_jit = jax.jit(unpack, static_argnames=("d",))


def _mse_loss(params, z, zdot, d, eps):
    log_priors, mu, prec_S, A, _ = unpack(params, d, eps)
    w = gmr.weights(z, log_priors, mu, prec_S)
    v = jnp.sum(w[:, :, None] * gmr._stacked_matvec(A, z), axis=1)
    return jnp.mean(jnp.sum((v - zdot) ** 2, axis=1)) / jnp.mean(jnp.sum(zdot**2, axis=1))


def _nll_loss(params, z, zdot, d, eps):
    log_priors, mu, prec_S, A, prec_Q = unpack(params, d, eps)
    logp_x = gmr.component_log_density(z, log_priors, mu, prec_S)  # (n, K)
    resid = zdot[:, None, :] - gmr._stacked_matvec(A, z)  # (n, K, d)
    y = jnp.einsum("kij,nkj->nki", prec_Q, resid)
    log_det = jnp.sum(jnp.log(jnp.diagonal(prec_Q, axis1=1, axis2=2)), axis=1)
    logp_v = -0.5 * jnp.sum(y * y, axis=-1) + log_det[None] - 0.5 * d * gmr.LOG_2PI
    return -jnp.mean(jax.scipy.special.logsumexp(logp_x + logp_v, axis=1))


_LOSSES = {"mse": _mse_loss, "likelihood": _nll_loss}


@partial(jax.jit, static_argnames=("objective", "d"))
def _value_and_grad(params, z, zdot, eps, objective, d):
    """Objective and its exact gradient; compiled once per (objective, shapes)."""
    return jax.value_and_grad(_LOSSES[objective])(params, z, zdot, d, eps)


class _Flat:
    """Flatten a dict of arrays to one float64 vector and back (for scipy)."""

    def __init__(self, tree):
        self.keys = sorted(tree)
        self.shapes = [np.shape(tree[k]) for k in self.keys]
        self.sizes = [int(np.prod(s)) for s in self.shapes]

    def ravel(self, tree):
        return np.concatenate([np.asarray(tree[k], float).ravel() for k in self.keys])

    def unravel(self, v):
        out, i = {}, 0
        for k, shape, size in zip(self.keys, self.shapes, self.sizes):
            out[k] = v[i:i + size].reshape(shape)
            i += size
        return out


# --- initialisation -------------------------------------------------------------

def _least_squares_A(W, z, zdot, ridge=1e-6):
    """Solve ``zdot_n ~ sum_k W_nk A_k z_n`` for all A_k jointly (ridge LS)."""
    n, K = W.shape
    d = z.shape[1]
    Phi = (W[:, :, None] * z[:, None, :]).reshape(n, K * d)
    G = Phi.T @ Phi
    G.flat[:: K * d + 1] += ridge * (np.trace(G) / (K * d) + 1e-12)
    coef = np.linalg.solve(G, Phi.T @ zdot)  # (K d, d): row (k, j), column i
    return coef.reshape(K, d, d).transpose(0, 2, 1)


def _initial_params(z, zdot, K, eps, objective, seed):
    """EM on ``[z; zdot]``, least-squares A_k, projection onto the stable set."""
    d = z.shape[1]
    gmm = GMM(n_components=K, reg_covar=1e-4, random_state=seed).fit(np.hstack([z, zdot]))
    mu = gmm.means_[:, :d]
    S = gmm.covariances_[:, :d, :d] + CHOL_FLOOR**2 * np.eye(d)
    W = GMM(n_components=K)  # weights of the position marginal
    W.priors_, W.means_, W.covariances_ = gmm.priors_, mu, S
    Wn = W.predict_proba(z)
    A = _least_squares_A(Wn, z, zdot)
    L, N = chart_from_A(A, eps, slack=1e-3 * np.median(np.abs(np.linalg.eigvals(A))) + 1e-9)
    params = {
        "logits": np.log(gmm.priors_),
        "mu": mu,
        "P": _packed_from_cov(S),
        "L": L,
        "N": N,
    }
    if objective == "likelihood":
        A_s = np.asarray(A_from_chart(L, N, eps))
        resid = zdot[:, None, :] - np.einsum("kij,nj->nki", A_s, z)
        Q = np.einsum("nk,nki,nkj->kij", Wn, resid, resid) / (Wn.sum(0)[:, None, None] + 1e-12)
        Q += (4 * CHOL_FLOOR) ** 2 * np.eye(d)
        params["R"] = _packed_from_cov(Q)
    return {k: np.asarray(v, float) for k, v in params.items()}


# --- the estimator ------------------------------------------------------------

class StableDS(MixtureDS):
    """GMR dynamical system fitted under the stability constraint (41).

    Every model that :meth:`fit` returns satisfies ``b_k = -A_k x_g`` and
    ``A_k + A_k^T <= -eps I``, so it is globally asymptotically stable at
    the attractor, from any start.

    Parameters
    ----------
    n_components : int or "bic"
        Number of Gaussians ``K``, or ``"bic"`` to pick it in
        ``1..max_components`` by the BIC of EM on ``[x; xdot]`` (as in the
        ds-opt evaluation of SEDS).
    objective : {"mse", "likelihood"}
    eps : float
        Stability margin in 1/s: the largest eigenvalue of ``A_k + A_k^T``
        is at most ``-eps``.
    n_restarts : int
        Independent initialisations (EM seeds); the best objective wins.
    max_iter : int
        L-BFGS iterations per restart.
    max_components : int
        Largest K tried by BIC.
    random_state : int or None

    Attributes
    ----------
    priors_, means_x_, covariances_x_, A_, b_, attractor_
        See :class:`~dspolicy.ds.MixtureDS`.
    means_ : array (K, 2d), covariances_ : array (K, 2d, 2d)
        The joint GMM over ``[x; xdot]`` (for ``"mse"`` the velocity
        covariance ``Q_k`` is the weighted residual covariance after the fit).
    objective_value_ : float
        Final objective: normalised MSE, or mean negative log-likelihood in
        the scaled coordinates.
    fit_info_ : dict
        ``K``, ``seconds``, ``n_iter``, ``restarts`` (objective per restart).
    """

    _default_eps = None  # set per instance from ``eps``

    def __init__(self, n_components=5, *, objective="mse", eps=1e-3, n_restarts=2, max_iter=400,
                 max_components=10, random_state=None):
        self.n_components = n_components
        self.objective = objective
        self.eps = eps
        self.n_restarts = n_restarts
        self.max_iter = max_iter
        self.max_components = max_components
        self.random_state = random_state

    def check_stability(self, eps=None):
        return super().check_stability(self.eps if eps is None else eps)

    def fit(self, X, Xdot=None, attractor=None):
        """Fit under (41).

        Parameters
        ----------
        X : Demonstrations, array (n_demos, n_steps, d), or array (n, d)
        Xdot : array like ``X``, or None with Demonstrations
        attractor : array (d,) or None
            Defaults to the mean of the demonstrations' end points.

        Returns
        -------
        self
        """
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"eps must be a positive number, got {self.eps}")
        t0 = time.perf_counter()
        X, Xdot, attractor = as_fit_data(X, Xdot, attractor)
        d = X.shape[1]
        scale = float(np.sqrt(np.mean(np.sum((X - attractor) ** 2, axis=1)))) or 1.0
        z = (X - attractor) / scale
        zdot = Xdot / scale
        seed0 = 0 if self.random_state is None else int(self.random_state)
        K = resolve_n_components(self.n_components, np.hstack([z, zdot]), self.max_components, seed0)

        zj, zdotj = jnp.asarray(z), jnp.asarray(zdot)
        best, restarts, n_iter = None, [], 0
        for r in range(max(1, int(self.n_restarts))):
            init = _initial_params(z, zdot, K, self.eps, self.objective, seed0 + 7919 * r)
            flat = _Flat(init)

            def fun(t, flat=flat):
                v, g = _value_and_grad(flat.unravel(t), zj, zdotj, self.eps, self.objective, d)
                v = float(v)
                g = flat.ravel(g)
                if not (np.isfinite(v) and np.all(np.isfinite(g))):
                    return 1e30, np.zeros_like(g)
                return v, g

            res = scipy.optimize.minimize(fun, flat.ravel(init), jac=True, method="L-BFGS-B",
                                          options={"maxiter": int(self.max_iter), "gtol": 1e-9,
                                                   "ftol": 1e-12})
            restarts.append(float(res.fun))
            n_iter += int(res.nit)
            logger.debug("restart %d: objective %.6g after %d iterations (%s)", r, res.fun, res.nit,
                         res.message)
            if best is None or res.fun < best[0]:
                best = (float(res.fun), flat.unravel(res.x))

        self.objective_value_ = best[0]
        self._set_from_params(best[1], d, scale, attractor, z, zdot)
        self.fit_info_ = {"K": K, "seconds": time.perf_counter() - t0, "n_iter": n_iter,
                          "restarts": restarts, "scale": scale}
        return self

    def _set_from_params(self, params, d, scale, attractor, z, zdot):
        params = {k: jnp.asarray(v) for k, v in params.items()}
        log_priors, mu, prec_S, A, prec_Q = (None if a is None else np.asarray(a)
                                             for a in _unpack_jit(params, d, self.eps))
        P_inv = np.linalg.inv(prec_S)
        S = P_inv @ np.swapaxes(P_inv, 1, 2)  # (P^T P)^-1 = P^-1 P^-T
        if prec_Q is None:  # mse: residual covariance of each component
            gmm = GMM(n_components=len(log_priors))
            gmm.priors_, gmm.means_, gmm.covariances_ = np.exp(log_priors), mu, S
            w = gmm.predict_proba(z)
            resid = zdot[:, None, :] - np.einsum("kij,nj->nki", A, z)
            Q = np.einsum("nk,nki,nkj->kij", w, resid, resid) / (w.sum(0)[:, None, None] + 1e-12)
            Q += CHOL_FLOOR**2 * np.eye(d)
        else:
            Q_inv = np.linalg.inv(prec_Q)
            Q = Q_inv @ np.swapaxes(Q_inv, 1, 2)
        self.priors_ = np.exp(log_priors)
        self.means_x_ = attractor + scale * mu
        self.covariances_x_ = scale**2 * S
        self.A_ = A
        self.b_ = -np.einsum("kij,j->ki", A, attractor)
        self.attractor_ = attractor
        AS = np.einsum("kij,kjl->kil", A, self.covariances_x_)
        self.means_ = np.hstack([self.means_x_, scale * np.einsum("kij,kj->ki", A, mu)])
        self.covariances_ = np.block([
            [self.covariances_x_, np.swapaxes(AS, 1, 2)],
            [AS, np.einsum("kij,klj->kil", AS, A) + scale**2 * Q],
        ])

    @classmethod
    def from_chart(cls, params, attractor, scale=1.0, eps=1e-3):
        """Build a model directly from chart parameters (scaled coordinates).

        Used by the property-based tests and by the ``chart`` exploration of
        the high level: any finite ``params`` gives a model satisfying (41).
        """
        params = {k: jnp.asarray(v) for k, v in params.items()}
        model = cls(n_components=int(params["logits"].shape[0]), eps=eps)
        attractor = np.asarray(attractor, float)
        d = attractor.shape[0]
        z = np.zeros((1, d))
        model._set_from_params(params, d, float(scale), attractor, z, z)
        return model

    def _extra_state(self):
        state = {"means": self.means_.tolist(), "covariances": self.covariances_.tolist()}
        if hasattr(self, "objective_value_"):
            state["objective_value"] = self.objective_value_
        if hasattr(self, "fit_info_"):
            state["fit_info"] = self.fit_info_
        return state

    def _set_extra_state(self, state):
        self.means_ = np.asarray(state["means"], float)
        self.covariances_ = np.asarray(state["covariances"], float)
        if "objective_value" in state:
            self.objective_value_ = float(state["objective_value"])
        if "fit_info" in state:
            self.fit_info_ = dict(state["fit_info"])
