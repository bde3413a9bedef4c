"""dspolicy: stable dynamical-system policies from demonstrations, improved by xNES.

The package reads like the paper, in this order:

==============================  ==============================================
``dspolicy.data``               demonstrations: loaders, preprocessing
``dspolicy.gmm``                Gaussian mixtures fitted by EM, eq. (2)-(3)
``dspolicy.gmr``                GMR velocity field f(x), eq. (4)-(8) (JAX)
``dspolicy.ds``                 fitted DS base class, unconstrained ``GMRDS``
``dspolicy.stable``             the constrained fit (41)-(44), ``StableDS``
``dspolicy.metrics``            rmse, edot, DTWD, swept error area
``dspolicy.lasa_benchmark``     the ds-opt LASA protocol
``dspolicy.optim``              xNES, CMA-ES (pycma), PI^BB: ask / tell
``dspolicy.policy``             improvable DS policy, stable exploration (45)-(49)
``dspolicy.obstacles``          spheres, boxes, cylinders, buckets (SDFs)
``dspolicy.costs``              cost terms (14), (61), (62), named
``dspolicy.rollout``            compiled, batched rollouts (JAX)
``dspolicy.tasks``              task configs, presets
``dspolicy.improve``            improvement runs, checkpoints, resume
``dspolicy.plotting``           streamline figures (imports matplotlib)
``dspolicy.plotting_improve``   learning-curve and rollout figures
``dspolicy.cli``                the ``dspolicy`` command line
==============================  ==============================================

Notation (as in NOTES.md)
-------------------------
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

from .data import Demonstrations, load_lasa
from .ds import GMRDS, StabilityReport, with_goal
from .exceptions import DataError, DSPolicyError, ModelFileError, OutlierDemoWarning
from .stable import StableDS

__version__ = "0.1.0"

__all__ = [
    "Demonstrations",
    "load_lasa",
    "GMRDS",
    "StableDS",
    "StabilityReport",
    "with_goal",
    "DSPolicyError",
    "DataError",
    "ModelFileError",
    "OutlierDemoWarning",
    "__version__",
]
