"""Exponential natural evolution strategies (xNES), the paper's Section IV and Algorithm 1.

Glasmachers et al. (GECCO 2010); Wierstra et al. (JMLR 2014), Algorithm 5.
The search distribution is ``N(mu, sigma^2 B B^T)`` with ``det(B) = 1``.  One
iteration, with ``l`` samples ranked by cost (rank 1 = lowest cost)::

    s_i ~ N(0, I),   x_i = mu + sigma B s_i
    u_i = max(0, ln(l/2 + 1) - ln i) / sum_j max(0, ln(l/2 + 1) - ln j) - 1/l
    G_delta = sum_i u_i s_i
    G_M     = sum_i u_i (s_i s_i^T - I)
    G_sigma = tr(G_M) / m,   G_B = G_M - G_sigma I
    mu    <- mu + eta_mu sigma B G_delta
    sigma <- sigma exp(eta_sigma / 2 G_sigma)
    B     <- B expm(eta_B / 2 G_B)

with ``l = 4 + floor(3 ln m)``, ``eta_mu = 1`` and
``eta_sigma = eta_B = (9 + 3 ln m) / (5 m sqrt(m))``.  This follows the
corrections of docs/method.md, section 3.5 (the paper's (38) drops
``sigma B``; Algorithm 1 samples with ``B^T`` but updates with ``B``: ``B`` is
used in both places).

Details of this implementation:

* Repaired solutions: ``tell`` uses the noise actually applied,
  ``s_i' = (sigma B)^{-1} (x_i' - mu)``.  A told row that is bit-identical to
  the row ``ask`` returned reuses the sampled ``s_i`` exactly.  The length of
  a recomputed ``s_i'`` is capped at ``max_repair_norm`` (default
  ``sqrt(m) + 2 m / (m + 2)``, the bound pycma's ``check_points`` uses for
  injected solutions): a repair that lands many standard deviations away
  (typically because the mean itself left the feasible set, where all repairs
  collapse onto the boundary) would otherwise blow up ``G_M``.
* The mean update ``mu + sum_i u_i (x_i' - mu)`` (for ``B = I``) is not a
  convex combination (the negative utilities push the mean away from bad
  samples), so the mean can leave a convex feasible set that every told
  solution lies in.  Assign the projected mean (``opt.mean = project(opt.mean)``
  after ``tell``) where that matters, as the high level does for condition (41).
  Observed on a ball-constrained sphere in ``m = 3`` (optimum on the
  boundary, repair and mean both projected): the default
  ``eta_B = (9 + 3 ln 3) / (5 * 3^1.5) = 0.47`` over-reacts to the collapse
  of the direction normal to the boundary and often stalls 0.1-0.3 away from
  the optimum, whereas ``eta_B = 0.05`` converges to 1e-8; for the larger
  ``m`` of policy search the default rate is already small.
* The condition number of the covariance ``B B^T`` is kept below
  ``max_condition`` (default ``1e14``, as pycma's ``condition_limit``): when
  it is exceeded, ``d_add = (s_max^2 - max_condition s_min^2) / (max_condition - 1)``
  is added to every squared singular value of ``B = U diag(s) W^T`` (pycma's
  rule), keeping ``U`` and ``W``.  This never triggers on the usual test
  problems; it keeps ``B`` invertible for ``s_i' = (sigma B)^{-1} (x_i' - mu)``.
* An update that would make the distribution non-finite is skipped (with a
  warning in the log).
* Ties (equal costs, in particular several ``+inf``) share the mean of their
  ranks' utilities, so the utilities still sum to zero and the order among
  tied samples does not matter.
* ``G_B`` is symmetric, so ``expm(eta_B/2 G_B) = V diag(exp(w)) V^T`` from its
  eigendecomposition (exact to round-off and far cheaper than a Pade
  ``scipy.linalg.expm`` for the small ``m`` of policy search).
* ``tr(G_B) = 0`` keeps ``det(B) = 1`` in exact arithmetic; after each update
  ``B`` is divided by ``det(B)^(1/m)`` when ``|ln det B| > 1e-12``, against
  round-off drift.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .base import Optimizer, initial_stds
from .state import OptimizerState, OptimizerStateError

logger = logging.getLogger(__name__)

#: ``B`` is renormalised when ``|ln det B|`` exceeds this
DET_TOL = 1e-12


def xnes_utilities(n):
    """The xNES rank-based utilities.

    Parameters
    ----------
    n : int
        Number of samples ``l``.

    Returns
    -------
    ndarray of shape (n,)
        ``u_i`` for ranks ``i = 1..n`` (rank 1 = lowest cost): non-increasing,
        summing to zero.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    w = np.maximum(0.0, math.log(n / 2.0 + 1.0) - np.log(np.arange(1, n + 1)))
    return w / w.sum() - 1.0 / n


