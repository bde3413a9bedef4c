"""dspolicy.data.quality: the roughness of demonstrations' velocities against closed forms, and the warning of
velocities that are mostly noise (a 1 kHz recording with 0.2 mm of noise), not of smooth recordings."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dspolicy.data import Demonstrations, load_demonstrations, make_synthetic
from dspolicy.data.quality import NOISY_VELOCITY_RATIO, smoothing_window, velocity_roughness, warn_noisy_velocities
from dspolicy.exceptions import NoisyVelocityWarning


def _circle(omega, dt, n, noise=0.0, seed=0, radius=1.0):
    t = np.arange(n) * dt
    x = radius * np.stack([np.cos(omega * t), np.sin(omega * t)], axis=1)
    v = radius * omega * np.stack([-np.sin(omega * t), np.cos(omega * t)], axis=1)
    if noise:
        x = x + noise * np.random.default_rng(seed).standard_normal(x.shape)
        return Demonstrations(x[None], dt=dt, goal=np.zeros(2))  # velocities by finite differences
    return Demonstrations(x[None], v[None], dt=dt, goal=np.zeros(2))


@pytest.mark.parametrize("omega, dt", [(1.0, 0.001), (3.0, 0.01), (0.5, 0.2)])
def test_the_roughness_of_uniform_circular_motion_is_its_chord(omega, dt):
    # |v_{n+1} - v_n| = |v| 2 sin(omega dt / 2) at every sample
    r = velocity_roughness(_circle(omega, dt, 400))
    np.testing.assert_allclose(r, [2 * np.sin(omega * dt / 2)], rtol=1e-9)


def test_white_noise_through_central_differences_has_roughness_sqrt_2_and_correlation_minus_a_quarter():
    x = np.random.default_rng(1).standard_normal((1, 20000, 2))
    r, c = velocity_roughness(Demonstrations(x, dt=0.001, goal=np.zeros(2)), correlation=True)
    assert abs(r[0] - np.sqrt(2)) < 0.03 and abs(c[0] + 0.25) < 0.02
    # uniform circular motion: consecutive changes turn by omega dt, c = cos(omega dt)
    _, c = velocity_roughness(_circle(2.0, 0.1, 300), correlation=True)
    np.testing.assert_allclose(c, [np.cos(0.2)], rtol=1e-9)


def test_a_coarsely_sampled_smooth_motion_is_rough_but_not_noise():
    coarse = make_synthetic(n_demos=3, n_steps=20, d=2, seed=1)
    r, c = velocity_roughness(coarse, correlation=True)
    assert np.all(r > NOISY_VELOCITY_RATIO) and np.all(c > 0.6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_noisy_velocities(coarse)


def test_a_noisy_1khz_recording_warns_with_its_smoothing_and_a_clean_one_does_not():
    noisy = _circle(1.0, 0.001, 6000, noise=2e-4, radius=0.1)  # 0.1 m/s, 0.2 mm of noise
    with pytest.warns(NoisyVelocityWarning, match=r"1 of 1 demonstrations look like noise.*--smooth 101"):
        r = warn_noisy_velocities(noisy)
    assert r[0] > NOISY_VELOCITY_RATIO
    smoothed = noisy.smooth(window=101)
    assert velocity_roughness(smoothed)[0] < 0.1  # the smoothing the warning names removes it
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_noisy_velocities(smoothed)
        for name in ("GShape", "Sharpc", "Multi_Models_2", "JShape"):  # the roughest LASA shapes: under 0.1
            warn_noisy_velocities(load_demonstrations(f"lasa:{name}"))


def test_the_smoothing_window_is_odd_and_about_a_tenth_of_a_second():
    assert smoothing_window(0.001) == 101 and smoothing_window(0.002) == 51 and smoothing_window(0.01) == 11
    assert smoothing_window(0.1) == 7  # never below 7 samples
