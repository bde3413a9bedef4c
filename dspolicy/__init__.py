"""dspolicy: stable dynamical-system policies from demonstrations, improved by xNES.

The maths is in ``docs/method.md``; the package follows it, from the data to
the robot.  The table is in layers: a subpackage imports only subpackages
of the layers above its own, never one beside it (``learn`` and ``optim``,
``evaluate`` and ``scenes``, ``improve`` and ``robot`` share a layer), and
never the top-level ``dspolicy``; tests/test_layout.py checks it:

==============================  ==============================================
``dspolicy.exceptions``         input errors (``ValueError`` subclasses),
                                ``NotFittedError``
``dspolicy._version``           ``__version__``, from the package metadata
``dspolicy._jobs``              what a running sweep job tells its sweep:
                                its updates, and whether it was cancelled
``dspolicy._pinning``           one CPU per local worker: the most idle ones
``dspolicy._io``                atomic file writes, the JSON codec
``dspolicy._jax``               JAX in 64-bit mode
``dspolicy.limits``             the size limits checked before any work
``dspolicy._engine``            where a sweep's jobs run: inline, a local
                                Dask cluster or a scheduler (imports Dask
                                only then, the ``cluster`` extra)
``dspolicy._rundir``            run directories: one writer (a lock), files
                                owned by the run that wrote them
``dspolicy.data``               demonstrations: the container, LASA, CSV,
                                NPZ, synthetic data
``dspolicy.learn``              the low level: EM, the GMR field (4)-(8), the
                                stability condition (41), ``GMRDS``,
                                ``StableDS`` (44), new goals, model files
``dspolicy.optim``              xNES, CMA-ES (pycma), PI^BB: ask / tell
``dspolicy.evaluate``           metrics (rmse, edot, DTWD, SEA), fit reports,
                                the ds-opt LASA benchmark
``dspolicy.scenes``             the bucket scene and the Panda hand spheres,
                                shared by the tasks and the robot
``dspolicy.improve``            the high level: the policy and its stable
                                exploration (45)-(49), obstacles, costs (14),
                                rollouts, variable impedance (50)-(63), task
                                configs, presets, the improvement loop,
                                optimizer comparisons
``dspolicy.robot``              a simulated Franka Emika Panda (MuJoCo), 1 kHz
                                impedance control, rollouts on the arm for
                                the high level; imports MuJoCo, which the
                                ``robot`` extra installs
``dspolicy.plotting``           figures; imports matplotlib
``dspolicy._cliutil``           the command line's checks and progress line
``dspolicy._demo``              ``dspolicy demo``
``dspolicy._suite``             ``dspolicy suite``
``dspolicy._sweep``             ``--jobs`` / ``--scheduler``, the sweeps'
                                progress line, ``dspolicy compare``
``dspolicy._export``            ``dspolicy export``
``dspolicy.cli``                the ``dspolicy`` command line
``dspolicy.__main__``           ``python -m dspolicy``
==============================  ==============================================

Notation (docs/method.md, section 1)
------------------------------------
``d``         dimension of the state ``x``
``K``         number of Gaussian components, index ``k``
``x, xd``     position and velocity; demonstrations are arrays of shape
              ``(n_demos, n_steps, d)``
``x_g``       the attractor (goal)
``w_k(x)``    mixture weights from the position marginal
              ``pi_k, mu_k^x, S_k^xx``
``A_k, b_k``  local linear systems (the paper's Lambda_k, d_k);
              ``f(x) = sum_k w_k(x) (A_k x + b_k)``
``eps``       stability margin: ``A_k + A_k^T <= -eps I``, ``b_k = -A_k x_g``

All public functions take and return NumPy arrays; JAX is used inside, in
64-bit mode.  ``import dspolicy`` imports neither MuJoCo nor matplotlib.
"""

from ._version import __version__
from .data import Demonstrations, load_lasa
from .exceptions import (
    DataError,
    DSPolicyError,
    LongDemonstrationWarning,
    ModelFileError,
    NoisyVelocityWarning,
    NotFittedError,
    OutlierDemoWarning,
)
from .learn import GMRDS, StabilityReport, StableDS, load_model, with_goal

__all__ = [
    "Demonstrations",
    "load_lasa",
    "GMRDS",
    "StableDS",
    "StabilityReport",
    "load_model",
    "with_goal",
    "DSPolicyError",
    "DataError",
    "ModelFileError",
    "NotFittedError",
    "LongDemonstrationWarning",
    "NoisyVelocityWarning",
    "OutlierDemoWarning",
    "__version__",
]
