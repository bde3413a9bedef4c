"""The Lyapunov-constrained GMR fit, paper (41)-(44): :class:`StableDS`; docs/method.md, section 2.5.

The fit searches the chart of :mod:`dspolicy.learn.stability`, which is
stable by construction, so every iterate of an unconstrained optimiser
satisfies (41) with margin ``eps`` (docs/method.md, section 2.4)::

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
the joint log-likelihood of (44); ``"rmse"`` fits the LASA metric itself.
Gradients are exact (JAX autodiff) and the optimiser is L-BFGS.  Fitting
happens in goal-centred coordinates scaled by the data's RMS radius ``s``:
``z = (x - x_g) / s``.  A uniform scaling leaves every ``A_k`` unchanged, so
the margin ``eps`` (in 1/s) means the same thing in both.
"""

from __future__ import annotations

import logging
import numbers
import os
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
import scipy
import scipy.optimize
from threadpoolctl import threadpool_limits

from .._jax import to_device
from ..exceptions import LongDemonstrationWarning, ModelFileError
from . import field, stability
from . import objective as obj
from .fitdata import as_fit_data, demo_positions, resolve_n_components, resolve_seed, rms_radius
from .gmm import GMM
from .mixture import MixtureDS
from .objective import CHOL_FLOOR, packed_from_cov, unpack

__all__ = ["StableDS", "OBJECTIVES", "LYAPUNOVS", "unpack", "map_restarts", "restart_threads"]

logger = logging.getLogger(__name__)

OBJECTIVES = ("mse", "likelihood", "rmse")
#: the Lyapunov function of the fit: ``1/2 |x - x_g|^2`` (condition (41)), or a learned
#: ``(x - x_g)^T P (x - x_g)`` (docs/method.md, section 2.11)
LYAPUNOVS = ("identity", "learned")

#: a fit of more samples than this with ``max_samples=None`` warns
#: (:class:`~dspolicy.exceptions.LongDemonstrationWarning`) that ``max_samples=SUGGESTED_MAX_SAMPLES``
#: would be many times faster (docs/benchmarks.md, "Long demonstrations")
LONG_FIT = obj.BATCH_ABOVE  # where the objective goes to batches: a long fit
SUGGESTED_MAX_SAMPLES = 2000
_SCIPY_VERSION = tuple(int(p) for p in scipy.__version__.split(".")[:2])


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


