"""One CPU per local worker: which CPUs, and the pinning itself (docs/cluster.md, "Workers").

XLA sizes its CPU thread pool by the CPUs a process may use when its backend
starts, so a worker held to one thread by :data:`dspolicy._engine.THREAD_ENV`
is also pinned to one CPU, before its first job, by Dask's preload hook
(:func:`dask_setup`): worker ``i`` (its name) to the ``i``-th of the CPUs the
engine chose for its cluster, the most idle just before the cluster started
(:func:`idle_cpus`), so that two commands on one machine do not both put
their workers on CPUs 0 .. N-1.  The engine hands them to the workers in
their environment (:data:`CPUS_ENV`, :func:`worker_env`), so that a worker
that replaces a dead one gets its predecessor's CPU, not the ``i``-th of all
(another worker's, perhaps).  Without them (none measured), worker ``i`` gets
the ``i``-th CPU the command may use.

Where the platform cannot pin (no ``os.sched_setaffinity``), nothing is
pinned and the thread limits alone apply.  Pinning does not change results.
"""

from __future__ import annotations

import logging
import os
import time

__all__ = ["CPUS_ENV", "pin_to_one_cpu", "dask_setup", "idle_cpus", "worker_env", "cpu_times"]

logger = logging.getLogger(__name__)

#: the environment variable that gives a local worker its cluster's CPUs (``"2,3"``; empty: those it may use)
CPUS_ENV = "DSPOLICY_WORKER_CPUS"


def allowed_cpus():
    """The CPUs this process may use, in order; None where the platform cannot tell."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None


def pin_to_one_cpu(index, cpus=None):
    """Pin every thread of this process to one CPU: the ``index``-th (modulo their number) of ``cpus``, by
    default of those it may use.

    Returns the CPU, or None where the platform cannot.  XLA sizes its CPU thread pool by the CPUs the process
    may use when its backend starts, so this must run before the first computation.
    """
    allowed = allowed_cpus()
    if allowed is None:
        return None
    cpus = allowed if not cpus else list(cpus)
    cpu = cpus[int(index) % len(cpus)]
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else [0]:
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except OSError:  # a thread that has just ended
            pass
    return cpu


def dask_setup(worker):
    """Dask's preload hook: a local worker of the engine (started with ``preload=["dspolicy._pinning"]``)
    pins itself to one CPU, by its name ``0 .. N-1``, of those in :data:`CPUS_ENV` (:func:`pin_to_one_cpu`)."""
    try:
        index = int(worker.name)
    except (TypeError, ValueError):
        return
    try:
        cpus = [int(c) for c in os.environ.get(CPUS_ENV, "").split(",") if c.strip()]
    except ValueError:
        cpus = None
    cpu = pin_to_one_cpu(index, cpus)
    logger.debug("worker %s pinned to CPU %s", worker.name, cpu)


def worker_env(cpus):
    """The environment that hands a cluster's workers ``cpus`` (:data:`CPUS_ENV`; None: those they may use)."""
    return {CPUS_ENV: ",".join(str(int(c)) for c in cpus or ())}


def cpu_times():
    """``{cpu: (idle, total)}`` clock ticks since boot, from ``/proc/stat`` (idle includes I/O wait); ``{}``
    where there is none."""
    out = {}
    try:
        with open("/proc/stat") as fh:
            for line in fh:
                name, *values = line.split()
                if name.startswith("cpu") and name[3:].isdigit():
                    v = [int(x) for x in values[:8]]
                    out[int(name[3:])] = (v[3] + v[4], sum(v))
    except (OSError, ValueError, IndexError):
        return {}
    return out


def idle_cpus(n, window=0.1):
    """The ``n`` CPUs of those this process may use that were the most idle over the next ``window`` seconds
    (``/proc/stat``), in the order of their numbers; ties keep the lower numbers.

    Returns all of them for ``n`` at least their number, and None where the platform cannot tell (no affinity,
    no ``/proc/stat``).
    """
    allowed = allowed_cpus()
    if allowed is None:
        return None
    if n >= len(allowed):
        return allowed
    before = cpu_times()
    time.sleep(window)
    after = cpu_times()
    if not before or not after:
        return None
    idle = {c: (after[c][0] - before[c][0]) / max(1, after[c][1] - before[c][1])
            for c in allowed if c in before and c in after}
    return sorted(sorted(allowed, key=lambda c: -idle.get(c, 0.0))[:n])  # stable: ties keep the lower numbers
