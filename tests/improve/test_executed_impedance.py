"""The stiffness task run by an executor (dspolicy.improve.executed.ExecutedImpedanceRollouts), without MuJoCo.

- the numpy reference of the impedance costs (costs.impedance_reference_costs) against the compiled kernel of
  ImpedanceRollouts, on the point mass's own trajectories, its command recomputed here from the paths;
- what the executor is given (the point-mass rollouts' x_d and K_P of the stable samples only) and how what it
  returns is costed: by hand from the returned trajectory, and a stop as a collision.

The arm itself (dspolicy.robot.TrackingExecutor) is tested in tests/robot/test_arm_stiffness.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from improve_support import hand_model

from dspolicy.improve.costs import collision_penalty_default, impedance_reference_costs
from dspolicy.improve.executed import ExecutedImpedanceRollouts
from dspolicy.improve.impedance import IMPEDANCE_COMPONENTS, ImpedanceRollouts, stiffness_policy

KB = (50.0, 2000.0)
DT, T = 1e-3, 300
MODEL2 = hand_model(d=2, K=3)


def policy_and_starts():
    pol = stiffness_policy(MODEL2, KB, k0=300.0)
    starts = np.stack([pol.attractor + [0.6, 0.4], pol.attractor + [-0.5, 0.7]])
    return pol, starts


def samples(pol, n=3, seed=0):
    rng = np.random.default_rng(seed)
    return pol.theta0 + 0.02 * rng.standard_normal((n, pol.theta0.size))


def test_the_numpy_reference_agrees_with_the_kernel_on_the_point_mass():
    pol, starts = policy_and_starts()
    via = pol.attractor + np.array([[0.3, 0.3], [0.1, 0.5]])
    weights = {"terminal": 1.0, "via_point": 2.0, "acceleration": 0.3, "velocity": 0.5, "control": 1e-3,
               "imitation": 4.0, "stiffness": 1e-3}
    ro = ImpedanceRollouts(pol, starts, dt=DT, n_steps=T, force=[0, 8], via_points=via, weights=weights)
    X = samples(pol)
    res = ro.evaluate(X)
    xs, vs, xds = ro.trajectories(X, return_velocities=True, return_desired=True)
    ks = ro.stiffness_profiles(X)
    w = ro.weight_vector()
    for p in range(X.shape[0]):
        for s in range(2):
            x, v, xd, k = xs[p, s], vs[p, s], xds[p, s], ks[p, s]
            vd = np.diff(xd, axis=0) / DT
            u = -k * (x[:-1] - xd[:-1]) - 2.0 * np.sqrt(k) * (v[:-1] - vd)  # unit damping, no feed-forward
            c = impedance_reference_costs(x, u, k, pol.attractor, DT, via, reference=ro.reference[s])
            assert set(c) == set(IMPEDANCE_COMPONENTS)
            for i, name in enumerate(IMPEDANCE_COMPONENTS):
                assert res.components_per_start[name][p, s] == pytest.approx(w[i] * c[name], rel=1e-7, abs=1e-12), \
                    name
    assert res.raw_components["imitation"].max() > 0 and res.raw_components["control"].max() > 0


class FakeArm:
    """An executor that returns a made-up 'tool' trajectory: the target, displaced by ``shift``, stopped at
    ``stop`` (-1: never); the command ``K (x_d - x)``.  Keeps what it was given."""

    def __init__(self, shift=(0.01, -0.02), stop=-1):
        self.shift, self.stop, self.calls = np.asarray(shift), stop, []

    def track(self, X_d, K, force, dt):
        self.calls.append((X_d, K, np.asarray(force), dt))
        out = []
        for p in range(X_d.shape[0]):
            row = []
            for s in range(X_d.shape[1]):
                x = X_d[p, s] + self.shift * np.linspace(0, 1, X_d.shape[2])[:, None]
                cmd = K[p, s] * (X_d[p, s, :-1] - x[:-1])
                if self.stop >= 0:
                    x[self.stop:] = x[self.stop]
                    cmd[self.stop:] = 0.0
                row.append({"x": x, "command": cmd, "k_p": K[p, s], "stop_step": self.stop,
                            "stop_reason": "contact" if self.stop >= 0 else None})
            out.append(row)
        return out


def test_the_executor_gets_the_point_mass_targets_of_the_stable_samples_and_is_costed_by_hand():
    pol, starts = policy_and_starts()
    via = pol.attractor + np.array([[0.3, 0.3]])
    arm = FakeArm()
    weights = {"terminal": 1.0, "via_point": 2.0, "acceleration": 0.3, "velocity": 0.5, "control": 1e-3,
               "stiffness": 1e-3}
    ro = ExecutedImpedanceRollouts(pol, starts, arm, dt=DT, n_steps=T, force=[0.0, 8.0], k_bounds=KB,
                                   via_points=via, weights=weights)
    X = samples(pol)
    bad = X[1].copy()
    bad[:pol.n_motion] = -bad[:pol.n_motion]  # A_k -> -A_k: violates (41)
    X[1] = bad
    res = ro.evaluate(X)
    assert len(arm.calls) == 1
    X_d, K, force, dt = arm.calls[0]
    assert X_d.shape == (2, 2, T + 1, 2) and K.shape == (2, 2, T, 2) and dt == DT
    np.testing.assert_array_equal(force, [0.0, 8.0])
    model = ImpedanceRollouts(pol, starts, dt=DT, n_steps=T, force=[0, 8], k_bounds=KB)
    xd_ref, k_ref = model.desired(X[[0, 2]])
    np.testing.assert_array_equal(X_d, xd_ref)
    np.testing.assert_array_equal(K, k_ref)
    assert res.total[1] == np.inf and not res.stable[1] and res.n_unstable == 1
    wv = np.array([weights.get(c, 0.0) for c in IMPEDANCE_COMPONENTS])
    for j, p in enumerate((0, 2)):
        per_start = []
        for s in range(2):
            x = X_d[j, s] + arm.shift * np.linspace(0, 1, T + 1)[:, None]
            V = np.diff(x, axis=0) / DT
            by_hand = {"terminal": np.sum((x[-1] - pol.attractor) ** 2),
                       "via_point": np.min(np.sum((x - via[0]) ** 2, axis=1)),
                       "acceleration": (np.linalg.norm(V[0]) + np.sum(np.linalg.norm(np.diff(V, axis=0), axis=1))) * DT,
                       "velocity": np.sum(np.linalg.norm(V, axis=1)) * DT,
                       "control": 0.5 * np.sum((K[j, s] * (X_d[j, s, :-1] - x[:-1])) ** 2) * DT,
                       "collision": 0.0, "imitation": 0.0,
                       "stiffness": np.sum(np.linalg.norm(K[j, s], axis=1)) * DT}
            per_start.append(sum(wv[i] * by_hand[c] for i, c in enumerate(IMPEDANCE_COMPONENTS)))
            for name, value in by_hand.items():
                assert res.components_per_start[name][p, s] == pytest.approx(
                    wv[IMPEDANCE_COMPONENTS.index(name)] * value, rel=1e-9, abs=1e-14), name
            assert res.goal_error[p, s] == pytest.approx(np.linalg.norm(x[-1] - pol.attractor))
        assert res.total[p] == pytest.approx(np.mean(per_start), rel=1e-9)
    assert not res.collided.any()


def test_a_stop_is_costed_as_a_collision_and_ends_the_running_costs():
    pol, starts = policy_and_starts()
    t_c = 120
    arm = FakeArm(stop=t_c)
    ro = ExecutedImpedanceRollouts(pol, starts, arm, dt=DT, n_steps=T, force=[0.0, 8.0], k_bounds=KB,
                                   weights={"velocity": 1.0, "stiffness": 1.0})
    res = ro.evaluate(pol.theta0)
    C = collision_penalty_default(starts, pol.attractor)
    assert res.collided.all() and res.contact.all() and not res.violation.any()
    assert np.all(res.collision_step == t_c)
    assert res.raw_components["collision"][0] == pytest.approx(C * (1 + (T - t_c) / T))
    K = arm.calls[0][1][0]
    np.testing.assert_allclose(res.components_per_start["stiffness"][0],
                               [np.sum(np.linalg.norm(K[s, :t_c], axis=1)) * DT for s in range(2)], rtol=1e-12)
    X = arm.calls[0][0][0] + arm.shift * np.linspace(0, 1, T + 1)[:, None]
    np.testing.assert_allclose(res.components_per_start["velocity"][0],
                               [np.sum(np.linalg.norm(np.diff(X[s, :t_c + 1], axis=0), axis=1)) for s in range(2)],
                               rtol=1e-9)


def test_bad_executors_and_forces_are_refused():
    pol, starts = policy_and_starts()
    with pytest.raises(ValueError, match="track"):
        ExecutedImpedanceRollouts(pol, starts, lambda *a: None, k_bounds=KB)
    with pytest.raises(ValueError, match="constant forces only"):
        ExecutedImpedanceRollouts(pol, starts, FakeArm(), k_bounds=KB,
                                  force={"type": "window", "force": [0, 8], "t_start": 0, "t_end": 1})
    ro = ExecutedImpedanceRollouts(pol, starts, FakeArm(), k_bounds=KB, n_steps=10,
                                   force=[{"type": "constant", "force": [1.0, 2.0]}, {"force": [0.5, 0.0]}])
    np.testing.assert_array_equal(ro.force, [1.5, 2.0])
