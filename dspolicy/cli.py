"""The ``dspolicy`` command line: arguments and printing only.

Subcommands: ``fit``, ``plot``, ``benchmark lasa``, ``improve``, ``compare``,
``suite``, ``simulate``, ``export`` and ``demo``; the work is done by the library.  Input errors
exit with status 2 and a one-line message on stderr, without a traceback.
Only this module configures logging output.  The robot (MuJoCo, the ``robot``
extra) and the figures (matplotlib) are imported by the commands that need them.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import textwrap
import warnings

import numpy as np

from . import scenes
from ._cliutil import (
    FIT_FILES,
    LINE,
    RENDER_FPS,
    ArgumentError,
    LiveLine,
    Progress,
    add_model_args,
    attach_arm,
    check_model_args,
    check_number,
    check_output_file,
    check_resume,
    error_message,
    figure,
    fit_line,
    fit_to_dir,
    max_components_kwargs,
    n_components_type,
    needs_robot,
    simulate_dirs,
    summary_line,
    vector3,
)
from ._demo import cmd_demo
from ._export import add_export_parser, cmd_export
from ._io import atomic_write, write_json
from ._rundir import RunDir
from ._suite import add_suite_parser, cmd_suite
from ._sweep import add_engine_args, arm_engine, make_engine, run_compare
from ._version import __version__
from .data import LASA_SINGLE_PATTERN, load_demonstrations, load_lasa, size_text
from .data.quality import warn_noisy_velocities
from .evaluate import lasa_benchmark, reproduction_settings
from .exceptions import DSPolicyError
from .improve import ConfigError, ImprovementRun, load_config, parse_entries, preset
from .improve.checkpoint import read_checkpoint
from .improve.config import prepare_task
from .improve.run import RUN_FILES
from .learn import GMRDS, StableDS, load_model, with_goal
from .learn.stability import matrix_name
from .limits import SIM_STEPS, check_limit

logger = logging.getLogger("dspolicy.cli")

EXIT_INPUT_ERROR = 2
EXIT_INTERNAL_ERROR = 1
#: the simulated arm's control period (s), dspolicy.robot.panda.DT (not imported: it loads MuJoCo)
SIM_DT = 0.001


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one ``dspolicy: error:`` line (exit status 2), as every input error."""

    def error(self, message):
        self.exit(EXIT_INPUT_ERROR, f"dspolicy: error: {message} (see '{self.prog} --help')\n")


class _CLIFormatter(logging.Formatter):
    def format(self, record):  # on an 80-column terminal, the next lines indented
        msg = record.getMessage()
        if record.levelno >= logging.WARNING:
            msg = f"dspolicy: {record.levelname.lower()}: {msg}"
        note = record.levelno < logging.WARNING  # kept: a note naming a path (not split at its spaces), a table
        return "\n".join(line if len(line) <= LINE or note and (os.sep in msg or line[:1].isspace() or "|" in line) else textwrap.fill(
            line, LINE, initial_indent="" if i == 0 else "  ", subsequent_indent="  ", break_long_words=False,
            break_on_hyphens=False) for i, line in enumerate(msg.splitlines()))


def _configure_logging(verbose, quiet):
    level = logging.DEBUG if verbose else (logging.WARNING if quiet else logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_CLIFormatter())
    root = logging.getLogger("dspolicy")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False

    def showwarning(message, category, filename, lineno, file=None, line=None):
        root.warning("%s", message)

    warnings.showwarning = showwarning




def _add_data_args(p, required=True):
    p.add_argument("--data", required=required,
                   help="lasa:NAME, synthetic[:Nd], or a .csv / .npz file (see docs/data_format.md)")
    p.add_argument("--subsample", type=int, default=1, help="keep every N-th sample (default: 1)")
    p.add_argument("--smooth", type=int, default=0, metavar="WINDOW",
                   help="Savitzky-Golay smoothing window in samples, odd (default: 0, off)")
    p.add_argument("--trim-rest", action="store_true", help="trim the resting tail of each demo")


def _add_limit_args(p):
    p.add_argument("--max-memory", type=float, default=None, metavar="GIB",
                   help="override limits.memory_gib, the memory limit of a run (default: 4)")
    p.add_argument("--max-steps", type=float, default=None,
                   help="override limits.rollout_steps, the integration steps of a run (default: 1e10)")


