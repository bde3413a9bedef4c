"""What the command line shares: argument checks, the progress line, output-path checks.

Every check here runs before any work; its error names the flag, the bad
value and what is valid (``--subsample: must be an integer >= 1, got 0``).
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import logging
import math
import os
import shutil
import sys
import textwrap
import time

import numpy as np

from ._io import read_json, write_json
from ._rundir import IdentityError, RunDir
from .evaluate import fit_report
from .evaluate.metrics import OUTWARD_HINT
from .exceptions import DSPolicyError
from .improve.schema import ConfigError, config_differences
from .learn.stability import matrix_name

__all__ = ["ArgumentError", "LiveLine", "Progress", "error_message", "simulate_dirs", "RENDER_FPS", "check_number",
           "add_model_args", "check_model_args", "max_components_kwargs",
           "check_output_file", "vector3", "fit_line", "wrap_parts", "figure",
           "fit_to_dir", "summary_line", "FIT_FILES", "SIM_FILES", "n_components_type", "ROBOT_INSTALL",
           "missing_robot_package", "needs_robot"]

logger = logging.getLogger(__name__)

#: the files that ``dspolicy fit`` and ``dspolicy simulate`` write in their folders
FIT_FILES = ("model.json", "metrics.json", "figure.png")
SIM_FILES = ("result.json",)

#: the largest integer a flag may hold (int64)
MAX_INT = 2**63 - 1
#: the width a progress line is cut to (an 80-column terminal, less the cursor)
LINE = 79


class ArgumentError(DSPolicyError):
    """A command-line value that cannot be used."""


def add_model_args(p, n_components, default_objective="mse", default_restarts=2, max_speed=False):
    """The fit's flags (``fit``, ``benchmark lasa``); ``n_components`` parses ``-K``; ``max_speed``: add
    ``--max-speed`` (the model's speed limit, docs/method.md, section 2.8) and ``--max-samples`` (long
    demonstrations, section 2.5)."""
    p.add_argument("--objective", choices=["mse", "likelihood", "rmse"], default=default_objective,
                   help="fit objective (default: %(default)s)")
    p.add_argument("-K", "--K", "--n-components", dest="K", type=n_components, default=None,
                   help="number of Gaussians, or 'bic' (default: bic for fit, 10 for benchmark)")
    p.add_argument("--max-components", type=int, default=None, metavar="N",
                   help="with -K bic: the largest K that BIC tries (default: 10; 15 for --model gmr)")
    p.add_argument("--lyapunov", choices=["identity", "learned"], default="identity",
                   help="Lyapunov function of the stability condition: |x - x_g|^2, or (x - x_g)^T P (x - x_g) with P "
                        "fitted too (docs/method.md, section 2.11; default: %(default)s)")
    p.add_argument("--eps", type=float, default=1e-3, help="stability margin in 1/s (default: %(default)s)")
    p.add_argument("--min-std", type=float, default=0.05,
                   help="floor on component widths, fraction of the data's RMS radius (default: %(default)s)")
    p.add_argument("--restarts", type=int, default=default_restarts,
                   help="independent initialisations (default: %(default)s)")
    p.add_argument("--max-iter", type=int, default=400, help="L-BFGS iterations (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    if max_speed:
        p.add_argument("--max-samples", type=int, default=None, metavar="M",
                       help="for long demonstrations: initialise and search on every ceil(N/M)-th sample, then "
                            "refine on all (docs/method.md, section 2.5; default: all samples throughout)")
        p.add_argument("--max-speed", type=float, default=None, metavar="V",
                       help="speed limit of the model's field, in the data's units per second; the fit ignores "
                            "it, predict, simulate, improve and the robot apply it (default: none)")


def max_components_kwargs(args):
    """``{"max_components": N}`` from ``--max-components``, or ``{}`` (the model's own default)."""
    return {} if args.max_components is None else {"max_components": args.max_components}


def check_model_args(args):
    """Every check of :func:`add_model_args`'s flags, before any work."""
    check_number("--eps", args.eps, low=0, low_open=True)
    check_number("--min-std", args.min_std, low=0, low_open=True, high=1)
    check_number("--restarts", args.restarts, low=1, integer=True)
    check_number("--max-iter", args.max_iter, low=1, integer=True)
    check_number("--seed", args.seed, low=0, integer=True)
    check_number("--max-components", args.max_components, low=1, integer=True)
    if args.max_components is not None and args.K not in (None, "bic"):
        raise ArgumentError(f"--max-components: the cap of -K bic; with -K {args.K} it has nothing to do (drop one)")
    if getattr(args, "max_samples", None) is not None:
        check_number("--max-samples", args.max_samples, low=10, integer=True)
    if getattr(args, "max_speed", None) is not None:
        check_number("--max-speed", args.max_speed, low=0, low_open=True)


def check_number(flag, value, *, low=None, high=None, low_open=False, integer=False, finite=True):
    """Refuse a flag's value outside ``[low, high]`` (``(low, high]`` with ``low_open``)."""
    if value is None:
        return value
    if isinstance(value, int) and abs(value) > MAX_INT:  # beyond int64: no count or size is that large
        raise ArgumentError(f"{flag}: {str(value)[:12]}... ({len(str(abs(value)))} digits) is too large")
    bad = (integer and (isinstance(value, float) and not value.is_integer())) or \
        (finite and not math.isfinite(value)) or math.isnan(value) or \
        (low is not None and (value <= low if low_open else value < low)) or (high is not None and value > high)
    if bad:
        rng = []
        if low is not None:
            rng.append(f"{'>' if low_open else '>='} {low:g}")
        if high is not None:
            rng.append(f"<= {high:g}")
        kind = "an integer" if integer else ("a finite number" if finite else "a number")
        raise ArgumentError(f"{flag}: must be {kind}{' ' + ' and '.join(rng) if rng else ''}, got {value:g}")
    return value


def n_components_type(text):
    """The argparse type of ``-K``: an integer >= 1, or ``"bic"``."""
    if text.lower() == "bic":
        return "bic"
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'bic', got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"K must be >= 1, got {value}")
    return value


