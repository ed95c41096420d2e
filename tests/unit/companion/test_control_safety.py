import math

import pytest

from companion.control.goal_seeker import GoalSeeker, SeekerLimits, heading_error_rad
from companion.safety.limits import (
    SafetyLimits,
    clamp_to_limits,
    command_problem,
    enforce_altitude_band,
)
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand

LIMITS = SeekerLimits(1.0, 0.5, 0.5, 0.6)
SAFETY = SafetyLimits(1.0, 0.5, 0.5, 0.6, min_altitude_m=0.4, max_altitude_m=3.0)


def telemetry(north=0.0, east=0.0, altitude=1.2, yaw=0.0, time_s=0.0) -> Telemetry:
    return Telemetry(
        time_s=time_s,
        position_ned=PositionNed(north, east, -altitude),
        attitude=Attitude(0.0, 0.0, yaw),
        autopilot_connected=True,
    )


def test_heading_error_sign_convention():
    assert heading_error_rad(0.0, 1.0, 0.0) == pytest.approx(0.0)
    assert heading_error_rad(0.0, 0.0, 1.0) == pytest.approx(math.pi / 2)  # goal to the right
    assert heading_error_rad(math.pi / 2, 1.0, 0.0) == pytest.approx(-math.pi / 2)


def test_seeker_flies_forward_when_facing_goal():
    seeker = GoalSeeker([(5.0, 0.0)], altitude_m=1.2, limits=LIMITS)
    cmd = seeker.command(telemetry(), 1.0)
    assert cmd.forward_m_s == pytest.approx(1.0)
    assert abs(cmd.yaw_rate_rad_s) < 1e-9 and abs(cmd.right_m_s) < 1e-9


def test_seeker_turns_before_going_when_goal_behind():
    seeker = GoalSeeker([(-5.0, 0.1)], altitude_m=1.2, limits=LIMITS)
    cmd = seeker.command(telemetry(), 1.0)
    assert cmd.forward_m_s == 0.0
    assert abs(cmd.yaw_rate_rad_s) == pytest.approx(0.6)


def test_seeker_holds_altitude_and_hovers_at_goal():
    seeker = GoalSeeker([(0.2, 0.0)], altitude_m=1.2, limits=LIMITS, success_radius_m=0.5)
    assert seeker.command(telemetry(), 1.0).is_hover
    low = GoalSeeker([(5.0, 0.0)], altitude_m=1.2, limits=LIMITS).command(
        telemetry(altitude=0.5), 1
    )
    assert low.down_m_s < 0  # climbs (down is negative)


def test_seeker_advances_waypoints():
    seeker = GoalSeeker([(1.0, 0.0), (1.0, 5.0)], altitude_m=1.2, limits=LIMITS)
    seeker.command(telemetry(north=0.9), 0.0)
    assert seeker.index == 1
    cmd = seeker.command(telemetry(north=1.0), 0.0)
    assert cmd.yaw_rate_rad_s > 0  # turn right towards east


def test_clamp_reports_what_changed():
    cmd = VelocityCommand(3.0, -2.0, 0.2, 0.1, 0.0)
    clipped, reasons = clamp_to_limits(cmd, SAFETY)
    assert (clipped.forward_m_s, clipped.right_m_s, clipped.down_m_s) == (1.0, -0.5, 0.2)
    assert len(reasons) == 2


@pytest.mark.parametrize(
    ("command", "problem"),
    [
        (VelocityCommand(math.inf, 0, 0, 0, 1.0), "forward_m_s is inf"),
        (VelocityCommand(0, -math.inf, 0, 0, 1.0), "right_m_s is -inf"),
        (VelocityCommand(0, 0, math.nan, 0, 1.0), "down_m_s is nan"),
        (VelocityCommand(0, 0, 0, math.nan, 1.0), "yaw_rate_rad_s is nan"),
        (VelocityCommand(0.5, 0, 0, 0, math.nan), "time stamp is nan"),
        (VelocityCommand(0.5, 0, 0, 0, 5.0), "in the future"),
    ],
)
def test_commands_that_are_not_numbers_are_refused_not_clipped(command, problem):
    # inf used to be clipped to the limit and flown at full speed; NaN time never went stale.
    found = command_problem(command, now_s=1.0)
    assert found is not None and problem in found
    assert command_problem(VelocityCommand(0.5, 0, 0, 0, 0.99), now_s=1.0) is None


def test_altitude_band_is_predictive_and_lets_the_vehicle_back_in():
    climb = VelocityCommand(0, 0, -0.5, 0, 0.0)
    near_ceiling, reasons = enforce_altitude_band(climb, 2.8, SAFETY, stopping_time_s=1.0)
    assert near_ceiling.down_m_s == pytest.approx(-0.2) and reasons
    at_ceiling, _ = enforce_altitude_band(climb, 3.1, SAFETY, stopping_time_s=1.0)
    assert at_ceiling.down_m_s == 0.0
    descend = VelocityCommand(0, 0, 0.5, 0, 0.0)
    back_down, reasons = enforce_altitude_band(descend, 3.1, SAFETY, stopping_time_s=1.0)
    assert back_down.down_m_s == 0.5 and not reasons
    at_floor, _ = enforce_altitude_band(descend, 0.3, SAFETY, stopping_time_s=1.0)
    assert at_floor.down_m_s == 0.0
    fine, reasons = enforce_altitude_band(VelocityCommand(1, 0, 0, 0, 0), 1.2, SAFETY, 1.0)
    assert fine.forward_m_s == 1.0 and not reasons


def test_seeker_holds_its_height_above_home_not_above_the_local_origin():
    # PX4 SIH: the estimator's origin 0.49 m below the vehicle at rest (home z = -0.49). At
    # z = -1.2 the vehicle is 0.71 m above the ground: the seeker must climb.
    seeker = GoalSeeker([(5.0, 0.0)], altitude_m=1.2, limits=LIMITS)
    tel = telemetry(altitude=1.2)
    assert seeker.command(tel, 1.0).down_m_s == pytest.approx(0.0)
    above_home = Telemetry(**{**vars(tel), "home_ned": PositionNed(0.0, 0.0, -0.49)})
    assert above_home.height_m == pytest.approx(0.71)
    assert seeker.command(above_home, 1.0).down_m_s < -0.2
