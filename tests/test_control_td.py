"""Tracking differentiator (Eq. 25, Han's discrete fhan form): derivatives, time optimality, no chatter."""

import math

import numpy as np
import pytest

from autopilot.control.td import fhan, run_td

DT = 0.004  # control period, s


def test_ramp_slope_recovered():
    t = np.arange(0, 4, DT)
    w = np.stack([0.5 * t, -2.0 * t, 0.1 * t + 3.0], axis=1)
    x1, x2 = run_td(30.0, w, DT)
    late = t > 1.0
    np.testing.assert_allclose(x2[late], np.broadcast_to([0.5, -2.0, 0.1], x2[late].shape), atol=1e-9)
    # x1 lags on Eq. (25)'s switching curve x1 − w = −x2|x2|/(2r), plus the sampling
    slope = np.array([0.5, 2.0, 0.1])
    lag_bound = slope**2 / (2 * 30.0) + 2 * DT * slope
    assert np.all(np.abs(x1[late] - w[late]) <= lag_bound)


def test_sine_derivative_recovered():
    a, om = 1.0, 2.0  # max |ẅ| = 4, well below r
    t = np.arange(0, 8, DT)
    w = np.stack([a * np.sin(om * t)] * 3, axis=1)
    _, x2 = run_td(100.0, w, DT)
    late = t > 2.0
    err = x2[late, 0] - a * om * np.cos(om * t[late])
    assert np.abs(err).max() < 0.05 * a * om


def test_step_is_time_optimal_and_bounded_by_r():
    r, step = 30.0, 2.0
    t = np.arange(0, 3, DT)
    w = np.zeros((t.size, 3))
    w[1:, :] = step  # initialised at 0 on the first sample, then a step
    x1, x2 = run_td(r, w, DT)
    acc = np.diff(x2[:, 0]) / DT
    assert np.abs(acc).max() <= r * (1 + 1e-9)  # |ẋ2| ≤ r, as in Eq. (25)
    t_opt = 2.0 * math.sqrt(step / r)  # bang-bang time of a double integrator with |ẍ| ≤ r
    reached = t[np.argmax(np.abs(x1[:, 0] - step) < 1e-6)]
    assert t_opt <= reached + DT and reached < t_opt + 10 * DT
    assert x1[:, 0].max() <= step * (1 + 1e-4)  # no overshoot beyond rounding of the last switching step


def test_no_chatter_on_constant_input_unlike_euler_sign_law():
    r = 30.0
    t = np.arange(0, 2, DT)
    w = np.full((t.size, 3), 1.0)
    w[0] = 0.0
    x1, x2 = run_td(r, w, DT)
    late = t > 1.0
    assert np.abs(x2[late]).max() < 1e-9  # settled exactly: x2 does not keep switching
    assert np.abs(x1[late] - 1.0).max() < 1e-9

    # the paper's bang-bang law integrated with Euler at the same rate keeps chattering (≈ r·h)
    y1, y2 = 0.0, 0.0
    tail = []
    for k in range(t.size):
        y1, y2 = y1 + DT * y2, y2 - DT * r * math.copysign(1.0, y1 - 1.0 + y2 * abs(y2) / (2 * r))
        if t[k] > 1.0:
            tail.append(y2)
    assert np.ptp(tail) > 0.5 * r * DT


def test_cascade_gives_second_derivative_of_a_sine():
    a, om, r = 1.0, 2.0, 200.0
    t = np.arange(0, 8, DT)
    w = np.stack([a * np.sin(om * t)] * 3, axis=1)
    _, v = run_td(r, w, DT)  # first TD: Ṗ_d
    _, acc = run_td(r, v, DT)  # second TD, fed with the first's x2: P̈_d
    late = t > 2.0
    err = acc[late, 0] + a * om**2 * np.sin(om * t[late])
    assert np.abs(err).max() < 0.1 * a * om**2


def test_cascade_on_constant_acceleration_has_eq25_bias():
    """On w = a t²/2, Eq. (25) slides on x1 − w = −x2²/(2r), so x2 grows at a(1 − a/r) + O(a²/r²), not a."""
    a, r = 0.8, 30.0
    t = np.arange(0, 4, DT)
    w = np.stack([0.5 * a * t**2] * 3, axis=1)
    _, v = run_td(r, w, DT)
    _, acc = run_td(r, v, DT)
    late = t > 1.5
    assert np.abs(acc[late, 0] - a / (1 + a / r)).max() < 2e-3
    assert abs(acc[-1, 0] - a) > 0.01  # the bias is real: raise r for accelerating references


def test_fhan_drives_origin_to_rest():
    assert fhan(0.0, 0.0, 30.0, DT) == 0.0
    assert fhan(1.0, 0.0, 30.0, DT) == pytest.approx(-30.0)  # far away: full bang
    assert fhan(-1.0, 0.0, 30.0, DT) == pytest.approx(30.0)
