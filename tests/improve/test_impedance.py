"""Tests of dspolicy.improve.impedance: the point mass under a learned variable stiffness.

docs/method.md, section 4: the controller (50) with unit-mass or mass-aware damping, the
semi-implicit Euler integration, the stiffness policy (60) and its sigmoid bounds, external
forces, and the costs (63).  The physics is checked against closed forms (the steady state
``F / K``, the overshoot of an under-damped oscillator, the linear response to a slow sine);
the controller law and the stiffness policy against numpy recomputations from the returned
paths; the costs against sums over those paths.  Stability of the motion part is judged by the
eigenvalue oracle.  What ``ImpedanceRollouts`` shares with the kinematic rollouts (argument
checks, non-finite parameters, ``stable`` flags, result assembly) is in test_rollout.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from improve_support import hand_model, mixture_weights, oracle_stable, paper_A

from dspolicy.improve.impedance import (
    IMPEDANCE_COMPONENTS,
    MAX_OMEGA_DT,
    ImpedanceRollouts,
    check_k_bounds,
    constant_stiffness_extra,
    n_stiffness_params,
    stiffness_map,
    stiffness_policy,
)
from dspolicy.improve.policy import DSPolicy

KB = (50.0, 2000.0)
MODEL2 = hand_model(d=2, K=3)
MODEL3 = hand_model(d=3, K=3)
#: the horizon of the tests that wait for the mass to settle (3 s at dt = 1e-3)
SETTLE = 3000


def _at_goal(policy, **kw):
    """Rollouts that start at the goal: x_d stays at x_g, so only the force acts."""
    return ImpedanceRollouts(policy, policy.attractor, **kw)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


# --------------------------------------------------------------------------
# the stiffness policy (60)
# --------------------------------------------------------------------------

def test_stiffness_map_and_constant_extra():
    assert stiffness_map(0.0, 10.0, 30.0) == pytest.approx(20.0)
    assert stiffness_map(np.array([-1e6, 1e6]), 10.0, 30.0).tolist() == [10.0, 30.0]
    raw = np.array([-3.0, -0.5, 0.0, 2.0])
    np.testing.assert_allclose(stiffness_map(raw, 10.0, 30.0), 10.0 + 20.0 * sigmoid(raw), rtol=1e-14)
    th = constant_stiffness_extra(2, 2, (10, 30), k0=[12.0, 25.0]).reshape(2, 2, 3)
    assert np.all(th[..., :2] == 0)
    np.testing.assert_allclose(stiffness_map(th[0, :, 2], 10.0, 30.0), [12.0, 25.0])
    np.testing.assert_array_equal(th[0], th[1])  # the same bias in every component
    np.testing.assert_array_equal(constant_stiffness_extra(2, 3, (10, 30)), np.zeros(2 * 3 * 4))  # mid value
    np.testing.assert_array_equal(constant_stiffness_extra(1, 2, (10, 10), k0=10.0), np.zeros(6))  # K_min = K_max
    with pytest.raises(ValueError, match="k0"):
        constant_stiffness_extra(2, 2, (10, 30), k0=40.0)
    with pytest.raises(ValueError, match="k0"):
        constant_stiffness_extra(2, 2, (10, 30), k0=10.0)  # the bound itself is not reachable


def test_stiffness_policy_layout():
    pol = stiffness_policy(MODEL2, KB, k0=300.0)
    assert n_stiffness_params(3, 2) == 3 * 2 * 3
    assert pol.n_extra == 18 and pol.n_params == pol.n_motion + 18 == 3 * 4 + 18
    assert pol.k_bounds == KB
    np.testing.assert_array_equal(pol.split(pol.theta0)[1], constant_stiffness_extra(3, 2, KB, 300.0))
    assert oracle_stable(paper_A(pol.theta0, 3, 2), pol.eps)[0]
    chart = stiffness_policy(MODEL2, KB, exploration="chart")
    assert chart.mode == "chart" and chart.n_extra == 18
    with pytest.raises(ValueError, match="stiffness mode"):
        stiffness_policy(MODEL2, KB, mode="diag")


@pytest.mark.parametrize("kb", [(0.0, 10.0), (-1.0, 10.0), (20.0, 10.0), (1.0, np.inf), (1.0,), "ab"])
def test_bad_bounds_raise(kb):
    with pytest.raises(ValueError, match="k_bounds"):
        check_k_bounds(kb)
    with pytest.raises(ValueError, match="k_bounds"):
        stiffness_policy(MODEL2, kb)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=3 * 2 * 3, max_size=3 * 2 * 3),
       st.floats(0.1, 100.0), st.floats(1.0, 1e3))
def test_stiffness_within_bounds(vals, kmin, span):
    kb = (kmin, kmin + span)
    pol = stiffness_policy(MODEL2, kb)
    theta = pol.theta0.copy()
    theta[pol.n_motion:] = vals
    ro = ImpedanceRollouts(pol, pol.attractor + 1.0, dt=1e-3, n_steps=50, force=[0, 8])
    prof = ro.stiffness_profiles(theta)
    assert np.all(np.isfinite(prof))
    assert np.all(prof >= kb[0]) and np.all(prof <= kb[1])


# --------------------------------------------------------------------------
# the controller (50), its integration and the stiffness policy, from the paths
# --------------------------------------------------------------------------

LAW_STEPS = 300


@pytest.mark.parametrize("mass, damping, feedforward", [(1.0, "unit", "none"), (2.0, "mass", "acceleration")])
def test_controller_law_integration_and_stiffness_policy(mass, damping, feedforward):
    """(50) u = -K (x - x_d) - K_D (xdot - xdot_d) + U_f, and (60) K_P = K_min + span sigmoid(raw), from the paths.

    ``raw_j = sum_k w_k(x_d) [x_d; 1]^T theta_k^j``, with the weights from scipy.
    """
    pol = stiffness_policy(MODEL2, KB, k0=300.0)
    rng = np.random.default_rng(0)
    theta = pol.theta0 + np.concatenate([np.zeros(pol.n_motion), 0.5 * rng.standard_normal(pol.n_extra)])
    dt, F = 1e-3, np.array([1.0, 8.0])
    start = pol.attractor + np.array([0.6, 0.4])
    ro = ImpedanceRollouts(pol, start, dt=dt, n_steps=LAW_STEPS, force=F, mass=mass, damping=damping,
                           feedforward=feedforward)
    xs, vs, xds = (a[0, 0] for a in ro.trajectories(theta, return_velocities=True, return_desired=True))
    ks = ro.stiffness_profiles(theta)[0, 0]  # (T, d)
    # the desired state: explicit Euler of the policy's field from the start
    np.testing.assert_array_equal(xds[0], start)
    vd = np.diff(xds, axis=0) / dt  # xdot_d,t, t = 0..T-1
    np.testing.assert_allclose(vd, pol.velocity(theta, xds[:-1]), rtol=1e-6, atol=1e-9)
    # the stiffness policy (60), with weights from scipy
    w = mixture_weights(xds[:-1], pol.priors, pol.means_x, pol.covariances_x)  # (T, K)
    th = theta[pol.n_motion:].reshape(3, 2, 3)
    raw = np.einsum("tk,kjc,tc->tj", w, th, np.hstack([xds[:-1], np.ones((LAW_STEPS, 1))]))
    np.testing.assert_allclose(ks, KB[0] + (KB[1] - KB[0]) * sigmoid(raw), rtol=1e-9)
    # the command from the integration: m (xdot_{t+1} - xdot_t) / dt - F, and from the law (50)
    np.testing.assert_array_equal(vs[0], 0.0)
    # x_{t+1} = x_t + dt xdot_{t+1}
    np.testing.assert_allclose(np.diff(xs, axis=0), dt * vs[1:], rtol=1e-12, atol=1e-16)
    u_int = mass * np.diff(vs, axis=0) / dt - F
    kd = 2.0 * np.sqrt(ks if damping == "unit" else mass * ks)
    u_law = -ks * (xs[:-1] - xds[:-1]) - kd * (vs[:-1] - vd)
    if feedforward == "acceleration":
        u_law += mass * np.diff(np.vstack([vd[:1], vd]), axis=0) / dt  # no kick at t = 0
    np.testing.assert_allclose(u_int, u_law, rtol=1e-6, atol=1e-6 * np.abs(u_law).max())
    # the control cost is that command: 1/2 sum |u|^2 dt
    res = ro.evaluate(theta)
    np.testing.assert_allclose(res.raw_components["control"], 0.5 * np.sum(u_law**2) * dt, rtol=1e-6)


def test_same_damping_for_unit_mass():
    pol = stiffness_policy(MODEL2, KB)
    start = pol.attractor + np.array([0.5, -0.3])
    a = ImpedanceRollouts(pol, start, dt=1e-3, n_steps=LAW_STEPS, force=[0, 8], damping="unit")
    b = ImpedanceRollouts(pol, start, dt=1e-3, n_steps=LAW_STEPS, force=[0, 8], damping="mass")
    np.testing.assert_allclose(a.trajectories(pol.theta0), b.trajectories(pol.theta0), rtol=1e-14)


# --------------------------------------------------------------------------
# physics at the goal: closed forms
# --------------------------------------------------------------------------

@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("k", [100.0, 800.0])
def test_steady_state_deviation_is_F_over_K(dim, k):
    pol = stiffness_policy(MODEL2 if dim == 2 else MODEL3, KB, k0=k)
    F = np.arange(1.0, dim + 1.0) * 2.0
    res = _at_goal(pol, dt=1e-3, n_steps=SETTLE, force=F, mass=1.0).evaluate(pol.theta0)
    np.testing.assert_allclose(res.final[0, 0] - pol.attractor, F / k, rtol=0.02)
    # the stiffness cost of a constant K: |K (1, .., 1)| T dt
    np.testing.assert_allclose(res.raw_components["stiffness"], k * np.sqrt(dim) * SETTLE * 1e-3, rtol=1e-9)


def test_damping_choice():
    """m = 4: "mass" damping is critical (no overshoot), "unit" damping (2 sqrt K) is under-damped."""
    k, m = 400.0, 4.0
    pol = stiffness_policy(MODEL2, KB, k0=k)
    F = np.array([0.0, 8.0])
    out = {}
    for damping in ("unit", "mass"):
        ro = _at_goal(pol, dt=1e-3, n_steps=SETTLE, force=F, mass=m, damping=damping)
        y = ro.trajectories(pol.theta0)[0, 0, :, 1] - pol.attractor[1]
        out[damping] = y
        assert abs(y[-1] - F[1] / k) < 0.02 * F[1] / k
    ss = F[1] / k
    assert out["mass"].max() <= ss * (1 + 1e-3)  # critically damped: no overshoot
    zeta = 2 * np.sqrt(k) / (2 * np.sqrt(m * k))  # = 1/sqrt(m) = 0.5
    overshoot = np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))
    assert out["unit"].max() == pytest.approx(ss * (1 + overshoot), rel=0.03)


def test_a_slow_sine_force_gives_the_linear_steady_state_response():
    pol = stiffness_policy(MODEL2, KB, k0=200.0)
    ro = _at_goal(pol, dt=1e-3, n_steps=SETTLE, force={"type": "sine", "amplitude": [0.0, 8.0], "frequency": 0.5,
                                                      "phase": 0.3, "offset": [1.0, 0.0]})
    xs = ro.trajectories(pol.theta0)[0, 0] - pol.attractor
    t = np.arange(SETTLE + 1) * 1e-3
    w, k, c = 2 * np.pi * 0.5, 200.0, 2 * np.sqrt(200.0)
    steady = np.imag(8.0 * np.exp(1j * (w * t + 0.3)) / (k - w**2 + 1j * c * w))  # the linear steady state
    np.testing.assert_allclose(xs[1500:, 1], steady[1500:], atol=2e-3 * 8 / k)
    np.testing.assert_allclose(xs[-1, 0], 1.0 / k, rtol=1e-3)  # the offset acts on x


def test_a_region_force_acts_only_inside_its_ball():
    pol = stiffness_policy(MODEL2, KB, k0=200.0)
    g = pol.attractor
    near = _at_goal(pol, dt=1e-3, n_steps=SETTLE, force={"type": "region", "force": [0, 8], "center": g, "radius": 1.0})
    far = _at_goal(pol, dt=1e-3, n_steps=SETTLE,
                   force={"type": "region", "force": [0, 8], "center": g + 10, "radius": 1.0})
    assert near.evaluate(pol.theta0).final[0, 0, 1] - g[1] == pytest.approx(0.04, rel=0.02)
    np.testing.assert_allclose(far.evaluate(pol.theta0).final[0, 0], g, atol=1e-12)


def test_a_force_window_that_ended_lets_the_mass_return():
    pol = stiffness_policy(MODEL2, KB, k0=200.0)
    win = _at_goal(pol, dt=1e-3, n_steps=SETTLE, force={"type": "window", "force": [0, 8], "t_start": 0.0,
                                                       "t_end": 1.0})
    res = win.evaluate(pol.theta0)
    assert res.goal_error[0, 0] < 1e-6
    assert res.raw_components["via_point"] == 0.0  # no via-points


def test_a_callable_force_and_a_list_of_forces_are_summed():
    pol = stiffness_policy(MODEL2, KB, k0=200.0)
    g = pol.attractor
    forces = [lambda x, t: np.array([8.0, 0.0]) + 0.0 * x, {"type": "constant", "force": [0.0, -4.0]}]
    res = _at_goal(pol, dt=1e-3, n_steps=SETTLE, force=forces).evaluate(pol.theta0)
    np.testing.assert_allclose(res.final[0, 0] - g, [0.04, -0.02], rtol=0.02)


# --------------------------------------------------------------------------
# arguments
# --------------------------------------------------------------------------

def test_bad_force_raises():
    pol = stiffness_policy(MODEL2, KB)
    with pytest.raises(ValueError, match="'force' has 3 entries, expected 2"):
        ImpedanceRollouts(pol, pol.attractor, force=[0, 8, 1])
    with pytest.raises(ValueError, match="'amplitude' has 1 entries"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "sine", "amplitude": [1.0], "frequency": 1.0})
    with pytest.raises(ValueError, match="missing 'frequency'"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "sine", "amplitude": [1.0, 0.0]})
    with pytest.raises(ValueError, match="'center' has 3 entries"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "region", "force": [0, 8], "center": [0, 0, 0],
                                                    "radius": 1.0})
    with pytest.raises(ValueError, match="'radius' must be a positive"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "region", "force": [0, 8], "center": [0, 0],
                                                    "radius": 0.0})
    with pytest.raises(ValueError, match="t_end"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "window", "force": [0, 8], "t_start": 2.0, "t_end": 1.0})
    with pytest.raises(ValueError, match="NaN"):
        ImpedanceRollouts(pol, pol.attractor, force=[0, np.nan])
    with pytest.raises(ValueError, match="unknown key.*'colour'"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "constant", "force": [0, 8], "colour": 1})
    with pytest.raises(ValueError, match="unknown type"):
        ImpedanceRollouts(pol, pol.attractor, force={"type": "magnet", "force": [0, 8]})


def test_bad_settings_raise():
    pol = stiffness_policy(MODEL2, KB)
    with pytest.raises(ValueError, match="n_extra"):
        ImpedanceRollouts(DSPolicy.from_model(MODEL2), pol.attractor, k_bounds=KB)
    plain = DSPolicy.from_model(MODEL2, n_extra=18)  # right size, but no k_bounds
    with pytest.raises(ValueError, match="k_bounds is required"):
        ImpedanceRollouts(plain, pol.attractor)
    one_d = DSPolicy(np.ones(1), np.zeros((1, 1)), np.ones((1, 1, 1)), -np.ones((1, 1, 1)), np.zeros(1),
                     n_extra=2)
    with pytest.raises(ValueError, match="2-D or 3-D"):
        ImpedanceRollouts(one_d, [1.0], k_bounds=KB)
    for kw, match in [({"mass": 0.0}, "mass"), ({"damping": "critical"}, "damping"),
                      ({"feedforward": "jerk"}, "feedforward"), ({"stiffness_weight": -1.0}, "stiffness"),
                      ({"weights": {"stiffness": np.nan}}, "stiffness"), ({"weights": {"jerk": 1.0}}, "jerk")]:
        with pytest.raises(ValueError, match=match):
            ImpedanceRollouts(pol, pol.attractor, **kw)


def test_dt_limit_is_half_over_omega():
    """``dt sqrt(K_max / m) <= 0.5``: with K_max = 2000 and m = 2, dt = 0.5 / sqrt(1000) is the limit."""
    pol = stiffness_policy(MODEL2, KB)
    limit = MAX_OMEGA_DT / np.sqrt(KB[1] / 2.0)
    assert MAX_OMEGA_DT == 0.5
    ImpedanceRollouts(pol, pol.attractor, dt=limit * (1 - 1e-9), mass=2.0)
    with pytest.raises(ValueError, match="dt"):
        ImpedanceRollouts(pol, pol.attractor, dt=limit * (1 + 1e-6), mass=2.0)


def test_weights_default_and_the_stiffness_key():
    pol = stiffness_policy(MODEL2, KB)
    ro = ImpedanceRollouts(pol, pol.attractor)
    np.testing.assert_array_equal(ro.weight_vector(), [1.0, 1.0, 1e-3, 0.0, 1e-6, 1.0, 0.0, 2e-4])  # (63)
    ro = ImpedanceRollouts(pol, pol.attractor, weights={"terminal": 5.0, "stiffness": 1e-3}, stiffness_weight=7.0)
    assert ro.stiffness_weight == 1e-3 and ro.weights.terminal == 5.0
    assert list(ro.components) == list(IMPEDANCE_COMPONENTS)


# --------------------------------------------------------------------------
# costs (63) and exploration
# --------------------------------------------------------------------------

def test_costs_against_the_paths():
    pol = stiffness_policy(MODEL2, KB, k0=300.0)
    starts = np.stack([pol.attractor + [0.6, 0.4], pol.attractor + [-0.5, 0.7]])
    via = pol.attractor + np.array([[0.3, 0.3]])
    ro = ImpedanceRollouts(pol, starts, dt=1e-3, n_steps=LAW_STEPS, force=[0, 8], via_points=via,
                           weights={"terminal": 1.0, "velocity": 0.5, "stiffness": 1e-3})
    X = np.stack([pol.theta0, pol.theta0 + 0.01])
    res = ro.evaluate(X)
    np.testing.assert_allclose(res.total, sum(res.components[c] for c in IMPEDANCE_COMPONENTS), rtol=1e-12)
    assert not res.collided.any() and np.all(res.raw_components["collision"] == 0.0)
    xs, vs, xds = ro.trajectories(X, return_velocities=True, return_desired=True)
    ks = ro.stiffness_profiles(X)
    assert xs.shape == (2, 2, LAW_STEPS + 1, 2) and ks.shape == (2, 2, LAW_STEPS, 2)
    np.testing.assert_allclose(xds[..., 0, :], xs[..., 0, :])
    dt = 1e-3
    expect = {
        "terminal": np.sum((xs[..., -1, :] - pol.attractor) ** 2, axis=-1),
        "via_point": np.min(np.sum((xs - via[0]) ** 2, axis=-1), axis=-1),
        "acceleration": np.sum(np.linalg.norm(np.diff(vs, axis=2), axis=-1), axis=-1) * dt,  # from rest
        "velocity": np.sum(np.linalg.norm(vs[..., 1:, :], axis=-1), axis=-1) * dt,
        "stiffness": np.sum(np.linalg.norm(ks, axis=-1), axis=-1) * dt,
    }
    for name, v in expect.items():
        np.testing.assert_allclose(res.raw_components[name], v.mean(axis=1), rtol=1e-9, err_msg=name)
        np.testing.assert_allclose(res.components_per_start[name], ro.weight_vector()[IMPEDANCE_COMPONENTS.index(name)]
                                   * v, rtol=1e-9, err_msg=name)


def test_repair_keeps_stiffness_part():
    pol = stiffness_policy(MODEL2, KB)
    rng = np.random.default_rng(0)
    X = pol.theta0 + rng.normal(scale=3.0 * np.max(np.abs(pol.A0)), size=(20, pol.n_params))
    R, info = pol.repair(pol.theta0, X)
    assert info["shaped_fraction"] > 0
    assert not oracle_stable(paper_A(X, 3, 2), pol.eps).all()  # the raw samples were not all stable
    np.testing.assert_array_equal(R[:, pol.n_motion:], X[:, pol.n_motion:])
    assert oracle_stable(paper_A(R, 3, 2), pol.eps).all()
    m = pol.project_mean(X[0])
    np.testing.assert_array_equal(m[pol.n_motion:], X[0, pol.n_motion:])
    assert oracle_stable(paper_A(m, 3, 2), pol.eps)[0]


def test_xnes_loop_few_updates():
    from dspolicy.optim import make_optimizer

    pol = stiffness_policy(MODEL2, KB)
    start = pol.attractor + np.array([0.6, 0.4])
    via = pol.attractor + np.array([[0.35, 0.35]])
    ro = ImpedanceRollouts(pol, start, dt=1e-3, n_steps=LAW_STEPS, force=[0, 8], via_points=via)
    opt = make_optimizer("xnes", pol.theta0, 0.1 * float(np.sqrt(np.mean(pol.theta0**2))), popsize=8, seed=0)
    costs = [float(ro.evaluate(np.repeat(opt.mean[None], 8, axis=0)).total[0])]
    for _ in range(5):
        X, _ = pol.repair(opt.mean, opt.ask())
        assert oracle_stable(paper_A(X, 3, 2), pol.eps).all()
        res = ro.evaluate(X)
        np.testing.assert_array_equal(res.stable, True)
        opt.tell(X, res.total)
        opt.mean = pol.project_mean(opt.mean)
        assert oracle_stable(paper_A(opt.mean, 3, 2), pol.eps)[0]
        costs.append(float(ro.evaluate(np.repeat(opt.mean[None], 8, axis=0)).total[0]))
    assert np.all(np.isfinite(costs))
