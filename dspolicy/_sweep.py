"""What the sweeps of the command line share: ``--jobs`` / ``--scheduler``, the progress line, ``compare``.

``compare``, ``suite`` and ``benchmark lasa`` run their independent jobs on
one :class:`dspolicy._engine.Engine` (docs/cluster.md).  Their progress is
one line in this process: jobs done, running, the ETA.  ``improve`` runs the
arm's rollouts of each update on one (:func:`arm_engine`).
"""

from __future__ import annotations

import logging
import os

from ._cliutil import ArgumentError, LiveLine, check_number, fit_line, wrap_parts
from ._engine import Engine
from ._io import write_json
from ._rundir import RunDir
from .improve import compare
from .improve.suite import plural

__all__ = ["add_engine_args", "make_engine", "scheduler_of", "arm_engine", "SweepLine", "run_compare", "COMPARE_FILES",
           "SCHEDULER_ENV"]

logger = logging.getLogger("dspolicy.cli")

COMPARE_FILES = ("compare.json", "compare.png")
#: the environment variable that gives --scheduler its default
SCHEDULER_ENV = "DSPOLICY_SCHEDULER"


def add_engine_args(p, what="jobs"):
    """``--jobs`` and ``--scheduler`` of a sweep command."""
    p.add_argument("--jobs", type=int, default=None,
                   help=f"{what} run at once on a local Dask cluster of this many worker processes; 1 runs "
                        f"them here, one after another (default: 1, or the scheduler of the config or "
                        f"${SCHEDULER_ENV} when one is set)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help=f"run the {what} on the workers of a running Dask scheduler, e.g. tcp://host:8786 "
                        f"(default: the config's run.scheduler, else ${SCHEDULER_ENV}, else none)")


def scheduler_of(args, configured=None, env=True):
    """The scheduler a sweep uses: ``--scheduler``, else the config's ``run.scheduler``, else $DSPOLICY_SCHEDULER.

    The most specific wins: the command line names this command, the config
    this task, the environment the whole session.  An explicit ``--jobs N``
    (1 included: run here) wins over a scheduler of the config or the
    environment; with ``--scheduler``, ``--jobs`` above 1 is refused
    (:func:`make_engine`).  ``env=False``: the environment is not read.  Returns None for none.
    """
    if args.scheduler is not None:
        return args.scheduler
    if args.jobs is not None:
        return None
    return configured or (os.environ.get(SCHEDULER_ENV) if env else None) or None


def make_engine(args, configured=None, env=True, entries=()):
    """The engine of ``--jobs`` / ``--scheduler`` (not started); checks the flags first.

    ``configured``: the config's ``run.scheduler`` (None: none); ``env``: whether $DSPOLICY_SCHEDULER counts;
    see :func:`scheduler_of`.  ``entries``: the sweep's optimizers (:func:`~dspolicy.improve.parse_entries`);
    local workers of CMA-ES jobs get pycma from their fork server (:class:`~dspolicy._engine.Engine`'s ``preload``).
    """
    check_number("--jobs", args.jobs, low=1, high=max(1, os.cpu_count() or 1), integer=True)
    jobs = 1 if args.jobs is None else args.jobs
    if args.scheduler is not None and jobs != 1:
        raise ArgumentError(f"--jobs {args.jobs} and --scheduler: the scheduler's workers run the jobs; "
                            f"give one of them")
    preload = ("cma",) if any(opt == "cmaes" for _, opt, _ in entries) else ()
    return Engine(jobs, scheduler_of(args, configured, env), connect_timeout=5.0, preload=preload).check()


