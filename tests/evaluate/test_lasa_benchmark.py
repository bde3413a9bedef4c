"""Tests of dspolicy.evaluate.lasa_benchmark: the ds-opt LASA protocol (docs/method.md, 7), its summary
and tables.

The fast tests use hand-made documents and hand-built linear models
``f(x) = A x`` with ``A = -c I`` (one component: the weight is 1 everywhere,
docs/method.md 2.2), whose protocol reproductions (forward Euler at
``dt = 0.01`` from sample 20) are ``(1 - 0.01 c)^j x_19``.

The slow test is a regression of the benchmark on two shapes, with the
benchmark's settings.  Reference values (``dspolicy benchmark lasa``,
docs/benchmarks.md): Sine 1.49 / 2.59 and Worm 1.25 / 2.04 (train / test
rmse, mm/s).  The bounds allow 30% for other seeds, BLAS and JAX versions;
the published SEDS mean over all shapes is 3.58 / 6.34.
"""

import math
import warnings

import numpy as np
import pytest

from dspolicy import StableDS
from dspolicy.data import Demonstrations, load_lasa
from dspolicy.evaluate import lasa_benchmark as lb
from dspolicy.evaluate import metrics
from dspolicy.exceptions import OutlierDemoWarning

BOUNDS = {"Sine": (1.95, 3.4), "Worm": (1.65, 2.7)}


def _row(K, rt, rs, et, es, dt_, ds, st_, ss, conv, eig, secs, eps=1e-3):
    return {"K": K, "rmse_train": rt, "rmse_test": rs, "edot_train": et, "edot_test": es, "dtwd_train": dt_,
            "dtwd_test": ds, "sea_train": st_, "sea_test": ss, "converged_fraction": conv, "max_sym_eig": eig,
            "fit_seconds": secs, "eps": eps}


@pytest.fixture
def per_shape():
    return {
        "Sine": _row(5, 1.5, 2.5, 0.125, 0.25, 1000.0, 2000.0, 10.0, 20.0, 1.0, -0.001, 2.0),
        "Worm": _row(7, 2.5, 4.5, 0.375, 0.5, 3000.0, 4000.0, 30.0, 40.0, 0.5, -0.01, 4.0),
        "Angle": _row(10, 3.5, 6.5, 0.5, 0.75, 2000.0, 6000.0, 20.0, 60.0, 0.75, -0.1, 30.0),
    }


def _linear(c, eps=1e-3, d=2):
    """StableDS f(x) = -c x (attractor at the origin)."""
    return StableDS.from_arrays([1.0], [np.zeros(d)], [np.eye(d)], [-c * np.eye(d)], np.zeros(d), eps=eps)


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        return fn(*args, **kwargs)


# --------------------------------------------------------------------------
# summary and tables of a hand-made document
# --------------------------------------------------------------------------


def test_summarize_by_hand(per_shape):
    s = lb.summarize(per_shape)
    assert s == pytest.approx({
        "rmse_train_mean": 2.5, "rmse_test_mean": 4.5,
        "edot_train_mean": 1.0 / 3.0, "edot_test_mean": 0.5,
        "dtwd_train_mean": 2000.0, "dtwd_test_mean": 4000.0,
        "sea_train_mean": 20.0, "sea_test_mean": 40.0,
        "converged_fraction_min": 0.5,  # the worst shape
        "max_sym_eig_max": -0.001,  # the worst margin
        "fit_seconds_median": 4.0,  # the median, not the mean (12)
        "n_shapes": 3,
    }, rel=1e-15)
    assert type(s["n_shapes"]) is int and type(s["rmse_train_mean"]) is float


def test_summarize_one_shape(per_shape):
    s = lb.summarize({"Worm": per_shape["Worm"]})
    assert s["rmse_test_mean"] == 4.5 and s["fit_seconds_median"] == 4.0 and s["n_shapes"] == 1