def default_learning_rates(m):
    """Default ``(eta_mu, eta_sigma, eta_B)`` in dimension ``m``.

    Parameters
    ----------
    m : int

    Returns
    -------
    tuple of float
        ``(1, (9 + 3 ln m) / (5 m sqrt(m)), (9 + 3 ln m) / (5 m sqrt(m)))``.
    """
    eta = (9.0 + 3.0 * math.log(m)) / (5.0 * m * math.sqrt(m))
    return 1.0, eta, eta


def tied_utilities(sorted_costs, utilities):
    """Average the utilities over groups of equal costs.

    Parameters
    ----------
    sorted_costs : ndarray of shape (n,)
        Costs in non-decreasing order.
    utilities : ndarray of shape (n,)
        Utilities by rank.

    Returns
    -------
    ndarray of shape (n,)
        ``utilities`` itself when there are no ties (bit-identical), else a
        copy where each group of equal costs holds its mean utility.
    """
    if sorted_costs.size < 2 or np.all(sorted_costs[1:] != sorted_costs[:-1]):
        return utilities
    _, inverse, counts = np.unique(sorted_costs, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=utilities)
    return (sums / counts)[inverse]


@dataclass(kw_only=True)
class XNESState(OptimizerState):
    """Full state of :class:`XNES`.

    Attributes
    ----------
    B : ndarray of shape (m, m)
        The normalised transformation (``det B = 1``).
    pending_x, pending_s : ndarray of shape (popsize, m) or None
        The last population returned by ``ask`` and its noise ``s_i``, until
        the next ``tell`` (so that a state saved between ``ask`` and ``tell``
        resumes exactly).
    """

    B: np.ndarray
    pending_x: np.ndarray | None
    pending_s: np.ndarray | None