def _initial_params(z, zdot, K, eps, min_std, objective, seed, lyapunov="identity"):
    """Initial chart parameters from EM on ``[z; zdot]`` (seeded by ``seed``).

    The position marginal gives the weights; all A_k are then solved jointly
    by least squares and projected onto the stable set.  With
    ``lyapunov="learned"`` the packed Lyapunov factor ``U`` joins the
    parameters at ``U = 0`` (``P = I``, docs/method.md, section 2.11): the
    same starting model, which the fit then moves in ``P`` and the ``A~_k``
    jointly.
    """
    d = z.shape[1]
    gmm = GMM(n_components=K, reg_covar=1e-4, random_state=seed).fit(np.hstack([z, zdot]))
    priors, means, covs = gmm.priors_, gmm.means_, gmm.covariances_
    mu = means[:, :d]
    S = covs[:, :d, :d] + min_std**2 * np.eye(d)
    Wn = GMM.from_params(priors, mu, S).predict_proba(z)  # the position marginal's responsibilities
    A = _least_squares_A(Wn, z, zdot)
    L, N = stability.chart_from_A(A, eps, slack=1e-3 * np.median(np.abs(np.linalg.eigvals(A))) + 1e-9)
    params = {
        "logits": np.log(priors),
        "mu": mu,
        "P": packed_from_cov(S, min_std),
        "L": L,
        "N": N,
    }
    if lyapunov == "learned":
        params["U"] = np.zeros(d * (d + 1) // 2)  # R = I
    if objective == "likelihood":
        A_s = stability.A_from_chart(L, N, eps)
        Q = _residual_covariances(Wn, A_s, z, zdot) + (4 * CHOL_FLOOR) ** 2 * np.eye(d)
        params["R"] = packed_from_cov(Q, CHOL_FLOOR)
    return {k: np.asarray(v, float) for k, v in params.items()}


def _residual_covariances(w, A, z, zdot, batch=obj.BATCH):
    """Weighted covariance of each component's residual ``zdot - A_k z``.

    ``w``: the responsibilities (n, K), or the :class:`~dspolicy.learn.field.WeightParams` whose weights
    are to be taken, batch by batch; ``A`` (K, d, d), ``z, zdot`` (n, d).  Returns (K, d, d):
    ``sum_n w_nk r_nk r_nk^T / sum_n w_nk``, summed over batches of ``batch`` samples (the largest
    array is (batch, K, d), whatever n).
    """
    K, d = A.shape[0], z.shape[1]
    acc, total = np.zeros((K, d, d)), np.zeros(K)
    for i in range(0, z.shape[0], batch):
        wb = field.weights(z[i:i + batch], w, np) if isinstance(w, field.WeightParams) else w[i:i + batch]
        resid = zdot[i:i + batch, None, :] - np.einsum("kij,nj->nki", A, z[i:i + batch])  # (n, K, d)
        R = np.swapaxes(resid, 0, 1)  # (K, n, d)
        acc += np.swapaxes(R * wb.T[:, :, None], 1, 2) @ R
        total += wb.sum(0)
    return acc / (total[:, None, None] + 1e-12)


def _neighbourhood(starts, X, radii=(0.05, 0.1)):
    """Starts and, around each, 2d perturbed copies per radius (fractions of the data's extent)."""
    d = starts.shape[1]
    extent = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0))) or 1.0
    offsets = extent * np.vstack([r * s * np.eye(d) for r in radii for s in (1.0, -1.0)])
    return np.vstack([starts, (starts[:, None, :] + offsets[None]).reshape(-1, d)])


def _evaluator(z, zdot, batch=obj.BATCH, above=obj.BATCH_ABOVE, n_batches=None):
    """The objective's value and exact gradient on the samples ``z, zdot`` (N, d).

    Returns ``evaluate(theta, eps, min_std, objective, d, layout) -> (value, grad)``:
    :func:`~dspolicy.learn.objective.value_and_grad` for ``N <= above``
    (all samples at once), else
    :func:`~dspolicy.learn.objective.value_and_grad_batched` in batches of
    ``batch`` samples (memory flat in N).  ``n_batches``: batched, in buffers
    of that many batches (the first ``ceil(N / batch)`` of them used), so
    that samples of different sizes share one compilation.
    """
    if n_batches is None and z.shape[0] <= above:
        args = (to_device(z), to_device(zdot))
        return lambda theta, *rest: obj.value_and_grad(theta, *args, *rest)
    zb, mask = obj.batches(z, batch)
    zdb = obj.batches(zdot, batch)[0]
    n_real = zb.shape[0]
    if n_batches is not None and n_batches > n_real:  # the unused batches: copies of a sample, masked out
        extra = n_batches - n_real
        zb = np.concatenate([zb, np.broadcast_to(zb[:1], (extra,) + zb.shape[1:])])
        zdb = np.concatenate([zdb, np.broadcast_to(zdb[:1], (extra,) + zdb.shape[1:])])
        mask = np.concatenate([mask, np.zeros((extra, batch))])
    args = (to_device(zb), to_device(zdb), to_device(mask), n_real, float(obj.mean_speed2(zdot, np)))
    return lambda theta, *rest: obj.value_and_grad_batched(theta, *args, *rest)


