"""PI^BB: black-box path-integral policy improvement with covariance adaptation.

Stulp & Sigaud (ICML 2012), "Path Integral Policy Improvement with Covariance
Matrix Adaptation"; the update is that of dmpbbo's ``UpdaterCovarAdaptation``
with the ``"PI-BB"`` (cost-weighting) eliteness.  One iteration with ``l``
samples::

    x_i ~ N(mu, Sigma)
    P_i = exp(-h (S_i - min S) / (max S - min S)) / sum_j (...)      h = 10
    mu_new    = sum_i P_i x_i
    Sigma_new = sum_i P_i (x_i - mu) (x_i - mu)^T                     (old mu)

followed by, in this order, an optional low-pass filter
``Sigma <- (1 - lr) Sigma_old + lr Sigma_new`` (``covar_learning_rate``), an
optional decay ``Sigma <- covar_decay^2 Sigma``, an optional restriction to the
diagonal, and a floor on the eigenvalues: every eigenvalue is raised to at
least ``max(covar_min_relative * lambda_max, sigma_min^2)`` (the relative
lower bound of dmpbbo's Matlab ``UpdaterPIBB``, default 0.01, prevents the
rank collapse of a covariance estimated from a few heavily weighted samples).

Costs ``+inf`` (and ``NaN``) get weight 0 (and the normalisation uses the finite costs only);
if all finite costs are equal the weights are uniform over them.  With
repaired solutions the update uses the told ``x_i'``, so the new mean is a
convex combination of told solutions (it stays in any convex feasible set).

The ``sigma`` attribute is ``sqrt(lambda_max(Sigma))``, the largest standard
deviation of the search distribution (also what ``tolx`` checks).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .base import Optimizer, initial_stds
from .state import OptimizerState, OptimizerStateError

logger = logging.getLogger(__name__)

COVAR_UPDATES = ("pibb", "decay", "fixed")


def pibb_weights(costs, h=10.0):
    """The PI^BB probability weights of a population.

    Parameters
    ----------
    costs : ndarray of shape (n,)
        Costs (``NaN`` and ``+inf`` get weight 0; ``-inf`` costs share all
        the weight).
    h : float
        Eliteness.

    Returns
    -------
    ndarray of shape (n,)
        Non-negative weights summing to 1 (all zero if no cost is below
        ``+inf``).
    """
    S = np.asarray(costs, dtype=float)
    w = np.zeros_like(S)
    if np.any(S == -np.inf):
        w[S == -np.inf] = 1.0
    else:
        ok = np.isfinite(S)
        if not np.any(ok):
            return w
        lo, hi = S[ok].min(), S[ok].max()
        w[ok] = np.exp(-h * (S[ok] - lo) / (hi - lo)) if hi > lo else 1.0
    return w / w.sum()


def _largest_std(C):
    """``sqrt(lambda_max(Sigma))``, PI^BB's ``sigma``."""
    return math.sqrt(float(np.linalg.eigvalsh(C)[-1]))


@dataclass(kw_only=True)
class PIBBState(OptimizerState):
    """Full state of :class:`PIBB`.

    Attributes
    ----------
    covariance : ndarray of shape (m, m)
        ``Sigma`` (symmetric positive definite).
    """

    covariance: np.ndarray


