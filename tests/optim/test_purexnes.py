"""XNES against the short reference implementation ``dspolicy.optim.purexnes.xnes_minimize``.

Both implement the loop of docs/method.md, section 3.5 and draw the same
normal deviates in the same order, so with the same seed their trajectories
agree to round-off.  The reference itself is checked for its budget rule,
its outputs and convergence.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from optim_helpers import ellipsoid_hessian, quadratic, rosenbrock, sphere

from dspolicy.optim import XNES, default_popsize
from dspolicy.optim.purexnes import xnes_minimize


def _xnes_like_reference(f, x0, sigma0, iterations, seed):
    opt = XNES(x0, sigma0, seed=seed, tolx=None, tolfun=None)
    means = []
    for _ in range(iterations):
        X = opt.ask()
        opt.tell(X, f(X))
        means.append(opt.mean)
    return opt, np.array(means).reshape(-1, len(x0))


@pytest.mark.parametrize("m, f, seed", [
    (5, quadratic(ellipsoid_hessian(5, 100.0)), 11),
    (2, rosenbrock, 0),
    (1, sphere, 3),
    (8, sphere, 5),
])
def test_xnes_matches_the_reference(m, f, seed):
    x0, sigma0 = np.linspace(0.2, 1.0, m), 0.7
    l = default_popsize(m)
    ref = xnes_minimize(lambda x: float(f(x)[0]), x0, sigma0, max_evals=150 * l, seed=seed)
    assert ref["evals"] == 150 * l and ref["means"].shape == (150, m)
    opt, means = _xnes_like_reference(f, x0, sigma0, 150, seed)
    np.testing.assert_allclose(means, ref["means"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(opt.mean, ref["mean"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(opt.B, ref["B"], rtol=0, atol=1e-10)
    assert opt.sigma == pytest.approx(ref["sigma"], rel=1e-10)
    assert opt.evals == ref["evals"]
    assert opt.result.fbest == pytest.approx(ref["fbest"], rel=1e-10)
    np.testing.assert_allclose(opt.result.xbest, ref["xbest"], rtol=0, atol=1e-10)
    # the trajectory moved: this is not a comparison of two idle runs
    assert np.abs(ref["means"][-1] - x0).max() > 0.1


def test_nan_counts_as_inf_in_both():
    """The third sample of every generation costs NaN (one per generation: no ties)."""
    calls = []

    def f_one(x):
        calls.append(1)
        return math.nan if len(calls) % 7 == 3 else float(np.sum(x ** 2))

    def f_rows(X):
        c = sphere(X)
        c[2] = np.nan
        return c

    x0, seed = np.array([0.6, -0.4, 0.3]), 2
    ref = xnes_minimize(f_one, x0, 0.3, max_evals=7 * 40, seed=seed)
    assert len(calls) == 280
    opt, means = _xnes_like_reference(f_rows, x0, 0.3, 40, seed)
    np.testing.assert_allclose(means, ref["means"], rtol=0, atol=1e-10)
    assert math.isfinite(ref["fbest"]) and opt.result.fbest == pytest.approx(ref["fbest"], rel=1e-10)
    # and NaN really is +inf, not a low cost: the same as telling +inf
    _, means_inf = _xnes_like_reference(lambda X: np.where(np.arange(len(X)) == 2, np.inf, sphere(X)),
                                            x0, 0.3, 40, seed)
    np.testing.assert_array_equal(means, means_inf)


def test_reference_budget_counts_whole_generations():
    calls = []

    def f(x):
        calls.append(x.copy())
        return float(np.sum(x ** 2))

    ref = xnes_minimize(f, np.ones(3), 0.5, max_evals=100, seed=0)      # l = 7: 14 generations, 98 evaluations
    assert ref["evals"] == 98 == len(calls) and ref["means"].shape == (14, 3)
    i = int(np.argmin([np.sum(x ** 2) for x in calls]))
    assert ref["fbest"] == np.sum(calls[i] ** 2)
    np.testing.assert_array_equal(ref["xbest"], calls[i])
    np.testing.assert_array_equal(ref["mean"], ref["means"][-1])
    assert np.linalg.det(ref["B"]) == pytest.approx(1.0, abs=1e-12)
    empty = xnes_minimize(f, np.ones(3), 0.5, max_evals=6, seed=0)      # less than one generation
    assert empty["evals"] == 0 and empty["xbest"] is None and empty["means"].shape == (0, 3)
    np.testing.assert_array_equal(empty["mean"], np.ones(3))


def test_reference_solves_the_sphere():
    ref = xnes_minimize(lambda x: float(np.sum(x ** 2)), np.ones(4), 0.5, max_evals=4000, seed=1)
    assert ref["fbest"] < 1e-10 and np.abs(ref["mean"]).max() < 1e-5
