"""What ``n_components="bic"`` chooses on trajectories: the K by BIC for each LASA shape, against its cap.

For every one of the 26 LASA shapes, at full length (7 x 1000 samples) and subsampled by 10 (7 x 100),
the K that :func:`dspolicy.learn.gmm.select_n_components_bic` picks on the fit's ``[z; zdot]`` (goal-centred,
divided by the RMS radius: what ``StableDS("bic")`` and ``GMRDS("bic")`` see), seed 0, with the caps
``max_components`` = 10 (StableDS's default) and 20.  Reported: the K of each shape and how many shapes pick the
cap itself, where BIC was still falling (docs/method.md, section 2.1; docs/benchmarks.md, "BIC on trajectories").
No timing: nothing here depends on the machine.

    python benchmarks/bench_bic.py          # prints, writes benchmarks/results/bic.json
    python benchmarks/run.py bic            # the same, through make bench
"""

from __future__ import annotations

import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

#: (subsample, max_components) in the order they run
CASES = [(1, 10), (1, 20), (10, 10)]


def joint_samples(demos):
    """The ``[z; zdot]`` (N, 2d) of a fit's BIC: goal-centred, both divided by the RMS radius."""
    from dspolicy.learn.fitdata import as_fit_data, rms_radius

    X, Xdot, goal = as_fit_data(demos, None, None)
    s = rms_radius(X, goal)
    return np.hstack([(X - goal) / s, Xdot / s])


def run(cases=CASES, shapes=None):
    from dspolicy.data import load_lasa
    from dspolicy.data._lasa import LASA_SINGLE_PATTERN
    from dspolicy.learn.gmm import select_n_components_bic

    shapes = list(shapes or LASA_SINGLE_PATTERN)
    rows = []
    for sub, cap in cases:
        ks = {}
        for name in shapes:
            ks[name], _ = select_n_components_bic(joint_samples(load_lasa(name).subsample(sub)), cap, random_state=0)
        n = int(load_lasa(shapes[0]).subsample(sub).lengths[0])
        rows.append({"subsample": sub, "samples_per_demo": n, "max_components": cap,
                     "at_cap": sum(k == cap for k in ks.values()), "n_shapes": len(ks), "K": ks})
        print(f"  subsample {sub:2d} ({n} per demo), max_components {cap}: {rows[-1]['at_cap']} of {len(ks)} "
              f"shapes at the cap; K from {min(ks.values())} to {max(ks.values())}", flush=True)
    return {"rows": rows}


def markdown(doc):
    """The table of docs/benchmarks.md from a result document."""
    lines = ["| samples per demo | max_components | shapes at the cap | K (fewest - most) |", "|---:|---:|---:|---:|"]
    for r in doc["rows"]:
        ks = r["K"].values()
        lines.append(f"| {r['samples_per_demo']} | {r['max_components']} | {r['at_cap']} of {r['n_shapes']} | "
                     f"{min(ks)} - {max(ks)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from dspolicy._io import write_json

    doc = {"benchmark": "bic", **run()}
    write_json(os.path.join(HERE, "results", "bic.json"), doc)
    print(markdown(doc))
