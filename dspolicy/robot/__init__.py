"""A simulated Franka Emika Panda (MuJoCo) executing dspolicy DS policies.

Importing this subpackage imports MuJoCo; ``import dspolicy`` does not.
MuJoCo, gymnasium-robotics (the Panda model) and Pillow (the GIFs) come with
the ``robot`` extra: ``pip install 'dspolicy[robot]'``.

``PandaSim``        scene (floor, table, bucket) + Panda + 1 kHz impedance control
``run_ds``          integrate a 3-D DS for x_d and track it; ``run_summary``
``ArmExecutor``     rollouts on the arm for the high level (``task.rollouts = "panda"``)
``TrackingExecutor`` the stiffness task's rollouts on the arm: x_d(t), K_P(t) and a force
``controller``      the Cartesian impedance law (paper (50)-(52)), contacts
``render_run``      PNG frames and a GIF of a run (``dspolicy.robot.render``)
"""

try:
    import mujoco  # noqa: F401  (first, for the error below)
except ModuleNotFoundError as exc:
    if exc.name != "mujoco":
        raise
    raise ModuleNotFoundError("dspolicy.robot needs MuJoCo, which the robot extra installs: "
                              "pip install 'dspolicy[robot]'", name="mujoco") from exc

from .controller import ContactCounter, ImpedanceController, apply_tool_force
from .panda import BUCKET_CENTER, PandaSim, build_spec, load_panda_spec, panda_asset_dir, run_ds
from .rollouts import ArmExecutor, arm_rollout, evaluate_population, rollout_chunk, run_summary
from .tracking import TrackingExecutor, track, track_chunk, track_population

__all__ = ["PandaSim", "run_ds", "run_summary", "build_spec", "load_panda_spec", "panda_asset_dir",
           "ImpedanceController", "ContactCounter", "apply_tool_force", "BUCKET_CENTER",
           "ArmExecutor", "arm_rollout", "evaluate_population", "rollout_chunk",
           "TrackingExecutor", "track", "track_chunk", "track_population"]
