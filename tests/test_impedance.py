"""Variable-impedance rollouts (dspolicy.impedance)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy.improve.impedance import (
    IMPEDANCE_COMPONENTS,
    ImpedanceRollouts,
    check_k_bounds,
    constant_stiffness_extra,
    stiffness_map,
    stiffness_policy,
)

KB = (50.0, 2000.0)


@pytest.fixture(scope="module")
def model2(small_stable_fit):
    return small_stable_fit(2, "mse", 3)


@pytest.fixture(scope="module")
def model3(small_stable_fit):
    return small_stable_fit(3, "mse", 3)


def _at_goal(policy, **kw):
    """Rollouts that start at the goal: x_d stays at x_g, so only the force acts."""
    return ImpedanceRollouts(policy, policy.attractor, **kw)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("k", [100.0, 800.0])
def test_steady_state_deviation_is_F_over_K(model2, model3, dim, k):
    model = model2 if dim == 2 else model3
    pol = stiffness_policy(model, KB, k0=k)
    F = np.arange(1.0, dim + 1.0) * 2.0
    ro = _at_goal(pol, dt=1e-3, n_steps=8000, force=F, mass=1.0)
    res = ro.evaluate(pol.theta0)
    dev = res.final[0, 0] - pol.attractor
    np.testing.assert_allclose(dev, F / k, rtol=0.02)
    prof = ro.stiffness_profiles(pol.theta0)
    assert prof.shape == (1, 1, 8000, dim)
    np.testing.assert_allclose(prof, k, rtol=1e-9)


def test_damping_choice(model2):
    """m = 4: "mass" damping is critical (no overshoot), "unit" damping (2 sqrt K) is under-damped."""
    k, m = 400.0, 4.0
    pol = stiffness_policy(model2, KB, k0=k)
    F = np.array([0.0, 8.0])
    out = {}
    for damping in ("unit", "mass"):
        ro = _at_goal(pol, dt=1e-3, n_steps=6000, force=F, mass=m, damping=damping)
        y = ro.trajectories(pol.theta0)[0, 0, :, 1] - pol.attractor[1]
        out[damping] = y
        assert abs(y[-1] - F[1] / k) < 0.02 * F[1] / k
    ss = F[1] / k
    assert out["mass"].max() <= ss * (1 + 1e-3)  # critically damped: no overshoot
    zeta = 2 * np.sqrt(k) / (2 * np.sqrt(m * k))  # = 1/sqrt(m) = 0.5
    overshoot = np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))
    assert out["unit"].max() == pytest.approx(ss * (1 + overshoot), rel=0.03)
    with pytest.raises(ValueError, match="damping"):
        _at_goal(pol, force=F, damping="critical")


def test_same_damping_for_unit_mass(model2):
    pol = stiffness_policy(model2, KB)
    start = pol.attractor + np.array([0.5, -0.3])
    a = ImpedanceRollouts(pol, start, dt=1e-3, n_steps=500, force=[0, 8], damping="unit").trajectories(pol.theta0)
    b = ImpedanceRollouts(pol, start, dt=1e-3, n_steps=500, force=[0, 8], damping="mass").trajectories(pol.theta0)
    np.testing.assert_allclose(a, b)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=3 * 2 * 3, max_size=3 * 2 * 3),
       st.floats(0.1, 100.0), st.floats(1.0, 1e3))
def test_stiffness_within_bounds(model2, vals, kmin, span):
    kb = (kmin, kmin + span)
    pol = stiffness_policy(model2, kb)
    theta = pol.theta0.copy()
    theta[pol.n_motion:] = vals
    ro = ImpedanceRollouts(pol, pol.attractor + 1.0, dt=1e-3, n_steps=50, force=[0, 8])
    prof = ro.stiffness_profiles(theta)
    assert np.all(np.isfinite(prof))
    assert np.all(prof >= kb[0]) and np.all(prof <= kb[1])


def test_stiffness_map_and_constant_extra():
    assert stiffness_map(0.0, 10.0, 30.0) == pytest.approx(20.0)
    assert stiffness_map(np.array([-1e6, 1e6]), 10.0, 30.0).tolist() == [10.0, 30.0]
    th = constant_stiffness_extra(2, 2, (10, 30), k0=[12.0, 25.0]).reshape(2, 2, 3)
    assert np.all(th[..., :2] == 0)
    np.testing.assert_allclose(stiffness_map(th[0, :, 2], 10.0, 30.0), [12.0, 25.0])
    with pytest.raises(ValueError, match="k0"):
        constant_stiffness_extra(2, 2, (10, 30), k0=40.0)


@pytest.mark.parametrize("kb", [(0.0, 10.0), (-1.0, 10.0), (20.0, 10.0), (1.0, np.inf), (1.0,)])
def test_bad_bounds_raise(model2, kb):
    with pytest.raises(ValueError, match="k_bounds"):
        check_k_bounds(kb)
    with pytest.raises(ValueError, match="k_bounds"):
        stiffness_policy(model2, kb)


def test_bad_force_raises(model2):
    pol = stiffness_policy(model2, KB)
    with pytest.raises(ValueError, match="'force' has 3 entries, expected 2"):
        ImpedanceRollouts(pol, pol.attractor, force=[0, 8, 1])
    with pytest.raises(ValueError, match="'amplitude' has 1 entries"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "sine", "amplitude": [1.0], "frequency": 1.0})
    with pytest.raises(ValueError, match="'center' has 3 entries"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "region", "force": [0, 8], "center": [0, 0, 0],
                                                    "radius": 1.0})
    with pytest.raises(ValueError, match="unknown type"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "magnet", "force": [0, 8]})
    with pytest.raises(ValueError, match="n_extra"):
        from dspolicy.improve.policy import DSPolicy
        ImpedanceRollouts(DSPolicy.from_model(model2), pol.attractor, k_bounds=KB)
    with pytest.raises(ValueError, match="dt"):
        ImpedanceRollouts(pol, pol.attractor, dt=0.1, force=[0, 8])


def test_time_and_space_varying_forces(model2):
    pol = stiffness_policy(model2, KB, k0=200.0)
    g = pol.attractor
    n = 6000
    # a sine force: the deviation oscillates; a slow one follows F(t)/K
    ro = _at_goal(pol, dt=1e-3, n_steps=n, force={"type": "sine", "amplitude": [0.0, 8.0], "frequency": 0.05})
    y = ro.trajectories(pol.theta0)[0, 0, :, 1] - g[1]
    t = np.arange(n + 1) * 1e-3
    w, k, c = 2 * np.pi * 0.05, 200.0, 2 * np.sqrt(200.0)
    steady = np.imag(8.0 * np.exp(1j * w * t) / (k - w**2 + 1j * c * w))  # the linear steady-state response
    np.testing.assert_allclose(y[3000:], steady[3000:], atol=1e-3 * 8 / k)
    # a region around the goal acts; one far away does not
    near = _at_goal(pol, dt=1e-3, n_steps=n, force={"type": "region", "force": [0, 8], "center": g, "radius": 1.0})
    far = _at_goal(pol, dt=1e-3, n_steps=n, force={"type": "region", "force": [0, 8], "center": g + 10, "radius": 1.0})
    assert near.evaluate(pol.theta0).final[0, 0, 1] - g[1] == pytest.approx(0.04, rel=0.02)
    assert abs(far.evaluate(pol.theta0).final[0, 0, 1] - g[1]) < 1e-12
    # a time window that ended: back to the goal; a callable force
    win = _at_goal(pol, dt=1e-3, n_steps=n, force={"type": "window", "force": [0, 8], "t_start": 0.0, "t_end": 1.0})
    assert win.evaluate(pol.theta0).goal_error[0, 0] < 1e-6
    cal = _at_goal(pol, dt=1e-3, n_steps=n, force=lambda x, t: np.array([8.0, 0.0]) + 0.0 * x)
    assert cal.evaluate(pol.theta0).final[0, 0, 0] - g[0] == pytest.approx(0.04, rel=0.02)


def test_repair_keeps_stiffness_part(model2):
    pol = stiffness_policy(model2, KB)
    rng = np.random.default_rng(0)
    X = pol.theta0 + rng.normal(scale=3.0 * np.max(np.abs(pol.A0)), size=(20, pol.n_params))
    R, info = pol.repair(pol.theta0, X)
    assert info["shaped_fraction"] > 0
    np.testing.assert_array_equal(R[:, pol.n_motion:], X[:, pol.n_motion:])
    assert pol.is_stable(R).all()
    m = pol.project_mean(X[0])
    np.testing.assert_array_equal(m[pol.n_motion:], X[0, pol.n_motion:])


def test_evaluate_interface_and_costs(model2):
    pol = stiffness_policy(model2, KB, k0=300.0)
    starts = np.stack([pol.attractor + [0.6, 0.4], pol.attractor + [-0.5, 0.7]])
    via = pol.attractor + np.array([[0.3, 0.3]])
    ro = ImpedanceRollouts(pol, starts, dt=1e-3, n_steps=3000, force=[0, 8], via_points=via,
                           weights={"terminal": 1.0, "stiffness": 1e-3})
    X = np.stack([pol.theta0, pol.theta0 + 0.01])
    res = ro.evaluate(X)
    assert set(res.components) == set(IMPEDANCE_COMPONENTS)
    tot = sum(res.components[c] for c in IMPEDANCE_COMPONENTS)
    np.testing.assert_allclose(res.total, tot)
    assert res.via_point_errors.shape == (2, 1) and res.goal_error.shape == (2, 2)
    assert res.n_unstable == 0 and res.finite.all() and not res.collided.any()
    # the components against the trajectories (numpy)
    xs, vs, xds = ro.trajectories(X, return_velocities=True, return_desired=True)
    ks = ro.stiffness_profiles(X)
    assert xs.shape == (2, 2, 3001, 2) and ks.shape == (2, 2, 3000, 2)
    np.testing.assert_allclose(xds[..., 0, :], xs[..., 0, :])
    raw_k = np.mean(np.sum(np.linalg.norm(ks, axis=-1), axis=-1) * 1e-3, axis=1)
    np.testing.assert_allclose(res.raw_components["stiffness"], raw_k, rtol=1e-9)
    via_sq = np.min(np.sum((xs - via[0]) ** 2, axis=-1), axis=-1)
    np.testing.assert_allclose(res.raw_components["via_point"], via_sq.mean(axis=1), rtol=1e-9)
    acc = np.sum(np.linalg.norm(np.diff(vs, axis=2), axis=-1), axis=-1) * 1e-3
    np.testing.assert_allclose(res.raw_components["acceleration"], acc.mean(axis=1), rtol=1e-9)
    # non-finite parameters -> +inf
    bad = pol.theta0.copy()
    bad[-1] = np.nan
    assert np.isinf(ro.evaluate(bad).total[0])


def test_xnes_loop_few_updates(model2):
    from dspolicy.optim import make_optimizer

    pol = stiffness_policy(model2, KB)
    start = pol.attractor + np.array([0.6, 0.4])
    via = pol.attractor + np.array([[0.35, 0.35]])
    ro = ImpedanceRollouts(pol, start, dt=1e-3, n_steps=2000, force=[0, 8], via_points=via)
    opt = make_optimizer("xnes", pol.theta0, 0.1 * float(np.sqrt(np.mean(pol.theta0**2))), popsize=8, seed=0)
    n_unstable = 0
    costs = [float(ro.evaluate(opt.mean).total[0])]
    for _ in range(5):
        X, _ = pol.repair(opt.mean, opt.ask())
        res = ro.evaluate(X)
        n_unstable += res.n_unstable
        opt.tell(X, res.total)
        opt.mean = pol.project_mean(opt.mean)
        costs.append(float(ro.evaluate(opt.mean).total[0]))
    assert n_unstable == 0
    assert np.all(np.isfinite(costs))
    assert pol.is_stable(opt.mean).all()
