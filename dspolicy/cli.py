"""The ``dspolicy`` command line: arguments and printing only.

Subcommands: ``fit``, ``plot``, ``benchmark lasa``, ``improve``, ``compare``,
``simulate`` and ``demo``; the work is done by the library.  Input errors
exit with status 2 and a one-line message on stderr, without a traceback.
Only this module configures logging output.  The robot (MuJoCo) and the
figures (matplotlib) are imported by the commands that need them.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import time
import warnings

import numpy as np

from . import scenes
from ._io import atomic_write, write_json
from .data import LASA_SINGLE_PATTERN, load_demonstrations, load_lasa
from .evaluate import fit_report, lasa_benchmark, reproduction_settings
from .exceptions import DSPolicyError
from .improve import ConfigError, ImprovementRun, build_task, compare, load_config, parse_entries, preset
from .learn import GMRDS, StableDS, load_model, with_goal

logger = logging.getLogger("dspolicy.cli")

EXIT_INPUT_ERROR = 2


class _CLIFormatter(logging.Formatter):
    def format(self, record):
        msg = record.getMessage()
        if record.levelno >= logging.WARNING:
            return f"dspolicy: {record.levelname.lower()}: {msg}"
        return msg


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


def _n_components(text):
    if text.lower() == "bic":
        return "bic"
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'bic', got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"K must be >= 1, got {value}")
    return value


def _add_model_args(p, default_objective="mse", default_restarts=2):
    p.add_argument("--objective", choices=["mse", "likelihood", "rmse"], default=default_objective,
                   help="fit objective (default: %(default)s)")
    p.add_argument("-K", "--K", "--n-components", dest="K", type=_n_components, default=None,
                   help="number of Gaussians, or 'bic' (default: bic for fit, 10 for benchmark)")
    p.add_argument("--eps", type=float, default=1e-3, help="stability margin in 1/s (default: %(default)s)")
    p.add_argument("--min-std", type=float, default=0.05,
                   help="floor on component widths, fraction of the data's RMS radius (default: %(default)s)")
    p.add_argument("--restarts", type=int, default=default_restarts,
                   help="independent initialisations (default: %(default)s)")
    p.add_argument("--max-iter", type=int, default=400, help="L-BFGS iterations (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")


def _add_data_args(p, required=True):
    p.add_argument("--data", required=required,
                   help="lasa:NAME, synthetic[:Nd], or a .csv / .npz file (see docs/data_format.md)")
    p.add_argument("--subsample", type=int, default=1, help="keep every N-th sample (default: 1)")
    p.add_argument("--smooth", type=int, default=0, metavar="WINDOW",
                   help="Savitzky-Golay smoothing window in samples (default: off)")
    p.add_argument("--trim-rest", action="store_true", help="trim the resting tail of each demo")


def build_parser():
    parser = argparse.ArgumentParser(prog="dspolicy", description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug output")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("fit", help="fit a stable DS to demonstrations")
    _add_data_args(p)
    _add_model_args(p)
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
    _add_model_args(b, default_objective="rmse", default_restarts=1)
    b.add_argument("--repetitions", type=int, default=1, help="fits per shape (default: %(default)s)")
    b.add_argument("--shapes", default=None, help="comma-separated subset of shapes (default: all 26)")
    b.add_argument("--json", default=None, metavar="PATH", help="write the results as JSON")
    b.add_argument("--markdown", default=None, metavar="PATH", help="write the tables as Markdown")
    b.add_argument("--plot", default=None, metavar="PATH", help="write a PNG grid of all shapes")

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

    p = sub.add_parser("compare", help="compare optimizers over seeds on a task")
    p.add_argument("config", nargs="?", help="task config (.toml or .json)")
    p.add_argument("--preset", default=None, help="a built-in task: viapoint, bucket, stiffness")
    p.add_argument("--optimizers", default="xnes,cmaes,pibb",
                   help="comma-separated; xnes-paper / xnes-chart pick the exploration (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per optimizer (default: %(default)s)")
    p.add_argument("--updates", type=int, default=None, help="override optimizer.updates")
    p.add_argument("--out", default=None, help="output directory (default: runs/compare-<name>)")

    p = sub.add_parser("simulate", help="execute a 3-D DS on the simulated Panda (MuJoCo)")
    p.add_argument("--robot", choices=["panda"], default="panda")
    p.add_argument("--model", required=True, help="a 3-D model JSON (fit / improve output)")
    p.add_argument("--scene", choices=["bucket", "empty"], default="bucket")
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
                   help="run the DS s times slower-or-equal, 0 < s <= 1 (default: 0.2 for bucket, else 1)")
    p.add_argument("--goal", default=None, metavar="X,Y,Z",
                   help="a new goal: the DS is translated there (Fig. 13); in the bucket scene the bucket moves "
                        "with it")
    p.add_argument("--render", default=None, metavar="PATH", help="write a GIF (and PNG frames) of the first start")
    p.add_argument("--out", default="runs/simulate", help="directory for result.json (default: %(default)s)")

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

def _load_data(args):
    demos = load_demonstrations(args.data)
    if args.subsample and args.subsample > 1:
        demos = demos.subsample(args.subsample)
    if args.smooth:
        demos = demos.smooth(window=args.smooth)
    if args.trim_rest:
        demos = demos.trim_rest()
    return demos


def _make_model(args, kind="stable"):
    K = "bic" if args.K is None else args.K
    if kind == "gmr":
        return GMRDS(K, random_state=args.seed)
    return StableDS(K, objective=args.objective, eps=args.eps, min_std=args.min_std,
                    n_restarts=args.restarts, max_iter=args.max_iter, random_state=args.seed)


def _figure(path, model, demos, traj, title):
    from .plotting import save_ds_figure, save_time_series_figure

    if model.n_dims_ in (2, 3):
        save_ds_figure(path, model, demos, traj, title=title)
    elif demos is not None:
        save_time_series_figure(path, demos, traj, title=title)
    else:
        raise ValueError(f"nothing to draw for a {model.n_dims_}-D model without --data")


def _fit_to_dir(demos, model, out, title):
    t0 = time.perf_counter()
    model.fit(demos)
    seconds = time.perf_counter() - t0
    metrics_doc, traj = fit_report(model, demos)
    metrics_doc["fit_seconds"] = seconds
    metrics_doc["data"] = demos.name
    model.save(os.path.join(out, "model.json"))
    write_json(os.path.join(out, "metrics.json"), metrics_doc)
    _figure(os.path.join(out, "figure.png"), model, demos, traj, title)
    return metrics_doc


def _summary_line(m):
    s = m["stability"]
    return (f"{m['model']} K={m['n_components']} d={m['n_dims']}: rmse {m['rmse']:.3g}, edot {m['edot']:.3g}, "
            f"converged {m['converged_fraction']:.0%}, max eig(A+A^T) {s['max_sym_eig']:.3g} "
            f"({'stable' if s['stable'] else 'NOT stable'}), fit {m['fit_seconds']:.2f} s")


def _task_doc(args):
    if (args.config is None) == (args.preset is None):
        raise ConfigError("give a config file or --preset NAME (one of them)")
    if args.preset:
        return preset(args.preset), args.preset
    return load_config(args.config), os.path.splitext(os.path.basename(args.config))[0]


class _Progress:
    """A one-line live progress bar on stderr (plain lines when not a terminal)."""

    def __init__(self, total, label=""):
        self.total, self.label = total, label
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, update, total, row):
        width = 24
        done = int(width * update / max(total, 1))
        line = (f"{self.label}[{'#' * done}{'.' * (width - done)}] {update}/{total} "
                f"cost {row['cost_mean']:.4g} (best {row['cost_best']:.4g}) sigma {row['sigma']:.3g} "
                f"rollouts {row['rollouts']} unstable {row['unstable']}"
                f"{' success' if row.get('success') else ''} {time.perf_counter() - self.t0:.1f}s")
        if self.tty:
            print("\r" + line, end="" if update < total else "\n", file=sys.stderr, flush=True)
        elif update == total or update % max(1, total // 10) == 0:
            print(line, file=sys.stderr, flush=True)


def _vector3(text, what):
    try:
        v = np.array([float(t) for t in text.split(",")])
    except ValueError:
        raise ValueError(f"{what}: expected three comma-separated numbers, got {text!r}") from None
    if v.shape != (3,):
        raise ValueError(f"{what}: expected three comma-separated numbers, got {text!r}")
    return v


# --- commands ------------------------------------------------------------------

def cmd_fit(args):
    demos = _load_data(args)
    model = _make_model(args, args.model)
    logger.info("fitting %s to %s: %d demos x %d steps, d=%d", type(model).__name__, demos.name,
                demos.n_demos, demos.n_steps, demos.n_dims)
    m = _fit_to_dir(demos, model, args.out, f"{type(model).__name__} on {demos.name}")
    print(_summary_line(m))
    print(f"wrote {args.out}/model.json, metrics.json, figure.png")
    return 0


def cmd_plot(args):
    model = load_model(args.model)
    demos = _load_data(args) if args.data else None
    if demos is not None and demos.n_dims != model.n_dims_:
        raise ValueError(f"--data {args.data} is {demos.n_dims}-D but the model {args.model} is {model.n_dims_}-D")
    traj = None
    if demos is not None and not args.no_repro:
        dt, n_steps, _ = reproduction_settings(demos)
        traj = model.simulate(demos.positions[:, 0], dt, n_steps)
    out = args.out or os.path.splitext(args.model)[0] + ".png"
    _figure(out, model, demos, traj, os.path.basename(args.model))
    print(f"wrote {out}")
    return 0


def cmd_benchmark_lasa(args):
    lb = lasa_benchmark
    shapes = None
    if args.shapes:
        shapes = [s.strip() for s in args.shapes.split(",") if s.strip()]
        for s in shapes:
            load_lasa(s)  # validates the name before any fitting
    K = 10 if args.K is None else args.K
    n = len(shapes or LASA_SINGLE_PATTERN)
    print(f"LASA benchmark (ds-opt protocol): {n} shapes, objective={args.objective}, K={K}, "
          f"repetitions={args.repetitions}")

    def progress(i, total, name, row):
        print(f"[{i + 1:2d}/{total}] {name:18s} K={row['K']:2d} rmse {row['rmse_train']:6.3f} / "
              f"{row['rmse_test']:6.3f}  dtwd {row['dtwd_train']:7.0f} / {row['dtwd_test']:7.0f}  "
              f"conv {row['converged_fraction']:.2f}  eig {row['max_sym_eig']:.2g}  {row['fit_seconds']:.2f} s",
              flush=True)

    kwargs = dict(eps=args.eps, min_std=args.min_std, max_iter=args.max_iter, n_restarts=args.restarts)
    result = lb.run(shapes, objective=args.objective, n_components=K, repetitions=args.repetitions,
                    seed=args.seed, model_kwargs=kwargs, progress=progress, keep_models=bool(args.plot))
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


def cmd_improve(args):
    doc, name = _task_doc(args)
    out = args.out or os.path.join("runs", name)
    # the overrides go into the config, so that they are checked with it, before the model is fitted
    overrides = {"name": args.optimizer, "exploration": args.exploration, "seed": args.seed, "updates": args.updates}
    doc.setdefault("optimizer", {}).update({k: v for k, v in overrides.items() if v is not None})
    if not args.resume and os.path.exists(os.path.join(out, "checkpoint.json")):
        raise ValueError(f"{out} already holds a run; use --resume to continue it or --out for a new one")
    task = build_task(doc, fit_progress=logger.info)
    run = ImprovementRun(task, out)
    if args.resume and not run.resume():
        logger.info("no checkpoint in %s; starting a new run", out)
    s = run.settings
    print(f"improving {name}: {s['name']} ({s['exploration']} exploration), {s['updates']} updates x "
          f"{s['popsize']} rollouts, seed {s['seed']}")
    result = run.run(_Progress(s["updates"]))
    if not args.no_figures:
        from .plotting import run_figures

        run_figures(out, run, run.snapshot_list())
    print(f"{'success' if result['success'] else 'no success'}: final cost {result['final_cost']:.4g}, "
          f"via-point errors {[round(e, 4) for e in result['via_point_errors']]}, collisions "
          f"{result['collisions']}, goal error {result['goal_error']:.3g}, {result['rollouts']} rollouts, "
          f"{result['seconds']:.1f} s, unstable {result['unstable']}")
    print(f"wrote {out}/config.json, history.csv, result.json, model.json"
          f"{'' if args.no_figures else ', costs.png, rollouts.png'}")
    return 0


def cmd_compare(args):
    doc, name = _task_doc(args)
    out = args.out or os.path.join("runs", f"compare-{name}")
    entries = parse_entries(args.optimizers)
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    task = build_task(doc, fit_progress=logger.info)
    os.makedirs(out, exist_ok=True)

    def progress(label, seed, updates):
        return _Progress(updates, label=f"{label} seed {seed} ")

    def on_entry(label, s):
        print(f"{label}: success {s['success_rate']:.0%}, rollouts to success median {s['median']} "
              f"(IQR {s['q1']}-{s['q3']}), final cost median {s['final_cost_median']:.4g}")

    result = {"task": name, **compare(task, entries, args.seeds, updates=args.updates, progress=progress,
                                      on_entry=on_entry)}
    write_json(os.path.join(out, "compare.json"), result)
    from .plotting import plot_compare

    plot_compare(os.path.join(out, "compare.png"), result["curves"])
    print(f"wrote {out}/compare.json, {out}/compare.png (unstable policies: {result['unstable_total']})")
    return 0


def cmd_simulate(args):
    model = load_model(args.model)
    if model.n_dims_ != 3:
        raise ValueError(f"the Panda needs a 3-D model; {args.model} is {model.n_dims_}-D")
    if args.start:
        starts = np.array([_vector3(s, "--start") for s in args.start])
    elif args.scene == "bucket":
        starts = scenes.make_bucket_demos().positions[:, 0]
    else:
        raise ValueError("give at least one --start X,Y,Z")
    vias = np.array([_vector3(v, "--via") for v in args.via]) if args.via else np.zeros((0, 3))
    force = _vector3(args.force, "--force") if args.force else None
    if not (args.k_p > 0):
        raise ValueError(f"--k-p must be positive, got {args.k_p}")
    base = (_vector3(args.base, "--base") if args.base
            else (np.array([-0.25, 0.0, 0.0]) if args.scene == "bucket" else None))
    time_scale = args.time_scale if args.time_scale is not None else (0.2 if args.scene == "bucket" else 1.0)
    if not (0.0 < time_scale <= 1.0):
        raise ValueError(f"--time-scale must be in (0, 1], got {time_scale}")
    bucket_center = None
    if args.goal:
        goal = _vector3(args.goal, "--goal")
        delta = goal - np.asarray(model.attractor_, float)
        if args.scene == "bucket":
            if abs(delta[2]) > 1e-9:
                raise ValueError(f"--goal: the bucket stands on the table, so the new goal must keep "
                                 f"z = {model.attractor_[2]:g} in the bucket scene")
            bucket_center = (np.asarray(scenes.BUCKET["center"], float) + delta).tolist()
        model = with_goal(model, goal)
    if args.render:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before MuJoCo loads
    from .robot import PandaSim, run_ds, run_summary

    sim = PandaSim(scene=args.scene, base=base, bucket_center=bucket_center)
    for i, x0 in enumerate(starts):  # every start is checked before anything runs
        try:
            sim.ik(x0)
        except ValueError as exc:
            raise ValueError(f"start {i} {np.round(x0, 3).tolist()}: {exc}") from None
    runs, first = [], None
    print(f"simulating {args.model} on the Panda ({args.scene} scene): {len(starts)} start(s), "
          f"{args.duration:g} s each, K_P = {args.k_p:g} N/m")
    for i, x0 in enumerate(starts):
        res = run_ds(sim, model, x0, duration=args.duration / time_scale, k_p=args.k_p, force=force,
                     time_scale=time_scale)
        r = run_summary(res, x0, vias)
        runs.append(r)
        print(f"  start {i}: contacts {r['contacts']}, goal error {r['goal_error']:.4f} m, "
              f"tracking rms {r['tracking_error_rms']:.4f} m, {r['real_time_factor']:.1f}x real time"
              f"{'' if r['stable'] else ', UNSTABLE: ' + str(r['unstable_reason'])}")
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
    write_json(os.path.join(args.out, "result.json"), result)
    if args.render:
        from .robot.render import render_run

        out_dir = args.render if not args.render.endswith(".gif") else os.path.dirname(args.render) or "."
        name = os.path.splitext(os.path.basename(args.render))[0] if args.render.endswith(".gif") else "run"
        paths = render_run(sim, first, out_dir, fps=10, name=name)
        print(f"wrote {paths['gif']}")
    print(f"wrote {args.out}/result.json: contacts {result['contacts']}, goal error {result['goal_error']:.4f} m")
    return 0


def cmd_demo(args):
    t0 = time.perf_counter()
    demos = load_lasa(args.shape).subsample(2)
    print(f"dspolicy demo: learning a stable DS from the LASA '{args.shape}' shape "
          f"({demos.n_demos} demos x {demos.n_steps} samples)")
    model = StableDS(10, objective="rmse", n_restarts=1, random_state=0,
                     convergence={"dt": 0.01, "n_steps": 3000, "tol": 0.1})
    m = _fit_to_dir(demos, model, args.out, f"StableDS on LASA {args.shape}")
    print(_summary_line(m))
    print(f"wrote {args.out}/model.json, {args.out}/metrics.json, {args.out}/figure.png")

    out = os.path.join(args.out, "viapoint")
    print(f"policy improvement: two via-points off the demonstrated '{preset('viapoint')['model']['source']}' "
          f"path, xNES with stability-preserving exploration, {args.updates} updates x 10 rollouts")
    run, result = _demo_improvement("viapoint", args.updates, out)
    print(f"  {'success' if result['success'] else 'no success yet'}: via-point errors "
          f"{[round(e, 3) for e in result['via_point_errors']]} (tolerance {run.via_tol:.3g}), "
          f"first success after {result['rollouts_to_success']} rollouts, unstable policies "
          f"{result['unstable']}")
    print(f"wrote {out}/result.json, history.csv, model.json, costs.png, rollouts.png")
    if not args.no_robot:
        _demo_bucket_on_panda(args)
    print(f"done ({time.perf_counter() - t0:.1f} s in all)")
    return 0


def _demo_improvement(preset_name, updates, out):
    """One improvement run of the demo, from scratch in ``out``, with figures; returns ``(run, result)``."""
    from .plotting import run_figures

    doc = preset(preset_name)
    doc["optimizer"]["updates"] = updates
    run = ImprovementRun(build_task(doc, fit_progress=logger.info), out)
    _clear_previous_run(out)
    result = run.run(_Progress(updates))
    run_figures(out, run, run.snapshot_list())
    return run, result


def _clear_previous_run(out):
    """The demo always starts afresh: remove what an earlier demo wrote to ``out`` (files and folders)."""
    if os.path.exists(os.path.join(out, "checkpoint.json")):
        for name in os.listdir(out):
            path = os.path.join(out, name)
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)


def _demo_bucket_on_panda(args):
    """The demo's last part: improve the bucket reach (3-D, hand model) and run it on the simulated Panda."""
    out = os.path.join(args.out, "bucket")
    print(f"obstacle avoidance: reach into a bucket that the 5 demonstrations pass through, "
          f"xNES, {args.bucket_updates} updates x 10 rollouts (the Panda's hand modelled as spheres)")
    run, result = _demo_improvement("bucket", args.bucket_updates, out)
    test = result.get("test_starts", {})
    print(f"  {'success' if result['success'] else 'no success'}: collisions {result['collisions']} of "
          f"{run.rollouts.n_starts} training starts, {test.get('collisions', '-')} of {test.get('n', 0)} held-out "
          f"starts; goal error {result['goal_error']:.2g} m; unstable policies {result['unstable']}")
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before MuJoCo loads
    from .robot import PandaSim, run_ds, run_summary

    sim = PandaSim("bucket", base=(-0.25, 0.0, 0.0))
    x0 = scenes.make_bucket_demos().positions[0, 0]
    time_scale = 0.2
    res = run_ds(sim, run.mean_model(), x0, duration=5.0 / time_scale, k_p=1000.0, time_scale=time_scale,
                 record_every=100)
    sim_result = {**run_summary(res, x0), "k_p": 1000.0}
    del sim_result["via_point_errors"]
    print(f"  on the simulated Panda (1 kHz impedance control, K_P = 1000 N/m, DS slowed to 0.2x): "
          f"robot-bucket contacts {res['contacts']}, fingertip {1000 * res['goal_error']:.1f} mm from the goal, "
          f"tracking rms {1000 * res['tracking_error_rms']:.1f} mm, {res['real_time_factor']:.0f}x real time")
    panda_dir = os.path.join(out, "panda")
    os.makedirs(panda_dir, exist_ok=True)
    try:
        from .robot.render import render_run

        paths = render_run(sim, res, panda_dir, fps=1, speedup=5.0, png=False, name="reach")
        sim_result["render"] = paths["gif"]
        print(f"wrote {paths['gif']}")
    except Exception as exc:  # noqa: BLE001 - rendering needs OpenGL (EGL); the run itself is done
        sim_result["render_error"] = f"{type(exc).__name__}: {exc}"
        print(f"  (no render: {sim_result['render_error']}; set MUJOCO_GL=egl or osmesa)")
    write_json(os.path.join(panda_dir, "result.json"), sim_result)
    print(f"wrote {out}/result.json, model.json, rollouts.png, {panda_dir}/result.json")


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args.verbose, args.quiet)
    handlers = {"fit": cmd_fit, "plot": cmd_plot, "demo": cmd_demo, "improve": cmd_improve,
                "compare": cmd_compare, "simulate": cmd_simulate}
    try:
        if args.command == "benchmark":
            return cmd_benchmark_lasa(args)
        return handlers[args.command](args)
    except (DSPolicyError, ValueError, OSError) as exc:
        if args.verbose:
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"dspolicy: error: {msg}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except KeyboardInterrupt:
        print("dspolicy: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
