"""Bad values refused before any work: the shape of what ``tell`` is given, and the memory of the population.

``tell`` takes exactly the ``popsize`` rows of one ``ask`` (of dimension
``m``) and ``popsize`` costs; ``-inf`` is refused, ``NaN`` is read as ``+inf``.
The constructor estimates the memory of the population and the ``(m, m)``
matrices (``memory_estimate``) and refuses an estimate above ``max_memory``
(default ``dspolicy.limits.MEMORY_BYTES``, 4 GiB) with a ``LimitError``
before it allocates anything; ``max_memory`` is not part of the state.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from optim_helpers import ALL, run, sphere

from dspolicy import limits
from dspolicy.exceptions import DSPolicyError
from dspolicy.limits import LimitError
from dspolicy.optim import CMAES, XNES, make_optimizer, memory_estimate, state_to_dict

M, POPSIZE = 5, 10


def _asked(cls, **kw):
    opt = cls(np.ones(M), 0.5, seed=0, popsize=POPSIZE, **kw)
    run(opt, sphere, iterations=2)
    return opt, opt.ask()


def _unchanged(opt, before):
    """Nothing of a refused ``tell`` was recorded, and the distribution did not move."""
    after = opt.get_state()
    assert (after.evals, after.iterations, after.fbest) == (before.evals, before.iterations, before.fbest)
    np.testing.assert_array_equal(after.mean, before.mean)
    assert after.sigma == before.sigma


# --- tell: shapes ----------------------------------------------------------------------------------------

BAD_SHAPES = [
    # (name, solutions from X, costs from X, message)
    ("one row", lambda X: X[:1], lambda X: sphere(X[:1]),
     r"tell: solutions has shape \(1, 5\); expected \(10, 5\), one row per ask\(\) sample"),
    ("popsize + 1 rows", lambda X: np.vstack([X, X[:1]]), lambda X: sphere(np.vstack([X, X[:1]])),
     r"tell: solutions has shape \(11, 5\); expected \(10, 5\)"),
    ("popsize - 1 rows", lambda X: X[:-1], lambda X: sphere(X[:-1]),
     r"tell: solutions has shape \(9, 5\); expected \(10, 5\)"),
    ("no rows", lambda X: X[:0], lambda X: sphere(X[:0]),
     r"tell: solutions has shape \(0, 5\); expected \(10, 5\)"),
    ("m - 1 columns", lambda X: X[:, :-1], lambda X: sphere(X),
     r"tell: solutions has shape \(10, 4\); expected \(10, 5\)"),
    ("m + 1 columns", lambda X: np.hstack([X, X[:, :1]]), lambda X: sphere(X),
     r"tell: solutions has shape \(10, 6\); expected \(10, 5\)"),
    ("a flat vector", lambda X: X.ravel(), lambda X: sphere(X),
     r"tell: solutions has shape \(50,\); expected \(10, 5\)"),
    ("a 3-d array", lambda X: X[None], lambda X: sphere(X),
     r"tell: solutions has shape \(1, 10, 5\); expected \(10, 5\)"),
    ("one cost too few", lambda X: X, lambda X: sphere(X)[:-1],
     r"tell: costs has shape \(9,\); expected \(10,\), one cost per row of solutions"),
    ("one cost too many", lambda X: X, lambda X: np.append(sphere(X), 1.0),
     r"tell: costs has shape \(11,\); expected \(10,\)"),
    ("a single cost", lambda X: X, lambda X: 1.0, r"tell: costs has shape \(\); expected \(10,\)"),
    ("costs as a column", lambda X: X, lambda X: sphere(X)[:, None], r"tell: costs has shape \(10, 1\); expected"),
    ("ragged rows", lambda X: [list(x) for x in X[:-1]] + [[1.0]], lambda X: sphere(X),
     r"tell: solutions must be an array of numbers"),
    ("text costs", lambda X: X, lambda X: ["a"] * len(X), r"tell: costs must be an array of numbers"),
]


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("name, solutions, costs, match", BAD_SHAPES, ids=[b[0] for b in BAD_SHAPES])
def test_tell_refuses_a_population_of_another_shape(cls, name, solutions, costs, match):
    opt, X = _asked(cls)
    before = opt.get_state()
    with pytest.raises(DSPolicyError, match=match):
        opt.tell(solutions(X), costs(X))
    _unchanged(opt, before)
    opt.tell(X, sphere(X))                                    # the right shape still works afterwards
    assert opt.iterations == before.iterations + 1 and opt.evals == before.evals + POPSIZE


@pytest.mark.parametrize("cls", ALL)
def test_the_shape_error_is_a_value_error(cls):
    opt, X = _asked(cls)
    with pytest.raises(ValueError, match="solutions"):
        opt.tell(X[:1], sphere(X[:1]))


@pytest.mark.parametrize("cls", ALL)
def test_one_row_of_m_one_may_be_flat_but_must_have_popsize_entries(cls):
    opt = cls([0.5], 0.3, seed=0, popsize=4)
    X = opt.ask()
    with pytest.raises(DSPolicyError, match=r"solutions has shape \(3, 1\); expected \(4, 1\)"):
        opt.tell(X[:3, 0], sphere(X[:3]))
    opt.tell(X[:, 0], sphere(X))
    assert opt.evals == 4


# --- tell: costs ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("row", [0, 3, POPSIZE - 1])
def test_tell_refuses_a_minus_inf_cost(cls, row):
    opt, X = _asked(cls)
    before = opt.get_state()
    f = sphere(X)
    f[row] = -np.inf
    with pytest.raises(DSPolicyError, match=rf"tell: costs\[{row}\] is -inf"):
        opt.tell(X, f)
    _unchanged(opt, before)
    assert opt.result.fbest > -math.inf


@pytest.mark.parametrize("cls", ALL)
def test_nan_and_plus_inf_costs_are_failed_rollouts(cls):
    """Both are accepted and read alike: they rank last and never become the best."""
    a, Xa = _asked(cls)
    b, Xb = _asked(cls)
    f = sphere(Xa)
    fa, fb = f.copy(), f.copy()
    fa[[0, 3]] = [np.nan, np.inf]
    fb[[0, 3]] = np.inf
    a.tell(Xa, fa)
    b.tell(Xb, fb)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.sigma == b.sigma
    assert a.result.fbest == b.result.fbest <= np.delete(f, [0, 3]).min()


@pytest.mark.parametrize("cls", ALL)
def test_tell_refuses_non_finite_solutions_naming_the_entry(cls):
    opt, X = _asked(cls)
    f = sphere(X)
    X[2, 4] = np.inf
    with pytest.raises(DSPolicyError, match=r"solutions\[2, 4\] is inf"):
        opt.tell(X, f)


# --- the memory bound ------------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_a_huge_popsize_is_refused_before_anything_is_allocated(cls):
    # 10^9 samples of dimension 3 are tens of GiB: were anything allocated, this test would exhaust the memory
    with pytest.raises(LimitError, match="popsize") as info:
        cls(np.zeros(3), 0.5, popsize=10**9)
    msg = str(info.value)
    assert "GiB" in msg and "above the limit of 4 GiB" in msg and "max_memory" in msg
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("cls", ALL)
def test_an_absurd_popsize_is_refused_too(cls):
    with pytest.raises(LimitError, match="popsize"):
        cls(np.zeros(3), 0.5, popsize=10**400)


@pytest.mark.parametrize("cls", ALL)
def test_a_huge_dimension_is_refused_by_its_covariance(cls):
    # x0 of 10^6 entries is 8 MB; its (m, m) covariance would be 8 TB
    with pytest.raises(LimitError, match=r"x0 \(dimension m=1000000\): the run needs about .* TiB"):
        cls(np.zeros(10**6), 0.5)


@pytest.mark.parametrize("cls", ALL)
def test_max_memory_raises_and_lowers_the_limit(cls):
    need = memory_estimate(M, 50)
    assert need == 8 * (8 * 50 * M + 8 * M * M)
    with pytest.raises(LimitError, match="popsize: the run needs about"):
        cls(np.ones(M), 0.5, popsize=50, max_memory=need - 1)
    opt = cls(np.ones(M), 0.5, popsize=50, max_memory=need, seed=0)
    assert opt.popsize == 50
    run(opt, sphere, iterations=2)
    # above the default limit, allowed by a larger max_memory (nothing is allocated at this popsize here)
    big = limits.MEMORY_BYTES // (8 * 8 * M) + 1
    with pytest.raises(LimitError, match="popsize"):
        cls(np.ones(M), 0.5, popsize=big)
    with pytest.raises(LimitError, match="popsize"):
        cls(np.ones(M), 0.5, popsize=big, max_memory=memory_estimate(M, big) - 1)


def test_a_popsize_above_the_default_limit_is_accepted_with_max_memory():
    """XNES allocates nothing of the population's size before ``ask``: the constructor alone is cheap."""
    big = limits.MEMORY_BYTES // (8 * 8 * M) + 1
    opt = XNES(np.ones(M), 0.5, popsize=big, max_memory=2 * limits.MEMORY_BYTES, seed=0)
    assert opt.popsize == big


