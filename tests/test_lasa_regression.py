"""A fast regression of the LASA benchmark on two shapes, with the benchmark's settings.

Reference values (``dspolicy benchmark lasa``, docs/benchmarks.md):
Sine 1.48 / 2.57 and Worm 1.27 / 2.08 (train / test rmse, mm/s).  The
bounds allow 30% for other seeds, BLAS and JAX versions; the published SEDS
mean over all shapes is 3.58 / 6.34.
"""

import pytest

from dspolicy.evaluate import lasa_benchmark as lb

BOUNDS = {"Sine": (1.95, 3.4), "Worm": (1.65, 2.7)}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_lasa_shape_regression(name):
    doc = lb.run([name])
    row = doc["shapes"][name]
    train_bound, test_bound = BOUNDS[name]
    assert row["rmse_train"] < train_bound
    assert row["rmse_test"] < test_bound
    assert row["converged_fraction"] == 1.0
    assert row["max_sym_eig"] <= -1e-3 + 1e-12
    assert row["dtwd_train"] < 2782 and row["dtwd_test"] < 3954  # the published SEDS means
