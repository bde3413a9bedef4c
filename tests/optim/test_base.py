"""The ask/tell/stop/result contract of ``dspolicy.optim.base``, for XNES, CMAES and PIBB alike.

Construction and option checks, the first population drawn from the seeded
generator, results and counters, non-finite costs, told solutions that differ
from the asked ones, mean assignment, the stop criteria (``stop_reasons`` on
hand-built states) and the common ``stds`` option (docs/method.md, sections
3.5-3.7).  Algorithm-specific behaviour is in ``test_xnes.py``,
``test_cmaes.py`` and ``test_pibb.py``; states and files in ``test_state.py``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from optim_helpers import ALL, run, sphere

from dspolicy.optim import (
    CMAES,
    OPTIMIZERS,
    PIBB,
    XNES,
    Optimizer,
    OptimizerState,
    OptimResult,
    default_popsize,
    make_optimizer,
    pibb_weights,
)
from dspolicy.optim.base import COMMON_OPTIONS, stop_reasons

STDS = np.array([1.0, 1.0, 10.0, 0.1])
#: relative tolerance on the initial covariance: pycma's initial C is diag(1 + 2.5e-5 i), not exactly I
REL = {XNES: 1e-12, PIBB: 1e-12, CMAES: 1e-3}


# --- construction ----------------------------------------------------------------------------

def test_default_popsize_closed_form():
    assert [default_popsize(m) for m in (1, 2, 3, 10, 100)] == [4, 6, 7, 10, 17]
    for m in range(1, 60):
        assert default_popsize(m) == 4 + math.floor(3 * math.log(m))


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("m", [1, 2, 5, 10, 30])
def test_first_population_comes_from_the_seeded_generator(cls, m):
    """``x_i = x0 + sigma0 z_i`` with ``z`` the first draws of ``default_rng(seed)``."""
    x0, sigma0, seed = np.linspace(-1.0, 1.0, m), 0.3, 1
    opt = cls(x0, sigma0, seed=seed)
    assert opt.popsize == default_popsize(m) and opt.dimension == m and opt.seed == seed
    X = opt.ask()
    Z = np.random.default_rng(seed).standard_normal((opt.popsize, m))
    if cls is XNES:                    # B = I: exactly x0 + sigma0 z
        np.testing.assert_allclose(X, x0 + sigma0 * Z, rtol=1e-15, atol=1e-15)
    elif cls is PIBB:                  # x0 + A z with A A^T = sigma0^2 I: A is sigma0 times a rotation
        np.testing.assert_allclose(np.linalg.norm(X - x0, axis=1), sigma0 * np.linalg.norm(Z, axis=1),
                                   rtol=1e-12)
    else:                              # pycma: the same deviates, its C starting at diag(1 + 2.5e-5 i)
        np.testing.assert_allclose((X - x0) / sigma0, Z, rtol=1e-3, atol=0)
    assert opt.stop() == {}
    opt7 = cls(x0, sigma0, seed=seed, popsize=8)
    assert opt7.popsize == 8 and opt7.ask().shape == (8, m)


@pytest.mark.parametrize("cls", ALL)
def test_seed_none_draws_a_recorded_seed(cls):
    a = cls(np.zeros(3), 0.5)
    assert isinstance(a.seed, int) and a.seed >= 0
    b = cls(np.zeros(3), 0.5, seed=a.seed)
    np.testing.assert_array_equal(a.ask(), b.ask())


def test_make_optimizer_names_and_errors():
    assert OPTIMIZERS == {"xnes": XNES, "cmaes": CMAES, "pibb": PIBB}
    for name, cls in (("xnes", XNES), ("CMAES", CMAES), ("Pibb", PIBB)):
        opt = make_optimizer(name, np.zeros(3), 0.5, seed=0, popsize=6)
        assert type(opt) is cls and opt.popsize == 6 and cls.name == name.lower()
        assert isinstance(opt, Optimizer)
    with pytest.raises(ValueError, match="cmaes.*pibb.*xnes"):
        make_optimizer("nes", np.zeros(3), 0.5)
    with pytest.raises(TypeError):
        Optimizer(np.zeros(3), 0.5)                      # abstract


BAD_ARGUMENTS = [
    ((np.zeros((2, 2)), 1.0), {}, ValueError, "x0"),
    ((np.zeros(0), 1.0), {}, ValueError, "x0"),
    (([0.0, np.nan], 1.0), {}, ValueError, "x0"),
    ((np.zeros(3), -1.0), {}, ValueError, "sigma0"),
    ((np.zeros(3), 0.0), {}, ValueError, "sigma0"),
    ((np.zeros(3), np.inf), {}, ValueError, "sigma0"),
    ((np.zeros(3), 1.0), {"popsize": 1}, ValueError, "popsize"),
    ((np.zeros(3), 1.0), {"popsize": 6.0}, ValueError, "popsize"),
    ((np.zeros(3), 1.0), {"popsize": True}, ValueError, "popsize"),
    ((np.zeros(3), 1.0), {"seed": -1}, ValueError, "seed"),
    ((np.zeros(3), 1.0), {"max_evals": 0}, ValueError, "max_evals"),
    ((np.zeros(3), 1.0), {"stagnation": 0}, ValueError, "stagnation"),
    ((np.zeros(3), 1.0), {"ftarget": np.nan}, ValueError, "ftarget"),
    ((np.zeros(3), 1.0), {"tolx": -1.0}, ValueError, "tolx"),
    ((np.zeros(3), 1.0), {"tolfun": np.nan}, ValueError, "tolfun"),
    ((np.zeros(3), 1.0), {"eta_b": 0.1}, TypeError, "unknown option"),
]


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("args, kw, exc, match", BAD_ARGUMENTS)
def test_bad_arguments_are_refused(cls, args, kw, exc, match):
    with pytest.raises(exc, match=match):
        cls(*args, **kw)


@pytest.mark.parametrize("cls", ALL)
def test_options_hold_the_defaults_and_are_a_copy(cls):
    opt = cls(np.zeros(2), 1.0, seed=0, max_evals=50)
    opts = opt.options
    assert {k: opts[k] for k in COMMON_OPTIONS} == {**COMMON_OPTIONS, "max_evals": 50}
    assert set(opts) == set(COMMON_OPTIONS) | set(cls.algorithm_options)
    opts["max_evals"] = 1
    assert opt.options["max_evals"] == 50


# --- results and counters --------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_result_tracks_the_best_told_solution(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    r = opt.result
    assert isinstance(r, OptimResult)
    assert r.xbest is None and r.fbest == math.inf and r.evals == 0 and r.iterations == 0
    np.testing.assert_array_equal(r.xmean, np.ones(3))
    told_X, told_f = [], []
    for _ in range(5):
        X = opt.ask()
        f = sphere(X)
        opt.tell(X, f)
        told_X.append(X)
        told_f.append(f)
    told_X, told_f = np.concatenate(told_X), np.concatenate(told_f)
    i = int(np.argmin(told_f))
    r = opt.result
    assert r.fbest == told_f[i]
    np.testing.assert_array_equal(r.xbest, told_X[i])
    assert opt.get_state().best_iteration == i // opt.popsize + 1
    assert r.evals == opt.evals == 5 * opt.popsize and r.iterations == opt.iterations == 5
    np.testing.assert_array_equal(r.xmean, opt.mean)
    assert r.sigma == opt.sigma
    # a frozen snapshot, not a view
    r.xbest[:] = 99.0
    np.testing.assert_array_equal(opt.result.xbest, told_X[i])
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.fbest = 0.0


def test_repr_reports_the_counters():
    opt = XNES(np.ones(3), 0.5, seed=0)
    assert repr(opt) == "XNES(m=3, popsize=7, iterations=0, evals=0, fbest=inf, sigma=0.5)"
    X = opt.ask()
    opt.tell(X, np.arange(7.0))
    assert repr(opt).startswith("XNES(m=3, popsize=7, iterations=1, evals=7, fbest=0,")


# --- non-finite costs --------------------------------------------------------------------------

def _told(cls, f_mod, seed=0):
    opt = cls(np.ones(4), 0.5, seed=seed)
    run(opt, sphere, iterations=3)
    X = opt.ask()
    opt.tell(X, f_mod(sphere(X)))
    return opt


def _with(value):
    def mod(f):
        f = f.copy()
        f[2] = value
        return f
    return mod


@pytest.mark.parametrize("cls", ALL)
def test_nan_counts_as_inf_and_ranks_last(cls):
    a, b = _told(cls, _with(np.nan)), _told(cls, _with(np.inf))
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.sigma == b.sigma
    np.testing.assert_array_equal(a.ask(), b.ask())
    assert math.isfinite(a.result.fbest) and a.result.fbest == b.result.fbest
    if cls is PIBB:
        # weight 0: the mean is the weighted mean of the other samples, and where that sample lies does not matter
        opt = cls(np.ones(4), 0.5, seed=0)
        run(opt, sphere, iterations=3)
        X = opt.ask()
        keep = np.arange(len(X)) != 2
        np.testing.assert_allclose(b.mean, pibb_weights(sphere(X[keep])) @ X[keep], rtol=0, atol=1e-14)
        X[2] = 10.0
        f = sphere(X)
        f[2] = np.inf
        opt.tell(X, f)
        np.testing.assert_allclose(b.mean, opt.mean, rtol=0, atol=1e-14)
        np.testing.assert_allclose(b.covariance, opt.covariance, rtol=0, atol=1e-14)
    else:
        # rank-based: a single non-finite cost acts as the worst one
        c = _told(cls, _with(1e300))
        np.testing.assert_allclose(b.mean, c.mean, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cls", ALL)
def test_mixed_nonfinite_costs_never_become_the_best(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    rng = np.random.default_rng(0)
    best = math.inf
    for _ in range(30):
        X = opt.ask()
        f = sphere(X)
        f[rng.random(f.size) < 0.4] = np.nan
        f[rng.random(f.size) < 0.2] = np.inf
        opt.tell(X, f)
        best = min(best, float(np.min(f[np.isfinite(f)], initial=np.inf)))
        assert np.all(np.isfinite(opt.mean)) and math.isfinite(opt.sigma)
    assert opt.result.fbest == best
    assert sphere(opt.result.xbest)[0] == best
    assert sphere(opt.mean)[0] < 0.5 * sphere(np.ones(3))[0]


@pytest.mark.parametrize("cls", ALL)
def test_all_inf_keeps_the_distribution_but_counts(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    run(opt, sphere, iterations=2)
    mean, sigma, evals, best = opt.mean, opt.sigma, opt.evals, opt.result.fbest
    X = opt.ask()
    opt.tell(X, np.full(len(X), np.inf))
    X = opt.ask()
    opt.tell(X, np.full(len(X), np.nan))
    np.testing.assert_array_equal(opt.mean, mean)
    assert opt.sigma == sigma
    assert opt.evals == evals + 2 * opt.popsize and opt.iterations == 4
    assert opt.result.fbest == best
    fresh = cls(np.ones(3), 0.5, seed=0)
    X = fresh.ask()
    fresh.tell(X, np.full(len(X), np.inf))
    assert fresh.result.xbest is None and fresh.result.fbest == math.inf
    np.testing.assert_array_equal(fresh.mean, np.ones(3))


# --- told solutions ------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_tell_needs_one_row_per_asked_sample(cls):
    """A failed rollout is told with the cost +inf, never left out (tests/optim/test_limits.py has the details)."""
    opt = cls(np.ones(3), 0.5, seed=0)
    X = opt.ask()
    with pytest.raises(ValueError, match=r"solutions has shape \(3, 3\); expected \(7, 3\)"):
        opt.tell(X[:3], sphere(X[:3]))
    X2 = np.vstack([X, X])
    with pytest.raises(ValueError, match=r"solutions has shape \(14, 3\); expected \(7, 3\)"):
        opt.tell(X2, sphere(X2))
    assert opt.evals == 0 and opt.iterations == 0


@pytest.mark.parametrize("cls", ALL)
def test_tell_refuses_malformed_populations(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    X = opt.ask()
    with pytest.raises(ValueError, match="costs"):
        opt.tell(X, sphere(X)[:-1])
    with pytest.raises(ValueError, match="shape"):
        opt.tell(X[:, :2], sphere(X))
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        opt.tell(Xn, sphere(X))
    assert opt.evals == 0 and opt.iterations == 0             # nothing was recorded


@pytest.mark.parametrize("cls", ALL)
def test_one_dimensional_solutions_are_a_column_when_m_is_one(cls):
    a, b = cls([0.5], 0.3, seed=2), cls([0.5], 0.3, seed=2)
    Xa, Xb = a.ask(), b.ask()
    a.tell(Xa, Xa[:, 0] ** 2)
    b.tell(Xb[:, 0], Xb[:, 0] ** 2)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.sigma == b.sigma


# --- mean assignment ---------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_mean_assignment(cls):
    opt = cls(np.zeros(2), 1.0, seed=0)
    X = opt.ask()
    opt.tell(X, sphere(X))
    opt.mean = [0.5, 0.5]
    np.testing.assert_array_equal(opt.mean, [0.5, 0.5])
    np.testing.assert_array_equal(opt.get_state().mean, [0.5, 0.5])
    np.testing.assert_array_equal(opt.result.xmean, [0.5, 0.5])
    X = opt.ask()
    # the population is drawn around the assigned mean: its average lies within 5 standard errors
    max_std = np.sqrt(np.linalg.eigvalsh(opt.covariance)[-1])
    assert np.abs(X.mean(axis=0) - 0.5).max() < 5 * max_std / np.sqrt(len(X))
    with pytest.raises(ValueError):
        opt.mean = [np.nan, 0.0]
    with pytest.raises(ValueError):
        opt.mean = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(opt.mean, [0.5, 0.5])        # refused values change nothing


# --- stop criteria -------------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_stop_max_evals_and_ftarget(cls):
    opt = run(cls(np.ones(3), 0.5, seed=0, max_evals=100), sphere)
    assert opt.stop() == {"max_evals": 100}
    assert opt.evals == opt.popsize * math.ceil(100 / opt.popsize)       # whole generations
    opt = run(cls(np.ones(3), 0.5, seed=0, ftarget=1e-2, max_evals=5000), sphere)
    assert opt.stop() == {"ftarget": 1e-2} and opt.result.fbest <= 1e-2


@pytest.mark.parametrize("cls", ALL)
def test_stop_tolfun_and_stagnation(cls):
    const = lambda X: np.ones(len(X))   # noqa: E731
    opt = cls(np.ones(3), 0.5, seed=0, stagnation=5, tolfun=None)
    for _ in range(5):
        X = opt.ask()
        opt.tell(X, const(X))
    assert "stagnation" not in opt.stop()      # best found in iteration 1, 4 iterations since
    X = opt.ask()
    opt.tell(X, const(X))
    assert opt.stop().get("stagnation") == 5
    # tolfun: once the window of 10 + ceil(30 m / l) iterations of equal best costs is full
    opt = cls(np.ones(3), 0.5, seed=0)
    window = 10 + math.ceil(30 * 3 / opt.popsize)
    for _ in range(window):
        assert "tolfun" not in opt.stop()
        X = opt.ask()
        opt.tell(X, const(X))
    assert opt.stop().get("tolfun") == 1e-12 and opt.iterations == window


@pytest.mark.parametrize("cls", ALL)
def test_tolx_compares_the_largest_standard_deviation(cls):
    """With ``stds`` the largest initial standard deviation is ``sigma0 max(stds)`` = 5."""
    assert "tolx" in cls(np.zeros(4), 0.5, seed=0, stds=STDS, tolx=5.0 * (1 + REL[cls])).stop()
    assert "tolx" not in cls(np.zeros(4), 0.5, seed=0, stds=STDS, tolx=5.0 * (1 - REL[cls])).stop()
    assert "tolx" not in cls(np.zeros(4), 0.5, seed=0, stds=STDS, tolx=None).stop()


def _state(**kw):
    base = dict(seed=0, popsize=4, options=dict(COMMON_OPTIONS), mean=np.zeros(2), sigma=1.0, evals=0,
                iterations=0, xbest=None, fbest=math.inf, best_iteration=0, fhist=np.zeros(0), rng_state={})
    opts = kw.pop("options", {})
    base.update(kw)
    base["options"] = {**base["options"], **opts}
    return OptimizerState(**base)


def test_stop_reasons_on_hand_built_states():
    # the defaults: only tolx and tolfun are active
    assert stop_reasons(_state(), max_std=1.0, window=3) == {}
    assert stop_reasons(_state(), max_std=1e-13, window=3) == {"tolx": 1e-12}
    assert stop_reasons(_state(), max_std=1e-12, window=3) == {}             # strict <
    # max_evals: evals >= max_evals
    o = {"max_evals": 20}
    assert stop_reasons(_state(evals=19, options=o), 1.0, 3) == {}
    assert stop_reasons(_state(evals=20, options=o), 1.0, 3) == {"max_evals": 20}
    # ftarget: fbest <= ftarget
    o = {"ftarget": 0.5}
    assert stop_reasons(_state(fbest=0.5 + 1e-12, options=o), 1.0, 3) == {}
    assert stop_reasons(_state(fbest=0.5, options=o), 1.0, 3) == {"ftarget": 0.5}
    # tolfun: a full window of finite best costs whose range is below tolfun
    assert stop_reasons(_state(fhist=np.array([1.0, 1.0])), 1.0, 3) == {}                  # window not full
    assert stop_reasons(_state(fhist=np.array([1.0, 1.0, 1.0])), 1.0, 3) == {"tolfun": 1e-12}
    assert stop_reasons(_state(fhist=np.array([1.0, 1.0 + 1e-11, 1.0])), 1.0, 3) == {}
    assert stop_reasons(_state(fhist=np.full(3, np.inf)), 1.0, 3) == {}                  # no finite cost yet
    assert stop_reasons(_state(fhist=np.ones(3), options={"tolfun": None}), 1.0, 3) == {}
    # stagnation: iterations - best_iteration >= stagnation
    o = {"stagnation": 4}
    assert stop_reasons(_state(iterations=6, best_iteration=3, options=o), 1.0, 3) == {}
    assert stop_reasons(_state(iterations=7, best_iteration=3, options=o), 1.0, 3) == {"stagnation": 4}
    # several at once, each mapped to its threshold
    s = _state(evals=30, fbest=-1.0, iterations=9, best_iteration=1,
               options={"max_evals": 30, "ftarget": 0.0, "stagnation": 2, "tolx": None})
    assert stop_reasons(s, 0.0, 3) == {"max_evals": 30, "ftarget": 0.0, "stagnation": 2}


# --- the stds option ----------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_initial_samples_have_the_requested_spread(cls):
    opt = make_optimizer(cls.name, np.zeros(4), 0.5, popsize=4000, seed=1, stds=STDS)
    X = opt.ask()
    # 4000 samples: the standard deviations are within about 3 / sqrt(2 n) = 3.4 % of the target
    np.testing.assert_allclose(X.std(axis=0), 0.5 * STDS, rtol=0.06)
    C = np.corrcoef(X.T)                               # the coordinates start uncorrelated
    assert np.max(np.abs(C - np.eye(4))) < 0.06
    np.testing.assert_allclose(opt.covariance, np.diag((0.5 * STDS) ** 2), rtol=REL[cls], atol=0)


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("bad", [[1.0, 0.0, 1.0, 1.0], [1.0, -1.0, 1.0, 1.0], [1.0, np.nan, 1.0, 1.0], [[1.0]]])
def test_bad_stds_are_refused(cls, bad):
    with pytest.raises(ValueError, match="stds"):
        cls(np.zeros(4), 0.5, seed=0, stds=bad)


@pytest.mark.parametrize("cls", ALL)
def test_stds_of_the_wrong_length_are_refused(cls):
    with pytest.raises(ValueError, match=r"stds must have shape \(4,\)"):
        cls(np.zeros(4), 0.5, seed=0, stds=[1.0, 2.0])
