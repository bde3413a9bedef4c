"""The high level: improving a stable DS policy for a task (docs/method.md, sections 3 and 4).

dmpbbo's three roles: the task (its cost), the task solver (rollouts) and the
updater (an optimizer of :mod:`dspolicy.optim`); :class:`ImprovementRun`
runs the loop and keeps the books.

==========================  ================================================
``policy``                  ``DSPolicy``: the searched ``A_k`` (9)-(13),
                            stability-preserving exploration (45)-(49)
``obstacles``               spheres, boxes, cylinders, buckets (signed
                            distances, NumPy and JAX), tool spheres
``costs``                   the named cost terms (14), (61)-(62)
``rollout``                 batched, compiled rollouts, and ``RolloutBase``,
                            the part shared with the impedance rollouts
``executed``                rollouts run by an executor (the simulated arm,
                            ``task.rollouts = "panda"``), costed alike; the
                            stiffness task's too
``impedance``               variable-impedance rollouts and the stiffness
                            policy (50)-(60), (63)
``runtime``                 ``ImpedanceRuntime``: ``f(x_d)`` and the
                            stiffness (60) for one state, in NumPy
``config``                  task configs: schema, validation, ``Task``
``identity``                a run's identity: the config's hash
``presets``                 the built-in tasks (Section VI)
``run``                     ``ImprovementRun``: the loop, checkpoints, resume
``checkpoint``              the checkpoint's format and reader, history.csv
``compare``                 optimizers compared over seeds
==========================  ================================================
"""

from .compare import compare, parse_entries
from .config import ConfigError, Task, build_task, load_config
from .costs import COMPONENTS, CostWeights
from .executed import ExecutedImpedanceRollouts, ExecutedRollouts
from .impedance import ImpedanceRollouts, stiffness_policy
from .obstacles import Box, Bucket, Cylinder, Sphere
from .policy import DSPolicy
from .presets import PRESETS, preset
from .rollout import RolloutResult, Rollouts
from .run import ImprovementRun, initial_step_sizes

__all__ = ["COMPONENTS", "Box", "Bucket", "ConfigError", "CostWeights", "Cylinder", "DSPolicy",
           "ExecutedImpedanceRollouts", "ExecutedRollouts", "ImpedanceRollouts", "ImprovementRun", "PRESETS", "RolloutResult", "Rollouts", "Sphere", "Task",
           "build_task", "compare", "initial_step_sizes", "load_config", "parse_entries", "preset",
           "stiffness_policy"]