def _restart(est, z, zdot, K, eps, evaluate, seed):
    """One restart of ``est`` (a :class:`StableDS`): EM's initialisation from ``seed`` on ``z, zdot`` (n, d),
    then L-BFGS on ``evaluate`` (:func:`_evaluator`).  Returns ``(objective, parameter tree, iterations)``."""
    init = _initial_params(z, zdot, K, eps, est.min_std, est.objective, seed, est.lyapunov)

    def checked(*args):  # on a thread of map_restarts: stopped there when another restart fails
        _check_stop()
        return evaluate(*args)

    return est._minimize(init, checked, eps, z.shape[1], est.max_iter)


def restart_threads(n_restarts):
    """Threads for ``n_restarts`` independent restarts: at most one per CPU this process may use, 1 with a
    SciPy older than 1.15 (whose Fortran L-BFGS-B is not known to be thread-safe)."""
    if _SCIPY_VERSION < (1, 15):
        return 1
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(int(n_restarts), cpus))


#: the stop of the restarts that run on this thread (map_restarts), checked by each objective evaluation
_RESTARTS = threading.local()


class _Stopped(Exception):
    """A restart on a thread, stopped because another failed or the caller was interrupted."""


def _check_stop():
    """Raise :class:`_Stopped` in a restart whose :func:`map_restarts` is stopping (the others' error, Ctrl-C)."""
    stop = getattr(_RESTARTS, "stop", None)
    if stop is not None and stop.is_set():
        raise _Stopped()


def _stoppable(fn, stop, seed):
    """``fn(seed)`` on a thread of :func:`map_restarts`, stopped at its next objective evaluation by ``stop``."""
    if stop.is_set():
        raise _Stopped()
    _RESTARTS.stop = stop
    try:
        return fn(seed)
    finally:
        _RESTARTS.stop = None


def map_restarts(fn, seeds):
    """``[fn(seed) for seed in seeds]``, in that order, on :func:`restart_threads` threads.

    The restarts are independent (each its own EM, its own L-BFGS, no shared
    state), so the results are the same, bit for bit, on any number of
    threads; they overlap where one thread waits for XLA or NumPy, which
    release the GIL (docs/benchmarks.md, "Long demonstrations").  When one
    fails, or the caller is interrupted (Ctrl-C) while it waits, the others
    stop at their next objective evaluation (:func:`_restart`), and
    the error is raised: not after every L-BFGS still running has ended.
    """
    seeds = list(seeds)
    n = restart_threads(len(seeds))
    if n == 1:
        return [fn(s) for s in seeds]
    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="dspolicy-restart") as pool:
        futures = [pool.submit(_stoppable, fn, stop, s) for s in seeds]
        try:
            return [f.result() for f in futures]
        except BaseException:
            stop.set()  # before the pool's exit waits for its threads
            raise


def _warn_long(n, max_samples):
    """Warn when ``n`` samples are fitted all at every stage (``max_samples`` None) and ``n > LONG_FIT``."""
    if max_samples is None and n > LONG_FIT:
        M = SUGGESTED_MAX_SAMPLES
        msg = (f"StableDS: a fit on all {n} samples at every stage (max_samples=None) is slow; max_samples={M} "
               f"fits 1 sample in {-(-n // M)}, then refines on all: many times faster (on the 100,000-sample "
               f"recording of docs/benchmarks.md, \"Long demonstrations\", 4-6x and within 1% of the rmse; "
               f"dspolicy fit --max-samples {M}, or model.max_samples in a task)")
        logger.debug(msg)
        warnings.warn(msg, LongDemonstrationWarning, stacklevel=4)


# --- the estimator ------------------------------------------------------------


def _sym_label(report):
    """``A+A^T``, or ``A~+A~^T`` (``A~ = R A R^-1``) for a report under a learned ``P``."""
    At = stability.matrix_name(report.lyapunov)
    return f"{At}+{At}^T" + (" (A~ = R A R^-1, R^T R = P)" if report.lyapunov == "learned" else "")


