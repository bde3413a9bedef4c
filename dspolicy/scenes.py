"""The bucket scene of the obstacle task (paper Section VI-A), shared by the presets and the robot.

One definition of the bucket (:data:`BUCKET`, a config entry of
:class:`dspolicy.improve.obstacles.Bucket` in world coordinates), its goal,
the Panda hand as spheres around the tool point, and the synthetic
demonstrations of the reach (:func:`make_bucket_demos`).  Coordinates are
metres, in the world frame of :mod:`dspolicy.robot` (the table top at
``z = 0``).
"""

from __future__ import annotations

import numpy as np

from .data import Demonstrations

__all__ = ["BUCKET", "BUCKET_GOAL", "PANDA_HAND_SPHERES", "PANDA_CARTESIAN_SPEED", "PANDA_CARTESIAN_ACCELERATION",
           "PANDA_TOOL_SPEED", "BUCKET_TIME_SCALE", "PANDA_PLANE", "PANDA_STEP", "DEFAULT_ARM", "arm_timing",
           "make_bucket_demos"]

#: the bucket of the 3-D obstacle task (Section VI-A): open-topped, on the table (z = 0)
BUCKET = {"type": "bucket", "center": [0.5, 0.0, 0.0], "radius": 0.15, "height": 0.15, "wall": 0.01,
          "bottom": 0.01}
BUCKET_GOAL = (0.5, 0.0, 0.03)
#: The Panda's hand and wrist as spheres ``[dx, dy, dz, r]`` around the tool
#: point (the fingertips; hand pointing down, arm reaching from -x, as in
#: ``dspolicy.robot`` with the base at (-0.25, 0, 0)).  Measured from the
#: collision geometry of the gymnasium-robotics Panda at the goal
#: (``docs/robot.md``): the fingers (within 3.5 cm of the axis, up to 10 cm
#: above the tips), the hand (a 0.2 x 0.06 m box 8-18 cm above the tips, its
#: corners 0.104 m from the axis: three spheres of radius 0.11 cover it at
#: every height) and, roughly, link 6 (towards the base, from 19 cm up).
PANDA_HAND_SPHERES = [[0.0, 0.0, 0.02, 0.035], [0.0, 0.0, 0.10, 0.11], [0.0, 0.0, 0.13, 0.11],
                      [0.0, 0.0, 0.16, 0.11], [-0.05, 0.0, 0.27, 0.10]]

#: Franka Emika Panda's documented Cartesian limits: translational speed (m/s) and acceleration (m/s^2)
PANDA_CARTESIAN_SPEED = 1.7
PANDA_CARTESIAN_ACCELERATION = 13.0
#: the speed limit of the bucket task's DS (m/s, the tool point's; the model's ``max_speed``, docs/method.md,
#: section 2.8).  Lower than PANDA_CARTESIAN_SPEED: on the simulated arm (base (-0.25, 0, 0), docs/robot.md)
#: the peak joint speed over its limit grows about in proportion to the tool speed, 0.44 at 0.25 m/s and 0.92
#: at 0.5 m/s from the benchmark's starts, so 0.4 m/s keeps a margin of about a quarter on every joint.
PANDA_TOOL_SPEED = 0.4
#: the arm's settings of a task (``task.arm``, :class:`dspolicy.improve.schema.ArmSection`, and the defaults of
#: :class:`dspolicy.robot.ArmExecutor`): the base of docs/robot.md (every start of the bucket's box in reach),
#: the stiffness of the transfer runs (N/m), and Franka's Cartesian acceleration for the start ramp
DEFAULT_ARM = {"base": [-0.25, 0.0, 0.0], "k_p": 1000.0, "max_acceleration": PANDA_CARTESIAN_ACCELERATION}
#: the time scale that keeps a DS without a speed limit within the joints' limits in the bucket scene
#: (docs/robot.md: the improved bucket DS without its limit trips them at 0.5)
BUCKET_TIME_SCALE = 0.2
#: the simulated arm's control and physics step (s): 1 kHz
PANDA_STEP = 0.001
#: Where a 2-D task lies on the simulated arm (``task.arm.plane``, docs/robot.md): the horizontal plane
#: ``world = origin + u e_u + v e_v`` (m), task u along world y and task v along world x, 0.25 m above the table and
#: 0.40 m in front of the default base (-0.25, 0, 0), as in benchmarks/bench_panda_stiffness.py (base at the origin,
#: plane origin (0.40, 0.235, 0.25)); the normal axis (world z) is held at ``k_normal`` (N/m).
PANDA_PLANE = {"origin": [0.15, 0.235, 0.25], "e_u": [0.0, 1.0, 0.0], "e_v": [1.0, 0.0, 0.0], "k_normal": 1000.0}


def arm_timing(max_speed, scene):
    """``(time_scale, max_acceleration)`` for a DS on the simulated Panda, from its ``max_speed`` (docs/robot.md).

    A DS with a speed limit runs at its own speed, starting from rest under
    Franka's Cartesian acceleration (``PANDA_CARTESIAN_ACCELERATION``); one
    without runs ``BUCKET_TIME_SCALE`` times slower in the bucket scene (at
    its own speed elsewhere), with no start ramp (``None``).
    """
    if max_speed is not None:
        return 1.0, PANDA_CARTESIAN_ACCELERATION
    return (BUCKET_TIME_SCALE if scene == "bucket" else 1.0), None


def make_bucket_demos(n_demos=5, n_steps=300, dt=0.01, seed=0):
    """Five synthetic demonstrations of a reach to the bottom of a bucket.

    The demonstrations were "recorded without the bucket": smooth,
    minimum-jerk-like curves from starts above the table, 0.35-0.45 m from
    the bucket, that come down to the goal at the bottom centre
    :data:`BUCKET_GOAL`.  They pass below the rim, so the imitated DS
    collides with the bucket wall (radius 0.15 m, height 0.15 m).

    Returns
    -------
    Demonstrations
        ``n_demos`` demos of ``n_steps`` samples in 3-D (metres).
    """
    rng = np.random.default_rng(seed)
    goal = np.asarray(BUCKET_GOAL, float)
    t = np.linspace(0.0, 1.0, n_steps)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5  # minimum-jerk phase
    pos = np.empty((n_demos, n_steps, 3))
    for i in range(n_demos):
        angle = np.deg2rad(180 + rng.uniform(-35, 35))
        r = rng.uniform(0.35, 0.45)
        start = goal + np.array([r * np.cos(angle), r * np.sin(angle), 0.0])
        start[2] = rng.uniform(0.22, 0.32)
        line = start + s[:, None] * (goal - start)
        # a gentle sideways bow, zero at both ends
        bow = 0.04 * rng.uniform(-1, 1) * np.sin(np.pi * s)
        normal = np.array([-np.sin(angle), np.cos(angle), 0.0])
        pos[i] = line + bow[:, None] * normal
    return Demonstrations(pos, dt=dt, goal=goal, name="bucket")
