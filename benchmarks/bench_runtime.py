"""The NumPy runtime of the field for control loops against ``predict``, one state per call.

A 1 kHz Cartesian controller has 1000 us per cycle for everything; the field
must take a small part of it.  ``model.runtime()`` (dspolicy/learn/runtime.py,
docs/method.md, section 2.9) evaluates ``f(x)`` for one state with NumPy on
preallocated buffers; the baseline, measured in the same run, is
``model.predict`` on the same single states (JAX dispatch).  Model: a
``StableDS`` with K = 10 components in d = 3 (random arrays, fixed seed);
also timed, for information: the same with the speed law of section 3.10
(``speed_A``), with ``max_speed``, and the variable-impedance runtime
(the motion with the speed law and the stiffness (60),
dspolicy/improve/runtime.py).  Each timing is the median over
blocks of calls on 1000 states that change from call to call; the runtime's
velocities are checked against ``predict`` on them.  Target: at most 20 us
per call for the plain model.

    python benchmarks/bench_runtime.py     # prints, writes benchmarks/results/runtime.json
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

K, D = 10, 3
TARGET_US = 20.0
N_STATES = 1000
BLOCKS = 7


def make_model(speed=False, seed=0):
    """A StableDS with K = 10, d = 3 from random arrays: (41) with margin 1 by construction."""
    from dspolicy.learn import StableDS

    rng = np.random.default_rng(seed)

    def stable(n):
        B, N = rng.normal(size=(2, n, D, D))
        return -(B @ np.swapaxes(B, 1, 2)) - 0.5 * np.eye(D) + 0.5 * (N - np.swapaxes(N, 1, 2))

    L = 0.3 * rng.normal(size=(K, D, D))
    covs = L @ np.swapaxes(L, 1, 2) + 0.05 * np.eye(D)
    return StableDS.from_arrays(rng.dirichlet(np.ones(K)), rng.normal(size=(K, D)), covs, stable(K),
                                rng.normal(size=D), speed_A=stable(K) if speed else None)


def per_call_us(call, states, blocks=BLOCKS):
    """Median over ``blocks`` of the mean time of one call (us), every call on the next state."""
    for x in states[:50]:  # warm up (JAX compiles on the first predict)
        call(x)
    times = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for x in states:
            call(x)
        times.append((time.perf_counter() - t0) / len(states) * 1e6)
    return float(np.median(times)), float(np.min(times))


def max_error(model, rt, states):
    """``max |runtime - predict|`` over the states, relative to the largest speed."""
    ref = model.predict(states)
    got = np.array([rt(x).copy() for x in states])
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


def run():
    rng = np.random.default_rng(1)
    doc = {"benchmark": "runtime", "K": K, "d": D, "target_us": TARGET_US, "states": N_STATES, "blocks": BLOCKS}
    model = make_model()
    states = model.means_x_[rng.integers(K, size=N_STATES)] + 0.5 * rng.normal(size=(N_STATES, D))
    rt = model.runtime()
    out = np.empty(D)
    doc["runtime_us"], doc["runtime_us_min"] = per_call_us(rt, states)
    doc["runtime_out_us"], _ = per_call_us(lambda x: rt.velocity(x, out=out), states)
    doc["predict_us"], doc["predict_us_min"] = per_call_us(model.predict, states[:200], blocks=3)
    doc["ratio"] = doc["predict_us"] / doc["runtime_us"]
    doc["meets_target"] = doc["runtime_us"] <= TARGET_US
    doc["max_relative_error"] = max_error(model, rt, states)
    speed = make_model(speed=True)
    rt_s = speed.runtime()
    doc["speed_law_runtime_us"], _ = per_call_us(rt_s, states)
    doc["speed_law_max_relative_error"] = max_error(speed, rt_s, states)
    rt_m = speed.with_max_speed(float(np.median(np.linalg.norm(speed.predict(states), axis=1)))).runtime()
    doc["speed_law_max_speed_runtime_us"], _ = per_call_us(rt_m, states)
    from dspolicy.improve.runtime import ImpedanceRuntime

    rt_i = ImpedanceRuntime(speed, rng.normal(size=K * D * (D + 1)), (200.0, 2000.0))
    doc["impedance_runtime_us"], _ = per_call_us(rt_i, states)
    doc.update({"numpy": np.__version__, "python": platform.python_version(),
                "processor": platform.processor() or platform.machine()})
    return doc


def summary(doc):
    return (f"runtime: {doc['runtime_us']:.1f} us/call (K = {doc['K']}, d = {doc['d']}; target <= "
            f"{doc['target_us']:g}: {'pass' if doc['meets_target'] else 'FAIL'}), predict {doc['predict_us']:.0f} us "
            f"-> {doc['ratio']:.0f}x; with the speed law {doc['speed_law_runtime_us']:.1f} us, and max_speed "
            f"{doc['speed_law_max_speed_runtime_us']:.1f} us, with the stiffness (60) "
            f"{doc['impedance_runtime_us']:.1f} us; max error {doc['max_relative_error']:.1e}")


if __name__ == "__main__":
    doc = run()
    print(json.dumps(doc, indent=1))
    print(summary(doc))
    from dspolicy._io import write_json

    print("wrote", write_json(os.path.join(HERE, "results", "runtime.json"), doc))
