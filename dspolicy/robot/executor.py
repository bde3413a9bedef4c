"""What the arm's executors share: one simulator, built on first use, and an engine that may run their work.

An executor of the high level (:class:`~dspolicy.robot.rollouts.ArmExecutor` for the DS tasks,
:class:`~dspolicy.robot.tracking.TrackingExecutor` for the stiffness task) turns a population into a list of
independent rollouts and runs them with :meth:`SimExecutor.map`: inline, one after the other on its own
:class:`PandaSim`; on an engine, cut into chunks, each a job on a worker's cached simulator
(:meth:`dspolicy._engine.Engine.map_sim`, docs/cluster.md).  Each rollout resets the simulator, so the results
are the same, bit for bit, whatever the engine.
"""

from __future__ import annotations

import functools

import numpy as np

from .._engine import Engine
from .panda import PandaSim

__all__ = ["SimExecutor", "rows"]


def rows(flat, n_starts):
    """A flat list of P x S results (sample-major) as a list (P) of lists (S)."""
    return [flat[i:i + n_starts] for i in range(0, len(flat), n_starts)]


class SimExecutor:
    """The simulator and the engine of an arm executor.

    Parameters
    ----------
    base : array (3,)
        The robot base (world coordinates, on the table).
    scene : {"bucket", "empty"}
    engine : dspolicy._engine.Engine or None
        Where the rollouts run: None (or an inline engine) on this executor's own sim; else in chunks on the
        engine's workers, each building its :class:`PandaSim` once.  Started and closed by its owner (one per
        run, not per update); it may be set after construction.
    """

    def __init__(self, base, scene, engine=None):
        self.base = np.asarray(base, float)
        self.scene = scene
        if engine is not None and not isinstance(engine, Engine):
            raise ValueError(f"engine must be a dspolicy._engine.Engine or None, got {engine!r}")
        self.engine = engine
        self._sim = None
        #: rollouts executed so far, and their wall time (s)
        self.n_rollouts, self.wall = 0, 0.0

    @property
    def sim(self):
        """This process's :class:`PandaSim`, built on first use."""
        if self._sim is None:
            self._sim = self.build()
        return self._sim

    @property
    def sim_key(self):
        """What a worker's cached simulator is: the kind, the scene and the base (:func:`worker_cache`)."""
        return ("panda", self.scene, tuple(float(v) for v in self.base))

    @property
    def build(self):
        """A picklable ``build()`` -> this executor's :class:`PandaSim` (sent to the workers)."""
        return functools.partial(PandaSim, self.scene, base=tuple(float(v) for v in self.base))

    def world(self, points):
        """Points (n, d) of the task's coordinates in the world's (n, 3): the same points here (a 3-D task's
        coordinates are the world's); the stiffness task's plane maps them in its executor."""
        return np.asarray(points, float).reshape(-1, 3)

    def first_unreachable(self, points):
        """``(i, why)`` for the first of ``points`` (the task's coordinates) that the tool cannot reach pointing
        down (:meth:`PandaSim.ik` on this process's sim), or None.  For a check before any work: a start out of
        reach is then found before the fit, not by a worker in the middle of a run."""
        for i, x in enumerate(self.world(points)):
            try:
                self.sim.ik(x)
            except ValueError as exc:
                return i, str(exc)
        return None

    def map(self, fn, items, **kw):
        """``fn(sim, items, **kw)``: a list, one result per item, in order; on the engine's workers in chunks
        when there is one, and counted (:attr:`n_rollouts`, :attr:`wall`)."""
        if self.engine is None or self.engine.inline:
            out = fn(self.sim, list(items), **kw)
        else:
            out = self.engine.map_sim(fn, items, key=self.sim_key, build=self.build, **kw)
        self.n_rollouts += len(out)
        self.wall += sum(o["wall"] for o in out)
        return out
