"""The built-in tasks (``dspolicy improve --preset NAME``), the experiments of the paper's Section VI.

``examples/*.toml`` hold the same configs as files; a test checks that they
agree.  The presets reproduce the paper's experiments, so they use the
paper's method: raw costs with its weights (``cost.normalize = false``, no
imitation term), ``paper`` exploration, the field's own speed, no restarts and no obstacle growth.  A task of one's own
starts from the defaults instead (docs/improvement.md).  docs/method.md, section 7, says which experiment each one
reproduces.
"""

from __future__ import annotations

import copy

from ..scenes import BUCKET, PANDA_HAND_SPHERES, PANDA_TOOL_SPEED
from .config import ConfigError

__all__ = ["PRESETS", "preset"]

PRESETS = {
    # Section 6 via-point comparison: a DS learned on a LASA shape, two via-points off the path
    "viapoint": {
        "model": {"source": "lasa:Sine", "n_components": 5, "objective": "mse", "subsample": 2,
                  "demos": [0, 1, 2, 3]},
        "task": {"starts": "demos", "dt": 0.01, "n_steps": 600,
                 "via_points": [[-26.7, 11.2], [-17.2, 6.4]],
                 "success": {"via_point_tol": 0.01, "goal_tol": 0.01}},
        "cost": {"terminal": 1.0, "via_point": 1.0, "acceleration": 1e-3, "velocity": 0.0, "control": 1e-6,
                 "normalize": False},
        "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.1, "popsize": 10, "updates": 200,
                      "seed": 0, "restarts": 0, "obstacle_growth": 0.0,
                      "result": "final", "speed": "free", "local_width": 0.0},
    },
    # Section VI-A: 3-D obstacle avoidance, reach into a bucket
    "bucket": {
        # the tool's speed limit on the Panda (docs/robot.md), seen by the optimizer's rollouts (section 2.8)
        "model": {"source": "bucket", "n_components": 5, "objective": "mse", "max_speed": PANDA_TOOL_SPEED},
        # improved from the 5 demo starts and 20 random starts above the table (seed 1);
        # evaluated from 10 other random starts (seed 0) that the optimizer never sees
        "task": {"starts": ["demos", {"random": 20, "low": [0.0, -0.25, 0.22], "high": [0.3, 0.25, 0.35],
                                      "seed": 1}],
                 "dt": 0.01, "n_steps": 500, "obstacles": [BUCKET], "tool_spheres": PANDA_HAND_SPHERES,
                 "success": {"goal_tol_abs": 0.01},
                 "test_starts": {"random": 10, "low": [0.0, -0.25, 0.22], "high": [0.3, 0.25, 0.35], "seed": 0}},
        # (62) with alpha = (1e-5, 0.1, 1e-3); the terminal weight is large because distances are
        # in metres: with weight 1 a policy that stalls 12 cm short of the goal costs only 0.014
        "cost": {"terminal": 1000.0, "acceleration": 1e-5, "velocity": 0.1, "control": 1e-3, "normalize": False},
        "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.3, "popsize": 10, "updates": 200,
                      "seed": 0, "restarts": 0, "obstacle_growth": 0.0,
                      "result": "final", "speed": "free", "local_width": 0.0},
    },
}


# Section VI-B: stiffness learning under F_ext = [0, 8] N (dspolicy.improve.impedance; docs/stiffness.md).
# LASA Sine is fitted in its own units and laid out at robot scale (model.scale = 1e-2: a 0.57 m
# workspace diagonal, so the 1 % tolerance is 5.7 mm); the via-points lie on the mean demonstration
# at 20/40/60/80 % of its length; squared position errors weigh 1e6 (mm^2).  The motion and the
# stiffness parameters get separate initial step sizes (sigma0 relative to the RMS of the A_k,
# sigma0_stiffness in logit units of the sigmoid (60)).
PRESETS["stiffness"] = {
    "model": {"source": "lasa:Sine", "n_components": 5, "objective": "mse", "subsample": 2,
              "demos": [0, 1, 2, 3], "scale": 1e-2},
    "task": {"starts": [[-0.4689, 0.01115]], "dt": 0.001, "n_steps": 7000,
             "via_points": [[-0.39524, 0.16497], [-0.2975, 0.0172], [-0.16855, -0.02843], [-0.04689, 0.10236]],
             "success": {"via_point_tol": 0.01, "goal_tol": 0.01},
             "impedance": {"k_bounds": [100.0, 3000.0], "mass": 1.0, "damping": "unit", "force": [0.0, 8.0]}},
    "cost": {"terminal": 1e6, "via_point": 1e6, "acceleration": 1e-3, "velocity": 0.0, "control": 1e-6,
             "stiffness": 2e-4, "normalize": False},
    "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.005, "sigma0_stiffness": 0.5,
                  "popsize": 10, "updates": 100, "seed": 0, "restarts": 0, "obstacle_growth": 0.0,
                  "result": "final", "speed": "free", "local_width": 0.0},
}


def preset(name):
    """A copy of a built-in task config."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[name])