def arm_engine(args, task):
    """``improve``'s engine (not started): ``--jobs`` / ``--scheduler`` checked, and plugged into the task's
    arm executor (``task.rollouts = "panda"``), which then runs each update's rollouts on it in chunks.

    The kinematic rollouts run here, vectorised: workers are refused for them, with one line, and neither the
    config's ``run.scheduler`` nor $DSPOLICY_SCHEDULER applies to them (a session's scheduler does not make every
    kinematic ``improve`` fail).
    """
    arm = hasattr(task.executor, "engine")
    configured = (task.config.get("run") or {}).get("scheduler")
    if not arm and args.scheduler is None and args.jobs is None and (configured or os.environ.get(SCHEDULER_ENV)):
        where = "run.scheduler" if configured else f"${SCHEDULER_ENV}"  # one line of at most 80 columns
        logger.info("improve: %s not used (the %s rollouts run here)", where, task.config["task"]["rollouts"])
    engine = make_engine(args, configured if arm else None, env=arm)
    if not engine.inline:
        if not arm:
            flag = f"--scheduler {args.scheduler}" if args.scheduler else f"--jobs {args.jobs}"
            raise ArgumentError(f"{flag}: only rollouts on the arm (task.rollouts = 'panda') run on workers; this "
                                f"task's {task.config['task']['rollouts']!r} rollouts run here, vectorised")
        task.executor.engine = engine
    return engine


def _duration(seconds):
    s = int(round(seconds))
    return f"{s // 3600}h{s // 60 % 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


class SweepLine(LiveLine):
    """The progress of a sweep on stderr: ``compare: 3/10 done (2 before), 2 running (130/400 updates), ETA 1m05s``.

    On a terminal one line, redrawn as each job ends and as the running jobs
    report their updates; otherwise a line per job.  Called as
    ``on_done(key, result, status)`` by :meth:`dspolicy._engine.Engine.run`.
    """

    def __init__(self, name, describe=None):
        super().__init__()
        self.name, self.describe = name, describe

    def __call__(self, key, result, status):
        eta = "" if status.eta is None or status.left == 0 else f", ETA {_duration(status.eta)}"
        before = f" ({status.reused} before)" if status.reused else ""
        upd, of = status.running_updates
        updates = f" ({upd}/{of} updates)" if of else ""
        line = (f"{self.name}: {status.reused + status.done}/{status.total} done{before}, {status.running} running"
                f"{updates}{eta}, {_duration(status.elapsed)}")
        if key is not None:
            line += f"; {key}" + ("" if self.describe is None else f" {self.describe(result)}")
        self.show(line, last=status.left == 0, plain=key is not None)


def _describe_job(rec):
    first = rec["rollouts_to_success"]
    return f"success at {first}" if first is not None else f"no success, cost {rec['final_cost']:.4g}"


def run_compare(args, task, name, entries, out, inputs):
    """``dspolicy compare``: every (entry, seed) job in its run folder under ``out/jobs``, then compare.json/png.

    A comparison run again with the same command reads its finished jobs
    back and resumes the others from their checkpoints.
    """
    engine = make_engine(args, task.config["run"]["scheduler"], entries=entries)
    # the engine connects before the fit (a scheduler that does not answer is found before any work); a local
    # cluster starts in the background meanwhile, and the sweep waits for it (its 2 s hidden behind the fit)
    with RunDir(out, "compare", COMPARE_FILES, inputs=inputs).open() as rd, engine.start(wait=False):
        task.fit(logger.info)
        n = len(entries) * args.seeds
        where = f"on {engine.scheduler}" if engine.scheduler else f"{engine.jobs} at a time"
        print(fit_line(f"compare {name}: {plural(n, 'job')} ({plural(len(entries), 'optimizer')} x "
                       f"{plural(args.seeds, 'seed')}), {where}"),
              flush=True)

        def on_entry(label, s):
            med = "none" if s["median"] is None else f"{s['median']:g} (IQR {s['q1']:g}-{s['q3']:g})"
            parts = [f"rollouts to success {med}", f"final cost {s['final_cost_median']:.4g}"]
            if s["imitation_ratio_median"] is not None:
                parts.append(f"imitation x{s['imitation_ratio_median']:.2f}")
            if s["speed_ratio_median"] is not None:
                parts.append(f"speed x{s['speed_ratio_median']:.2f}")
            print(wrap_parts(f"{label}: success {s['success_rate']:.0%}", parts))

        doc = compare(task, entries, args.seeds, updates=args.updates, on_entry=on_entry, out=out,
                      engine=engine, on_job=SweepLine("compare", _describe_job))
        result = {"task": name, **doc}
        write_json(rd.path("compare.json"), result)
        from .plotting import plot_compare

        plot_compare(rd.path("compare.png"), result["curves"])
    print(f"wrote {out}/compare.json, {out}/compare.png (unstable policies: {result['unstable_total']})")
    return result
