"""CMA-ES through pycma (``cma``, Hansen et al.), behind the common ask/tell contract.

The adapter keeps pycma quiet (``verbose=-9``, ``verb_log=0``,
``verb_disp=0``: no output, no files) and makes it reproducible without
touching NumPy's global random state: pycma's ``randn`` option is set to the
adapter's own ``np.random.Generator(PCG64(seed))``, and pycma's ``seed``
option is set to ``NaN`` so that pycma neither seeds nor reads the global
generator.  (pycma's own ``seed`` would call ``np.random.seed``, where ``0``
means "random"; routing ``randn`` instead isolates each instance from every
other user of ``np.random``, which exact resumption needs.)

Resumption by replay.  pycma's internal state is not JSON-friendly, so the
state of :class:`CMAES` is the seed, ``x0``, ``sigma0``, the options and the
full history of told ``(solutions, costs)`` together with the number of
``ask`` calls before each ``tell``.  :meth:`CMAES.set_state` builds a fresh
pycma instance and replays that history; pycma is deterministic given the
stream of normal deviates, so the replayed instance is in the same state and
the next ``ask`` is bit-identical.  The replay costs one pycma ask/tell per
iteration (no cost evaluations), and the file grows with the number of
evaluations.  A replay that does not reproduce the saved mean (e.g. another
pycma version) is reported with a warning in the log.

Assigning the mean (``opt.mean = project(opt.mean)``, as for xNES) sets
pycma's ``es.mean``; pycma's next ``tell`` measures the steps from it.  The
assignments are logged with their position in the ask/tell sequence and are
replayed too.

Costs: ``NaN`` and ``+inf`` are passed to pycma as a finite value above every
finite cost of the generation, so they rank last; a generation whose costs
are all ``+inf`` is not told to pycma at all (its mean stays), but it is
counted.  Solutions that differ from the asked ones (repairs) are passed to
pycma's ``tell``, which handles them (``check_points=None``: unknown
solutions with overly long steps are clipped in the Mahalanobis norm).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .._io import to_json
from .base import Optimizer, initial_stds
from .state import OptimizerState, OptimizerStateError

logger = logging.getLogger(__name__)

#: pycma options that the adapter sets itself
_FIXED_CMA_OPTIONS = ("popsize", "seed", "randn", "verbose", "verb_log", "verb_disp", "maxfevals")

#: pycma stop criteria already covered by the common options (not reported twice)
_COVERED = ("maxfevals", "ftarget", "tolx", "tolfun", "tolfunhist")


def _import_cma():
    """pycma, imported when a CMAES is created: importing it loads matplotlib (about 1.5 s)."""
    import cma

    return cma


@dataclass(kw_only=True)
class CMAESState(OptimizerState):
    """State of :class:`CMAES`: everything needed to replay the run.

    ``mean``, ``sigma`` and ``rng_state`` of the base class are snapshots
    used to check the replay.

    Attributes
    ----------
    x0 : ndarray of shape (m,)
        Initial mean.
    sigma0 : float
        Initial step size.
    hist_x : ndarray of shape (iterations, popsize, m)
        Every told population.
    hist_f : ndarray of shape (iterations, popsize)
        Its costs (``NaN`` already mapped to ``+inf``).
    hist_asks : ndarray of shape (iterations,)
        Number of ``ask`` calls before each ``tell``.
    pending_asks : int
        ``ask`` calls since the last ``tell``.
    mean_set_at : ndarray of shape (k, 2)
        For each assignment of the mean: ``(iteration, asks)``, the number of
        ``tell`` and of ``ask`` calls (since that ``tell``) before it.
    mean_set_values : ndarray of shape (k, m)
        The assigned means.
    cma_version : str
        pycma's version when saved.
    """

    x0: np.ndarray
    sigma0: float
    hist_x: np.ndarray
    hist_f: np.ndarray
    hist_asks: np.ndarray
    pending_asks: int
    mean_set_at: np.ndarray
    mean_set_values: np.ndarray
    cma_version: str


class CMAES(Optimizer):
    """CMA-ES (pycma) with the common ask/tell/stop/state interface.

    Parameters
    ----------
    x0 : array_like of shape (m,)
        Initial mean.
    sigma0 : float
        Initial step size.
    popsize : int, optional
        Default ``4 + floor(3 ln m)`` (pycma's default).
    seed : int, optional
        Seed of the generator that feeds pycma's ``randn``.
    cma_options : dict, optional
        Further pycma options (e.g. ``{"CMA_diagonal": True}``); the adapter
        owns ``popsize, seed, randn, verbose, verb_log, verb_disp,
        maxfevals``.  pycma's own ``tolx``, ``tolfun`` and ``ftarget`` are
        disabled (``tolfunhist`` too) in favour of the common options.
    max_memory : float, optional
        Limit in bytes on the estimated memory (default 4 GiB); see
        :class:`~dspolicy.optim.base.Optimizer`.
    **options
        ``max_evals``, ``ftarget``, ``tolx``, ``tolfun``, ``stagnation``.
        ``tolx`` applies to ``sigma * sqrt(lambda_max(C))``.

    Notes
    -----
    :meth:`stop` also reports pycma's remaining termination criteria that
    are met (e.g. ``"cma_tolstagnation"``, ``"cma_conditioncov"``), prefixed
    with ``cma_``.  ``tell`` needs exactly ``popsize`` solutions (as every optimizer).  The state keeps
    every told population, ``popsize * m * 8`` bytes per iteration, which ``max_memory`` does not bound.
    """

    name = "cmaes"
    algorithm_options = {"cma_options": None}

    @classmethod
    def _check_algorithm_options(cls, opts):
        co = opts["cma_options"]
        if co is None:
            opts["cma_options"] = {}
            return
        if not isinstance(co, dict):
            raise ValueError("cma_options must be a dict")
        owned = sorted(set(co) & set(_FIXED_CMA_OPTIONS))
        if owned:
            raise ValueError(f"cma_options may not set {owned}; the adapter sets them")
        if "CMA_stds" in co and opts.get("stds") is not None:
            raise ValueError("give per-coordinate step sizes once: stds or cma_options['CMA_stds'], not both")
        try:
            to_json(co, exact=True)  # must be storable
        except TypeError as exc:
            raise ValueError(f"cma_options must be storable as JSON: {exc}") from None
        opts["cma_options"] = dict(co)

    def _new_es(self, x0, sigma0, opts, popsize):
        cma = _import_cma()
        rng = self._rng

        def randn(*shape):
            return rng.standard_normal(shape)

        inopts = {
            "tolx": 0, "tolfun": 0, "tolfunhist": 0, "ftarget": -np.inf,
            **opts["cma_options"],
            **({} if opts["stds"] is None else {"CMA_stds": initial_stds(opts, len(x0))}),
            "popsize": popsize,
            "seed": np.nan,
            "randn": randn,
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
            "maxfevals": np.inf,
        }
        es = cma.CMAEvolutionStrategy(np.array(x0, dtype=float), float(sigma0), inopts)
        if es.popsize != popsize:
            raise ValueError(f"pycma uses popsize {es.popsize}, not {popsize}")
        return es

    def _init_algorithm(self, x0, sigma0, opts, popsize):
        m = x0.size
        self._es = self._new_es(x0, sigma0, opts, popsize)
        return {"x0": x0.copy(), "sigma0": float(sigma0), "hist_x": np.zeros((0, popsize, m)),
                "hist_f": np.zeros((0, popsize)), "hist_asks": np.zeros(0, dtype=np.int64), "pending_asks": 0,
                "mean_set_at": np.zeros((0, 2), dtype=np.int64), "mean_set_values": np.zeros((0, m)),
                "cma_version": str(getattr(_import_cma(), "__version__", "unknown"))}

    # --- attributes ----------------------------------------------------------------------

    @property
    def mean(self):
        return np.array(self._es.mean, dtype=float)

    @mean.setter
    def mean(self, value):
        value = self._as_mean(value)
        st = self.state
        self._es.mean = value.copy()
        st.mean = value.copy()
        st.mean_set_at = np.vstack([st.mean_set_at, np.array([[st.iterations, st.pending_asks]], np.int64)])
        st.mean_set_values = np.vstack([st.mean_set_values, value[None]])

    @property
    def sigma(self):
        return float(self._es.sigma)

    @property
    def es(self):
        """cma.CMAEvolutionStrategy: the wrapped pycma instance (do not drive it directly)."""
        return self._es

    @property
    def covariance(self):
        """ndarray of shape (m, m): ``sigma^2 C`` of pycma (including ``sigma_vec``).

        With ``CMA_diagonal`` pycma's sampler holds no matrix (its ``C`` is
        the identity and the adaptation lives in ``sigma_vec``).
        """
        C = self._es.sm.covariance_matrix
        C = np.diag(np.asarray(self._es.sm.variances, dtype=float)) if C is None else np.asarray(C, dtype=float)
        scale = np.ones(self.dimension) * np.asarray(getattr(self._es.sigma_vec, "scaling", 1.0), dtype=float)
        return self.sigma ** 2 * scale[:, None] * C * scale[None, :]

    def _max_std(self):
        return math.sqrt(max(float(np.linalg.eigvalsh(self.covariance)[-1]), 0.0))

    def _extra_stop(self):
        out = {}
        for key, value in dict(self._es.stop()).items():
            if key not in _COVERED:
                out["cma_" + key] = value
        return out

    # --- ask / tell ------------------------------------------------------------------------

    def ask(self):
        self.state.pending_asks += 1
        return np.array(self._es.ask(), dtype=float)

    @staticmethod
    def _tell_es(es, X, f):
        if np.all(f == np.inf):
            return
        finite = np.isfinite(f)
        g = f.copy()
        if not np.all(finite):
            top = float(np.max(f[finite])) if np.any(finite) else 0.0
            g[~finite & (f > 0)] = top + max(1.0, abs(top))
            # -inf ranks first: map below every finite cost (tell refuses -inf; older histories may hold it)
            if np.any(f == -np.inf):
                low = float(np.min(f[finite])) if np.any(finite) else 0.0
                g[f == -np.inf] = low - max(1.0, abs(low))
        es.tell([x.copy() for x in X], g.tolist(), copy=True)

    def _update(self, X, f):
        self._tell_es(self._es, X, f)
        self._log(X, f)

    def _skip_update(self, X, f):
        self._log(X, f)

    def _log(self, X, f):
        st = self.state
        st.mean, st.sigma = self.mean, self.sigma  # pycma's, copied after every change
        st.hist_x = np.concatenate([st.hist_x, X[None]])
        st.hist_f = np.concatenate([st.hist_f, f[None]])
        st.hist_asks = np.append(st.hist_asks, np.int64(st.pending_asks))
        st.pending_asks = 0

    # --- state ---------------------------------------------------------------------------------

    state_class = CMAESState

    def _snapshot(self, state):
        """pycma holds the distribution: its mean and step size go into the copy."""
        state.mean = self.mean
        state.sigma = float(self.sigma)

    def _restore(self, state):
        m, n, it = state.mean.size, state.popsize, state.iterations

        def bad(msg):
            raise OptimizerStateError(f"invalid CMAES state: {msg}")

        x0 = state.x0
        if not isinstance(x0, np.ndarray) or x0.shape != (m,) or not np.all(np.isfinite(x0)):
            bad(f"x0 must be a finite array of shape ({m},)")
        if not (isinstance(state.sigma0, (int, float)) and math.isfinite(state.sigma0) and state.sigma0 > 0):
            bad("sigma0 must be positive")
        for name, shape in (("hist_x", (it, n, m)), ("hist_f", (it, n)), ("hist_asks", (it,))):
            a = getattr(state, name)
            if not isinstance(a, np.ndarray) or a.shape != shape:
                bad(f"{name} must have shape {shape}")
        if not np.all(np.isfinite(state.hist_x)) or np.any(np.isnan(state.hist_f)):
            bad("hist_x must be finite and hist_f free of NaN")
        if state.hist_asks.dtype.kind not in "iu" or np.any(state.hist_asks < 0):
            bad("hist_asks must be non-negative integers")
        if not isinstance(state.pending_asks, int) or state.pending_asks < 0:
            bad("pending_asks must be a non-negative integer")
        if int(state.hist_f.size) != state.evals:
            bad(f"evals={state.evals} but the history holds {state.hist_f.size} costs")
        at, values = state.mean_set_at, state.mean_set_values
        if (not isinstance(at, np.ndarray) or at.ndim != 2 or at.shape[1] != 2 or at.dtype.kind not in "iu"
                or not isinstance(values, np.ndarray) or values.shape != (at.shape[0], m)
                or not np.all(np.isfinite(values))):
            bad(f"mean_set_at must have shape (k, 2) and mean_set_values shape (k, {m})")
        # replay from the seed
        self._rng = np.random.default_rng(state.seed)
        state.x0, state.sigma0 = x0.astype(float), float(state.sigma0)
        self._es = self._new_es(state.x0, state.sigma0, state.options, n)
        sets = {}
        for (k, j), v in zip(at.tolist(), values):
            sets.setdefault((k, j), []).append(v)
        for k in range(it + 1):
            n_asks = int(state.hist_asks[k]) if k < it else state.pending_asks
            for j in range(n_asks + 1):
                for v in sets.pop((k, j), []):
                    self._es.mean = v.astype(float)
                if j < n_asks:
                    self._es.ask()
            if k < it:
                self._tell_es(self._es, state.hist_x[k], state.hist_f[k])
        if sets:
            bad(f"mean assignments at positions {sorted(sets)} lie outside the history")
        state.hist_x, state.hist_f = state.hist_x.astype(float), state.hist_f.astype(float)
        state.hist_asks = state.hist_asks.astype(np.int64)
        state.mean_set_at, state.mean_set_values = at.astype(np.int64), values.astype(float)
        if not (np.array_equal(self.mean, state.mean) and self.sigma == state.sigma
                and self._rng.bit_generator.state == state.rng_state):
            logger.warning("CMAES replay of %d iterations did not reproduce the saved state "
                           "(saved with pycma %s, running %s): the resumed run is not bit-identical",
                           it, state.cma_version, getattr(_import_cma(), "__version__", "unknown"))
