"""Test functions and drivers shared by the tests of ``dspolicy.optim`` (not a test module)."""

from __future__ import annotations

import math

import numpy as np

from dspolicy.optim import CMAES, PIBB, XNES

#: the three optimizers, for the tests of the common contract
ALL = (XNES, CMAES, PIBB)


def sphere(X):
    X = np.atleast_2d(X)
    return np.sum(X ** 2, axis=1)


def rosenbrock(X):
    X = np.atleast_2d(X)
    return np.sum(100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2, axis=1)


def rotation(m, seed):
    """A random orthogonal matrix (QR of a Gaussian matrix, signs fixed)."""
    Q, R = np.linalg.qr(np.random.default_rng(seed).standard_normal((m, m)))
    return Q * np.sign(np.diag(R))


def ellipsoid_hessian(m, condition=100.0, rotated=True, seed=3):
    """``Q diag(condition^(i / (m - 1))) Q^T`` (``Q = I`` when not rotated)."""
    D = np.diag(condition ** (np.arange(m) / (m - 1)))
    if not rotated:
        return D
    Q = rotation(m, seed)
    return Q @ D @ Q.T


def quadratic(H):
    """``f(x) = x^T H x / 2`` on rows."""
    def f(X):
        X = np.atleast_2d(X)
        return 0.5 * np.einsum("ij,jk,ik->i", X, H, X)
    return f


BOX = (-1.0, 1.0)


def box_repair(X):
    return np.clip(X, *BOX)


def shifted_sphere(X):
    """Sphere around (2, ..., 2), outside the box: the box optimum is the corner (1, ..., 1)."""
    return sphere(np.atleast_2d(X) - 2.0)


def ball_repair(X):
    return X / np.maximum(1.0, np.linalg.norm(X, axis=-1, keepdims=True))


def run(opt, f, iterations=None, repair=None):
    """Drive ``opt`` until it stops (or for a number of iterations)."""
    k = 0
    while not opt.stop() and (iterations is None or k < iterations):
        X = opt.ask()
        if repair is not None:
            X = repair(X)
        opt.tell(X, f(X))
        k += 1
    return opt


def evals_to_target(cls, f, x0, sigma0, target, budget, seed):
    opt = cls(x0, sigma0, seed=seed, ftarget=target, max_evals=budget, tolx=None, tolfun=None)
    run(opt, f)
    return opt.evals if opt.result.fbest <= target else math.inf


def history_run(opt, n, f=sphere, rng_seed=0):
    """Run ``n`` iterations with repairs, mean assignments and NaN costs mixed in.

    The choices depend only on ``rng_seed`` and ``opt.iterations``, so two
    optimizers in the same state make the same choices.  Returns the asked
    populations.
    """
    rng = np.random.default_rng(rng_seed + opt.iterations)
    asked = []
    for _ in range(n):
        X = opt.ask()
        asked.append(X.copy())
        Xt = np.clip(X, -1.5, 1.5) if rng.random() < 0.5 else X
        c = f(Xt)
        if rng.random() < 0.3:
            c[rng.integers(len(c))] = np.nan
        opt.tell(Xt, c)
        if rng.random() < 0.3:
            opt.mean = np.clip(opt.mean, -0.9, 0.9)
    return asked


def generator_from(rng_state):
    """A fresh ``np.random.Generator`` in the state ``rng_state`` (a bit generator's ``state`` dict)."""
    bitgen = getattr(np.random, rng_state["bit_generator"])()
    bitgen.state = rng_state
    return np.random.Generator(bitgen)
