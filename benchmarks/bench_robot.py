"""Real-time factor of the simulated Panda with the 1 kHz impedance controller in the loop.

One core (MuJoCo is single-threaded; BLAS threads pinned to 1), bucket
scene, a 5 s circular target above the bucket with a sinusoidal stiffness
and an 8 N tool force: simulated time / wall time of ``PandaSim.run``
(controller, contact counting, instability checks and recording included).
Also reported: the physics alone (``mj_step`` with zero torques) for
comparison.  Target: >= 10x real time.

    python benchmarks/bench_robot.py     # prints, writes benchmarks/results/robot.json
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

SECONDS = 5.0
REPEATS = 3
TARGET = 10.0


def run():
    """Median real-time factor (and details) of the controller-in-the-loop simulation."""
    import mujoco

    from dspolicy.robot import PandaSim

    t0 = time.perf_counter()
    sim = PandaSim("bucket")
    build_s = time.perf_counter() - t0
    x0 = np.array([0.5, 0.0, 0.45])

    def target(t):
        return x0 + [0.08 * np.cos(2 * np.pi * 0.5 * t) - 0.08, 0.08 * np.sin(2 * np.pi * 0.5 * t), 0.0]

    rtf, err = [], []
    for _ in range(REPEATS):
        sim.reset(x0=x0)
        res = sim.run(target, duration=SECONDS, k_p=lambda t: 650 + 350 * np.sin(2 * np.pi * t),
                      force=[0.0, 0.0, -8.0])
        assert res["stable"], res["unstable_reason"]
        rtf.append(res["real_time_factor"])
        err.append(res["tracking_error_rms"])
    m, d = sim.model, sim.data
    sim.reset(x0=x0)
    n = int(SECONDS / sim.dt)
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    physics_rtf = SECONDS / (time.perf_counter() - t0)
    med = float(np.median(rtf))
    return {
        "benchmark": "robot",
        "real_time_factor": med,
        "real_time_factor_runs": rtf,
        "target": TARGET,
        "meets_target": med >= TARGET,
        "physics_only_real_time_factor": float(physics_rtf),
        "controller_rate_hz": 1.0 / sim.dt,
        "simulated_seconds": SECONDS,
        "tracking_error_rms": float(np.median(err)),
        "build_seconds": build_s,
        "mujoco": mujoco.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
    }


if __name__ == "__main__":
    doc = run()
    print(json.dumps(doc, indent=1))
    out = os.path.join(HERE, "results", "robot.json")
    from dspolicy._io import write_json

    write_json(out, doc)
    print("wrote", out)
