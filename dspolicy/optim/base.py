"""The ask/tell contract shared by every optimizer (pycma's ``interfaces.py``).

An optimizer keeps a search distribution over ``R^m`` and is driven by a
loop that the caller owns:

>>> import numpy as np
>>> from dspolicy.optim import PIBB
>>> opt = PIBB(np.full(3, 2.0), 0.5, seed=0, max_evals=2000)
>>> while not opt.stop():
...     X = opt.ask()                      # (popsize, m)
...     X = np.clip(X, 0.5, None)          # optional, e.g. a projection onto x >= 0.5
...     opt.tell(X, (X ** 2).sum(axis=1))  # lower is better
>>> np.round(opt.result.xbest, 2).tolist()
[0.5, 0.5, 0.5]

Conventions shared by all optimizers (see the subpackage docstring for the
notation):

* ``tell`` takes exactly ``popsize`` solutions, one per row that ``ask``
  returned, and one cost per solution; any other shape is refused (a rollout
  that failed is told with the cost ``+inf``, not left out).  The solutions
  may differ from what ``ask`` returned; the update uses the solutions *told*.
* Costs are floats; ``NaN`` is read as ``+inf`` (a failed rollout); ``-inf``
  is refused.  ``+inf`` costs rank last and never become the best.  If every
  cost of a generation is ``+inf`` the distribution is left unchanged, but the
  evaluations and the iteration are still counted.
* The constructor estimates the memory the population and the ``(m, m)``
  matrices need (:func:`memory_estimate`) and refuses, before allocating
  anything, an estimate above ``max_memory`` (default
  :data:`dspolicy.limits.MEMORY_BYTES`, 4 GiB) with a
  :class:`dspolicy.limits.LimitError`.
* ``opt.mean = value`` replaces the mean (e.g. by its projection onto a
  feasible set) between ``tell`` and the next ``ask``; it is part of the state.
* :meth:`Optimizer.stop` returns a dictionary of the criteria that are met,
  each mapped to its threshold (empty when the run should go on).
* The whole state is one dataclass, :attr:`Optimizer.state` (static
  settings -- seed, popsize, options -- and the dynamic distribution and
  counters).  It is the optimizer's own: read it, never write it (use
  ``opt.mean = ...`` and :meth:`Optimizer.set_state`).  The live state's
  ``rng_state`` is left empty, since the generator holds it;
  :meth:`Optimizer.get_state` returns a copy with ``rng_state`` (and, for
  CMA-ES, pycma's mean and step size) filled in, and
  :meth:`Optimizer.set_state` restores it
  exactly: an optimizer restored from a state (or from a file written by
  :meth:`Optimizer.save`, :mod:`dspolicy.optim.state`) produces bit-identical
  ``ask`` outputs to one that was never interrupted.
"""

from __future__ import annotations

import abc
import copy
import logging
import math
import numbers
import os
from typing import Any, ClassVar

import numpy as np

from .. import limits
from ..exceptions import DSPolicyError
from . import state as _state
from .state import OptimizerState, OptimizerStateError, OptimResult

__all__ = ["Optimizer", "COMMON_OPTIONS", "default_popsize", "load_optimizer", "memory_estimate", "check_memory"]

logger = logging.getLogger(__name__)

#: options understood by every optimizer, with their defaults
COMMON_OPTIONS = {
    "max_evals": None,
    "ftarget": None,
    "tolx": 1e-12,
    "tolfun": 1e-12,
    "stagnation": None,
    "stds": None,
}

#: arrays of the population's shape (popsize, m) alive at once in ask/tell (the
#: caller's, the told copy, the noise, sorted and weighted copies, pending rows)
POPULATION_COPIES = 8
#: (m, m) matrices alive at once (the covariance or B, its eigenvectors, the
#: gradient, the updated matrix and the temporaries of their products)
MATRIX_COPIES = 8


