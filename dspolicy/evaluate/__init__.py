"""Evaluating fitted dynamical systems.

==========================  ================================================
``metrics``                 rmse, edot (velocities); DTW distance, swept
                            error area (trajectories); arrival checks
``report``                  the report of ``dspolicy fit`` (``metrics.json``)
``lasa_benchmark``          the ds-opt LASA protocol (``dspolicy benchmark
                            lasa``)
==========================  ================================================
"""

from . import lasa_benchmark, metrics
from .report import fit_report, reproduction_settings

__all__ = ["fit_report", "lasa_benchmark", "metrics", "reproduction_settings"]
