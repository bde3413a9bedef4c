"""The ask/tell contract shared by every optimizer, its state, and its files.

An optimizer keeps a search distribution over ``R^m`` and is driven by a
loop that the caller owns::

    opt = XNES(x0, sigma0, seed=0, max_evals=5000)
    while not opt.stop():
        X = opt.ask()                      # (popsize, m)
        X = repair(X)                      # optional, e.g. a projection
        opt.tell(X, [cost(x) for x in X])  # lower is better
    opt.result.xbest

Conventions shared by all optimizers (see the subpackage docstring for the
notation):

* ``tell`` accepts solutions that differ from what ``ask`` returned; the
  update uses the solutions *told*.
* Costs are floats; ``NaN`` is read as ``+inf``.  Non-finite costs rank last
  and never become the best.  If every cost of a generation is ``+inf`` the
  distribution is left unchanged, but the evaluations and the iteration are
  still counted.
* ``opt.mean = value`` replaces the mean (e.g. by its projection onto a
  feasible set) between ``tell`` and the next ``ask``; it is part of the state.
* :meth:`Optimizer.stop` returns a dictionary of the criteria that are met,
  each mapped to its threshold (empty when the run should go on).
* :meth:`Optimizer.get_state` returns a dataclass holding the whole state,
  the random generator's included, and :meth:`Optimizer.set_state` restores it
  exactly: an optimizer restored from a state (or from a file written by
  :meth:`Optimizer.save`) produces bit-identical ``ask`` outputs to one that
  was never interrupted.

File format (``format_version`` 1).  JSON::

    {"format": "dspolicy-optimizer", "format_version": 1, "class": "XNES",
     "state": {field: value, ...}}

where arrays are ``{"__ndarray__": [flat values], "dtype": ..., "shape": ...}``
and non-finite floats are the strings ``"inf"``, ``"-inf"``, ``"nan"`` (JSON
floats are written with ``repr``, which round-trips exactly).  NPZ (chosen by
a ``.npz`` suffix): one array per top-level array field, keyed by the field
name, plus ``__meta__``, a 0-d string array holding the JSON of the header and
of every other field.  Loading never unpickles (``allow_pickle=False``).
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import io
import json
import logging
import math
import numbers
import os
import tempfile
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..exceptions import DSPolicyError

logger = logging.getLogger(__name__)

FORMAT = "dspolicy-optimizer"
FORMAT_VERSION = 1

#: options understood by every optimizer, with their defaults
COMMON_OPTIONS = {
    "max_evals": None,
    "ftarget": None,
    "tolx": 1e-12,
    "tolfun": 1e-12,
    "stagnation": None,
    "stds": None,
}

#: optimizer class name -> optimizer class (filled by ``Optimizer.__init_subclass__``)
_REGISTRY: dict[str, type[Optimizer]] = {}


class OptimizerStateError(DSPolicyError):
    """An optimizer state or state file that is corrupt, inconsistent, or of an unknown version."""


def default_popsize(m):
    """The default population size ``l = 4 + floor(3 ln m)``.

    Parameters
    ----------
    m : int
        Search-space dimension (``m >= 1``).

    Returns
    -------
    int
    """
    return 4 + int(math.floor(3.0 * math.log(m)))


@dataclass(frozen=True)
class OptimResult:
    """Summary of a run so far.

    Attributes
    ----------
    xbest : ndarray of shape (m,) or None
        The best solution told so far (``None`` until a cost below ``+inf``
        has been told).
    fbest : float
        Its cost (``inf`` if none).
    xmean : ndarray of shape (m,)
        The current mean of the search distribution.
    evals : int
        Number of costs told.
    iterations : int
        Number of calls to ``tell``.
    sigma : float
        The current global step size (see each optimizer for its meaning).
    """

    xbest: np.ndarray | None
    fbest: float
    xmean: np.ndarray
    evals: int
    iterations: int
    sigma: float


@dataclass(kw_only=True)
class OptimizerState:
    """Fields of the state that every optimizer has.

    Attributes
    ----------
    seed : int
        The seed the random generator was created from.
    popsize : int
        Population size ``l``.
    options : dict
        All options (common and algorithm-specific), JSON-able.
    mean : ndarray of shape (m,)
        Mean of the search distribution.
    sigma : float
        Global step size.
    evals, iterations : int
        Counters of told costs and of ``tell`` calls.
    xbest : ndarray of shape (m,) or None
        Best solution so far.
    fbest : float
        Its cost.
    best_iteration : int
        The iteration (1-based) at which ``fbest`` last improved (0: never).
    fhist : ndarray of shape (k,)
        The best cost of each of the last ``k`` iterations (for ``tolfun``).
    rng_state : dict
        ``np.random.Generator.bit_generator.state``.
    """

    seed: int
    popsize: int
    options: dict
    mean: np.ndarray
    sigma: float
    evals: int
    iterations: int
    xbest: np.ndarray | None
    fbest: float
    best_iteration: int
    fhist: np.ndarray
    rng_state: dict


def _check_int(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _make_rng(rng_state=None, seed=None):
    if rng_state is None:
        return np.random.default_rng(seed)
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
    **options
        Algorithm-specific options (see the subclass).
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
            _REGISTRY[cls.__name__] = cls

    def __init__(self, x0, sigma0, *, popsize=None, seed=None, **options):
        x0 = np.array(x0, dtype=float)
        if x0.ndim != 1 or x0.size < 1:
            raise ValueError(f"x0 must be a non-empty 1-d array, got shape {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite")
        sigma0 = float(sigma0)
        if not (np.isfinite(sigma0) and sigma0 > 0):
            raise ValueError(f"sigma0 must be a positive finite float, got {sigma0!r}")
        m = x0.size
        self.popsize = default_popsize(m) if popsize is None else _check_int("popsize", popsize, 2)
        if seed is None:
            seed = int(np.random.SeedSequence().entropy)
        self.seed = _check_int("seed", seed, 0)
        self._options = self._parse_options(options)
        self._rng = np.random.default_rng(self.seed)
        self._m = m
        self._check_stds_length()
        self._evals = 0
        self._iterations = 0
        self._xbest = None
        self._fbest = math.inf
        self._best_iteration = 0
        self._fhist = []
        self._init_algorithm(x0, sigma0)
        logger.debug("%s: m=%d popsize=%d seed=%d options=%s", type(self).__name__, m,
                     self.popsize, self.seed, self._options)

    # --- options -------------------------------------------------------------

    @classmethod
    def _parse_options(cls, options):
        allowed = {**COMMON_OPTIONS, **cls.algorithm_options}
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise TypeError(f"{cls.__name__} got unknown option(s) {unknown}; valid options: {sorted(allowed)}")
        opts = {**allowed, **options}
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
        cls._check_algorithm_options(opts)
        return opts

    @classmethod
    def _check_algorithm_options(cls, opts):
        """Validate (and normalise in place) the algorithm-specific options."""

    @property
    def options(self):
        """dict: a copy of all options."""
        return copy.deepcopy(self._options)

    # --- the algorithm (subclasses) -------------------------------------------

    @abc.abstractmethod
    def _init_algorithm(self, x0, sigma0):
        """Set up the search distribution."""

    def _check_stds_length(self):
        stds = self._options["stds"]
        if stds is not None and len(stds) != self._m:
            raise ValueError(f"stds must have shape ({self._m},), got ({len(stds)},)")

    def _initial_stds(self):
        """The ``stds`` option as an array (m,) (ones when not given).

        ``stds`` multiplies ``sigma0`` per coordinate, as pycma's
        ``CMA_stds``: the initial standard deviation of coordinate ``i`` is
        ``sigma0 * stds[i]``.  Use it when the coordinates have different
        scales (e.g. the motion ``A_k`` and the stiffness parameters).
        """
        stds = self._options["stds"]  # its length was checked against m (_check_stds_length)
        return np.ones(self._m) if stds is None else np.asarray(stds, dtype=float)

    def _as_mean(self, value):
        """``value`` as a finite mean vector of shape (m,), for the ``mean`` setters."""
        value = np.array(value, dtype=float).reshape(-1)
        if value.shape != (self._m,) or not np.all(np.isfinite(value)):
            raise ValueError(f"mean must be a finite array of shape ({self._m},)")
        return value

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
    @abc.abstractmethod
    def mean(self):
        """ndarray of shape (m,): the current mean (a copy)."""

    @property
    @abc.abstractmethod
    def sigma(self):
        """float: the current global step size."""

    @abc.abstractmethod
    def _max_std(self):
        """The largest standard deviation of the search distribution (for ``tolx``)."""

    @abc.abstractmethod
    def _algorithm_state(self):
        """dict of the subclass's state fields (copies)."""

    @abc.abstractmethod
    def _set_algorithm_state(self, state):
        """Restore the subclass's part from a validated ``state``."""

    def _extra_stop(self):
        """Additional stop reasons of the subclass (dict)."""
        return {}

    # --- tell ------------------------------------------------------------------

    @property
    def dimension(self):
        """int: the search-space dimension ``m``."""
        return self._m

    def _check_tell(self, solutions, costs):
        X = np.array(solutions, dtype=float)
        if X.ndim == 1 and self._m == 1:
            X = X[:, None]
        if X.ndim != 2 or X.shape[1] != self._m or X.shape[0] < 1:
            raise ValueError(f"solutions must have shape (n, {self._m}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("solutions must be finite")
        f = np.array(costs, dtype=float).reshape(-1)
        if f.shape[0] != X.shape[0]:
            raise ValueError(f"got {f.shape[0]} costs for {X.shape[0]} solutions")
        f[np.isnan(f)] = np.inf
        return X, f

    def tell(self, solutions, costs):
        """Update the search distribution with evaluated solutions.

        Parameters
        ----------
        solutions : array_like of shape (n, m)
            The solutions that were evaluated.  They may differ from those
            returned by :meth:`ask` (e.g. repaired or projected); the update
            uses these.
        costs : array_like of shape (n,)
            Their costs, lower is better.  ``NaN`` counts as ``+inf``;
            non-finite costs rank last.
        """
        X, f = self._check_tell(solutions, costs)
        self._record(X, f)
        if np.all(f == np.inf):
            logger.debug("%s iteration %d: all %d costs are +inf, distribution unchanged",
                         type(self).__name__, self._iterations + 1, f.size)
            self._skip_update(X, f)
        else:
            self._update(X, f)
        self._iterations += 1
        if logger.isEnabledFor(logging.DEBUG):
            logger.debug("%s iteration %d: evals=%d fbest=%.6g sigma=%.3g", type(self).__name__,
                         self._iterations, self._evals, self._fbest, self.sigma)

    @property
    def _tolfun_window(self):
        return 10 + int(math.ceil(30.0 * self._m / self.popsize))

    def _record(self, X, f):
        self._evals += f.size
        i = int(np.argmin(f))
        if f[i] < self._fbest:
            self._fbest = float(f[i])
            self._xbest = X[i].copy()
            self._best_iteration = self._iterations + 1
        self._fhist.append(float(f[i]))
        del self._fhist[:-self._tolfun_window]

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
        o = self._options
        reasons = {}
        if o["max_evals"] is not None and self._evals >= o["max_evals"]:
            reasons["max_evals"] = o["max_evals"]
        if o["ftarget"] is not None and self._fbest <= o["ftarget"]:
            reasons["ftarget"] = o["ftarget"]
        if o["tolx"] is not None and self._max_std() < o["tolx"]:
            reasons["tolx"] = o["tolx"]
        if o["tolfun"] is not None and len(self._fhist) >= self._tolfun_window:
            h = np.asarray(self._fhist)
            if np.all(np.isfinite(h)) and h.max() - h.min() < o["tolfun"]:
                reasons["tolfun"] = o["tolfun"]
        if o["stagnation"] is not None and self._iterations - self._best_iteration >= o["stagnation"]:
            reasons["stagnation"] = o["stagnation"]
        reasons.update(self._extra_stop())
        return reasons

    @property
    def result(self):
        """OptimResult: best solution, current mean and counters."""
        return OptimResult(
            xbest=None if self._xbest is None else self._xbest.copy(),
            fbest=self._fbest,
            xmean=self.mean,
            evals=self._evals,
            iterations=self._iterations,
            sigma=self.sigma,
        )

    @property
    def evals(self):
        """int: number of costs told so far."""
        return self._evals

    @property
    def iterations(self):
        """int: number of ``tell`` calls so far."""
        return self._iterations

    # --- state -------------------------------------------------------------------

    def get_state(self):
        """The full state of the optimizer.

        Returns
        -------
        OptimizerState
            An instance of :attr:`state_class` (independent copies).
        """
        return self.state_class(
            seed=self.seed,
            popsize=self.popsize,
            options=copy.deepcopy(self._options),
            mean=self.mean,
            sigma=float(self.sigma),
            evals=self._evals,
            iterations=self._iterations,
            xbest=None if self._xbest is None else self._xbest.copy(),
            fbest=self._fbest,
            best_iteration=self._best_iteration,
            fhist=np.array(self._fhist, dtype=float),
            rng_state=copy.deepcopy(self._rng.bit_generator.state),
            **self._algorithm_state(),
        )

    def set_state(self, state):
        """Restore a state returned by :meth:`get_state` (or loaded from a file).

        Parameters
        ----------
        state : OptimizerState
            An instance of :attr:`state_class`.

        Raises
        ------
        OptimizerStateError
            If the state is of the wrong class or inconsistent.
        """
        if not isinstance(state, self.state_class):
            raise OptimizerStateError(f"{type(self).__name__}.set_state needs a {self.state_class.__name__}, "
                                      f"got {type(state).__name__}")
        state = copy.deepcopy(state)
        self._validate_common(state)
        self.seed = int(state.seed)
        self.popsize = int(state.popsize)
        try:
            self._options = self._parse_options(
                {k: v for k, v in state.options.items() if k in {**COMMON_OPTIONS, **self.algorithm_options}})
        except (TypeError, ValueError) as exc:
            raise OptimizerStateError(f"invalid options in state: {exc}") from exc
        self._m = state.mean.size
        try:
            self._check_stds_length()
        except ValueError as exc:
            raise OptimizerStateError(f"invalid options in state: {exc}") from exc
        self._evals = int(state.evals)
        self._iterations = int(state.iterations)
        self._xbest = state.xbest
        self._fbest = float(state.fbest)
        self._best_iteration = int(state.best_iteration)
        self._fhist = [float(v) for v in state.fhist]
        self._rng = _make_rng(state.rng_state)
        self._set_algorithm_state(state)

    @classmethod
    def from_state(cls, state):
        """A new optimizer restored from ``state``.

        Parameters
        ----------
        state : OptimizerState
            A state of this class (or, when called on :class:`Optimizer`, of
            any registered optimizer).

        Returns
        -------
        Optimizer
        """
        target = cls
        if cls is Optimizer or not cls.name:
            target = next((c for c in _REGISTRY.values() if type(state) is c.state_class), None)
            if target is None:
                raise OptimizerStateError(f"no optimizer has state class {type(state).__name__}")
        obj = target.__new__(target)
        obj.set_state(state)
        return obj

    @staticmethod
    def _validate_common(state):
        def bad(msg):
            raise OptimizerStateError(f"invalid optimizer state: {msg}")

        for name in ("seed", "popsize", "evals", "iterations", "best_iteration"):
            v = getattr(state, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 0:
                bad(f"{name} must be a non-negative integer, got {v!r}")
        if state.popsize < 2:
            bad("popsize must be >= 2")
        if not isinstance(state.options, dict):
            bad("options must be a dict")
        if not isinstance(state.rng_state, dict):
            bad("rng_state must be a dict")
        mean = state.mean
        if not isinstance(mean, np.ndarray) or mean.ndim != 1 or mean.size < 1 or mean.dtype.kind != "f":
            bad("mean must be a non-empty 1-d float array")
        if not np.all(np.isfinite(mean)):
            bad("mean must be finite")
        if not isinstance(state.sigma, numbers.Real) or not (np.isfinite(state.sigma) and state.sigma > 0):
            bad(f"sigma must be positive and finite, got {state.sigma!r}")
        if state.xbest is not None and (not isinstance(state.xbest, np.ndarray) or state.xbest.shape != mean.shape):
            bad("xbest must be None or an array shaped like mean")
        if not isinstance(state.fbest, numbers.Real) or math.isnan(state.fbest):
            bad("fbest must be a float")
        if not isinstance(state.fhist, np.ndarray) or state.fhist.ndim != 1:
            bad("fhist must be a 1-d array")
        if state.best_iteration > state.iterations:
            bad("best_iteration exceeds iterations")

    # --- files -------------------------------------------------------------------

    def save(self, path, format=None):
        """Write the state to a file (JSON, or NPZ for a ``.npz`` path).

        Parameters
        ----------
        path : str or os.PathLike
            Destination; written atomically (temporary file + rename).
        format : {"json", "npz"}, optional
            Overrides the choice by suffix.
        """
        save_state(self.get_state(), path, format=format)

    @classmethod
    def load(cls, path):
        """An optimizer restored from a file written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike

        Returns
        -------
        Optimizer
            Of the class recorded in the file.  Called on a subclass, the file
            must hold that class.

        Raises
        ------
        OptimizerStateError
            (a ``ValueError``) for a corrupt file, an unknown format version,
            or a state of another class.
        """
        state = load_state(path)
        target = cls if cls is not Optimizer and cls.name else _REGISTRY[_class_of(state)]
        if cls is not Optimizer and cls.name and type(state) is not cls.state_class:
            raise OptimizerStateError(f"{os.fspath(path)!r} holds a {type(state).__name__}, not a "
                                      f"{cls.state_class.__name__}")
        try:
            return target.from_state(state)
        except OptimizerStateError:
            raise
        except (TypeError, ValueError, KeyError, AttributeError, IndexError, np.linalg.LinAlgError) as exc:
            raise OptimizerStateError(f"invalid optimizer state in {os.fspath(path)!r}: {exc}") from exc

    def __repr__(self):
        return (f"{type(self).__name__}(m={self._m}, popsize={self.popsize}, iterations={self._iterations}, "
                f"evals={self._evals}, fbest={self._fbest:.6g}, sigma={self.sigma:.3g})")


# --- encoding ------------------------------------------------------------------------

_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _encode_float(v):
    v = float(v)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def _encode(value):
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise OptimizerStateError(f"cannot store arrays of dtype {value.dtype}")
        flat = value.ravel().tolist()
        if value.dtype.kind == "f":
            flat = [_encode_float(v) for v in flat]
        return {"__ndarray__": flat, "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        v = _encode_float(value)
        return v if isinstance(v, float) else {"__float__": v}
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise OptimizerStateError(f"cannot store a dict key of type {type(k).__name__}")
            out[k] = _encode(v)
        return out
    if isinstance(value, (list, tuple)):
        return [_encode(v) for v in value]
    raise OptimizerStateError(f"cannot store a value of type {type(value).__name__}")


def _decode(value):
    if isinstance(value, dict):
        if "__ndarray__" in value:
            try:
                dtype = np.dtype(value["dtype"])
                if dtype.kind not in "biuf":
                    raise ValueError(f"dtype {dtype}")
                flat = [(_NONFINITE[v] if isinstance(v, str) else v) for v in value["__ndarray__"]]
                return np.array(flat, dtype=dtype).reshape([int(s) for s in value["shape"]])
            except (KeyError, TypeError, ValueError) as exc:
                raise OptimizerStateError(f"bad array in state: {exc}") from exc
        if "__float__" in value:
            try:
                return _NONFINITE[value["__float__"]]
            except (KeyError, TypeError) as exc:
                raise OptimizerStateError(f"bad float in state: {value!r}") from exc
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value


def _class_of(state):
    cls = next((c for c in _REGISTRY.values() if type(state) is c.state_class), None)
    if cls is None:
        raise OptimizerStateError(f"no optimizer has state class {type(state).__name__}")
    return cls.__name__


def _header(state):
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "class": _class_of(state)}


def state_to_dict(state):
    """The JSON-able dictionary of an optimizer state (see the module docstring).

    Parameters
    ----------
    state : OptimizerState

    Returns
    -------
    dict
    """
    return {**_header(state),
            "state": {f.name: _encode(getattr(state, f.name)) for f in dataclasses.fields(state)}}


def _state_from_fields(cls_name, fields):
    cls = _REGISTRY.get(cls_name) if isinstance(cls_name, str) else None
    if cls is None:
        raise OptimizerStateError(f"unknown optimizer class {cls_name!r}; known: {sorted(_REGISTRY)}")
    state_cls = cls.state_class
    if not isinstance(fields, dict):
        raise OptimizerStateError("'state' must be an object")
    names = {f.name for f in dataclasses.fields(state_cls)}
    missing, unknown = sorted(names - set(fields)), sorted(set(fields) - names)
    if missing or unknown:
        raise OptimizerStateError(f"{cls_name} state: missing fields {missing}, unknown fields {unknown}")
    # the values are validated by ``set_state`` (``Optimizer.load``)
    return state_cls(**fields)


def _check_header(d):
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise OptimizerStateError(f"not a {FORMAT} file")
    version = d.get("format_version")
    if version != FORMAT_VERSION:
        raise OptimizerStateError(f"unsupported format_version {version!r} (this version reads {FORMAT_VERSION})")


def state_from_dict(d):
    """The optimizer state stored in a dictionary made by :func:`state_to_dict`.

    Parameters
    ----------
    d : dict

    Returns
    -------
    OptimizerState

    Raises
    ------
    OptimizerStateError
        If the dictionary is not a valid state of a known version.
    """
    _check_header(d)
    fields = d.get("state")
    if not isinstance(fields, dict):
        raise OptimizerStateError("'state' must be an object")
    return _state_from_fields(d.get("class"), {k: _decode(v) for k, v in fields.items()})


def save_state(state, path, format=None):
    """Write an optimizer state to ``path`` as JSON or NPZ.

    Parameters
    ----------
    state : OptimizerState
    path : str or os.PathLike
    format : {"json", "npz"}, optional
        Default: ``"npz"`` if ``path`` ends with ``.npz``, else ``"json"``.
    """
    path = os.fspath(path)
    if format is None:
        format = "npz" if path.lower().endswith(".npz") else "json"
    if format not in ("json", "npz"):
        raise ValueError(f"format must be 'json' or 'npz', got {format!r}")
    if format == "json":
        data = json.dumps(state_to_dict(state), allow_nan=False).encode("utf-8")
    else:
        arrays, meta = {}, {}
        for f in dataclasses.fields(state):
            v = getattr(state, f.name)
            if isinstance(v, np.ndarray):
                if v.dtype.kind not in "biuf":
                    raise OptimizerStateError(f"cannot store arrays of dtype {v.dtype}")
                arrays[f.name] = v
            else:
                meta[f.name] = _encode(v)
        if "__meta__" in arrays:
            raise OptimizerStateError("field name __meta__ is reserved")
        header = {**_header(state), "state": meta, "arrays": sorted(arrays)}
        buf = io.BytesIO()
        np.savez(buf, __meta__=np.array(json.dumps(header, allow_nan=False)), **arrays)
        data = buf.getvalue()
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".optstate-", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_state(path):
    """Read an optimizer state written by :func:`save_state`.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    OptimizerState

    Raises
    ------
    OptimizerStateError
        For a corrupt or truncated file, an unknown format version, or an
        inconsistent state.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        raw = fh.read()
    if raw[:4] == b"PK\x03\x04":
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                header = json.loads(str(z["__meta__"][()]))
                _check_header(header)
                names = header.get("arrays")
                if not isinstance(names, list) or set(names) != set(z.files) - {"__meta__"}:
                    raise OptimizerStateError("array list in __meta__ does not match the file")
                arrays = {name: z[name] for name in names}
        except OptimizerStateError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, KeyError, ValueError, OSError, ...
            raise OptimizerStateError(f"corrupt optimizer state file {path!r}: {exc}") from exc
        meta = header.get("state")
        if not isinstance(meta, dict):
            raise OptimizerStateError("'state' must be an object")
        fields = {k: _decode(v) for k, v in meta.items()}
        overlap = set(fields) & set(arrays)
        if overlap:
            raise OptimizerStateError(f"fields stored twice: {sorted(overlap)}")
        fields.update(arrays)
        return _state_from_fields(header.get("class"), fields)
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OptimizerStateError(f"corrupt optimizer state file {path!r}: {exc}") from exc
    try:
        return state_from_dict(d)
    except OptimizerStateError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise OptimizerStateError(f"invalid optimizer state in {path!r}: {exc}") from exc


def load_optimizer(path):
    """An optimizer of whatever class is recorded in the file at ``path``.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Optimizer
    """
    return Optimizer.load(path)