def default_popsize(m):
    """The default population size ``l = 4 + floor(3 ln m)`` for dimension ``m >= 1``."""
    return 4 + int(math.floor(3.0 * math.log(m)))


def _check_int(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _make_rng(rng_state):
    name = rng_state.get("bit_generator") if isinstance(rng_state, dict) else None
    bitgen_cls = getattr(np.random, name, None) if isinstance(name, str) else None
    if bitgen_cls is None or not isinstance(bitgen_cls, type) or not issubclass(bitgen_cls, np.random.BitGenerator):
        raise OptimizerStateError(f"unknown bit generator in rng_state: {name!r}")
    bitgen = bitgen_cls()
    try:
        bitgen.state = copy.deepcopy(rng_state)
    except (TypeError, ValueError, KeyError) as exc:
        raise OptimizerStateError(f"invalid rng_state: {exc}") from exc
    return np.random.Generator(bitgen)


def _checked_start(x0, sigma0):
    x0 = np.array(x0, dtype=float)
    if x0.ndim != 1 or x0.size < 1:
        raise ValueError(f"x0 must be a non-empty 1-d array, got shape {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be finite")
    sigma0 = float(sigma0)
    if not (np.isfinite(sigma0) and sigma0 > 0):
        raise ValueError(f"sigma0 must be a positive finite float, got {sigma0!r}")
    return x0, sigma0


def _checked_max_memory(max_memory):
    """The memory limit in bytes: ``max_memory`` checked, or the default."""
    if max_memory is None:
        return limits.MEMORY_BYTES
    if isinstance(max_memory, bool) or not isinstance(max_memory, numbers.Real) or not max_memory > 0:
        raise ValueError(f"max_memory must be a positive number of bytes or None, got {max_memory!r}")
    return max_memory


def memory_estimate(m, popsize):
    """Bytes an optimizer of dimension ``m`` and population ``popsize`` needs (estimate).

    ``8 * (POPULATION_COPIES * popsize * m + MATRIX_COPIES * m * m)``: the
    copies of the population that ask/tell hold at once, and the full
    ``(m, m)`` covariance (xNES's ``B``) with the matrices of its update.
    CMA-ES's history of told populations (``popsize * m * 8`` bytes more per
    iteration) is not included.

    Returns
    -------
    int
    """
    return 8 * (POPULATION_COPIES * popsize * m + MATRIX_COPIES * m * m)


def check_memory(m, popsize, max_memory=None):
    """Refuse a dimension and population whose :func:`memory_estimate` exceeds ``max_memory`` bytes.

    The default limit is :data:`dspolicy.limits.MEMORY_BYTES` (4 GiB).

    Raises
    ------
    dspolicy.limits.LimitError
        Naming ``popsize`` (or ``x0`` when the ``(m, m)`` term dominates), the
        estimate and the limit.
    ValueError
        For a ``max_memory`` that is not a positive number.
    """
    limit = _checked_max_memory(max_memory)
    estimate = memory_estimate(m, popsize)
    field = "popsize" if POPULATION_COPIES * popsize >= MATRIX_COPIES * m else f"x0 (dimension m={m})"
    estimate = float(estimate) if estimate < 1e300 else math.inf   # float() of a huge int overflows
    limits.check_limit(field, estimate, limit, kind="memory", how="the max_memory keyword")


def _as_floats(name, value):
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DSPolicyError(f"tell: {name} must be an array of numbers: {exc}") from None


def _checked_population(solutions, costs, m, popsize):
    """Told solutions (popsize, m) and costs (popsize,), ``NaN`` costs read as ``+inf``, ``-inf`` refused."""
    X = _as_floats("solutions", solutions)
    if X.ndim == 1 and m == 1:
        X = X[:, None]
    if X.shape != (popsize, m):
        raise DSPolicyError(f"tell: solutions has shape {X.shape}; expected {(popsize, m)}, "
                            "one row per ask() sample")
    bad = np.argwhere(~np.isfinite(X))
    if bad.size:
        i, j = bad[0]
        raise DSPolicyError(f"tell: solutions must be finite; solutions[{i}, {j}] is {X[i, j]}")
    f = _as_floats("costs", costs)
    if f.shape != (popsize,):
        raise DSPolicyError(f"tell: costs has shape {f.shape}; expected {(popsize,)}, one cost per row of solutions")
    bad = np.flatnonzero(f == -np.inf)
    if bad.size:
        raise DSPolicyError(f"tell: costs[{bad[0]}] is -inf; a cost must be finite, or +inf or NaN "
                            "(both read as a failed rollout)")
    f[np.isnan(f)] = np.inf
    return X, f


def _record(state, X, f, window):
    """Count the told costs and keep the best solution and the per-iteration best costs."""
    state.evals += f.size
    i = int(np.argmin(f))
    if f[i] < state.fbest:
        state.fbest = float(f[i])
        state.xbest = X[i].copy()
        state.best_iteration = state.iterations + 1
    state.fhist = np.append(state.fhist, float(f[i]))[-window:]


def stop_reasons(state, max_std, window):
    """The common termination criteria met by ``state`` (see :meth:`Optimizer.stop`)."""
    o, s = state.options, state
    reasons = {}
    if o["max_evals"] is not None and s.evals >= o["max_evals"]:
        reasons["max_evals"] = o["max_evals"]
    if o["ftarget"] is not None and s.fbest <= o["ftarget"]:
        reasons["ftarget"] = o["ftarget"]
    if o["tolx"] is not None and max_std < o["tolx"]:
        reasons["tolx"] = o["tolx"]
    if o["tolfun"] is not None and len(s.fhist) >= window:
        h = s.fhist
        if np.all(np.isfinite(h)) and h.max() - h.min() < o["tolfun"]:
            reasons["tolfun"] = o["tolfun"]
    if o["stagnation"] is not None and s.iterations - s.best_iteration >= o["stagnation"]:
        reasons["stagnation"] = o["stagnation"]
    return reasons


def _parse_common(opts):
    if opts["max_evals"] is not None:
        opts["max_evals"] = _check_int("max_evals", opts["max_evals"], 1)
    if opts["stagnation"] is not None:
        opts["stagnation"] = _check_int("stagnation", opts["stagnation"], 1)
    if opts["ftarget"] is not None:
        opts["ftarget"] = float(opts["ftarget"])
        if math.isnan(opts["ftarget"]):
            raise ValueError("ftarget must not be NaN")
    for key in ("tolx", "tolfun"):
        if opts[key] is not None:
            opts[key] = float(opts[key])
            if not opts[key] >= 0:
                raise ValueError(f"{key} must be >= 0 or None, got {opts[key]!r}")
    if opts["stds"] is not None:
        stds = np.asarray(opts["stds"], dtype=float)
        if stds.ndim != 1 or stds.size < 1 or not np.all(np.isfinite(stds)) or np.any(stds <= 0):
            raise ValueError("stds must be a 1-d array of positive finite numbers (one per coordinate)")
        opts["stds"] = [float(v) for v in stds]


def _parse_options(cls, options, m):
    """The common and ``cls``'s algorithm options with their defaults, checked, for dimension ``m``."""
    allowed = {**COMMON_OPTIONS, **cls.algorithm_options}
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise TypeError(f"{cls.__name__} got unknown option(s) {unknown}; valid options: {sorted(allowed)}")
    opts = {**allowed, **options}
    _parse_common(opts)
    cls._check_algorithm_options(opts)
    stds = opts["stds"]
    if stds is not None and len(stds) != m:
        raise ValueError(f"stds must have shape ({m},), got ({len(stds)},)")
    return opts


def initial_stds(opts, m):
    """The ``stds`` option as an array (m,) (ones when not given).

    ``stds`` multiplies ``sigma0`` per coordinate, as pycma's ``CMA_stds``:
    use it when the coordinates have different scales (e.g. the motion
    ``A_k`` and the stiffness parameters).
    """
    return np.ones(m) if opts["stds"] is None else np.asarray(opts["stds"], dtype=float)


class Optimizer(abc.ABC):
    """Base class of the ask/tell optimizers (pycma-style interface).

    Parameters
    ----------
    x0 : array_like of shape (m,)
        Initial mean.
    sigma0 : float
        Initial step size (> 0).
    popsize : int, optional
        Population size; default ``4 + floor(3 ln m)``.
    seed : int, optional
        Seed of the ``np.random.Generator``; ``None`` draws one from the
        operating system (it is then available as :attr:`seed`).
    max_evals : int, optional
        Stop once this many costs were told.
    ftarget : float, optional
        Stop once the best cost is ``<= ftarget``.
    tolx : float, optional
        Stop once the largest standard deviation of the search distribution
        is below ``tolx`` (default ``1e-12``; ``None`` disables).
    tolfun : float, optional
        Stop once the range of the per-iteration best costs over the last
        ``10 + ceil(30 m / popsize)`` iterations is below ``tolfun`` (default
        ``1e-12``; ``None`` disables).
    stagnation : int, optional
        Stop after this many iterations without improvement of the best cost.
    stds : array_like of shape (m,), optional
        Per-coordinate multipliers of ``sigma0`` (pycma's ``CMA_stds``): the
        initial standard deviation of coordinate ``i`` is ``sigma0 * stds[i]``.
        xNES starts with ``B = diag(stds) / g`` and ``sigma = g sigma0``
        (``g`` the geometric mean of ``stds``, so that ``det B = 1``); PI^BB
        with ``Sigma = sigma0^2 diag(stds^2)``.  Default: all ones.
    max_memory : float, optional
        Limit in bytes on :func:`memory_estimate`, above which the constructor raises
        :class:`~dspolicy.limits.LimitError` (default 4 GiB, ``limits.MEMORY_BYTES``); not part of the state.
    **options
        Algorithm-specific options (see the subclass).

    Attributes
    ----------
    state : OptimizerState
        The whole state (an instance of :attr:`state_class`), held once.
    """

    #: name used by :func:`dspolicy.optim.make_optimizer`
    name: ClassVar[str] = ""
    #: the state dataclass of the subclass
    state_class: ClassVar[type[OptimizerState]] = OptimizerState
    #: algorithm-specific options and their defaults
    algorithm_options: ClassVar[dict[str, Any]] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.name:
            _state.register(cls)

    def __init__(self, x0, sigma0, *, popsize=None, seed=None, max_memory=None, **options):
        x0, sigma0 = _checked_start(x0, sigma0)
        m = x0.size
        popsize = default_popsize(m) if popsize is None else _check_int("popsize", popsize, 2)
        check_memory(m, popsize, max_memory)  # before anything of the population's size is allocated
        if seed is None:
            seed = int(np.random.SeedSequence().entropy)
        seed = _check_int("seed", seed, 0)
        opts = _parse_options(type(self), options, m)
        self._rng = np.random.default_rng(seed)
        common = dict(seed=seed, popsize=popsize, options=opts, mean=x0.copy(), sigma=sigma0, evals=0,
                      iterations=0, xbest=None, fbest=math.inf, best_iteration=0, fhist=np.zeros(0), rng_state={})
        self.state = self.state_class(**{**common, **self._init_algorithm(x0, sigma0, opts, popsize)})
        logger.debug("%s: m=%d popsize=%d seed=%d options=%s", type(self).__name__, m, popsize, seed, opts)

    # --- options -------------------------------------------------------------

    @classmethod
    def _check_algorithm_options(cls, opts):
        """Validate (and normalise in place) the algorithm-specific options."""

    @property
    def options(self):
        """dict: a copy of all options."""
        return copy.deepcopy(self.state.options)

    @property
    def _options(self):
        return self.state.options

    @property
    def seed(self):
        """int: the seed of the random generator."""
        return self.state.seed

    @property
    def popsize(self):
        """int: the population size ``l``."""
        return self.state.popsize

    @property
    def dimension(self):
        """int: the search-space dimension ``m``."""
        return int(self.state.mean.size)

    def _as_mean(self, value):
        """``value`` as a finite mean vector of shape (m,), for the ``mean`` setters."""
        value = np.array(value, dtype=float).reshape(-1)
        if value.shape != (self.dimension,) or not np.all(np.isfinite(value)):
            raise ValueError(f"mean must be a finite array of shape ({self.dimension},)")
        return value

    # --- the algorithm (subclasses) -------------------------------------------

    @abc.abstractmethod
    def _init_algorithm(self, x0, sigma0, opts, popsize):
        """The initial fields of the subclass's state (may override ``mean`` and ``sigma``)."""

    @abc.abstractmethod
    def ask(self):
        """Sample a population.

        Returns
        -------
        ndarray of shape (popsize, m)
            New candidate solutions (a fresh array the caller may modify).
        """

    @abc.abstractmethod
    def _update(self, X, f):
        """Update the distribution from told solutions ``X`` and cleaned costs ``f``
        (``NaN`` already replaced by ``inf``, not all ``inf``)."""

    def _skip_update(self, X, f):
        """Called instead of :meth:`_update` when every cost is ``+inf``."""

    @property
    def mean(self):
        """ndarray of shape (m,): the current mean (a copy)."""
        return self.state.mean.copy()

    @mean.setter
    def mean(self, value):
        self.state.mean = self._as_mean(value)
        self._mean_changed()

    def _mean_changed(self):
        """Called after the mean was assigned (xNES forgets its pending population's noise)."""

    @property
    def sigma(self):
        """float: the current global step size."""
        return self.state.sigma

    @abc.abstractmethod
    def _max_std(self):
        """The largest standard deviation of the search distribution (for ``tolx``)."""

    def _snapshot(self, state):
        """Fill the fields of a copy of the state that live elsewhere (pycma's, for CMAES)."""

    @abc.abstractmethod
    def _restore(self, state):
        """Validate the subclass's fields of ``state`` and rebuild what lives elsewhere."""

    def _extra_stop(self):
        """Additional stop reasons of the subclass (dict)."""
        return {}

    # --- tell ------------------------------------------------------------------

    def tell(self, solutions, costs):
        """Update the search distribution with evaluated solutions.

        Parameters
        ----------
        solutions : array_like of shape (popsize, m)
            The solutions that were evaluated, one row per sample of the last
            :meth:`ask` (for ``m = 1`` also shape ``(popsize,)``).  They may
            differ from those returned by :meth:`ask` (e.g. repaired or
            projected); the update uses these.
        costs : array_like of shape (popsize,)
            Their costs, lower is better.  ``+inf`` marks a failed rollout and
            ``NaN`` counts as ``+inf``: they rank last and never become the
            best.  ``-inf`` is refused.

        Raises
        ------
        DSPolicyError
            (a ValueError) for any other shape, non-finite solutions or a ``-inf`` cost; nothing is recorded.
        """
        X, f = _checked_population(solutions, costs, self.dimension, self.popsize)
        _record(self.state, X, f, self._tolfun_window)
        s = self.state
        if np.all(f == np.inf):
            logger.debug("%s iteration %d: all %d costs are +inf, distribution unchanged",
                         type(self).__name__, s.iterations + 1, f.size)
            self._skip_update(X, f)
        else:
            self._update(X, f)
        s.iterations += 1
        if logger.isEnabledFor(logging.DEBUG):
            logger.debug("%s iteration %d: evals=%d fbest=%.6g sigma=%.3g", type(self).__name__,
                         s.iterations, s.evals, s.fbest, self.sigma)

    @property
    def _tolfun_window(self):
        return 10 + int(math.ceil(30.0 * self.dimension / self.popsize))

    # --- stopping and results ----------------------------------------------------

    def stop(self):
        """Termination criteria that are met.

        Returns
        -------
        dict
            ``{criterion: threshold}`` for each criterion met, among
            ``"max_evals"``, ``"ftarget"``, ``"tolx"``, ``"tolfun"``,
            ``"stagnation"`` (and subclass-specific ones); empty if none.
        """
        reasons = stop_reasons(self.state, self._max_std(), self._tolfun_window)
        reasons.update(self._extra_stop())
        return reasons

    @property
    def result(self):
        """OptimResult: best solution, current mean and counters."""
        s = self.state
        return OptimResult(xbest=None if s.xbest is None else s.xbest.copy(), fbest=s.fbest, xmean=self.mean,
                           evals=s.evals, iterations=s.iterations, sigma=self.sigma)

    @property
    def evals(self):
        """int: number of costs told so far."""
        return self.state.evals

    @property
    def iterations(self):
        """int: number of ``tell`` calls so far."""
        return self.state.iterations

    # --- state -------------------------------------------------------------------

    def get_state(self):
        """A copy of the full state, the random generator's included (:attr:`state_class`)."""
        out = copy.deepcopy(self.state)
        out.rng_state = copy.deepcopy(self._rng.bit_generator.state)
        self._snapshot(out)
        return out

    def set_state(self, state):
        """Restore a state returned by :meth:`get_state` (or loaded from a file).

        Raises
        ------
        OptimizerStateError
            If the state is of the wrong class or inconsistent.
        """
        if not isinstance(state, self.state_class):
            raise OptimizerStateError(f"{type(self).__name__}.set_state needs a {self.state_class.__name__}, "
                                      f"got {type(state).__name__}")
        state = copy.deepcopy(state)
        _state.validate_common(state)
        try:
            allowed = {**COMMON_OPTIONS, **self.algorithm_options}
            state.options = _parse_options(type(self), {k: v for k, v in state.options.items() if k in allowed},
                                           state.mean.size)
        except (TypeError, ValueError) as exc:
            raise OptimizerStateError(f"invalid options in state: {exc}") from exc
        _state.normalize_common(state)
        self._rng = _make_rng(state.rng_state)
        self._restore(state)
        self.state = state

    @classmethod
    def from_state(cls, state):
        """A new optimizer restored from ``state`` (on :class:`Optimizer`: of the state's own class)."""
        target = _state.optimizer_class(state) if (cls is Optimizer or not cls.name) else cls
        obj = target.__new__(target)
        obj.set_state(state)
        return obj

    # --- files -------------------------------------------------------------------

    def save(self, path, format=None):
        """Write the state to a file (JSON, or NPZ for a ``.npz`` path), atomically."""
        _state.save_state(self.get_state(), path, format=format)

    @classmethod
    def load(cls, path):
        """An optimizer restored from a file written by :meth:`save`.

        Called on a subclass, the file must hold that class.

        Raises
        ------
        OptimizerStateError
            (a ``ValueError``) for a corrupt file, an unknown format version,
            or a state of another class.
        """
        state = _state.load_state(path)
        if cls is not Optimizer and cls.name and type(state) is not cls.state_class:
            raise OptimizerStateError(f"{os.fspath(path)!r} holds a {type(state).__name__}, not a "
                                      f"{cls.state_class.__name__}")
        try:
            return cls.from_state(state)
        except OptimizerStateError:
            raise
        except (TypeError, ValueError, KeyError, AttributeError, IndexError, np.linalg.LinAlgError) as exc:
            raise OptimizerStateError(f"invalid optimizer state in {os.fspath(path)!r}: {exc}") from exc

    def __repr__(self):
        s = self.state
        return (f"{type(self).__name__}(m={self.dimension}, popsize={s.popsize}, iterations={s.iterations}, "
                f"evals={s.evals}, fbest={s.fbest:.6g}, sigma={self.sigma:.3g})")


def load_optimizer(path):
    """An optimizer of whatever class is recorded in the file at ``path``."""
    return Optimizer.load(path)