def test_markdown_table_by_hand(per_shape):
    doc = {"shapes": per_shape, "summary": lb.summarize(per_shape), "seds_published": lb.SEDS_PUBLISHED}
    assert lb.markdown_table(doc).split("\n") == [
        "| shape | K | rmse train | rmse test | edot train | edot test | DTWD train | DTWD test "
        "| converged | max eig(A+A^T) | fit s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        "| Sine | 5 | 1.50 | 2.50 | 0.125 | 0.250 | 1000 | 2000 | 1.00 | -0.001 | 2.00 |",
        "| Worm | 7 | 2.50 | 4.50 | 0.375 | 0.500 | 3000 | 4000 | 0.50 | -0.01 | 4.00 |",
        "| Angle | 10 | 3.50 | 6.50 | 0.500 | 0.750 | 2000 | 6000 | 0.75 | -0.1 | 30.00 |",
        "",
        "| summary | dspolicy | published SEDS | change |",
        "|---|---:|---:|---:|",
        "| rmse train (mean) | 2.50 | 3.58 | -30% |",  # 2.5 / 3.58 - 1 = -30.2%
        "| rmse test (mean) | 4.50 | 6.34 | -29% |",  # 4.5 / 6.34 - 1 = -29.0%
        "| DTWD train (mean) | 2000 | 2782 | -28% |",  # -28.1%
        "| DTWD test (mean) | 4000 | 3954 | +1% |",  # +1.2%
        "| converged fraction (worst shape) | 0.50 | | |",
        "| max eig(A_k + A_k^T) (worst shape) | -0.001 | | |",
        "| fit seconds (median) | 4.00 | | |",
    ]


# --------------------------------------------------------------------------
# the protocol's pieces
# --------------------------------------------------------------------------


def test_split_shape_is_demos_1_to_4_and_5_to_7_every_2nd_sample():
    train, test = lb.split_shape("Sine")
    raw = load_lasa("Sine")
    for split, idx in ((train, slice(0, 4)), (test, slice(4, 7))):
        np.testing.assert_array_equal(split.positions, raw.positions[idx, ::2])
        np.testing.assert_array_equal(split.velocities, raw.velocities[idx, ::2])
        np.testing.assert_array_equal(split.times, raw.times[idx, ::2])
        np.testing.assert_array_equal(split.goal, raw.goal)
    assert (train.n_demos, test.n_demos, train.n_steps) == (4, 3, 500)


def test_default_model_settings():
    p = lb.default_model().get_params()
    assert (p["objective"], p["n_components"], p["random_state"], p["n_restarts"]) == ("rmse", 10, 0, 1)
    assert p["convergence"] == {"dt": 0.01, "n_steps": 3000, "tol": 0.1, "start_index": 19}
    q = lb.default_model("mse", "bic", 7, n_restarts=3, max_iter=5).get_params()
    assert (q["objective"], q["n_components"], q["random_state"], q["n_restarts"], q["max_iter"]) == \
        ("mse", "bic", 7, 3, 5)


def _ray(r, phi, n=30, speed=1.0, turn=0.0):
    """n samples 0.9^j r u along the ray u = (cos phi, sin phi), with velocities -speed x turned by ``turn``."""
    x = (0.9 ** np.arange(n))[:, None] * r * np.array([np.cos(phi), np.sin(phi)])
    R = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    return x, (-speed * x) @ R.T


