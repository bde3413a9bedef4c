"""Shared fixtures: fitted models reused across test modules.

JAX compiles every new (objective, K, n, d) combination, which costs a few
seconds each, so fitted models are session-scoped and small fits share the
same data shapes wherever possible.
"""

from __future__ import annotations

import functools
import os

import pytest

# headless rendering (software EGL) for every test that renders, whichever module imports MuJoCo first
os.environ.setdefault("MUJOCO_GL", "egl")

from jax import monitoring

from dspolicy import GMRDS, StableDS
from dspolicy.data import load_lasa, make_synthetic

#: LASA shape used by the model-level tests, and how it is reduced.
LASA_SHAPE = "Sine"
LASA_SUBSAMPLE = 2
LASA_DEMOS = (0, 1, 2, 3)
LASA_K = 5

#: Settings of the small constrained fits (shared, so that JAX compiles once
#: per (objective, d)).
SMALL_K = 3
SMALL_MAX_ITER = 30
SMALL_EPS = 1e-2


def small_synthetic(d):
    """A small synthetic data set in dimension ``d`` (3 demos x 60 steps)."""
    return make_synthetic(n_demos=3, n_steps=60, d=d, seed=1)


@functools.cache
def _small_stable_fit(d, objective, n_components):
    demos = small_synthetic(d)
    est = StableDS(n_components, objective=objective, eps=SMALL_EPS, n_restarts=1,
                   max_iter=SMALL_MAX_ITER, max_components=SMALL_K, random_state=0)
    fitted = est.fit(demos)
    assert fitted is est
    return est


@pytest.fixture(scope="session")
def small_stable_fit():
    """``factory(d, objective, n_components)`` -> a cached fitted StableDS on small synthetic data."""
    return _small_stable_fit


@pytest.fixture(scope="session")
def lasa_demos():
    """Sine, every 2nd sample, first 4 demos (4 x 500 x 2)."""
    return load_lasa(LASA_SHAPE).subsample(LASA_SUBSAMPLE).select(list(LASA_DEMOS))


@pytest.fixture(scope="session")
def stable_lasa(lasa_demos):
    return StableDS(LASA_K, max_iter=60, random_state=0).fit(lasa_demos)


@pytest.fixture(scope="session")
def gmr_lasa(lasa_demos):
    return GMRDS(LASA_K, random_state=0).fit(lasa_demos)


@pytest.fixture(scope="session")
def synth3_demos():
    return small_synthetic(3)


@pytest.fixture(scope="session")
def stable_synth3(small_stable_fit):
    """StableDS (mse, K=3, eps=1e-2) fitted on ``make_synthetic(d=3)`` data."""
    return small_stable_fit(3, "mse", SMALL_K)


def _compile_events(fn):
    """The names of JAX's compilation events (tracing, lowering, XLA) while ``fn()`` runs."""
    events = []

    def listen(name, secs, **kw):
        if name.startswith("/jax/core/compile/"):
            events.append(name)

    monitoring.register_event_duration_secs_listener(listen)
    try:
        fn()
    finally:
        unregister = getattr(monitoring, "unregister_event_duration_listener", None)
        if unregister is not None:
            unregister(listen)
        else:  # older JAX
            from jax._src import monitoring as _m
            _m._unregister_event_duration_listener_by_callback(listen)
    return events


@pytest.fixture
def compile_events():
    """``compile_events(fn)``: the names of JAX's compilation events (its own monitoring) while ``fn()`` runs."""
    return _compile_events