def build_parser():
    parser = _Parser(prog="dspolicy", description="Stable dynamical-system policies learned from demonstrations, "
                     "improved by natural evolution strategies, run on a simulated Franka Panda.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug output")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress: warnings, errors and the "
                        "results only")
    parser.add_argument("--version", action="version", version=f"dspolicy {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("fit", help="fit a stable DS to demonstrations")
    _add_data_args(p)
    add_model_args(p, n_components_type, max_speed=True)
    p.add_argument("--model", choices=["stable", "gmr"], default="stable",
                   help="StableDS (constrained) or GMRDS (unconstrained EM baseline)")
    p.add_argument("--out", default="runs/fit", help="output directory (default: %(default)s)")

    p = sub.add_parser("plot", help="streamlines of a fitted model with demos and reproductions")
    p.add_argument("model", help="model JSON written by 'dspolicy fit'")
    _add_data_args(p, required=False)
    p.add_argument("--out", default=None, help="PNG path (default: next to the model)")
    p.add_argument("--no-repro", action="store_true", help="do not draw reproductions")

    p = sub.add_parser("benchmark", help="benchmarks")
    bsub = p.add_subparsers(dest="benchmark", required=True)
    b = bsub.add_parser("lasa", help="the LASA handwriting benchmark, ds-opt protocol")
    add_model_args(b, n_components_type, default_objective="rmse", default_restarts=1)
    b.set_defaults(K=10)  # -K's default for the benchmark (add_model_args' None is bic, fit's)
    b.add_argument("--repetitions", type=int, default=1, help="fits per shape (default: %(default)s)")
    b.add_argument("--shapes", default=None, help="comma-separated subset of shapes (default: all 26)")
    b.add_argument("--json", default=None, metavar="PATH", help="write the results as JSON")
    b.add_argument("--markdown", default=None, metavar="PATH", help="write the tables as Markdown")
    b.add_argument("--plot", default=None, metavar="PATH", help="write a PNG grid of all shapes")
    b.add_argument("--out", default=None, metavar="DIR", help="a run folder per (shape, repetition) fit; the same "
                   "command run again reads the finished fits back (default: none)")
    add_engine_args(b, "fits")

    p = sub.add_parser("improve", help="improve a DS policy with xNES / CMA-ES / PI^BB on a task")
    p.add_argument("config", nargs="?", help="task config (.toml or .json)")
    p.add_argument("--preset", default=None, help="a built-in task: viapoint, bucket, stiffness")
    p.add_argument("--out", default=None, help="run directory (default: runs/<preset or config name>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--optimizer", default=None, help="override optimizer.name (xnes, cmaes, pibb)")
    p.add_argument("--exploration", default=None, help="override optimizer.exploration (paper, chart)")
    p.add_argument("--seed", type=int, default=None, help="override optimizer.seed")
    p.add_argument("--updates", type=int, default=None, help="override optimizer.updates")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_engine_args(p, "arm rollouts (task.rollouts = 'panda') of each update,")
    _add_limit_args(p)

    p = sub.add_parser("compare", help="compare optimizers over seeds on a task")
    p.add_argument("config", nargs="?", help="task config (.toml or .json)")
    p.add_argument("--preset", default=None, help="a built-in task: viapoint, bucket, stiffness")
    p.add_argument("--optimizers", default="xnes,cmaes,pibb",
                   help="comma-separated; xnes-paper / xnes-chart pick the exploration (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per optimizer (default: %(default)s)")
    p.add_argument("--updates", type=int, default=None, help="override optimizer.updates")
    p.add_argument("--out", default=None, help="output directory (default: runs/compare-<name>); the same command "
                   "run again skips the finished jobs and resumes the others")
    add_engine_args(p)
    _add_limit_args(p)

    add_suite_parser(sub)
    add_export_parser(sub)

    p = sub.add_parser("simulate", help="execute a 3-D DS on the simulated Panda (MuJoCo)")
    p.add_argument("--robot", choices=["panda"], default="panda", help="the robot (default: %(default)s)")
    p.add_argument("--model", required=True, help="a 3-D model JSON (fit / improve output)")
    p.add_argument("--scene", choices=["bucket", "empty"], default="bucket",
                   help="bucket: the table with the bucket of the bucket task; empty: the table alone "
                        "(default: %(default)s)")
    p.add_argument("--start", action="append", default=None, metavar="X,Y,Z",
                   help="a start of the tool (m), repeatable (default for --scene bucket: the 5 demo starts)")
    p.add_argument("--via", action="append", default=None, metavar="X,Y,Z", help="a via-point to report, repeatable")
    p.add_argument("--duration", type=float, default=5.0,
                   help="seconds of DS time per start; the arm runs duration / time-scale (default: %(default)s)")
    p.add_argument("--k-p", type=float, default=1000.0, help="Cartesian stiffness in N/m (default: %(default)s)")
    p.add_argument("--force", default=None, metavar="FX,FY,FZ", help="constant external force on the tool (N)")
    p.add_argument("--base", default=None, metavar="X,Y,Z",
                   help="robot base position in task coordinates (default: -0.25,0,0 for --scene bucket, else origin)")
    p.add_argument("--time-scale", type=float, default=None,
                   help="run the DS s times slower-or-equal, 0 < s <= 1 (default: 1 for a model with a max_speed "
                        "or a scene other than bucket, else 0.2)")
    p.add_argument("--max-acceleration", type=float, default=None, metavar="A",
                   help="start the target from rest, its speed growing at most A m/s^2; 0: off (default: 13, "
                        "Franka's Cartesian limit, for a model with a max_speed, else 0)")
    p.add_argument("--goal", default=None, metavar="X,Y,Z",
                   help="a new goal: the DS is translated there (Fig. 13); in the bucket scene the bucket moves "
                        "with it")
    p.add_argument("--render", default=None, metavar="PATH",
                   help="a GIF file (PATH.gif) of the first start, or a folder for the GIF and its PNG frames")
    p.add_argument("--out", default="runs/simulate", help="directory for result.json (default: %(default)s)")
    p.add_argument("--max-steps", type=float, default=SIM_STEPS,
                   help="limit on the 1 kHz control steps per start (default: %(default)g)")
    p.add_argument("--allow-unstable", action="store_true",
                   help="run a model that is not certified stable by (41) (e.g. a GMRDS)")

    p = sub.add_parser("demo", help="the main job on built-in data")
    p.add_argument("--out", default="runs/demo", help="output directory (default: %(default)s)")
    p.add_argument("--shape", default="GShape", help="LASA shape to learn (default: %(default)s)")
    p.add_argument("--updates", type=int, default=80, help="via-point improvement updates (default: %(default)s)")
    p.add_argument("--bucket-updates", type=int, default=200,
                   help="bucket-reach improvement updates (default: %(default)s)")
    p.add_argument("--no-robot", action="store_true",
                   help="skip the last part (bucket reach improved and run on the simulated Panda)")
    return parser


# --- helpers -------------------------------------------------------------------

def _check_data_args(args):
    check_number("--subsample", args.subsample, low=1, integer=True)
    check_number("--smooth", args.smooth, low=0, integer=True)


def _load_data(args):
    _check_data_args(args)
    demos = load_demonstrations(args.data)
    if args.subsample > 1:
        try:
            demos = demos.subsample(args.subsample)
        except DSPolicyError as exc:  # a step that leaves a demonstration too few samples
            raise ArgumentError(f"--subsample: {exc}") from None
    if args.smooth:
        shortest = int(demos.lengths.min())
        if args.smooth > shortest:
            logger.warning("--smooth %d is longer than the shortest demonstration (%d samples): the window is cut to "
                           "each demonstration that short, which bends its whole path and moves its end point",
                           args.smooth, shortest)
        try:
            demos = demos.smooth(window=args.smooth)
        except ValueError as exc:
            raise ArgumentError(f"--smooth: {exc}") from None
    if args.trim_rest:
        demos = demos.trim_rest()
    return demos


def _data_file(spec):
    """The file behind a ``--data`` / ``model.source`` spec, if it is one."""
    return spec if spec and os.path.isfile(spec) else None


def _make_model(args, kind="stable"):
    K = "bic" if args.K is None else args.K
    if kind == "gmr":
        if args.lyapunov != "identity":
            raise ArgumentError(f"--lyapunov {args.lyapunov}: the GMR baseline (--model gmr) has no stability "
                                "condition; use it with the constrained fit (--model stable)")
        return GMRDS(K, random_state=args.seed, max_speed=getattr(args, "max_speed", None), **max_components_kwargs(args))
    return StableDS(K, objective=args.objective, lyapunov=args.lyapunov, eps=args.eps, min_std=args.min_std,
                    n_restarts=args.restarts, max_iter=args.max_iter, random_state=args.seed, **max_components_kwargs(args),
                    max_samples=getattr(args, "max_samples", None), max_speed=getattr(args, "max_speed", None))


def _task_doc(args):
    if (args.config is None) == (args.preset is None):
        raise ConfigError("give a config file or --preset NAME (one of them)")
    if args.preset:
        doc, name = preset(args.preset), args.preset
    else:
        doc, name = load_config(args.config), os.path.splitext(os.path.basename(args.config))[0]
    if not isinstance(doc, dict):
        raise ConfigError(f"{args.config}: a task config must be a table (a JSON object), got a "
                          f"{type(doc).__name__}")
    _override(doc, "limits", {"memory_gib": args.max_memory, "rollout_steps": args.max_steps})
    return doc, name


def _override(doc, section, values):
    """Merge the command line's ``values`` (None: not given) into ``doc[section]``, to be checked with it.

    A section that is not a table is left as it is: the schema refuses it, naming it.
    """
    given = {k: v for k, v in values.items() if v is not None}
    if given and isinstance(doc.get(section, {}), dict):
        doc[section] = {**doc.get(section, {}), **given}


# --- commands ------------------------------------------------------------------

def cmd_fit(args):
    check_model_args(args)
    demos = _load_data(args)
    warn_noisy_velocities(demos)  # its advice is the fit's (plot draws what it is given)
    model = _make_model(args, args.model)
    with RunDir(args.out, "fit", FIT_FILES, inputs=[_data_file(args.data)]).open() as rd:
        logger.info("fitting %s to %s: %s", type(model).__name__, demos.name, size_text(demos))
        m = fit_to_dir(demos, model, rd, f"{type(model).__name__} on {demos.name}",
                       {"subsample": args.subsample, "smooth": args.smooth, "trim_rest": bool(args.trim_rest)})
    print(summary_line(m))
    print(f"wrote {args.out}/model.json, metrics.json, figure.png")
    return 0


def cmd_plot(args):
    model = load_model(args.model)
    demos = _load_data(args) if args.data else None
    if demos is not None and demos.n_dims != model.n_dims_:
        raise ValueError(f"--data {args.data} is {demos.n_dims}-D but the model {args.model} is {model.n_dims_}-D")
    out = args.out or os.path.splitext(args.model)[0] + ".png"
    for what, inp in (("the model", args.model), ("--data", _data_file(args.data))):
        if inp is not None and os.path.exists(out) and os.path.samefile(out, inp):
            raise ArgumentError(f"--out: {out} is {what}, an input; give another --out")
    if args.out is None and os.path.lexists(out):  # a name derived from the model's: never replace a file silently
        raise ArgumentError(f"--out: {out} exists; pass --out {out} to replace it, or another --out")
    check_output_file("--out", out)
    traj = None
    if demos is not None and not args.no_repro:
        dt, n_steps, _ = reproduction_settings(demos)
        traj = model.simulate(demos.positions[:, 0], dt, n_steps)
    figure(out, model, demos, traj, os.path.basename(args.model))
    print(f"wrote {out}")
    return 0


def cmd_benchmark_lasa(args):
    lb = lasa_benchmark
    check_model_args(args)
    check_number("--repetitions", args.repetitions, low=1, integer=True)
    for flag, path in (("--json", args.json), ("--markdown", args.markdown), ("--plot", args.plot)):
        check_output_file(flag, path)  # before the benchmark, not after it
    shapes = None
    if args.shapes is not None:
        shapes = [s.strip() for s in args.shapes.split(",") if s.strip()]
        if not shapes:
            raise ArgumentError(f"--shapes: expected comma-separated LASA shape names, got {args.shapes!r}")
        for s in shapes:
            load_lasa(s)  # validates the name before any fitting
    n = len(shapes or LASA_SINGLE_PATTERN)
    print(f"LASA benchmark (ds-opt protocol): {n} shapes, K={args.K}, repetitions={args.repetitions}")
    print(f"  objective={args.objective}, lyapunov={args.lyapunov}")

    def progress(i, total, name, row):
        # at most 80 columns: the DTW distances are in the table at the end
        print(fit_line(f"[{i + 1:2d}/{total}] {name:14.14s} K={row['K']:2d} rmse {row['rmse_train']:5.2f}/"
                       f"{row['rmse_test']:5.2f} conv {row['converged_fraction']:.2f} eig {row['max_sym_eig']:.2g} "
                       f"{row['fit_seconds']:.1f}s"), flush=True)

    kwargs = dict(eps=args.eps, min_std=args.min_std, max_iter=args.max_iter, n_restarts=args.restarts,
                  lyapunov=args.lyapunov, **max_components_kwargs(args))
    with make_engine(args) as engine:
        result = lb.run(shapes, objective=args.objective, n_components=args.K, repetitions=args.repetitions,
                        seed=args.seed, model_kwargs=kwargs, progress=progress, keep_models=bool(args.plot),
                        engine=engine, out=args.out)
    doc, kept = result if args.plot else (result, None)
    print()
    print(lb.markdown_table(doc).split("\n\n", 1)[1])
    if args.json:
        write_json(args.json, doc)
        print(f"wrote {args.json}")
    if args.markdown:
        atomic_write(args.markdown, lb.markdown_table(doc) + "\n")
        print(f"wrote {args.markdown}")
    if args.plot:
        from .plotting import plot_lasa_grid

        plot_lasa_grid(kept, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _task_inputs(task, args):
    """The files a task run reads (none may be one of its outputs): the config, the model, the data."""
    m = task.config["model"]
    return [args.config, m["path"], _data_file(m["source"])]


def cmd_improve(args):
    doc, name = _task_doc(args)
    out = args.out or os.path.join("runs", name)
    # the overrides go into the config, so that they are checked with it, before the model is fitted
    overrides = {"name": args.optimizer, "exploration": args.exploration, "seed": args.seed, "updates": args.updates}
    _override(doc, "optimizer", overrides)
    task = attach_arm(prepare_task(doc))  # every check but the fit's
    rd = RunDir(out, "improve", RUN_FILES, inputs=_task_inputs(task, args))
    check_resume(rd, task.config, resume=args.resume, identity=task.config_hash, has_run="checkpoint.json")
    checkpoint = os.path.join(out, "checkpoint.json")
    updates = None  # a resume without --updates keeps the run's own budget, not the config's
    if args.resume and os.path.exists(checkpoint):
        ck = read_checkpoint(checkpoint, task.config_hash)  # before the fit; the policy is checked after it
        updates = ck["updates"] if args.updates is None else None
    engine = arm_engine(args, task).start()  # one engine for the run; a scheduler that does not answer: no folder
    with engine, rd.open(resume=args.resume, identity=task.config_hash, has_run="checkpoint.json"):
        task.fit(logger.info)
        run = ImprovementRun(task, rd, updates=updates).open(resume=args.resume)
        s = run.settings
        print(f"improving {name}: {s['name']} ({s['exploration']} exploration), {s['updates']} updates x "
              f"{s['popsize']} rollouts, seed {s['seed']}")
        result = run.run(Progress(s["updates"]))
        if not args.no_figures:
            from .plotting import run_figures

            run_figures(out, run, run.snapshot_list())
    print(f"{'success' if result['success'] else 'no success'}: the {result['result']} mean (update "
          f"{result['result_update']}), cost {result['final_cost']:.4g}")
    print(f"  goal error {result['goal_error']:.3g}, collisions {result['collisions']}")
    if result["via_point_errors"]:
        print(f"  via-point errors {[round(e, 4) for e in result['via_point_errors']]} (tolerance {run.via_tol:.3g})")
    print(f"  {result['rollouts']} rollouts ({result['restarts']} restarts), {result['seconds']:.1f} s, unstable "
          f"policies {result['unstable']}")
    if result["imitation_error"] is not None:
        print(fit_line(f"  imitation error {result['imitation_error']:#.3g} (imitated DS "
                       f"{result['imitation_error_initial']:#.3g}, ratio {result['imitation_ratio']:.2f})"))
    if result["speed_ratio"] is not None:
        print(f"  peak speed x{result['speed_ratio']:.2f} the imitated DS's ({run.settings['speed']} speed)")
    print(f"wrote {out}/:\n  config.json, history.csv, result.json, model.json"
          f"{'' if args.no_figures else ', costs.png, rollouts.png'}")
    return 0


def cmd_compare(args):
    doc, name = _task_doc(args)
    out = args.out or os.path.join("runs", f"compare-{name}")
    entries = parse_entries(args.optimizers)
    check_number("--seeds", args.seeds, low=1, integer=True)
    _override(doc, "optimizer", {"updates": args.updates})
    task = attach_arm(prepare_task(doc))
    task.check_limits(runs=len(entries) * args.seeds)
    run_compare(args, task, name, entries, out, _task_inputs(task, args))
    return 0


def _simulate_settings(args, model):
    """Every check of ``simulate`` that does not need MuJoCo: starts, vias, force, gains, durations, stability."""
    if model.n_dims_ != 3:
        raise ValueError(f"--model: the Panda needs a 3-D model; {args.model} is {model.n_dims_}-D")
    rep = model.check_stability(0.0)  # the A_k and, for a field that keeps a speed, its speed_A_
    if not rep.stable and not args.allow_unstable:
        At = matrix_name(rep.lyapunov)  # A~ = R A R^-1 under a learned P (method.md, 2.11)
        raise ArgumentError(f"--model: {args.model} is not certified stable (max eig({At}_k + {At}_k^T) = "
                            f"{rep.max_sym_eig:.3g}, must be < 0, and b_k = -A_k x_g); it may not reach its goal. "
                            f"Pass --allow-unstable to run it anyway")
    if args.start:
        starts = np.array([vector3(s, "--start") for s in args.start])
    elif args.scene == "bucket":
        starts = scenes.make_bucket_demos().positions[:, 0]
    else:
        raise ArgumentError("--start: give at least one --start X,Y,Z (the empty scene has no default starts)")
    vias = np.array([vector3(v, "--via") for v in args.via]) if args.via else np.zeros((0, 3))
    force = vector3(args.force, "--force") if args.force else None
    check_number("--k-p", args.k_p, low=0, low_open=True)
    check_number("--duration", args.duration, low=0, low_open=True)
    default_scale, default_acceleration = scenes.arm_timing(model.max_speed, args.scene)
    time_scale = args.time_scale if args.time_scale is not None else default_scale
    check_number("--max-acceleration", args.max_acceleration, low=0)
    if args.max_acceleration is None:
        args.max_acceleration = default_acceleration or 0.0
    check_number("--time-scale", time_scale, low=0, low_open=True, high=1)
    check_number("--max-steps", args.max_steps, low=1)
    steps = args.duration / time_scale / SIM_DT
    check_limit("--duration / --time-scale", steps, args.max_steps, kind="steps",
                how=f"--max-steps (each start runs duration / time-scale = {args.duration / time_scale:g} s "
                    f"at 1 kHz)")
    return starts, vias, force, time_scale


def cmd_simulate(args):
    model = load_model(args.model)
    starts, vias, force, time_scale = _simulate_settings(args, model)
    base = (vector3(args.base, "--base") if args.base
            else (np.array([-0.25, 0.0, 0.0]) if args.scene == "bucket" else None))
    bucket_center = None
    if args.goal:
        goal = vector3(args.goal, "--goal")
        delta = goal - np.asarray(model.attractor_, float)
        if args.scene == "bucket":
            if abs(delta[2]) > 1e-9:
                raise ValueError(f"--goal: the bucket stands on the table, so the new goal must keep "
                                 f"z = {model.attractor_[2]:g} in the bucket scene")
            bucket_center = (np.asarray(scenes.BUCKET["center"], float) + delta).tolist()
        model = with_goal(model, goal)
    rd, render = simulate_dirs(args, time_scale)
    rd.check()  # writes nothing: the folders are opened (locked) once the starts and the goal are checked
    if render is not None:
        if render[0] is not None:
            render[0].check()
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before MuJoCo loads
    from .robot import PandaSim

    sim = PandaSim(scene=args.scene, base=base, bucket_center=bucket_center)
    points = [(f"start {i} {np.round(x0, 3).tolist()}", x0) for i, x0 in enumerate(starts)]
    goal_name = "--goal" if args.goal else f"the goal of {args.model}"
    points.append((f"{goal_name} {np.round(model.attractor_, 3).tolist()}", np.asarray(model.attractor_, float)))
    for what, x in points:  # every start, and the goal, is checked before anything runs
        try:
            sim.ik(x)
        except ValueError as exc:
            raise ArgumentError(f"{what}: {exc}") from None
    with rd.open():
        result, first = _simulate_starts(args, sim, model, starts, vias, force, time_scale, bucket_center, rd)
        if render is not None:
            from .robot.render import render_run, write_gif

            render_rd, name = render
            if render_rd is None:
                path = write_gif(sim, first, name, fps=RENDER_FPS)
            else:
                with (contextlib.nullcontext() if render_rd is rd else render_rd.open()):
                    path = render_run(sim, first, render_rd.root, fps=RENDER_FPS, name=name)["gif"]
            print(f"wrote {path}")
    print(f"wrote {args.out}/result.json: contacts {result['contacts']}, goal error {result['goal_error']:.4f} m")
    return 0


def _simulate_starts(args, sim, model, starts, vias, force, time_scale, bucket_center, rd):
    """Run the DS on the arm from every start; writes result.json; returns ``(result, first run)``."""
    from .robot import run_ds, run_summary

    runs, first = [], None
    print(f"simulating {args.model} on the Panda ({args.scene} scene): {len(starts)} start(s), "
          f"{args.duration:g} s each, K_P = {args.k_p:g} N/m")
    for i, x0 in enumerate(starts):
        res = run_ds(sim, model, x0, duration=args.duration / time_scale, k_p=args.k_p, force=force,
                     time_scale=time_scale, max_acceleration=args.max_acceleration or None)
        r = run_summary(res, x0, vias)
        runs.append(r)
        print(f"  start {i}: contacts {r['contacts']}, goal error {1e3 * r['goal_error']:.1f} mm, "
              f"tracking rms {1e3 * r['tracking_error_rms']:.1f} mm, {r['real_time_factor']:.0f}x real time")
        if not r["stable"]:
            print(f"    UNSTABLE: {r['unstable_reason']}")
        if first is None:
            first = res
    result = {
        "robot": args.robot, "scene": args.scene, "model": args.model, "k_p": args.k_p,
        "goal": [float(v) for v in model.attractor_], "bucket_center": bucket_center,
        "force": None if force is None else force.tolist(),
        "contacts": int(sum(r["contacts"] for r in runs)),
        "goal_error": float(max(r["goal_error"] for r in runs)),
        "via_point_errors": [float(max(r["via_point_errors"][j] for r in runs)) for j in range(len(vias))],
        "tracking_error_rms": float(max(r["tracking_error_rms"] for r in runs)),
        "real_time_factor": float(np.median([r["real_time_factor"] for r in runs])),
        "stable": all(r["stable"] for r in runs),
        "runs": runs,
    }
    write_json(rd.path("result.json"), result)
    return result, first


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args.verbose, args.quiet)
    handlers = {"fit": cmd_fit, "plot": cmd_plot, "demo": cmd_demo, "improve": cmd_improve,
                "compare": cmd_compare, "simulate": needs_robot(cmd_simulate), "suite": cmd_suite,
                "export": cmd_export}
    try:
        if args.command == "benchmark":
            return cmd_benchmark_lasa(args)
        return handlers[args.command](args)
    except (DSPolicyError, ValueError, OSError) as exc:
        if args.verbose:
            raise
        print(f"dspolicy: error: {error_message(exc)}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except KeyboardInterrupt:
        LiveLine.end()  # a progress line left open on the terminal
        hint = {"improve": "; continue with the same command and --resume",
                "compare": "; the same command continues it (finished jobs are kept)"}.get(args.command, "")
        print(f"dspolicy: interrupted{hint}", file=sys.stderr)
        return 130
    except (RecursionError, MemoryError) as exc:
        if args.verbose:
            raise
        print(f"dspolicy: error: out of {'memory' if isinstance(exc, MemoryError) else 'stack'} "
              f"(an input too large or nested too deeply); rerun with -v for details", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except Exception as exc:  # noqa: BLE001 - a bug: no traceback unless -v, but say so
        if args.verbose:
            raise
        print(f"dspolicy: internal error ({type(exc).__name__}); please report it with the output of "
              f"'dspolicy -v ...'", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
