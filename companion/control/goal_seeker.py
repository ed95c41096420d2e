"""Telemetry-based waypoint follower: the navigator used until the VLFly planner lands.

It is the seam where `WaypointPlanner` plugs in: both turn (telemetry, camera frame, time) into a
body-frame `VelocityCommand`. This one uses only the vehicle's local position, so it is also the
operator's "fly to a known position" mode on a real aircraft.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from companion.control import NavigatorInfo
from companion.types import PositionNed, Telemetry, VelocityCommand


@dataclass(frozen=True)
class GoalSeekerGains:
    speed_gain_per_s: float = 0.8  # m/s of forward speed per metre to the waypoint
    yaw_gain_per_s: float = 1.5  # rad/s of yaw rate per radian of heading error
    cross_track_gain_per_s: float = 1.0
    altitude_gain_per_s: float = 1.0
    waypoint_radius_m: float = 0.4


@dataclass(frozen=True)
class SeekerLimits:
    max_forward_m_s: float
    max_lateral_m_s: float
    max_vertical_m_s: float
    max_yaw_rate_rad_s: float


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def heading_error_rad(yaw_rad: float, north_m: float, east_m: float) -> float:
    """Signed angle (right positive) from the vehicle's heading to the vector (north, east)."""
    bearing = math.atan2(east_m, north_m)
    return (bearing - yaw_rad + math.pi) % (2.0 * math.pi) - math.pi


class GoalSeeker:
    """Follows waypoints in local NED at a fixed altitude, facing the direction of travel."""

    def __init__(
        self,
        waypoints: Sequence[tuple[float, float]],
        altitude_m: float,
        limits: SeekerLimits,
        success_radius_m: float = 0.5,
        gains: GoalSeekerGains | None = None,
    ) -> None:
        if not waypoints:
            raise ValueError("GoalSeeker needs at least one waypoint (the goal)")
        self.waypoints = [(float(n), float(e)) for n, e in waypoints]
        self.altitude_m = altitude_m
        self.limits = limits
        self.success_radius_m = success_radius_m
        self.gains = gains or GoalSeekerGains()
        self.index = 0

    @property
    def goal(self) -> tuple[float, float]:
        return self.waypoints[-1]

    def info(self) -> NavigatorInfo:
        return NavigatorInfo(goal=self.goal)

    def distance_to_goal_m(self, position: PositionNed) -> float:
        north, east = self.goal
        return math.hypot(north - position.north_m, east - position.east_m)

    def reached(self, position: PositionNed) -> bool:
        return self.distance_to_goal_m(position) <= self.success_radius_m

    def command(self, telemetry: Telemetry, now_s: float, frame: object = None) -> VelocityCommand:
        """The velocity command for this tick; hover when position or attitude is unknown.

        `frame` (the camera image) is unused: this navigator flies on telemetry alone.
        """
        position, attitude = telemetry.position_ned, telemetry.attitude
        if position is None or attitude is None:
            return VelocityCommand.hover(now_s)
        if self.reached(position):
            return VelocityCommand.hover(now_s)
        # Advance past intermediate waypoints that are close enough.
        while self.index < len(self.waypoints) - 1:
            north, east = self.waypoints[self.index]
            if math.hypot(north - position.north_m, east - position.east_m) > (
                self.gains.waypoint_radius_m
            ):
                break
            self.index += 1
        north, east = self.waypoints[self.index]
        d_north, d_east = north - position.north_m, east - position.east_m
        distance = math.hypot(d_north, d_east)
        error = heading_error_rad(attitude.yaw_rad, d_north, d_east)
        g, lim = self.gains, self.limits
        alignment = max(0.0, math.cos(error)) ** 2  # turn first, then go
        forward = min(lim.max_forward_m_s, g.speed_gain_per_s * distance) * alignment
        right = _clip(g.cross_track_gain_per_s * distance * math.sin(error), lim.max_lateral_m_s)
        right *= alignment
        height = telemetry.height_m
        altitude_error = 0.0 if height is None else self.altitude_m - height
        down = _clip(-g.altitude_gain_per_s * altitude_error, lim.max_vertical_m_s)
        yaw_rate = _clip(g.yaw_gain_per_s * error, lim.max_yaw_rate_rad_s)
        return VelocityCommand(forward, right, down, yaw_rate, now_s)
