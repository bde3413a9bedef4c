"""``dspolicy suite``: a folder of task configs, improved by several optimizers over seeds (docs/improvement.md).

Writes ``suite.json`` after every run (so an interrupted suite continues
with ``--resume``, running only what it has not done), then ``suite.md``
(its tables) and ``suite.png``, one panel per task before and after
improvement.
"""

from __future__ import annotations

import logging
import os

from ._cliutil import check_number, fit_line, wrap_parts
from ._io import atomic_write, read_json, write_json
from ._rundir import RunDir
from ._sweep import SweepLine, add_engine_args, make_engine
from .exceptions import DSPolicyError
from .improve.compare import parse_entries
from .improve.config import ConfigError
from .improve.suite import SUITE_VERSION, load_suite, plural, run_suite, suite_markdown, summarize

__all__ = ["add_suite_parser", "cmd_suite", "SUITE_FILES"]

logger = logging.getLogger("dspolicy.cli")

SUITE_FILES = ("suite.json", "suite.md", "suite.png")
DEFAULT_ENTRIES = "xnes-chart,xnes-paper,cmaes"


def add_suite_parser(sub):
    p = sub.add_parser("suite", help="run a folder of task configs with several optimizers over seeds")
    p.add_argument("folder", help="a folder of task configs (*.toml, *.json), e.g. benchmarks/tasks")
    p.add_argument("--optimizers", default=DEFAULT_ENTRIES,
                   help="comma-separated; xnes-paper / xnes-chart pick the exploration (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per optimizer and task (default: %(default)s)")
    p.add_argument("--updates", type=int, default=None,
                   help="override optimizer.updates of every task (a run with other updates is another run for "
                        "--resume)")
    p.add_argument("--tasks", default=None, help="comma-separated subset of the folder's tasks")
    p.add_argument("--out", default="runs/suite", help="output directory (default: %(default)s)")
    p.add_argument("--resume", action="store_true", help="keep the runs already in --out/suite.json")
    p.add_argument("--no-figure", action="store_true", help="skip suite.png")
    add_engine_args(p, "fits and runs")
    return p


def _earlier_records(rd):
    path = rd.path("suite.json")
    if not os.path.exists(path):
        return []
    doc = read_json(path, expect=dict)
    if doc.get("version") != SUITE_VERSION or not isinstance(doc.get("records"), list):
        raise DSPolicyError(f"{path}: not a suite.json of version {SUITE_VERSION}; use another --out")
    for rec in doc["records"]:  # records written before they held their --updates: the suite's
        if isinstance(rec, dict):
            rec.setdefault("updates_override", doc.get("updates"))
    return doc["records"]


def _describe_run(rec):
    return f"success at {rec['rollouts_to_success']}" if rec["success"] else f"no success, cost {rec['final_cost']:.4g}"


def _configured_scheduler(tasks):
    """The ``run.scheduler`` the suite's task configs name (None: none); two different ones are refused."""
    named = {}
    for _, path, doc in tasks:
        run = doc.get("run")
        if isinstance(run, dict) and run.get("scheduler") is not None:
            named.setdefault(run["scheduler"], path)
    if len(named) > 1:
        (a, pa), (b, pb) = list(named.items())[:2]
        raise ConfigError(f"run.scheduler: {pa} names {a!r} and {pb} {b!r}; a suite runs on one scheduler "
                          f"(give --scheduler)")
    return next(iter(named), None)


def cmd_suite(args):
    entries = parse_entries(args.optimizers)
    check_number("--seeds", args.seeds, low=1, integer=True)
    check_number("--updates", args.updates, low=1, integer=True)
    names = None if args.tasks is None else [s.strip() for s in args.tasks.split(",") if s.strip()]
    tasks = load_suite(args.folder, names)
    engine = make_engine(args, None if args.scheduler is not None or args.jobs is not None
                         else _configured_scheduler(tasks), entries=entries)
    rd = RunDir(args.out, "suite", SUITE_FILES, inputs=[path for _, path, _ in tasks])
    with rd.open(resume=args.resume, has_run="suite.json"):
        done = _earlier_records(rd) if args.resume else []
        n_runs = len(tasks) * len(entries) * args.seeds
        print(fit_line(f"suite: {plural(len(tasks), 'task')} x {plural(len(entries), 'optimizer')} x "
                       f"{plural(args.seeds, 'seed')} = {plural(n_runs, 'run')}"
                       + (f" ({len(done)} done before)" if done else "")))

        def doc_of(records):
            return {"version": SUITE_VERSION, "folder": args.folder, "optimizers": [e[0] for e in entries],
                    "seeds": args.seeds, "updates": args.updates, "records": records,
                    "summary": summarize(records, entries)}

        line = SweepLine("suite", _describe_run)

        def on_run(rec, records):
            ratio = "-" if rec["imitation_ratio"] is None else f"{rec['imitation_ratio']:.2f}"
            first = rec["rollouts_to_success"] if rec["success"] else "-"
            line.clear()  # the live line on stderr, redrawn after this one
            print(fit_line(f"[{len(records)}/{n_runs}] {rec['task']} {rec['optimizer']} s{rec['seed']}: "
                           f"{'success' if rec['success'] else 'FAILED'} ({first}), imitation x{ratio}"), flush=True)
            write_json(rd.path("suite.json"), doc_of(records))

        records, figures = run_suite(tasks, entries, args.seeds, updates=args.updates, done=done, on_run=on_run,
                                     engine=engine, out=args.out, on_job=line)
        doc = doc_of(records)
        write_json(rd.path("suite.json"), doc)
        atomic_write(rd.path("suite.md"), suite_markdown(doc))
        if not args.no_figure:
            from .plotting import plot_suite

            plot_suite(rd.path("suite.png"), figures)
    for label, s in doc["summary"]["overall"].items():
        med = "none" if s["rollouts_median"] is None else f"{s['rollouts_median']:g}"
        ratio = "-" if s["imitation_ratio_median"] is None else f"{s['imitation_ratio_median']:.2f}"
        print(wrap_parts(f"{label}: {s['success_rate']:.0%} of {s['runs']} succeed",
                         [f"median {med} rollouts", f"imitation x{ratio}", f"unstable {s['unstable']}"]))
    print(f"wrote {args.out}/suite.json, suite.md" + ("" if args.no_figure else ", suite.png"))
    return 0