def check_output_file(flag, path):
    """Refuse an output file that cannot be written, before the work that produces it."""
    if path is None:
        return
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ArgumentError(f"{flag}: {path} is a folder; give a file name")
    if os.path.exists(path):
        if not os.access(path, os.W_OK):
            raise ArgumentError(f"{flag}: {path} is not writable")
        return
    folder = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(folder):
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise ArgumentError(f"{flag}: cannot create {path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ArgumentError(f"{flag}: cannot write {path}: {folder} is not writable")


def vector3(text, what):
    """Three comma-separated finite numbers."""
    try:
        v = np.array([float(t) for t in text.split(",")])
    except ValueError:
        raise ArgumentError(f"{what}: expected three comma-separated numbers, got {text!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ArgumentError(f"{what}: expected three comma-separated finite numbers, got {text!r}")
    return v


def error_message(exc):
    """One line for an input error; an OSError as ``file: reason``, without Python's ``[Errno N]``."""
    if isinstance(exc, OSError) and exc.strerror:
        where = os.fspath(exc.filename) if exc.filename is not None else ""
        msg = exc.strerror if (not where or where in exc.strerror) else f"{where}: {exc.strerror}"
    else:
        msg = str(exc).strip()
    return msg.splitlines()[0] if msg else type(exc).__name__


def check_resume(rd, config, **kwargs):
    """``rd.check(**kwargs)``; a resume refused for another config names the settings that differ.

    They are read from the run's ``config.json`` (the resolved config it ran with), up to three.
    """
    try:
        return rd.check(**kwargs)
    except IdentityError as exc:
        try:
            changed = config_differences(read_json(os.path.join(rd.root, "config.json")), config)
        except (OSError, DSPolicyError, ValueError):
            raise exc from None
        if not changed:
            raise
        more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
        raise IdentityError(f"{rd.root}: the run there was made with another config (changed: "
                            f"{'; '.join(changed[:3])}{more}); --resume needs that run's own config, or use "
                            f"another --out") from None


def fit_line(text, width=LINE):
    """``text`` cut to ``width`` characters (``...`` at the end when cut)."""
    return text if len(text) <= width else text[: width - 3] + "..."


def wrap_parts(first, parts, width=LINE, indent="  "):
    """``first`` and ``parts`` joined by ``", "`` on as many lines as ``width`` needs, broken between parts
    (the next lines indented), each line at most ``width`` (:func:`fit_line`); one string.

    For result lines (a comparison's optimizer, a suite's), which must not lose their last numbers to a cut.
    """
    lines, line = [], first
    for part in parts:
        if len(line) + 2 + len(part) <= width:
            line += ", " + part
        else:
            lines.append(line + ",")
            line = indent + part
    return "\n".join(fit_line(text, width) for text in [*lines, line])


def _best(row):
    """``best COST``: the best mean policy's cost so far (``cost_best_mean``, what ``optimizer.result =
    "best"`` returns; a success beats a lower failing cost), then ``growing NN%`` while the obstacles grow."""
    text = f"best {row['cost_best_mean']:.4g}"
    if row.get("growth", 1.0) < 1.0:
        text += f" growing {row['growth']:.0%}"
    return text


class LiveLine:
    """A line on stderr that redraws itself on a terminal, at most 79 columns (plain lines otherwise).

    The base of :class:`Progress` and of the sweeps' progress (``dspolicy._sweep.SweepLine``).
    """

    #: whether a terminal's line was left without its newline (the last :meth:`show` was not ``last``)
    drawn = False

    @staticmethod
    def end():
        """End a line left open on the terminal (Ctrl-C in the middle of a sweep), so that what is printed
        next starts on a line of its own."""
        if LiveLine.drawn:
            print(file=sys.stderr, flush=True)
            LiveLine.drawn = False

    def __init__(self):
        self.tty = sys.stderr.isatty()
        self.width = min(LINE, shutil.get_terminal_size((80, 24)).columns - 1) if self.tty else LINE

    def clear(self):
        """Blank the line on a terminal, so that a line printed next (on stdout) starts clean; the next
        :meth:`show` draws it again."""
        if self.tty:
            print("\r" + " " * self.width + "\r", end="", file=sys.stderr, flush=True)
            LiveLine.drawn = False

    def show(self, line, last, plain):
        """Draw ``line`` (cut to the width); ``last`` ends it with a newline; ``plain``: whether a
        non-terminal gets this line (a log needs fewer lines than a live display)."""
        line = fit_line(line, self.width)
        if self.tty:  # padded, so that a shorter line clears the longer one before it
            print("\r" + line.ljust(self.width), end="\n" if last else "", file=sys.stderr, flush=True)
            LiveLine.drawn = not last
        elif plain or last:
            print(line, file=sys.stderr, flush=True)


class Progress(LiveLine):
    """A one-line live progress bar on stderr, at most 79 columns (plain lines when not a terminal).

    ``[########........] 12/200 cost 3.21 best 2.9 sigma 0.08 unstable 0 4s``: the mean policy's cost,
    the best mean's so far (the result's), the step size, the unstable samples, ``ok`` when the mean
    succeeds, and the time.
    """

    def __init__(self, total, label=""):
        super().__init__()
        self.total, self.label = total, label
        self.t0 = time.perf_counter()

    def __call__(self, update, total, row):
        bar = 16
        done = int(bar * update / max(total, 1))
        line = (f"{self.label}[{'#' * done}{'.' * (bar - done)}] {update}/{total} cost {row['cost_mean']:.4g} "
                f"{_best(row)} sigma {row['sigma']:.2g}"
                f"{' unstable ' + str(row['unstable']) if row['unstable'] else ''}"
                f"{' ok' if row.get('success') else ''} {time.perf_counter() - self.t0:.0f}s")
        self.show(line, last=update >= total, plain=update % max(1, total // 10) == 0)


def figure(path, model, demos, traj, title):
    """The figure of a fitted model: streamlines (2-D, 3-D) or time series (other dimensions)."""
    from .plotting import save_ds_figure, save_time_series_figure

    if model.n_dims_ in (2, 3):
        save_ds_figure(path, model, demos, traj, title=title)
    elif demos is not None:
        save_time_series_figure(path, demos, traj, title=title)
    else:
        raise ValueError(f"nothing to draw for a {model.n_dims_}-D model without --data")


def fit_to_dir(demos, model, rd, title, preprocessing=None):
    """Fit ``model`` on ``demos``; write ``model.json``, ``metrics.json``, ``figure.png`` in the open RunDir ``rd``.

    ``preprocessing``: what was done to the data before (``--subsample``, ``--smooth``, ``--trim-rest``), kept in
    ``metrics.json`` so that two fits of one source with other preprocessing can be told apart.
    """
    t0 = time.perf_counter()
    model.fit(demos)
    seconds = time.perf_counter() - t0
    logger.info("fitted in %.1f s; reproducing the %d demonstrations and scoring them", seconds, demos.n_demos)
    metrics_doc, traj = fit_report(model, demos)
    metrics_doc["fit_seconds"] = seconds
    metrics_doc["data"] = demos.name
    if preprocessing is not None:
        metrics_doc["preprocessing"] = dict(preprocessing)
    model.save(rd.path("model.json"))
    write_json(rd.path("metrics.json"), metrics_doc)
    figure(rd.path("figure.png"), model, demos, traj, title)
    return metrics_doc


def summary_line(m, hint=True):
    """Two lines on a fit, from its ``metrics.json``; with ``hint`` (``dspolicy fit``), a note when the data move
    away from the goal where the fit's Lyapunov function cannot (:data:`~dspolicy.evaluate.metrics.OUTWARD_HINT`)."""
    s = m["stability"]
    At = matrix_name(s.get("lyapunov", "identity"))  # under a learned P: A~ = R A R^-1 (method.md, 2.11)
    out = (f"{m['model']} K={m['n_components']} d={m['n_dims']}: rmse {m['rmse']:.3g}, edot {m['edot']:.3g}, "
           f"converged {m['converged_fraction']:.0%},\n  max eig({At}+{At}^T) {s['max_sym_eig']:.3g} "
           f"({'stable' if s['stable'] else 'NOT stable'}), fit {m['fit_seconds']:.2f} s")
    if hint and m["model"] == "StableDS" and s.get("lyapunov", "identity") == "identity" and \
            m.get("outward_fraction", 0.0) >= OUTWARD_HINT:
        out += "\n" + textwrap.fill(
            f"note: {m['outward_fraction']:.0%} of the demonstrated speed points away from the goal, which no field "
            "stable under |x - x_g|^2 can follow; --lyapunov learned fits the Lyapunov function too, which relaxes "
            "that limit (docs/method.md, section 2.11)", LINE, subsequent_indent="  ", break_on_hyphens=False)
    return out


#: frames per simulated second of simulate --render
RENDER_FPS = 10


def simulate_dirs(args, time_scale):
    """The RunDirs of ``simulate``: ``--out`` (result.json), and ``(RunDir, name)`` of ``--render`` or None.

    The render folder owns the GIF and the PNG frames it may write (at most one per 1/RENDER_FPS s of the
    run); when it is ``--out`` itself, one RunDir owns both.
    """
    if not args.render:
        return RunDir(args.out, "simulate", SIM_FILES, inputs=[args.model]), None
    gif = args.render.endswith(".gif")
    check_output_file("--render", args.render if gif else os.path.join(args.render, "run.gif"))
    if gif:  # a file the user named: written there (atomically), with no frames and no folder claimed
        return RunDir(args.out, "simulate", SIM_FILES, inputs=[args.model]), (None, args.render)
    out_dir = (os.path.dirname(args.render) or ".") if gif else args.render
    name = os.path.splitext(os.path.basename(args.render))[0] if gif else "run"
    n_frames = int(args.duration / time_scale * RENDER_FPS) + 2
    files = (f"{name}.gif",) + tuple(f"{name}_{i:04d}.png" for i in range(n_frames))
    if os.path.realpath(out_dir) == os.path.realpath(args.out):
        rd = RunDir(args.out, "simulate", SIM_FILES + files, inputs=[args.model])
        return rd, (rd, name)
    return (RunDir(args.out, "simulate", SIM_FILES, inputs=[args.model]),
            (RunDir(out_dir, "render", files, inputs=[args.model]), name))


#: the packages of the ``robot`` extra (pyproject.toml): import name -> the name pip installs
ROBOT_PACKAGES = {"mujoco": "mujoco", "gymnasium_robotics": "gymnasium-robotics", "PIL": "Pillow"}
ROBOT_INSTALL = "pip install 'dspolicy[robot]'"


def attach_arm(task):
    """Plug the simulated arm into ``task`` when ``task.rollouts = "panda"``; returns the task.

    Here, above both, because the high level and the robot share a layer and
    import neither the other (dspolicy/__init__.py): the high level only knows
    an executor callable (dspolicy.improve.executed), the robot only runs DS
    models (dspolicy.robot.rollouts).
    """
    t = task.config["task"]
    if t["rollouts"] == "panda" and task.executor is None:
        from .robot import ArmExecutor, TrackingExecutor  # MuJoCo

        task.executor = (TrackingExecutor if t["impedance"] is not None else ArmExecutor).from_config(t)
        for field, points, starts in (("task.starts", task.starts, True), ("task.test_starts", task.test_starts, True),
                                      ("the goal (the model's attractor)", np.reshape(task.goal, (1, -1)), False)):
            bad = task.executor.first_unreachable(points) if len(points) else None
            if bad is not None:  # found before the fit, not by a worker in the middle of the run
                which = f"start {bad[0]} of {len(points)}: " if starts else ""
                raise ConfigError(f"{field}: {which}{bad[1]}; on the arm (task.rollouts = 'panda') every start and "
                                  f"the goal must be reachable")
    return task


def missing_robot_package():
    """The pip name of the first package of the ``robot`` extra that is not installed, or None.

    Found with :func:`importlib.util.find_spec`, which imports none of them.
    """
    for module, package in ROBOT_PACKAGES.items():
        if importlib.util.find_spec(module) is None:
            return package
    return None


def needs_robot(command):
    """``command(args)``, with a missing package of the ``robot`` extra turned into one error line naming it.

    Only a :class:`ModuleNotFoundError` for one of :data:`ROBOT_PACKAGES` is turned into an
    :class:`ArgumentError` (exit status 2); any other error passes unchanged.
    """

    @functools.wraps(command)
    def run(args):
        try:
            return command(args)
        except ModuleNotFoundError as exc:
            package = ROBOT_PACKAGES.get((exc.name or "").split(".")[0])
            if package is None:
                raise
            raise ArgumentError(f"'dspolicy {args.command}' needs the robot extra ({package} is not installed): "
                                f"{ROBOT_INSTALL}") from None

    return run
