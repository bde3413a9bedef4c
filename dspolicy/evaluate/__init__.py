"""Evaluating fitted dynamical systems.

==========================  ================================================
``imitation``               the imitation error of a policy (DTW per point)
``metrics``                 rmse, edot (velocities); DTW distance, swept
                            error area (trajectories); arrival checks
``report``                  the report of ``dspolicy fit`` (``metrics.json``)
``lasa_benchmark``          the ds-opt LASA protocol (``dspolicy benchmark
                            lasa``)
==========================  ================================================
"""

from . import imitation, lasa_benchmark, metrics
from .report import fit_report, reproduction_settings

__all__ = ["fit_report", "imitation", "lasa_benchmark", "metrics", "reproduction_settings"]
