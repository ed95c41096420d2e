import math

import numpy as np
import pytest

from sitl.dynamics import Multirotor, MultirotorLimits, body_to_ned, wrap_pi


def fly(vehicle: Multirotor, seconds: float, dt: float = 0.005) -> None:
    for _ in range(round(seconds / dt)):
        vehicle.step(dt)


def test_body_to_ned_rotates_by_yaw():
    assert body_to_ned(1.0, 0.0, 0.0) == pytest.approx((1.0, 0.0))
    assert body_to_ned(1.0, 0.0, math.pi / 2) == pytest.approx((0.0, 1.0), abs=1e-12)
    assert body_to_ned(0.0, 1.0, math.pi / 2) == pytest.approx((-1.0, 0.0), abs=1e-12)


def test_wrap_pi():
    assert wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(0.5) == pytest.approx(0.5)


def test_first_order_lag_reaches_target_and_respects_speed_limit():
    limits = MultirotorLimits(max_horizontal_speed_m_s=2.0, velocity_time_constant_s=0.2)
    vehicle = Multirotor(limits, position_ned=(0, 0, -2.0))
    vehicle.set_velocity_target_ned(5.0, 0.0, 0.0, 0.0)  # above the limit
    fly(vehicle, 0.2)
    speed_after_tau = vehicle.state.velocity_ned[0]
    assert 0.5 < speed_after_tau < 1.9  # still converging (lag and accel limit)
    fly(vehicle, 3.0)
    assert vehicle.state.velocity_ned[0] == pytest.approx(2.0, abs=1e-3)


def test_acceleration_limit_bounds_speed_change():
    limits = MultirotorLimits(max_horizontal_accel_m_s2=1.0, velocity_time_constant_s=0.01)
    vehicle = Multirotor(limits, position_ned=(0, 0, -2.0))
    vehicle.set_velocity_target_ned(3.0, 0.0, 0.0, 0.0)
    fly(vehicle, 1.0)
    assert vehicle.state.velocity_ned[0] == pytest.approx(1.0, abs=0.01)


def test_floor_stops_descent_and_sliding():
    vehicle = Multirotor(position_ned=(0, 0, -1.0))
    vehicle.set_velocity_target_ned(1.0, 0.0, 1.0, 0.0)
    fly(vehicle, 4.0)
    assert vehicle.state.on_ground
    assert vehicle.state.position_ned[2] == 0.0
    assert np.allclose(vehicle.state.velocity_ned, 0.0)


def test_yaw_rate_integrates_in_air_only():
    vehicle = Multirotor(position_ned=(0, 0, -1.0))
    vehicle.set_velocity_target_ned(0.0, 0.0, 0.0, 0.5)
    fly(vehicle, 2.0)
    assert 0.6 < vehicle.state.yaw_rad < 1.0
    grounded = Multirotor()
    grounded.set_velocity_target_ned(0.0, 0.0, 0.0, 0.5)
    fly(grounded, 1.0)
    assert grounded.state.yaw_rad == 0.0