def test_the_default_limit_is_read_when_the_optimizer_is_built(monkeypatch):
    monkeypatch.setattr(limits, "MEMORY_BYTES", memory_estimate(M, 20) - 1)
    with pytest.raises(LimitError, match="popsize"):
        XNES(np.ones(M), 0.5, popsize=20)
    XNES(np.ones(M), 0.5, popsize=19)


@pytest.mark.parametrize("cls", ALL)
def test_make_optimizer_passes_max_memory_through(cls):
    need = memory_estimate(M, 50)
    with pytest.raises(LimitError, match="popsize"):
        make_optimizer(cls.name, np.ones(M), 0.5, popsize=50, max_memory=need - 1)
    opt = make_optimizer(cls.name, np.ones(M), 0.5, popsize=50, max_memory=need, seed=0)
    assert type(opt) is cls and opt.popsize == 50


@pytest.mark.parametrize("cls", ALL)
def test_max_memory_is_not_part_of_the_state(cls):
    a = cls(np.ones(M), 0.5, seed=0, popsize=POPSIZE)
    b = cls(np.ones(M), 0.5, seed=0, popsize=POPSIZE, max_memory=10 * limits.MEMORY_BYTES)
    run(a, sphere, iterations=2)
    run(b, sphere, iterations=2)
    assert "max_memory" not in a.options and "max_memory" not in b.options
    da, db = state_to_dict(a.get_state()), state_to_dict(b.get_state())
    assert da == db
    restored = cls.from_state(b.get_state())
    np.testing.assert_array_equal(restored.ask(), b.ask())


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("bad", [0, -1, math.nan, -math.inf, True, "4e9", [1e9]])
def test_bad_max_memory_is_refused(cls, bad):
    with pytest.raises(ValueError, match="max_memory"):
        cls(np.ones(M), 0.5, max_memory=bad)


# --- popsize must be an integer ---------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("bad", [True, False, 10.7, 10.0, "10", 1, 0, -5, np.float64(10.0), [10]])
def test_popsize_must_be_an_integer_of_at_least_two(cls, bad):
    with pytest.raises(ValueError, match="popsize") as info:
        cls(np.ones(M), 0.5, popsize=bad)
    assert repr(bad) in str(info.value)


@pytest.mark.parametrize("cls", ALL)
def test_numpy_integer_popsize_is_accepted(cls):
    opt = cls(np.ones(M), 0.5, popsize=np.int64(12), seed=0)
    assert opt.popsize == 12 and type(opt.popsize) is int
    assert opt.ask().shape == (12, M)


def test_cmaes_and_xnes_refuse_the_same_estimate():
    """The estimate depends on m and popsize only, so the three optimizers share one bound."""
    need = memory_estimate(M, 30)
    for cls in (XNES, CMAES):
        with pytest.raises(LimitError):
            cls(np.ones(M), 0.5, popsize=30, max_memory=need - 1)
