"""The turntable plant obeys its limits and reaches its goals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.plate import TORQUE_OFF_DECEL, PlatePlant


def test_velocity_mode_ramps_at_the_limit_then_holds():
    p = PlatePlant(ripple_fraction=0.0)
    p.command_velocity(1.0, 2.0, 4.0)
    s = p.state(np.array([0.5, 1.25, 1.5, 3.0]))
    np.testing.assert_allclose(s.rate, [0.0, 1.0, 2.0, 2.0])
    np.testing.assert_allclose(s.accel, [0.0, 4.0, 0.0, 0.0])
    assert s.angle[-1] == pytest.approx(0.5 * 4 * 0.5**2 + 2.0 * 1.5)


@pytest.mark.parametrize("w0", [0.0, 1.0, -1.0, 3.0])
@pytest.mark.parametrize("goal", [math.pi, -2.0, 0.05, 20.0])
def test_position_mode_is_a_limited_trapezoid_ending_on_goal(w0, goal):
    p = PlatePlant(ripple_fraction=0.0)
    if w0:
        p.command_velocity(0.0, w0, 100.0)
    p.command_position(1.0, goal, rate_limit=2.0, accel_limit=3.0)
    t = np.linspace(1.0, 40.0, 40001)
    s = p.state(t)
    assert np.abs(s.accel).max() <= 3.0 + 1e-12
    after = np.abs(s.rate[t > 1.0 + abs(w0) / 3.0 + 1e-6])
    assert after.max() <= 2.0 + 1e-9
    assert s.angle[-1] == pytest.approx(goal, abs=1e-9)
    assert s.rate[-1] == 0.0
    # angle is the integral of rate (no jumps between segments)
    np.testing.assert_allclose(
        np.diff(s.angle), 0.5 * (s.rate[1:] + s.rate[:-1]) * np.diff(t), atol=1e-6
    )


def test_torque_off_brakes_to_rest():
    p = PlatePlant(ripple_fraction=0.0)
    p.command_velocity(0.0, 2.0, 100.0)
    p.torque_off(1.0)
    s = p.state(np.array([1.0 + 2.0 / TORQUE_OFF_DECEL + 0.01, 5.0]))
    np.testing.assert_allclose(s.rate, 0.0)
    assert s.angle[0] == s.angle[1]


def test_ripple_is_consistent_angle_rate_accel():
    p = PlatePlant(ripple_fraction=0.01, ripple_order=8)
    p.command_velocity(0.0, 1.0, 10.0)
    t = np.linspace(1.0, 3.0, 200001)
    s = p.state(t)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(s.angle, dt)[1:-1], s.rate[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(s.rate, dt)[1:-1], s.accel[1:-1], atol=1e-4)
    assert np.ptp(s.rate) == pytest.approx(0.02, rel=0.01)


def test_forget_keeps_recent_motion():
    p = PlatePlant(ripple_fraction=0.0)
    for k in range(100):
        p.command_velocity(float(k), (-1) ** k, 50.0)
    before = p.state(np.array([99.5]))
    p.forget_before(98.0)
    assert p.state(np.array([99.5])).angle == pytest.approx(before.angle)