class PIBB(Optimizer):
    """PI^BB with cost-weighted covariance adaptation (Stulp & Sigaud 2012).

    Parameters
    ----------
    x0 : array_like of shape (m,)
        Initial mean.
    sigma0 : float
        Initial standard deviation: ``Sigma_0 = sigma0^2 I``, or
        ``sigma0^2 diag(stds^2)`` with the ``stds`` option.
    popsize : int, optional
        Default ``4 + floor(3 ln m)`` (as xNES).
    seed : int, optional
        Seed of the ``np.random.Generator``.
    h : float, optional
        Eliteness of the exponential cost weighting (default 10).
    covar_update : {"pibb", "decay", "fixed"}, optional
        ``"pibb"`` (default): weighted covariance adaptation; ``"decay"``: no
        adaptation, ``Sigma`` is only multiplied by ``covar_decay^2`` each
        iteration; ``"fixed"``: ``Sigma`` never changes.
    covar_learning_rate : float in (0, 1], optional
        Low-pass filter between the old and the new covariance (default 1).
    covar_decay : float in (0, 1], optional
        Factor on the standard deviations after each update (default 1: none).
    covar_min_relative : float in [0, 1), optional
        Eigenvalue floor relative to the largest eigenvalue (default 0.01);
        with ``stds``, applied to ``diag(stds)^-1 Sigma diag(stds)^-1``.
    sigma_min : float, optional
        Absolute floor on every standard deviation (default 0).
    diag_only : bool, optional
        Keep only the diagonal of the adapted covariance (default False).
    max_memory : float, optional
        Limit in bytes on the estimated memory (default 4 GiB); see
        :class:`~dspolicy.optim.base.Optimizer`.
    **options
        ``max_evals``, ``ftarget``, ``tolx``, ``tolfun``, ``stagnation``.

    Notes
    -----
    ``sigma`` is ``sqrt(lambda_max(Sigma))``.  Samples are drawn as
    ``x_i = mu + A z_i`` with ``z_i ~ N(0, I)`` and ``A = V diag(sqrt(w))``
    from the eigendecomposition ``Sigma = V diag(w) V^T``.
    """

    name = "pibb"
    algorithm_options = {
        "h": 10.0,
        "covar_update": "pibb",
        "covar_learning_rate": 1.0,
        "covar_decay": 1.0,
        "covar_min_relative": 0.01,
        "sigma_min": 0.0,
        "diag_only": False,
    }

    @classmethod
    def _check_algorithm_options(cls, opts):
        opts["h"] = float(opts["h"])
        if not (math.isfinite(opts["h"]) and opts["h"] > 0):
            raise ValueError(f"h must be positive, got {opts['h']!r}")
        if opts["covar_update"] not in COVAR_UPDATES:
            raise ValueError(f"covar_update must be one of {COVAR_UPDATES}, got {opts['covar_update']!r}")
        for key in ("covar_learning_rate", "covar_decay"):
            opts[key] = float(opts[key])
            if not 0 < opts[key] <= 1:
                raise ValueError(f"{key} must lie in (0, 1], got {opts[key]!r}")
        opts["covar_min_relative"] = float(opts["covar_min_relative"])
        if not 0 <= opts["covar_min_relative"] < 1:
            raise ValueError(f"covar_min_relative must lie in [0, 1), got {opts['covar_min_relative']!r}")
        opts["sigma_min"] = float(opts["sigma_min"])
        if not (math.isfinite(opts["sigma_min"]) and opts["sigma_min"] >= 0):
            raise ValueError(f"sigma_min must be >= 0, got {opts['sigma_min']!r}")
        opts["diag_only"] = bool(opts["diag_only"])

    def _init_algorithm(self, x0, sigma0, opts, popsize):
        cov = sigma0 ** 2 * np.diag(initial_stds(opts, x0.size) ** 2)
        return {"covariance": cov, "sigma": _largest_std(cov)}

    @property
    def covariance(self):
        """ndarray of shape (m, m): ``Sigma`` (a copy)."""
        return self.state.covariance.copy()

    def _max_std(self):
        return self.sigma

    def ask(self):
        st = self.state
        w, V = np.linalg.eigh(st.covariance)
        A = V * np.sqrt(np.maximum(w, 0.0))
        Z = self._rng.standard_normal((st.popsize, self.dimension))
        return st.mean + Z @ A.T

    @staticmethod
    def _eig_floor(C, rel, absolute):
        w, V = np.linalg.eigh(C)
        top = max(float(w[-1]), 0.0)
        floor = max(rel * top, absolute, 1e-14 * top, np.finfo(float).tiny)
        if w[0] < floor:
            w = np.maximum(w, floor)
            C = (V * w) @ V.T
            C = 0.5 * (C + C.T)
        return C

    def _floor(self, C):
        o = self._options
        C = 0.5 * (C + C.T)
        if o["diag_only"]:
            C = np.diag(np.diag(C))
        if o["stds"] is None:
            return self._eig_floor(C, o["covar_min_relative"], o["sigma_min"] ** 2)
        # with per-coordinate scales, the relative floor acts in the scaled coordinates
        # S^-1 C S^-1 (S = diag(stds)); an isotropic floor would lift the small-scale
        # coordinates to the large ones' level after one update
        s = initial_stds(o, self.dimension)
        Cs = self._eig_floor(C / np.outer(s, s), o["covar_min_relative"], 0.0)
        C = Cs * np.outer(s, s)
        return self._eig_floor(C, 0.0, o["sigma_min"] ** 2) if o["sigma_min"] > 0 else C

    def _update(self, X, f):
        o, st = self._options, self.state
        P = pibb_weights(f, o["h"])
        mean_old = st.mean
        st.mean = P @ X
        if o["covar_update"] == "fixed":
            return
        if o["covar_update"] == "pibb":
            D = X - mean_old
            C_new = (D.T * P) @ D
            lr = o["covar_learning_rate"]
            C = C_new if lr == 1.0 else (1.0 - lr) * st.covariance + lr * C_new
        else:
            C = st.covariance
        if o["covar_decay"] != 1.0:
            C = o["covar_decay"] ** 2 * C
        st.covariance = self._floor(C)
        st.sigma = _largest_std(st.covariance)

    state_class = PIBBState

    def _restore(self, state):
        m = state.mean.size
        C = state.covariance
        if not isinstance(C, np.ndarray) or C.shape != (m, m) or not np.all(np.isfinite(C)):
            raise OptimizerStateError(f"invalid PIBB state: covariance must be a finite ({m}, {m}) array")
        if not np.allclose(C, C.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(C).max()))) \
                or np.linalg.eigvalsh(0.5 * (C + C.T))[0] <= 0:
            raise OptimizerStateError("invalid PIBB state: covariance must be symmetric positive definite")
        state.covariance = C.astype(float)
        state.sigma = _largest_std(state.covariance)
