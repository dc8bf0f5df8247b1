"""firmware_bridge.robots.acceleration: the acceleration the UR and PX4 backends report."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.robots.acceleration import VelocityDifferentiator


def test_a_sinusoidal_velocity_gives_its_derivative_with_the_filter_lag():
    """v = A sin(w t) sampled at 500 Hz (RTDE): after the filter settles, the output is
    A w cos(w t) seen through a first-order lag of tau (gain 1/sqrt(1 + (w tau)^2))."""
    tau, w, amp = 0.03, 2 * math.pi * 1.0, 0.3
    d = VelocityDifferentiator(tau)
    ts = np.arange(0.0, 3.0, 0.002)
    out = np.array([d.update(t, np.array([amp * math.sin(w * t), 0.0, 0.0]))[0] for t in ts])
    tail = ts > 1.0
    gain = 1.0 / math.sqrt(1.0 + (w * tau) ** 2)
    assert np.max(np.abs(out[tail])) == pytest.approx(amp * w * gain, rel=0.02)
    lag = math.atan(w * tau) / w
    ref = amp * w * gain * np.cos(w * (ts[tail] - lag))
    assert np.max(np.abs(out[tail] - ref)) < 0.02 * amp * w


def test_repeated_samples_gaps_and_nan_do_not_spike():
    d = VelocityDifferentiator(0.03)
    d.update(0.0, np.zeros(3))
    a = d.update(0.01, np.array([0.01, 0.0, 0.0]))  # 1 m/s^2, filtered
    assert 0.0 < a[0] < 1.0
    assert np.array_equal(d.update(0.01, np.array([5.0, 0.0, 0.0])), a)  # same sample time
    assert np.array_equal(d.update(0.02, np.array([np.nan, 0.0, 0.0])), a)
    # a 2 s stall: no difference across it (it would be a fake acceleration)
    assert np.array_equal(d.update(2.0, np.array([1.0, 0.0, 0.0])), a)
    with pytest.raises(ValueError):
        VelocityDifferentiator(0.0)
