"""Shared helpers of the tests of ``dspolicy.improve`` (imported by them; not a test module).

- independent oracles: the stability condition (41) from ``np.linalg.eigvalsh(A + A^T)``, and
  the mixture weights from ``scipy.stats``;
- small hand-built models and policies (no fit);
- the built-in presets, fitted once per session (``functools.cache``);
- hypothesis strategies of random obstacles and of points near their corners, edges and faces.

This is a plain module rather than ``tests/improve/conftest.py``: a second ``conftest.py``
below ``tests/`` would shadow the top-level one for every ``from conftest import ...``.
"""

from __future__ import annotations

import copy
import functools
import itertools

import numpy as np
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from dspolicy import StableDS
from dspolicy.improve.obstacles import Box, Bucket, Cylinder, Sphere

# --------------------------------------------------------------------------
# the oracle of condition (41)
# --------------------------------------------------------------------------


def lam_max(A):
    """``lambda_max(A + A^T)`` of each matrix (..., d, d) -> (...), by ``np.linalg.eigvalsh``."""
    A = np.asarray(A, float)
    return np.linalg.eigvalsh(A + np.swapaxes(A, -1, -2))[..., -1]


def oracle_stable(A, eps, rtol=1e-9):
    """Condition (41) per policy, A (P, K, d, d) -> bool (P,).

    ``lambda_max(A_k + A_k^T) <= -eps`` for every ``k``, up to a round-off tolerance
    ``rtol (1 + max |A|)``; non-finite matrices are unstable.
    """
    A = np.asarray(A, float)
    out = np.zeros(A.shape[0], dtype=bool)
    for p in range(A.shape[0]):
        if np.all(np.isfinite(A[p])):
            tol = rtol * (1.0 + np.max(np.abs(A[p])))
            out[p] = bool(np.all(lam_max(A[p]) <= -eps + tol))
    return out


def paper_A(theta, K, d):
    """The ``A_k`` of paper-mode parameter vectors, (P, m) -> (P, K, d, d) (row-major, by hand)."""
    theta = np.atleast_2d(np.asarray(theta, float))
    return theta[:, : K * d * d].reshape(theta.shape[0], K, d, d)


def bias_residual(model):
    """``max_k |b_k + A_k x_g|`` of a fitted model, computed here."""
    return float(np.max(np.abs(model.b_ + np.einsum("kij,j->ki", model.A_, model.attractor_))))


def sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def skew(A):
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def random_stable_A(rng, K, d, eps, margin=0.0, scale=1.0):
    """Random ``A_k`` with ``sym(A_k) <= -(eps/2 + margin) I`` and a random skew part."""
    L = scale * rng.standard_normal((K, d, d))
    W = scale * rng.standard_normal((K, d, d))
    return -(L @ np.swapaxes(L, 1, 2) + (0.5 * eps + margin) * np.eye(d)) + (W - np.swapaxes(W, 1, 2))


def mixture_weights(X, priors, means, covs):
    """``w_k(x) = pi_k N(x; mu_k, S_k) / sum_j ...`` with scipy's densities, (n, d) -> (n, K)."""
    X = np.atleast_2d(X)
    dens = np.stack([p * multivariate_normal(m, c).pdf(X).reshape(-1) for p, m, c in zip(priors, means, covs)],
                    axis=1)
    return dens / dens.sum(axis=1, keepdims=True)


# --------------------------------------------------------------------------
# hand-built models (no fit)
# --------------------------------------------------------------------------

GOAL2 = np.array([0.2, -0.1])


def hand_model(d=2, K=3, eps=1e-2, seed=0, goal=None):
    """A fitted-looking StableDS built from arrays: components spread from the goal to ~(1, 1)."""
    rng = np.random.default_rng(seed)
    goal = (GOAL2 if d == 2 else np.array([0.2, -0.1, 0.1])) if goal is None else np.asarray(goal, float)
    t = np.linspace(0.0, 1.0, K)
    means = goal + t[:, None] * (np.ones(d) - goal) + 0.05 * rng.standard_normal((K, d))
    covs = np.stack([(0.2 + 0.05 * k) * np.eye(d) for k in range(K)])
    A = random_stable_A(rng, K, d, eps, margin=0.5, scale=0.5)
    return StableDS.from_arrays(np.full(K, 1.0 / K), means, covs, A, goal, eps=eps)