class XNES(Optimizer):
    """Exponential natural evolution strategy (xNES).

    Parameters
    ----------
    x0 : array_like of shape (m,)
        Initial mean ``mu``.
    sigma0 : float
        Initial step size ``sigma`` (``B`` starts at the identity; with the
        ``stds`` option at ``diag(stds) / g`` and ``sigma = g sigma0``, ``g``
        the geometric mean of ``stds``).
    popsize : int, optional
        ``l``; default ``4 + floor(3 ln m)``.
    seed : int, optional
        Seed of the ``np.random.Generator`` (PCG64).
    eta_mu, eta_sigma, eta_B : float, optional
        Learning rates; defaults ``1`` and ``(9 + 3 ln m) / (5 m sqrt(m))``.
    max_repair_norm : float, optional
        Cap on the length of the noise recomputed for a repaired solution;
        default ``sqrt(m) + 2 m / (m + 2)``; ``math.inf`` disables it.
    max_condition : float, optional
        Largest condition number of ``B B^T`` (default ``1e14``).
    max_memory : float, optional
        Limit in bytes on the estimated memory (default 4 GiB); see
        :class:`~dspolicy.optim.base.Optimizer`.
    **options
        ``max_evals``, ``ftarget``, ``tolx``, ``tolfun``, ``stagnation``; see
        :class:`~dspolicy.optim.base.Optimizer`.  ``tolx`` applies to
        ``sigma * ||B||_2``, the largest standard deviation.

    Attributes
    ----------
    mean : ndarray of shape (m,)
    sigma : float
    B : ndarray of shape (m, m)
    covariance : ndarray of shape (m, m)
        ``sigma^2 B B^T``.

    Examples
    --------
    >>> import numpy as np
    >>> opt = XNES(np.ones(3), 0.5, seed=0, ftarget=1e-10)
    >>> while not opt.stop():
    ...     X = opt.ask()
    ...     opt.tell(X, (X ** 2).sum(axis=1))
    >>> bool(opt.result.fbest <= 1e-10)
    True
    """

    name = "xnes"
    algorithm_options = {"eta_mu": None, "eta_sigma": None, "eta_B": None, "max_repair_norm": None,
                         "max_condition": 1e14}

    @classmethod
    def _check_algorithm_options(cls, opts):
        for key in ("eta_mu", "eta_sigma", "eta_B", "max_repair_norm"):
            if opts[key] is not None:
                opts[key] = float(opts[key])
                if not (opts[key] > 0 and (key == "max_repair_norm" or math.isfinite(opts[key]))):
                    raise ValueError(f"{key} must be a positive float, got {opts[key]!r}")
        opts["max_condition"] = float(opts["max_condition"])
        if not opts["max_condition"] > 1:
            raise ValueError(f"max_condition must be > 1, got {opts['max_condition']!r}")

    def _init_algorithm(self, x0, sigma0, opts, popsize):
        # stds: B0 = diag(stds) / g and sigma0 * g with g the geometric mean, so that det(B0) = 1
        stds = initial_stds(opts, x0.size)
        g = float(np.exp(np.mean(np.log(stds))))
        return {"sigma": float(sigma0) * g, "B": np.diag(stds / g), "pending_x": None, "pending_s": None}

    # --- attributes ----------------------------------------------------------------

    def _mean_changed(self):
        # the mean was assigned after ``tell`` (e.g. a projection onto the feasible set):
        # the noise of a pending population is recomputed against the new mean
        self.state.pending_x = self.state.pending_s = None

    @property
    def max_repair_norm(self):
        """float: the cap on the length of a recomputed (repaired) noise vector."""
        c, m = self._options["max_repair_norm"], self.dimension
        return math.sqrt(m) + 2.0 * m / (m + 2.0) if c is None else c

    @property
    def B(self):
        """ndarray of shape (m, m): the normalised transformation (a copy)."""
        return self.state.B.copy()

    @property
    def covariance(self):
        """ndarray of shape (m, m): ``sigma^2 B B^T``."""
        return self.state.sigma ** 2 * (self.state.B @ self.state.B.T)

    @property
    def learning_rates(self):
        """tuple of float: ``(eta_mu, eta_sigma, eta_B)`` in use."""
        d_mu, d_sigma, d_B = default_learning_rates(self.dimension)
        o = self._options
        return (d_mu if o["eta_mu"] is None else o["eta_mu"],
                d_sigma if o["eta_sigma"] is None else o["eta_sigma"],
                d_B if o["eta_B"] is None else o["eta_B"])

    def _max_std(self):
        return self.state.sigma * float(np.linalg.norm(self.state.B, 2))

    # --- ask / tell -------------------------------------------------------------------

    def ask(self):
        st = self.state
        S = self._rng.standard_normal((st.popsize, self.dimension))
        X = st.mean + st.sigma * (S @ st.B.T)
        st.pending_s = S
        st.pending_x = X.copy()
        return X

    def noise_of(self, solutions):
        """The noise ``s = (sigma B)^{-1} (x - mu)`` that produces ``solutions``.

        Rows identical to the last ``ask`` output give back the sampled noise
        exactly; the other rows are capped at :attr:`max_repair_norm`.

        Parameters
        ----------
        solutions : ndarray of shape (n, m)

        Returns
        -------
        ndarray of shape (n, m)
        """
        st = self.state
        X = np.asarray(solutions, dtype=float)
        S = np.empty_like(X)
        known = np.zeros(X.shape[0], dtype=bool)
        if st.pending_x is not None:
            k = min(X.shape[0], st.pending_x.shape[0])
            known[:k] = np.all(X[:k] == st.pending_x[:k], axis=1)
            S[:k][known[:k]] = st.pending_s[:k][known[:k]]
        if not np.all(known):
            D = (X[~known] - st.mean) / st.sigma
            try:
                R = np.linalg.solve(st.B, D.T).T
            except np.linalg.LinAlgError:
                R = np.linalg.lstsq(st.B, D.T, rcond=None)[0].T
            norms = np.linalg.norm(R, axis=1)
            cap = self.max_repair_norm
            long = norms > cap
            if np.any(long):
                R[long] *= (cap / norms[long])[:, None]
                logger.debug("xNES: capped %d repaired noise vectors of length up to %.3g at %.3g",
                             int(long.sum()), float(norms.max()), cap)
            S[~known] = R
            logger.debug("xNES: %d of %d told solutions differ from the asked ones; using their actual noise",
                         int(np.sum(~known)), X.shape[0])
        return S

    def _update(self, X, f):
        S = self.noise_of(X)
        n, m = X.shape
        eta_mu, eta_sigma, eta_B = self.learning_rates
        order = np.argsort(f, kind="stable")
        S = S[order]
        u = tied_utilities(f[order], xnes_utilities(n))
        eye = np.eye(m)
        G_delta = u @ S
        G_M = S.T @ (u[:, None] * S) - u.sum() * eye
        G_M = 0.5 * (G_M + G_M.T)
        G_sigma = np.trace(G_M) / m
        G_B = G_M - G_sigma * eye
        st = self.state
        st.pending_x = st.pending_s = None
        with np.errstate(over="ignore", invalid="ignore"):
            mean = st.mean + eta_mu * st.sigma * (st.B @ G_delta)
            sigma = st.sigma * math.exp(min(0.5 * eta_sigma * G_sigma, 700.0))
            w, V = np.linalg.eigh(0.5 * eta_B * G_B)            # expm of a symmetric matrix
            B = st.B @ ((V * np.exp(w)) @ V.T)
            ok = bool(np.all(np.isfinite(mean)) and np.isfinite(sigma) and sigma > 0 and np.all(np.isfinite(B)))
            if ok:
                B = self._limit_condition(B)
                sign, logdet = np.linalg.slogdet(B)
                ok = bool(np.all(np.isfinite(B)) and sign > 0 and np.isfinite(logdet))
        if not ok:
            logger.warning("xNES iteration %d: the update is not finite; distribution left unchanged",
                           st.iterations + 1)
            return
        if abs(logdet) > DET_TOL:
            B = B * math.exp(-logdet / m)
        st.mean, st.sigma, st.B = mean, sigma, B

    def _limit_condition(self, B):
        limit = self._options["max_condition"]
        if self.dimension == 1:
            return B
        U, sv, Wt = np.linalg.svd(B)
        sv = sv / sv[0]                      # scale-free; det(B) is restored by the caller
        sq = sv ** 2
        if sq[0] <= limit * sq[-1]:
            return B
        add = (sq[0] - limit * sq[-1]) / (limit - 1.0)
        logger.debug("xNES: condition of B B^T %.3g exceeds %.3g; adding %.3g to its eigenvalues",
                     sq[0] / max(sq[-1], np.finfo(float).tiny), limit, add)
        return (U * np.sqrt(sq + add)) @ Wt

    def _skip_update(self, X, f):
        self.state.pending_x = self.state.pending_s = None

    # --- state --------------------------------------------------------------------------

    state_class = XNESState

    def _restore(self, state):
        m = state.mean.size
        B = state.B
        if not isinstance(B, np.ndarray) or B.shape != (m, m) or not np.all(np.isfinite(B)):
            raise OptimizerStateError(f"invalid XNES state: B must be a finite ({m}, {m}) array")
        sign, logdet = np.linalg.slogdet(B)
        if sign <= 0 or abs(logdet) > 1e-6:
            raise OptimizerStateError(f"invalid XNES state: det(B) must be 1, got {sign * math.exp(logdet):.6g}")
        px, ps = state.pending_x, state.pending_s
        if (px is None) != (ps is None):
            raise OptimizerStateError("invalid XNES state: pending_x and pending_s must both be set or None")
        if px is not None:
            for name, a in (("pending_x", px), ("pending_s", ps)):
                if not isinstance(a, np.ndarray) or a.ndim != 2 or a.shape[1] != m or a.shape != px.shape:
                    raise OptimizerStateError(f"invalid XNES state: {name} must have shape (n, {m})")
        state.sigma = float(state.sigma)
        state.B = B.astype(float)
        state.pending_x = None if px is None else px.astype(float)
        state.pending_s = None if ps is None else ps.astype(float)
