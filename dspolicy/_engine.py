"""The engine of sweeps: independent jobs run inline, on a local Dask cluster, or on a running cluster.

One code path from a laptop to a cluster (docs/cluster.md):

- ``jobs=1`` without a scheduler: the jobs run one after another in this
  process, in their order.  Dask is not needed (nor imported).
- ``jobs=N``: a ``distributed.LocalCluster`` of N worker processes with one
  thread each and no dashboard, started for the sweep and closed after it.
- ``scheduler="tcp://host:8786"``: the workers of a Dask scheduler that is
  already running (Slurm through dask-jobqueue, Kubernetes, ``dask
  scheduler`` / ``dask worker`` by hand).  A scheduler that does not answer
  within ``connect_timeout`` seconds is an :class:`EngineError`.

A job is a module-level function and its arguments; it must be a pure
function of them (seeds come from the job's identity, never from the order
in which jobs finish), so that every engine returns the same results, bit
for bit.  The results come back to this process, keyed by the job's key;
the callbacks run here too, as each job finishes.

Threads.  Each worker runs one job at a time, and its numerical libraries
are held to one thread (:data:`THREAD_ENV`, set in the environment of a
local worker before it starts, that is, before it imports JAX: XLA reads
``XLA_FLAGS`` once, when its CPU backend starts), so that N workers do not
fight over the cores.  Workers started elsewhere take their environment
from whoever starts them (docs/cluster.md).

Threads, measured (docs/cluster.md): :data:`THREAD_ENV` alone does not hold
XLA to one thread (its CPU runtime still runs a kernel on a pool as large as
the CPUs the process may use, and dispatches it from another thread); so a
local worker is also pinned to one CPU of those the command may use, before
it runs a job, so before XLA sizes its pool: worker ``i`` to the ``i``-th of
the CPUs that were the most idle as the cluster started (:mod:`dspolicy._pinning`).

Progress and cancelling.  A job reports its updates with
:func:`dspolicy._jobs.job_update`; the counts reach :class:`SweepStatus`
(inline directly, from workers as Dask events).  Cancelled futures (Ctrl-C,
or the sweep's end) stop their running jobs at their next update.  Ctrl-C on a
terminal reaches every process of the foreground group, the local workers
too: they ignore it (:func:`dask_setup`, their preload hook), so that the
command alone handles it, cancels the jobs and closes the cluster, instead of
each worker dying with a traceback of its own.

Starting in the background.  ``start(wait=False)`` starts a local cluster in a
thread and returns at once, so that the command does its own work meanwhile
(``compare`` fits its task); the first :meth:`Engine.run` waits for it.  While
the nanny spawns the workers it sets :data:`THREAD_ENV` in this process's
environment (and puts it back after), so this process's XLA is started first,
with its own flags.

Forking the workers.  On Linux a local cluster's workers are forked from a
fork server (``multiprocessing``'s ``forkserver``) that has imported Dask and
dspolicy once (:data:`WORKER_PRELOAD`), not started and imported one by one:
on 2 cores their imports competed with the command's own work (measured in
docs/cluster.md).  JAX is imported there but not started, so each worker's XLA
still starts in the worker, with :data:`THREAD_ENV` (Dask's nanny sets it in
the worker too).  The server starts with the first local cluster of the
process, with its imports; a later cluster forks its workers from the same
server, and a dead worker's replacement is spawned, as elsewhere.

Per-worker state.  :func:`worker_cache` builds an object once per worker
process (a simulator, a compiled model) and hands the same object to every
later job on that worker.

A worker that dies: the scheduler runs its job again on another worker (a
job resumes from its checkpoint); after ``distributed.scheduler.allowed-failures``
deaths of the same job the sweep stops with an :class:`EngineError`.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
import uuid

from . import _jobs
from ._pinning import idle_cpus, worker_env
from .exceptions import DSPolicyError

__all__ = ["Engine", "EngineError", "SweepStatus", "worker_cache", "sim_job", "split_chunks", "THREAD_ENV",
           "WORKER_PRELOAD", "INSTALL_HINT"]

logger = logging.getLogger(__name__)

#: the environment of a local worker: one thread for XLA's CPU backend (its Eigen pool and its
#: intra-op pool) and for the BLAS / OpenMP libraries under NumPy and SciPy
THREAD_ENV = {
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}

#: what the fork server of a local cluster imports before it forks the workers (see the module's docstring)
WORKER_PRELOAD = ("distributed", "dspolicy._engine", "dspolicy.improve")

#: a local cluster: one thread a worker, no dashboard; the HTTP server on a free port (8787 may be another cluster's,
#: and Dask warns); the preload hooks (``dask_setup``): one CPU a worker, and the workers leave Ctrl-C to the command
LOCAL_CLUSTER = {"threads_per_worker": 1, "processes": True, "dashboard_address": None, "silence_logs": logging.ERROR,
                 "scheduler_kwargs": {"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                 "preload": ["dspolicy._pinning", "dspolicy._engine"]}

INSTALL_HINT = "parallel jobs need Dask: pip install 'dspolicy[cluster]' (or run with --jobs 1)"

_CACHE = {}


class EngineError(DSPolicyError):
    """The engine cannot run the sweep: Dask missing, no scheduler, a job that killed its workers."""


def worker_cache(key, build):
    """The object ``build()`` returns, built once per worker process and kept for its later jobs.

    Parameters
    ----------
    key : hashable
        What the object is (e.g. ``("panda", scene_hash)``); another key builds another object.
    build : callable
        ``build()`` -> the object; called on the first request of ``key`` in this process.

    Examples
    --------
    >>> calls = []
    >>> a = worker_cache(("doctest", 1), lambda: calls.append(1) or [0])
    >>> b = worker_cache(("doctest", 1), lambda: calls.append(1) or [0])
    >>> a is b, calls
    (True, [1])
    """
    try:
        return _CACHE[key]
    except KeyError:
        obj = _CACHE[key] = build()
        return obj


def sim_job(key, build, fn, chunk, kw):
    """One chunk of rollouts on this worker's simulator: ``fn(worker_cache(key, build), chunk, **kw)``.

    The job of :meth:`Engine.map_sim`, a module-level function so that a
    worker imports it by name.  The simulator is built once per worker
    process and key; ``fn`` must reset it before each rollout, so that a
    rollout's result does not depend on the rollouts the worker ran before it.
    """
    return fn(worker_cache(key, build), chunk, **kw)


def split_chunks(items, n):
    """``items`` cut into at most ``n`` contiguous chunks of sizes that differ by at most one, in order.

    Examples
    --------
    >>> split_chunks(list(range(7)), 3)
    [[0, 1, 2], [3, 4], [5, 6]]
    >>> split_chunks([1], 4)
    [[1]]
    """
    items = list(items)
    n = max(1, min(int(n), len(items)))
    q, r = divmod(len(items), n)
    bounds = [i * q + min(i, r) for i in range(n + 1)]
    return [items[a:b] for a, b in zip(bounds, bounds[1:]) if b > a]


class SweepStatus:
    """What a sweep's progress display shows: jobs done, running, still to do, and the ETA.

    ``done`` counts the jobs finished in this sweep; ``reused`` the jobs found
    finished before it (not run again, not counted in the ETA).
    """

    def __init__(self, total, workers, reused=0):
        self.total, self.workers, self.reused = int(total), int(workers), int(reused)
        self.done = 0
        self.t0 = time.perf_counter()
        #: key -> (updates done, updates in all) of the running jobs that reported (dspolicy._jobs.job_update)
        self.updates = {}

    @property
    def running_updates(self):
        """``(done, total)``: the updates of the running jobs that reported, summed; ``(0, 0)`` if none did."""
        counts = list(self.updates.values())  # a copy: a Dask event may add one meanwhile
        return sum(c[0] for c in counts), sum(c[1] for c in counts)

    @property
    def left(self):
        return self.total - self.reused - self.done

    @property
    def running(self):
        return min(self.left, self.workers)

    @property
    def elapsed(self):
        return time.perf_counter() - self.t0

    @property
    def eta(self):
        """Seconds to the end, from the mean time per job so far, the running jobs counted by their updates done
        (None until a twentieth of a job is done: the first updates also pay for the start and the compiles)."""
        work = self.done + sum(d / t for d, t in list(self.updates.values()) if t > 0)
        if work < 0.05:
            return None
        return self.elapsed / work * max(0.0, self.total - self.reused - work)


class Engine:
    """Where a sweep's jobs run (see the module's docstring).

    Parameters
    ----------
    jobs : int
        Local worker processes; 1 runs the jobs inline.  Ignored with ``scheduler``.
    scheduler : str or None
        The address of a running Dask scheduler.
    connect_timeout : float
        Seconds to wait for ``scheduler`` to answer.
    cluster : bool
        A local cluster even for ``jobs=1`` (one worker process): the same engine as ``jobs=N``, to
        measure 1 worker against N (benchmarks/).  Ignored with ``scheduler``.
    preload : sequence of str
        Modules the fork server imports for the jobs, besides :data:`WORKER_PRELOAD` (the first local cluster's).

    Use it as a context manager: the local cluster starts on entry and stops on exit.
    """

    def __init__(self, jobs=1, scheduler=None, *, connect_timeout=10.0, cluster=False, preload=()):
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise EngineError(f"jobs: must be an integer >= 1, got {jobs!r}")
        if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
            raise EngineError(f"scheduler: expected an address like tcp://host:8786, got {scheduler!r}")
        self.jobs, self.scheduler = jobs, None if scheduler is None else scheduler.strip()
        self.connect_timeout = float(connect_timeout)
        self.cluster = bool(cluster)
        self.preload = tuple(preload)
        self.client = self._cluster = None
        #: a local cluster's start under way in a thread (``start(wait=False)``), and what it ended with
        self._starting, self._started = None, {}

    @property
    def inline(self):
        """Whether the jobs run in this process."""
        return self.jobs == 1 and self.scheduler is None and not self.cluster

    # -- starting and stopping -------------------------------------------------------
    def check(self):
        """Refuse, before any work, an engine that needs Dask where Dask is not installed; returns ``self``."""
        if not self.inline:
            try:
                import dask.distributed  # noqa: F401
            except ImportError:
                raise EngineError(INSTALL_HINT) from None
        return self

    def __enter__(self):
        if self._starting is None:  # a start already under way (start(wait=False)) goes on in the background
            self.start()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def start(self, wait=True):
        """Start the local cluster or connect to the scheduler (nothing for an inline engine); returns ``self``.

        ``wait=False``: a local cluster starts in a background thread, so that the command can do its own
        work meanwhile (``compare`` fits its task: the 2 s of the workers' start are hidden behind the fit).
        The first :meth:`run` (or ``start()``) waits for it and raises what the start raised.  A scheduler
        is connected to at once either way (one that does not answer is found before any work).
        """
        if self._starting is not None:
            if wait:
                self._wait_started()
            return self
        if self.inline or self.client is not None:
            return self
        try:
            import dask
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise EngineError(INSTALL_HINT) from None
        if self.scheduler is None and not wait:
            jax = sys.modules.get("jax")
            if jax is not None:  # this process's XLA starts now, with its own flags, not with the workers'
                jax.devices()    # that the nanny sets in this process's environment around their spawn
            self._starting = threading.Thread(target=_start_in_thread, daemon=True, name="dspolicy-cluster-start",
                                              args=(self._started, self._start_local, dask, Client, LocalCluster))
            self._starting.start()
            return self
        if self.scheduler is not None:
            self.client = self._connect(Client)
            try:  # a scheduler without workers would leave every job waiting
                self.client.wait_for_workers(1, timeout=self.connect_timeout)
            except (OSError, TimeoutError) as exc:
                self.client.close()
                self.client = None
                raise EngineError(f"--scheduler: the Dask scheduler at {self.scheduler} has no worker after "
                                  f"{self.connect_timeout:g} s ({type(exc).__name__})") from None
            logger.info("connected to %s: %d workers", self.scheduler, self.workers)
            return self
        self._cluster, self.client = self._start_local(dask, Client, LocalCluster)
        logger.info("local Dask cluster: %d workers", self.jobs)
        return self

    def _start_local(self, dask, Client, LocalCluster):
        """A local cluster of :attr:`jobs` workers and its client: ``(cluster, client)``."""
        # the CPUs before the workers' start makes them busy; in the nanny's environment of each worker (and of
        # its replacement), and in this process's, where the nanny reads it, whatever this process had
        pinning = worker_env(idle_cpus(self.jobs))
        env = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **THREAD_ENV, **pinning}
        # the nanny sets the variables in this process around the spawn; ours are put back afterwards
        with _restored_environ(env), dask.config.set({"distributed.nanny.pre-spawn-environ": env,
                                                      **_fork_server(dask, self.preload)}):
            os.environ.update(pinning)
            cluster = LocalCluster(n_workers=self.jobs, **LOCAL_CLUSTER)
        try:
            client = Client(cluster)
            logger.debug("workers pinned to CPUs %s", pinning)
            return cluster, client
        except BaseException:
            cluster.close()
            raise

    def _wait_started(self):
        """Wait for the start of ``start(wait=False)``; raise its error, else take its cluster and client."""
        thread, self._starting = self._starting, None
        if thread is None:
            return
        thread.join()
        got, self._started = self._started, {}
        if "error" in got:
            raise got["error"]
        self._cluster, self.client = got["result"]
        logger.info("local Dask cluster: %d workers (started in %.1f s, in the background)", self.jobs,
                    got["seconds"])

    def _connect(self, Client):
        """A client of :attr:`scheduler`, within :attr:`connect_timeout` seconds of wall time.

        ``Client(timeout=)`` gives up when nothing answers, but not when a
        port accepts the connection and never speaks Dask's protocol; the
        connection is therefore made in a daemon thread, given a hard limit
        (the thread is left behind if it hangs; the command then exits).
        """
        box = {}

        def connect():
            try:
                box["client"] = Client(self.scheduler, timeout=self.connect_timeout)
            except Exception as exc:  # noqa: BLE001 - reported below, whatever it is
                box["error"] = exc

        thread = threading.Thread(target=connect, daemon=True, name="dspolicy-connect")
        thread.start()
        thread.join(self.connect_timeout + 2.0)
        if "client" in box:
            return box["client"]
        exc = box.get("error")
        why = "no answer" if exc is None else f"{type(exc).__name__}: {exc}"
        raise EngineError(f"--scheduler: no Dask scheduler answered at {self.scheduler} within "
                          f"{self.connect_timeout:g} s ({why})")

    def close(self):
        """Stop the local cluster, or disconnect from the scheduler (a start under way is waited for first)."""
        try:
            self._wait_started()
        except Exception as exc:  # noqa: BLE001 - nothing ran on it: the error is no longer anyone's
            logger.debug("the local cluster's start failed: %s", exc)
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        self.client = self._cluster = None

    @property
    def workers(self):
        """The jobs that can run at once: 1 inline, else the workers' threads."""
        if self.inline:
            return 1
        if self.client is None:  # not started, or starting in the background
            return self.jobs
        return max(1, sum(self.client.nthreads().values()))

    # -- running ---------------------------------------------------------------------
    def run(self, fn, items, *, shared=None, on_done=None, reused=0):
        """Run ``fn`` on every item; returns ``{key: result}`` in the order of ``items``.

        Parameters
        ----------
        fn : callable
            A module-level function (a worker imports it by name).
        items : sequence of (key, args)
            ``key`` (a string) names the job; ``args`` is a tuple.
        shared : object, optional
            Passed as ``fn``'s first argument to every job; sent once to each
            worker, not once per job (e.g. a fitted task).
        on_done : callable, optional
            ``on_done(key, result, status)`` in this process as each job ends
            (:class:`SweepStatus`); also ``on_done(None, None, status)``
            before the first job and, for the display, at most every
            :data:`dspolicy._jobs.REPORT_EVERY` seconds while the running jobs
            report their updates (:func:`dspolicy._jobs.job_update`).
        reused : int
            Jobs of the sweep found finished before it (for the display).

        Raises
        ------
        EngineError
            When a job's workers died too often; a job's own error is raised as it is.
        """
        items = list(items)
        if not self.inline and self.client is None:  # started here (or waited for), closed by close()
            self.start()
        status = SweepStatus(len(items) + reused, self.workers, reused)
        if on_done is not None:
            on_done(None, None, status)
        out = {}
        if self.inline:
            for key, args in items:
                with _jobs.running(_InlineHook(key, status, on_done)):
                    out[key] = fn(*args) if shared is None else fn(shared, *args)
                status.updates.pop(key, None)
                status.done += 1
                if on_done is not None:
                    on_done(key, out[key], status)
            return out
        return self._run_dask(fn, items, shared, on_done, status, out)

    def map_sim(self, fn, items, *, key, build, chunks=None, **kw):
        """``fn(sim, chunk, **kw)`` over ``items`` cut into chunks, each a job on a worker's cached simulator.

        Parameters
        ----------
        fn : callable
            A module-level function ``fn(sim, chunk, **kw)`` -> a list, one result per item of ``chunk``
            (e.g. :func:`dspolicy.robot.rollouts.rollout_chunk`).
        items : sequence
            The work, e.g. the (model, start) pairs of a population, P x S.
        key : hashable
            What the simulator is (:func:`worker_cache`): its kind, scene, base, ...
        build : callable
            ``build()`` -> the simulator; a picklable module-level callable (a class, a
            ``functools.partial``), called once per worker process and key.
        chunks : int or None
            How many jobs; default twice the workers (a rollout that stops early makes its
            chunk shorter).  The split is :func:`split_chunks`, a function of the items alone.
        kw
            Passed to ``fn``.

        Returns
        -------
        list
            The results of the items, in their order, whatever the engine and the order in which
            the chunks finished.  Inline, one chunk runs in this process (on this process's cached
            simulator).
        """
        items = list(items)
        if not items:
            return []
        if self.inline:
            return list(sim_job(key, build, fn, items, kw))
        n = 2 * self.workers if chunks is None else int(chunks)
        parts = split_chunks(items, n)
        done = self.run(sim_job, [(f"chunk{i}", (key, build, fn, part, kw)) for i, part in enumerate(parts)])
        out = [r for i in range(len(parts)) for r in done[f"chunk{i}"]]
        if len(out) != len(items):
            raise EngineError(f"map_sim: {fn.__name__} returned {len(out)} results for {len(items)} items")
        return out

    def _run_dask(self, fn, items, shared, on_done, status, out):
        from dask.distributed import as_completed

        try:
            from distributed.scheduler import KilledWorker
        except ImportError:  # pragma: no cover - older layouts
            KilledWorker = RuntimeError
        token = uuid.uuid4().hex[:8]
        topic = f"dspolicy-{token}"  # the running jobs' updates (dspolicy._jobs), as Dask events

        def on_event(event):
            key, done, total = event[1][:3]
            if key not in out:
                status.updates[key] = (done, total)

        try:
            self.client.subscribe_topic(topic, on_event)
        except AttributeError:  # pragma: no cover - a Dask without events: the line shows jobs only
            pass
        head = () if shared is None else (self.client.scatter(shared, broadcast=True, hash=False),)
        futures = {self.client.submit(_jobs.in_worker, fn, topic, key, *head, *args, key=f"{key}-{token}",
                                      pure=False): key
                   for key, args in items}
        order = {key: i for i, (key, _) in enumerate(items)}
        try:
            ac = as_completed(list(futures))
            while not ac.is_empty():
                batch = ac.next_batch(block=False) or _next_within(ac, _jobs.REPORT_EVERY)
                if not batch:  # no job ended: redraw the line with the updates reported meanwhile
                    if on_done is not None and status.updates:
                        on_done(None, None, status)
                    continue
                for fut in sorted(batch, key=lambda f: order[futures[f]]):
                    key = futures[fut]
                    try:
                        out[key] = fut.result()
                    except KilledWorker as exc:
                        raise EngineError(f"job {key}: its worker died while running it, too often to try again "
                                          f"({exc}); the finished jobs and the checkpoints are kept: run the same "
                                          f"command again to continue") from None
                    status.updates.pop(key, None)
                    status.done += 1
                    if on_done is not None:
                        on_done(key, out[key], status)
        finally:  # also on Ctrl-C: a cancelled job stops at its next update (dspolicy._jobs)
            pending = [f for f in futures if not f.done()]
            if pending:
                self.client.cancel(pending)
            try:
                self.client.unsubscribe_topic(topic)
            except (AttributeError, ValueError):  # pragma: no cover
                pass
        return {key: out[key] for key, _ in items}


@contextlib.contextmanager
def _restored_environ(keys):
    """``with _restored_environ(keys):`` -- this process's environment variables ``keys`` as they were, after."""
    before = {k: os.environ.get(k) for k in keys}
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _fork_server(dask, preload=()):
    """The Dask config that forks a local cluster's workers from a fork server importing :data:`WORKER_PRELOAD`
    and ``preload``; ``{}`` (spawned workers, Dask's default) where there is none: not Linux, or a Dask without
    ``get_mp_context``."""
    if not sys.platform.startswith("linux") or "forkserver" not in multiprocessing.get_all_start_methods():
        return {}
    try:
        from distributed.utils import get_mp_context
    except ImportError:  # pragma: no cover - another layout of Dask
        return {}
    key = "distributed.worker.multiprocessing-method"
    with dask.config.set({key: "forkserver"}):
        get_mp_context().set_forkserver_preload([*WORKER_PRELOAD, *preload])  # after Dask's own: replaced
    return {key: "forkserver"}


def dask_setup(worker):
    """Dask's preload hook of a local worker of the engine: ignore SIGINT (the module's docstring, "Progress
    and cancelling"); the command's process cancels the jobs and stops the worker."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _start_in_thread(box, start, *args):
    """The thread of ``Engine.start(wait=False)``: ``start(*args)`` into ``box`` (``"result"`` or ``"error"``)."""
    t0 = time.perf_counter()
    try:
        box["result"] = start(*args)
    except BaseException as exc:  # noqa: BLE001 - raised in the command's thread, by Engine._wait_started
        box["error"] = exc
    box["seconds"] = time.perf_counter() - t0


def _next_within(ac, seconds):
    """The futures of ``as_completed`` ``ac`` that end within ``seconds`` (at least one if any does), else []."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if ac.has_ready():
            return ac.next_batch(block=False)
        time.sleep(0.05)
    return []


class _InlineHook:
    """The :func:`dspolicy._jobs.job_update` hook of an inline job: its count for the line, redrawn at most every
    :data:`dspolicy._jobs.REPORT_EVERY` seconds."""

    def __init__(self, key, status, on_done):
        self.key, self.status, self.on_done, self.last = key, status, on_done, time.monotonic()

    def __call__(self, done, total):
        self.status.updates[self.key] = (done, total)
        now = time.monotonic()
        if self.on_done is not None and now - self.last >= _jobs.REPORT_EVERY:
            self.last = now
            self.on_done(None, None, self.status)
