import math

import pytest

from companion.control.goal_seeker import GoalSeeker, SeekerLimits, heading_error_rad
from companion.safety import SafetyLimits, SafetySupervisor, clamp_to_limits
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


def test_clamp_reports_what_changed_and_kills_nan():
    cmd = VelocityCommand(3.0, -2.0, float("nan"), 0.1, 0.0)
    clipped, reasons = clamp_to_limits(cmd, SAFETY)
    assert (clipped.forward_m_s, clipped.right_m_s, clipped.down_m_s) == (1.0, -0.5, 0.0)
    assert len(reasons) == 3


def test_supervisor_hovers_on_stale_telemetry_and_guards_altitude():
    supervisor = SafetySupervisor(SAFETY)
    stale = supervisor.filter(VelocityCommand(1, 0, 0, 0, 5.0), telemetry(time_s=0.0), 5.0)
    assert stale.command.is_hover and "stale" in stale.reasons[0]
    high = supervisor.filter(VelocityCommand(0, 0, -0.5, 0, 1.0), telemetry(altitude=3.1), 1.0)
    assert high.command.down_m_s == 0.0
    low = supervisor.filter(VelocityCommand(0, 0, 0.5, 0, 1.0), telemetry(altitude=0.3), 1.0)
    assert low.command.down_m_s == 0.0
    fine = supervisor.filter(VelocityCommand(0.5, 0, 0, 0, 1.0), telemetry(), 1.0)
    assert not fine.changed