def _is_int(v, low):
    """Whether ``v`` is a whole number >= ``low`` (an int, or a float with no fraction; not a bool, NaN or inf)."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or not np.isfinite(v):
        return False
    return float(v) == int(v) and int(v) >= low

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
    objective : {"mse", "likelihood", "rmse"}
        ``"mse"``: mean squared velocity error (the SEDS default).
        ``"likelihood"``: joint log-likelihood of ``[x; xdot]``, paper (44).
        ``"rmse"``: the mean over points of the per-point RMS velocity error,
        i.e. the LASA benchmark's ``rmse`` metric itself (an L1-type loss
        that lets the points (41) cannot fit weigh in less).
    lyapunov : {"identity", "learned"}
        ``"identity"``: the Lyapunov function ``1/2 |x - x_g|^2`` of (41).
        ``"learned"``: ``(x - x_g)^T P (x - x_g)``, ``P = R^T R`` (``lyapunov_matrix_``,
        ``det P = 1``) fitted with the ``A_k`` (a P-QLF, as in LPV-DS; docs/method.md,
        section 2.11): every iterate satisfies ``A_k^T P + P A_k <= -eps P``.
    eps : float
        Stability margin in 1/s: the largest eigenvalue of ``A_k + A_k^T``
        is at most ``-eps`` (of ``A~_k + A~_k^T``, ``A~_k = R A_k R^-1``,
        with a learned ``P``).
    min_std : float
        Floor on the standard deviations of the position marginals
        ``S_k^xx``, as a fraction of the data's RMS distance to the
        attractor.  Wider components give smoother fields that generalise
        better to new demonstrations.
    n_restarts : int
        Independent initialisations (EM seeds); the best objective wins.  They run on
        :func:`restart_threads` threads, with the same result on any number.
    max_iter : int
        L-BFGS iterations per restart.
    max_components : int
        Largest K tried by BIC.
    max_samples : int or None
        For long demonstrations (docs/method.md, section 2.5, "Long
        demonstrations").  None (the default): every stage uses all samples
        (a :class:`~dspolicy.exceptions.LongDemonstrationWarning` above ``LONG_FIT``).
        An int ``M``: when there are ``N > M`` samples, the initialisations, the BIC
        and the restarts' L-BFGS run on every ``ceil(N / M)``-th sample, and the winner
        is then refined on all samples for ``polish_iter`` iterations;
        ``objective_value_`` is the objective on all samples.
    polish_iter : int >= 0
        L-BFGS iterations on all samples after the subsampled restarts (only
        with ``max_samples``).
    convergence : dict or None
        If given, e.g. ``{"dt": 0.01, "n_steps": 3000, "tol": 0.1}``, the
        fit checks that Euler reproductions from every demonstration's start
        (sample ``start_index``, default 0), and from points 5% and 10% of the
        data's extent around each start, come within ``tol`` of the attractor in
        ``n_steps``.  While one does not, the margin is raised
        (x4, at most 5 times) and the fit continues from where it was.  (41)
        guarantees convergence, but not its speed: a tiny margin can leave
        slow regions where a reproduction crawls.
    random_state : int or None, default 0
        Seed of the EM initialisations (restart ``r`` uses ``seed + 7919 r``).
        ``None`` draws a fresh seed, as in scikit-learn; the seed used is
        ``seed_`` and ``fit_info_["seed"]``
        (:func:`~dspolicy.learn.fitdata.resolve_seed`, the same rule as
        :class:`~dspolicy.learn.mixture.GMRDS`).
    max_speed : float > 0 or None
        Speed limit of the field (data units per second; docs/method.md,
        section 2.8), applied by ``predict`` and ``simulate``; the fit
        (and its convergence check) ignores it.  None: no limit.

    Attributes
    ----------
    priors_, means_x_, covariances_x_, A_, b_, attractor_, velocity_covariances_
        See :class:`~dspolicy.learn.mixture.MixtureDS`.
    eps_ : float
        The margin of the returned model (``eps``, or larger after the
        convergence check).
    means_ : array (K, 2d), covariances_ : array (K, 2d, 2d)
        The joint GMM over ``[x; xdot]`` (for ``"mse"`` and ``"rmse"`` the
        velocity covariance ``Q_k`` is the weighted residual covariance).
    objective_value_ : float
        Final objective (normalised, in the scaled coordinates).
    fit_info_ : dict
        ``K``, ``seconds``, ``n_iter``, ``restarts`` (objective per restart),
        ``eps`` (the margins tried), ``scale``, ``seed``, ``n_samples``,
        ``stride`` (of the subsample; 1 without ``max_samples``) and
        ``n_polish`` (the refinement's iteration budget used).
    seed_ : int
        The seed the fit used.
    """

    def __init__(self, n_components=5, *, objective="mse", lyapunov="identity", eps=1e-3, min_std=0.05,
                 n_restarts=2, max_iter=400, max_components=10, max_samples=None, polish_iter=50, convergence=None,
                 random_state=0, max_speed=None):
        self.n_components = n_components
        self.objective = objective
        self.lyapunov = lyapunov
        self.eps = eps
        self.min_std = min_std
        self.n_restarts = n_restarts
        self.max_iter = max_iter
        self.max_components = max_components
        self.max_samples = max_samples
        self.polish_iter = polish_iter
        self.convergence = convergence
        self.random_state = random_state
        self.max_speed = max_speed

    _tied_bias = True

    def check_stability(self, eps=None):
        """Report (41) with the model's own margin ``eps_`` unless ``eps`` is given."""
        if eps is None:
            eps = getattr(self, "eps_", self.eps)
        return super().check_stability(eps)

    def _set_fitted(self, *args, **kwargs):
        super()._set_fitted(*args, **kwargs)
        if not hasattr(self, "eps_"):
            self.eps_ = float(self.eps)

    def _validate_fitted(self):
        report = self.check_stability()
        if not report.stable:
            raise ValueError(f"the arrays violate the stability condition (41) of a {type(self).__name__} "
                             f"(under its {report.lyapunov} Lyapunov function: max eig of {_sym_label(report)} = "
                             f"{report.max_sym_eig:.3g} with margin {report.eps:g}, "
                             f"|b + A x_g| = {report.max_bias_residual:.3g})")

    def _validate(self):
        field.check_max_speed(self.max_speed)
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.lyapunov not in LYAPUNOVS:
            raise ValueError(f"lyapunov must be one of {LYAPUNOVS}, got {self.lyapunov!r}")
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"eps must be a positive number, got {self.eps}")
        if not (np.isfinite(self.min_std) and self.min_std > 0):
            raise ValueError(f"min_std must be a positive number, got {self.min_std}")
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter}")
        if self.max_samples is not None and not _is_int(self.max_samples, 10):
            raise ValueError(f"max_samples must be None or an integer >= 10, got {self.max_samples!r}")
        if not _is_int(self.polish_iter, 0):
            raise ValueError(f"polish_iter must be an integer >= 0, got {self.polish_iter!r}")
        if self.convergence is not None:
            unknown = set(self.convergence) - {"dt", "n_steps", "tol", "start_index"}
            if unknown:
                raise ValueError(f"unknown convergence settings: {sorted(unknown)}")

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
        self._validate()
        # one BLAS thread: the fit's BLAS calls (L-BFGS-B's vectors, EM's D x D blocks) are far too small to
        # share, and a threaded BLAS spends more time waking its threads than computing (the fit of
        # docs/benchmarks.md, "Long demonstrations", runs 2x faster without them, with the same result)
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(X, Xdot, attractor)

    def _fit(self, X, Xdot, attractor):
        t0 = time.perf_counter()
        starts_all = demo_positions(X)
        X, Xdot, attractor = as_fit_data(X, Xdot, attractor)
        d = X.shape[1]
        scale = rms_radius(X, attractor)
        z = (X - attractor) / scale
        zdot = Xdot / scale
        seed0 = resolve_seed(self.random_state)
        _warn_long(z.shape[0], self.max_samples)
        stride = 1 if self.max_samples is None else -(-z.shape[0] // int(self.max_samples))
        zs, zdots = z[::stride], zdot[::stride]  # every stride-th sample: each demonstration evenly
        if stride == 1:
            full = coarse = _evaluator(z, zdot)
        else:  # both stages in batches of the subsample's size, in buffers of one shape: one compilation for both
            B = zs.shape[0]
            n_b = -(-z.shape[0] // B)
            full, coarse = (_evaluator(a, b, batch=B, n_batches=n_b) for a, b in ((z, zdot), (zs, zdots)))
        K = resolve_n_components(self.n_components, np.hstack([zs, zdots]), self.max_components, seed0,
                                 sampled=None if stride == 1 else (self.max_samples, stride, z.shape[0]))
        best, restarts, n_iter = None, [], 0
        eps = float(self.eps)

        seeds = [seed0 + 7919 * r for r in range(max(1, int(self.n_restarts)))]
        for value, params, nit in map_restarts(partial(_restart, self, zs, zdots, K, eps, coarse), seeds):
            restarts.append(value)
            n_iter += nit
            if best is None or value < best[0]:
                best = (value, params)
        n_polish = 0
        if stride > 1:  # the winner, refined on all samples
            best = self._minimize(best[1], full, eps, d, self.polish_iter)[:2]
            n_polish += self.polish_iter
        tried = [eps]
        self.eps_ = eps
        self._set_from_params(best[1], d, scale, attractor, z, zdot)
        if self.convergence is not None:
            conv = dict(self.convergence)
            starts = _neighbourhood(starts_all[:, int(conv.get("start_index", 0))], X)
            for _ in range(5):
                if self._reproductions_converge(starts, conv):
                    break
                eps *= 4.0
                tried.append(eps)
                logger.info("reproductions too slow to converge; raising the margin to eps=%.3g", eps)
                value, params, nit = self._minimize(best[1], coarse, eps, d, self.max_iter)
                n_iter += nit
                if stride > 1:
                    value, params, _ = self._minimize(params, full, eps, d, self.polish_iter)
                    n_polish += self.polish_iter
                best = (value, params)
                self.eps_ = eps
                self._set_from_params(params, d, scale, attractor, z, zdot)
        self.objective_value_ = best[0]
        self.fit_info_ = {"K": K, "seconds": time.perf_counter() - t0, "n_iter": n_iter,
                          "restarts": restarts, "eps": tried, "scale": scale, "seed": seed0,
                          "n_samples": int(z.shape[0]), "stride": stride, "n_polish": n_polish}
        self.seed_ = seed0
        self._validate_fitted()  # the chart guarantees (41); checked, not assumed
        return self

    def _minimize(self, init, evaluate, eps, d, max_iter):
        """L-BFGS from the parameter tree ``init`` on the samples of ``evaluate`` (:func:`_evaluator`);
        ``max_iter = 0`` only evaluates.  Returns ``(objective, parameter tree, iterations)``."""
        layout = obj.layout(init)

        def fun(t):
            v, g = evaluate(t, eps, self.min_std, self.objective, d, layout)
            v = float(v)
            g = np.array(g, dtype=float)  # a copy: scipy must not hold JAX's buffer
            if not (np.isfinite(v) and np.all(np.isfinite(g))):
                return 1e30, np.zeros_like(g)
            return v, g

        theta = obj.flatten(init)
        if int(max_iter) == 0:
            return fun(theta)[0], init, 0
        res = scipy.optimize.minimize(fun, theta, jac=True, method="L-BFGS-B",
                                      options={"maxiter": int(max_iter), "gtol": 1e-9, "ftol": 1e-12})
        logger.debug("objective %.6g after %d iterations (%s)", res.fun, res.nit, res.message)
        return float(res.fun), obj.unflatten(res.x, layout), int(res.nit)

    def _reproductions_converge(self, starts, conv):
        model = self if self.max_speed is None else self.with_max_speed(None)  # the fit ignores the limit
        traj = model.simulate(starts, float(conv.get("dt", 0.01)), int(conv.get("n_steps", 3000)))
        dist = np.linalg.norm(traj - self.attractor_, axis=2).min(axis=1)
        return bool(np.all(dist < float(conv.get("tol", 0.1))))

    def _set_from_params(self, params, d, scale, attractor, z, zdot):
        """The fitted arrays from chart parameters (scaled coordinates) and the data ``z, zdot``."""
        # in NumPy: once per fit, where compiling these programs would cost more than running them
        params = {k: np.asarray(v, float) for k, v in params.items()}
        eps = getattr(self, "eps_", self.eps)
        log_priors, mu, prec_S, A, prec_Q = unpack(params, d, eps, self.min_std, np)
        P_inv = np.linalg.inv(prec_S)
        S = P_inv @ np.swapaxes(P_inv, 1, 2)  # (P^T P)^-1 = P^-1 P^-T
        if prec_Q is None:  # mse, rmse: residual covariance of each component
            wp = field.WeightParams(log_priors, mu, prec_S)  # the weights batch by batch: memory flat in N
            Q = _residual_covariances(wp, A, z, zdot) + CHOL_FLOOR**2 * np.eye(d)
        else:
            Q_inv = np.linalg.inv(prec_Q)
            Q = Q_inv @ np.swapaxes(Q_inv, 1, 2)
        P_V = None
        if "U" in params:  # P = R^T R, det 1 (a uniform scaling of the coordinates leaves it unchanged)
            R_V = stability.lyapunov_from_packed(params["U"], d)
            P_V = stability.sym(R_V.T @ R_V)
        self._set_fitted(np.exp(log_priors), attractor + scale * mu, scale**2 * S, A, attractor,
                         velocity_covariances=scale**2 * Q, lyapunov_matrix=P_V)

    @classmethod
    def from_chart(cls, params, attractor, scale=1.0, eps=1e-3):
        """Build a model directly from chart parameters (scaled coordinates).

        Used by the property-based tests (the high level's ``chart`` exploration
        builds its A_k with the same chart): any finite ``params`` gives a model satisfying (41)
        (with ``U`` in ``params``: under its learned ``P``, section 2.11).
        """
        model = cls(int(np.shape(params["logits"])[0]), eps=eps, lyapunov="learned" if "U" in params else "identity")
        model.eps_ = float(eps)
        attractor = np.asarray(attractor, float)
        d = attractor.shape[0]
        z = np.zeros((1, d))
        model._set_from_params(params, d, float(scale), attractor, z, z)
        return model

    def _extra_state(self):
        state = {**super()._extra_state(), "eps": self.eps_}
        if hasattr(self, "objective_value_"):
            state["objective_value"] = self.objective_value_
        if hasattr(self, "fit_info_"):
            state["fit_info"] = self.fit_info_
        return state

    def _read_extra_state(self, state):
        self.eps_ = float(state.get("eps", self.eps))
        if "objective_value" in state:
            self.objective_value_ = float(state["objective_value"])
        if "fit_info" in state:
            self.fit_info_ = dict(state["fit_info"])

    def _validate_file(self):
        report = self.check_stability()
        if not report.stable:
            raise ModelFileError(
                f"the StableDS in this file violates the stability condition (41) under its {report.lyapunov} "
                f"Lyapunov function (max eig of {_sym_label(report)} = {report.max_sym_eig:.3g}, "
                f"|b + A x_g| = {report.max_bias_residual:.3g})")
