"""What a running sweep job tells its sweep: the updates it has done, and whether it should stop.

A job of :class:`dspolicy._engine.Engine` (a compare or suite run, say)
calls :func:`job_update` after each of its updates.  Outside a sweep the
call does nothing.  Inside one, what happens depends on where the job runs
(docs/cluster.md):

- inline, in the command's process: the engine's hook records the count
  for the progress line (:class:`dspolicy._engine.SweepStatus`);
- on a Dask worker (:func:`in_worker` runs the job there): the count goes to
  the command's process as a Dask event on the sweep's topic, at most every
  :data:`REPORT_EVERY` seconds per job (no shared file system needed; a Dask
  without worker events reports nothing, and the line shows jobs only); and
  a job whose future was cancelled (the command was interrupted, or it
  ended) raises :class:`JobCancelled` at its next update, instead of running
  on to its end.  Its checkpoint holds every update it finished.

This module imports nothing of dspolicy and Dask only in a worker.
"""

from __future__ import annotations

import threading
import time

__all__ = ["job_update", "running", "in_worker", "JobCancelled", "REPORT_EVERY"]

#: the least time in seconds between two reports of one job from a worker
REPORT_EVERY = 0.5

_CURRENT = threading.local()


class JobCancelled(Exception):
    """The sweep that runs this job cancelled it (on a worker); the job stops at its next update."""


def job_update(done, total):
    """Tell the sweep running this job that it has done ``done`` of its ``total`` updates (nothing outside one).

    Raises
    ------
    JobCancelled
        On a worker, when the job's future was cancelled.
    """
    hook = getattr(_CURRENT, "hook", None)
    if hook is not None:
        hook(int(done), int(total))


class running:
    """``with running(hook):`` -- :func:`job_update` calls ``hook(done, total)`` in this thread meanwhile."""

    def __init__(self, hook):
        self.hook = hook

    def __enter__(self):
        self.before, _CURRENT.hook = getattr(_CURRENT, "hook", None), self.hook
        return self

    def __exit__(self, *exc):
        _CURRENT.hook = self.before
        return False


def in_worker(fn, topic, key, *args):
    """``fn(*args)`` on a Dask worker, its :func:`job_update` calls reported on ``topic`` as ``[key, done, total]``."""
    with running(_WorkerHook(topic, key)):
        return fn(*args)


class _WorkerHook:
    """The :func:`job_update` hook of a job on a Dask worker: events to the sweep, and the cancel check."""

    def __init__(self, topic, key):
        self.topic, self.key, self.last = topic, key, None
        try:
            from distributed import get_worker
            from distributed.worker import thread_state

            self.worker, self.task = get_worker(), thread_state.key
            # the cancel check reads the worker's own books (no message to the scheduler); a Dask whose books
            # are laid out otherwise gets no check, and its jobs run to their end
            self.can_cancel = self._state() not in (None, "cancelled")
        except (ImportError, ValueError, AttributeError):
            self.worker, self.can_cancel = None, False

    def _state(self):
        try:
            ts = self.worker.state.tasks.get(self.task)
        except AttributeError:
            return None
        return None if ts is None else ts.state

    def __call__(self, done, total):
        if self.worker is None:
            return
        if self.can_cancel and self._state() in (None, "cancelled"):  # released or cancelled: nobody waits for it
            raise JobCancelled(f"job {self.key}: cancelled by its sweep after {done} of {total} updates")
        now = time.monotonic()
        if self.last is None or now - self.last >= REPORT_EVERY or done == total:
            self.last = now
            try:
                self.worker.log_event(self.topic, [self.key, done, total])
            except Exception:  # noqa: BLE001 - progress is a nicety: a failed report must not fail the job
                self.worker = None