def test_evaluate_model_closed_form():
    # f(x) = -0.1 x; train velocities -0.2 x (pred - ref = 0.1 x, same direction), test velocities
    # -0.1 x turned by 90 degrees (|pred - ref| = 0.1 sqrt(2) |x|, orthogonal)
    c = 0.1
    model = _linear(c)
    tr = [_ray(1.0, 0.0, speed=2 * c), _ray(100.0, np.pi / 2, speed=2 * c)]
    te = [_ray(1.0, np.pi / 4, speed=c, turn=np.pi / 2)]
    train = _quiet(Demonstrations.from_list, [p for p, _ in tr], velocities=[v for _, v in tr], dt=0.1)
    test = Demonstrations.from_list([p for p, _ in te], velocities=[v for _, v in te], dt=0.1)
    out = lb.evaluate_model(model, train, test)

    radii = 0.9 ** np.arange(30)
    assert out["rmse_train"] == pytest.approx(np.mean(np.r_[radii, 100 * radii]) * c / math.sqrt(2), rel=1e-12)
    # parallel: 1 - n / (n + 1e-12) with n = |pred| |ref| = 0.02 |x|^2 (the epsilon of edot)
    norms = 2 * c**2 * np.r_[radii, 100 * radii] ** 2
    assert out["edot_train"] == pytest.approx(np.mean(1e-12 / (norms + 1e-12)), rel=1e-6, abs=1e-15)
    assert out["rmse_test"] == pytest.approx(np.mean(radii) * c, rel=1e-12)
    assert out["edot_test"] == pytest.approx(1.0, abs=1e-12)

    # reproductions from sample 20 (index 19), Euler at dt = 0.01 for 3000 steps, cut within 0.1
    q = 1.0 - 0.01 * c
    x19 = 0.9**19
    k = math.ceil(math.log(0.1 / x19) / math.log(q))  # r = 1 arrives after k steps
    assert k == 301
    assert 100 * x19 * q**3000 > 0.1  # r = 100 does not arrive in 3000 steps
    assert out["converged_fraction"] == pytest.approx(2.0 / 3.0)
    j = np.arange(3001)[:, None]
    expected_train = [
        q ** j[: k + 1] * x19 * np.array([1.0, 0.0]),
        q**j * 100 * x19 * np.array([0.0, 1.0]),
    ]
    expected_test = [q ** j[: k + 1] * x19 * np.array([1.0, 1.0]) / math.sqrt(2)]
    for got, want in ((out["repro_train"], expected_train), (out["repro_test"], expected_test)):
        assert [len(g) for g in got] == [len(w) for w in want]
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12)
    # DTW of each reproduction against its whole demonstration (from sample 1)
    dtw_train = np.mean([metrics.dtw_distance(w, p) for w, (p, _) in zip(expected_train, tr)])
    assert out["dtwd_train"] == pytest.approx(dtw_train, rel=1e-9)
    assert out["dtwd_test"] == pytest.approx(metrics.dtw_distance(expected_test[0], te[0][0]), rel=1e-9)
    # each reproduction runs along its demo's ray: no swept area
    assert out["sea_train"] == pytest.approx(0.0, abs=1e-6)
    assert out["sea_test"] == pytest.approx(0.0, abs=1e-6)
    assert out["max_sym_eig"] == pytest.approx(np.linalg.eigvalsh(-2 * c * np.eye(2)).max(), rel=1e-12)


def test_run_aggregates_repetitions(monkeypatch):
    # repetition r gets seed r; seed 0: A = -I (every reproduction arrives), seed 1: A = -0.1 I
    # (too slow: none arrives in 3000 steps)
    rates = {0: 1.0, 1: 0.1}
    margins = {0: 0.05, 1: 0.1}
    made = []

    def fake_default_model(objective, n_components, random_state, **kwargs):
        assert (objective, n_components, kwargs) == ("mse", 3, {"max_iter": 2})
        m = _linear(rates[random_state], eps=margins[random_state])
        m.fit = lambda demos: m  # already "fitted"
        made.append(m)
        return m

    monkeypatch.setattr(lb, "default_model", fake_default_model)
    calls = []
    doc, kept = lb.run(["Sine"], objective="mse", n_components=3, repetitions=2, seed=0,
                       model_kwargs={"max_iter": 2}, progress=lambda *a: calls.append(a), keep_models=True)
    train, test = lb.split_shape("Sine")
    ref = [lb.evaluate_model(m, train, test) for m in made]
    assert [r["converged_fraction"] for r in ref] == [1.0, 0.0]
    row = doc["shapes"]["Sine"]
    for key in ("rmse_train", "rmse_test", "edot_train", "edot_test", "dtwd_train", "dtwd_test", "sea_train",
                "sea_test"):
        assert row[key] == pytest.approx(0.5 * (ref[0][key] + ref[1][key]), rel=1e-12), key
    assert row["converged_fraction"] == 0.0  # the worst repetition
    assert row["max_sym_eig"] == pytest.approx(-0.2)  # the worst margin: eigvalsh(-0.2 I)
    assert row["eps"] == 0.1 and row["K"] == 1
    assert calls == [(0, 1, "Sine", row)]
    assert doc["protocol"] == "ds-opt" and doc["objective"] == "mse"
    assert doc["settings"] == {"n_components": 3, "repetitions": 2, "seed": 0, "subsample": 2, "dt": 0.01,
                               "max_steps": 3000, "tol": 0.1, "start_sample": 20, "max_iter": 2}
    assert doc["summary"] == lb.summarize(doc["shapes"])
    assert doc["seds_published"] == {"rmse_train": 3.58, "rmse_test": 6.34, "dtwd_train": 2782.0,
                                     "dtwd_test": 3954.0}
    (name, model, tr, te, rep_tr, rep_te), = kept
    assert name == "Sine" and model is made[-1]
    np.testing.assert_array_equal(tr.positions, train.positions)
    assert [len(r) for r in rep_tr] == [len(r) for r in ref[1]["repro_train"]]


# --------------------------------------------------------------------------
# the regression
# --------------------------------------------------------------------------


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