def small_config(model_path, **task):
    """A cheap improvement task on a saved 2-D model: 2 starts, 1 via-point, 80 steps, popsize 6, raw costs."""
    doc = {
        "model": {"path": str(model_path)},
        "task": {"starts": [[1.0, 0.9], [0.9, -0.5]], "dt": 0.02, "n_steps": 80, "via_points": [[0.7, 0.6]],
                 "success": {"via_point_tol_abs": 0.05, "goal_tol_abs": 0.05}},
        "cost": {"terminal": 1.0, "via_point": 1.0, "acceleration": 1e-3, "velocity": 0.0, "control": 1e-6,
                 "normalize": False},
        "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.2, "popsize": 6, "updates": 8,
                      "seed": 0},
    }
    doc["task"].update(copy.deepcopy(task))
    return doc


# --------------------------------------------------------------------------
# the presets, fitted once per session
# --------------------------------------------------------------------------


@functools.cache
def preset_task(name):
    """``build_task(preset(name))``: the preset's model fitted once per test session."""
    from dspolicy.improve import build_task, preset

    return build_task(preset(name))


# --------------------------------------------------------------------------
# obstacles: random ones (hypothesis) and their kinks
# --------------------------------------------------------------------------

KINDS = ("sphere", "box", "cylinder", "bucket")


def feature_points(ob):
    """Points on the corners, edges, faces and axis of ``ob`` (where the sdf has kinks)."""
    d, c = ob.dim, ob.center
    if isinstance(ob, Box):
        return np.array([c + np.array(s) * ob.half_sizes for s in itertools.product((-1, 0, 1), repeat=d)])
    if isinstance(ob, Sphere) or (isinstance(ob, Cylinder) and d == 2):
        return np.array([c] + [c + s * ob.radius * e for e in np.eye(d) for s in (-1, 1)])
    if isinstance(ob, Cylinder):
        rhos, zs = [0.0, ob.radius], [0.0, 0.5 * ob.height, ob.height]
    else:
        r, w, h, b = ob.radius, ob.wall, ob.height, ob.bottom
        rhos, zs = [0.0, r, r + 0.5 * w, r + w], [0.0, 0.5 * b, b, 0.5 * (b + h), h]
    pts = []
    for rho, z in itertools.product(rhos, zs):
        if d == 2:
            pts += [c + [rho, z], c + [-rho, z]]
        else:
            pts += [c + [rho * np.cos(a), rho * np.sin(a), z] for a in (0.0, 2.0)]
    return np.array(pts)


def make_obstacle(kind, d, center, s):
    """An obstacle of ``kind`` from a center (d,) and four positive size draws ``s``."""
    if kind == "sphere":
        return Sphere(center, s[0])
    if kind == "box":
        return Box(center, s[:d])
    if kind == "cylinder":
        return Cylinder(center, s[0], s[1])
    return Bucket(center, s[0], s[1] + s[3], wall=s[2], bottom=s[3])  # bottom < height


sizes = st.lists(st.floats(1e-3, 2.0), min_size=4, max_size=4)
coords = st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3)
unit = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


def direction(v, d):
    """The first ``d`` entries of ``v``, normalised (``e_0`` if they are ~0)."""
    v = np.asarray(v[:d], float)
    n = np.linalg.norm(v)
    return v / n if n > 1e-6 else np.eye(d)[0]


@st.composite
def obstacles(draw, kind=None, d=None):
    """A random obstacle of ``kind`` (any) in dimension ``d`` (2 or 3), sizes 1e-3 .. 4."""
    kind = draw(st.sampled_from(KINDS)) if kind is None else kind
    d = draw(st.sampled_from([2, 3])) if d is None else d
    return make_obstacle(kind, d, np.array(draw(coords)[:d]), np.array(draw(sizes)))


@st.composite
def points_near(draw, ob):
    """A point at a random distance (1e-9 .. 3) from one of the obstacle's feature points."""
    feats = feature_points(ob)
    base = feats[draw(st.integers(0, len(feats) - 1))]
    return base + 10.0 ** draw(st.floats(-9.0, 0.5)) * direction(draw(unit), ob.dim)


@st.composite
def point_pairs(draw, ob):
    """``(x, y)``: ``x`` near a feature of ``ob``, ``y`` at a random distance (1e-9 .. 3) from it."""
    x = draw(points_near(ob))
    y = x + 10.0 ** draw(st.floats(-9.0, 0.5)) * direction(draw(unit), ob.dim)
    return x, y


class FitReached(Exception):
    """Raised by a patched ``StableDS.fit``: the config passed every check and the fit would start."""


def saved_hand_model(folder):
    """``hand_model(d=2, K=3)`` saved as ``folder/hand.json``; returns the path (a task's ``model.path``)."""
    path = folder / "hand.json"
    hand_model(d=2, K=3).save(path)
    return path
