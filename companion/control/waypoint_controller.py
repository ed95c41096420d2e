"""Turns one ViNT waypoint into a body-frame velocity command (paper III-C.4, eq. 6).

The deploy code's law: scale the normalised waypoint (x forward, y left) by v_max / f_c, then
v = dx / DT clipped to [0, v_max] and w = atan(dy / dx) / DT clipped to +-w_max, DT = 1 / f_c.
f_c is the rate the planner produces waypoints at (the deploy code's frame rate; its waypoints
are positions one frame apart), so callers pass the plan rate here even when the controller is
ticked faster in between plans. That yaw law is a P controller on the heading error with gain
1 / DT = f_c; we keep it as the
default (kp = f_c, ki = kd = 0) and expose I and D for tuning. We use atan2 rather than atan so
a waypoint behind the vehicle turns it the short way instead of flipping sign.

Signs: the planner's y is LEFT positive; our yaw rate is NED (clockwise seen from above
positive), so a waypoint to the left gives a negative yaw rate. The paper has no altitude
control; we add a P altitude hold so the unicycle law flies at a fixed height.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.types import VelocityCommand

_EPS = 1e-8  # the deploy code's "no displacement" test


def _clip(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


@dataclass(frozen=True)
class HeadingPidGains:
    """Heading PID: rad/s of yaw rate per rad of error (kp), per rad*s (ki), per rad/s (kd).

    `kp=None` means the deploy code's 1 / DT = control_hz.
    """

    kp_per_s: float | None = None
    ki_per_s2: float = 0.0
    kd: float = 0.0


class WaypointController:
    """Unicycle law from the VLFly deploy code plus an altitude hold; pure, time passed in."""

    def __init__(
        self,
        max_forward_m_s: float,
        max_yaw_rate_rad_s: float,
        control_hz: float,
        waypoint_spacing_m: float | None = None,
        gains: HeadingPidGains | None = None,
        altitude_m: float | None = None,
        altitude_gain_per_s: float = 1.0,
        max_vertical_m_s: float = 0.5,
        slow_in_turns: bool = False,
    ) -> None:
        if max_forward_m_s <= 0 or max_yaw_rate_rad_s <= 0 or control_hz <= 0:
            raise ValueError("max_forward_m_s, max_yaw_rate_rad_s and control_hz must be > 0")
        self.max_forward_m_s = max_forward_m_s
        self.max_yaw_rate_rad_s = max_yaw_rate_rad_s
        self.control_hz = control_hz
        self.period_s = 1.0 / control_hz  # the deploy code's DT
        # Eq. 6 scales by v_max / f_c (the distance flown in one period at full speed); a known
        # metric spacing of the training waypoints overrides it.
        self.scale_m = (
            waypoint_spacing_m if waypoint_spacing_m is not None else max_forward_m_s / control_hz
        )
        self.gains = gains or HeadingPidGains()
        self.kp_per_s = self.gains.kp_per_s if self.gains.kp_per_s is not None else control_hz
        self.altitude_m = altitude_m
        self.altitude_gain_per_s = altitude_gain_per_s
        self.max_vertical_m_s = max_vertical_m_s
        # Not in the deploy code: forward speed times cos(heading error), none beyond 90
        # degrees, so a sharp turn is flown tight instead of as a 1 m radius arc (v / w_max).
        self.slow_in_turns = slow_in_turns
        self._integral = 0.0
        self._last_error: float | None = None

    def reset(self) -> None:
        self._integral = 0.0
        self._last_error = None

    def heading_error_rad(self, waypoint: Sequence[float] | np.ndarray) -> tuple[float, float]:
        """(metric dx forward, heading error LEFT positive) for a normalised waypoint."""
        wp = np.asarray(waypoint, dtype=np.float64).reshape(-1)
        dx, dy = float(wp[0]) * self.scale_m, float(wp[1]) * self.scale_m
        if abs(dx) < _EPS and abs(dy) < _EPS:
            # No displacement: turn to the predicted heading (cos, sin) if there is one.
            error = math.atan2(float(wp[3]), float(wp[2])) if wp.size >= 4 else 0.0
            return 0.0, error
        return dx, math.atan2(dy, dx)

    def carry_waypoint(
        self, waypoint: Sequence[float] | np.ndarray, command: VelocityCommand, dt_s: float
    ) -> np.ndarray:
        """`waypoint` (normalised, body frame at plan time) turned by the yaw `command` flew
        for `dt_s`: dead reckoning from our own commands, no position fix.

        Between two plans the controller is ticked several times on the same waypoint; held
        still in the body frame, its heading error never shrinks while the vehicle turns
        towards it, so the P law keeps turning for the whole plan period and overshoots (a
        wiggle along the route). Turning the waypoint with the vehicle lets the error decay.
        Only the rotation is carried: the deploy law sets v = dx / DT, so the vehicle reaches
        the waypoint's distance in about one plan period, and a translated waypoint would be
        passed (dx < 0: a sudden large heading error) whenever a plan comes late.
        """
        wp = np.asarray(waypoint, dtype=np.float64).reshape(-1).copy()
        if wp.size < 2 or dt_s <= 0 or not np.all(np.isfinite(wp[:2])):
            return wp
        turned_left = -command.yaw_rate_rad_s * dt_s  # NED yaw rate is clockwise positive
        c, s = math.cos(turned_left), math.sin(turned_left)
        # Points (x, y) and the predicted heading (cos, sin) turn the same way.
        for i in (0, 2) if wp.size >= 4 else (0,):
            x, y = wp[i], wp[i + 1]
            wp[i], wp[i + 1] = c * x + s * y, -s * x + c * y
        return wp

    def command(
        self,
        waypoint_xy_normalised: Sequence[float] | np.ndarray,
        altitude_m_now: float | None,
        now_s: float,
        dt_s: float | None = None,
    ) -> VelocityCommand:
        """The command for one waypoint ((x, y) or (x, y, cos, sin)); `dt_s` defaults to DT."""
        wp = np.asarray(waypoint_xy_normalised, dtype=np.float64).reshape(-1)
        if wp.size < 2 or not np.all(np.isfinite(wp[:2])):
            self.reset()
            return VelocityCommand.hover(now_s)
        dt = dt_s if dt_s is not None and dt_s > 0 else self.period_s
        dx, error = self.heading_error_rad(wp)
        forward = _clip(dx / self.period_s, 0.0, self.max_forward_m_s)
        if self.slow_in_turns:
            forward *= max(0.0, math.cos(error))
        g = self.gains
        if g.ki_per_s2:
            self._integral += error * dt
            # Anti-windup: the integral term alone never exceeds the yaw-rate limit.
            bound = self.max_yaw_rate_rad_s / abs(g.ki_per_s2)
            self._integral = _clip(self._integral, -bound, bound)
        derivative = 0.0 if self._last_error is None else (error - self._last_error) / dt
        self._last_error = error
        w_left = self.kp_per_s * error + g.ki_per_s2 * self._integral + g.kd * derivative
        w_left = _clip(w_left, -self.max_yaw_rate_rad_s, self.max_yaw_rate_rad_s)
        # Left-positive turn -> NED yaw rate (clockwise positive): negate. `+ 0.0` avoids -0.0.
        return VelocityCommand(forward, 0.0, self._down(altitude_m_now), -w_left + 0.0, now_s)

    def turn_in_place(
        self, yaw_rate_rad_s: float, altitude_m_now: float | None, now_s: float
    ) -> VelocityCommand:
        """No forward speed, the NED ``yaw_rate_rad_s`` within the limit, altitude held."""
        rate = _clip(yaw_rate_rad_s, -self.max_yaw_rate_rad_s, self.max_yaw_rate_rad_s)
        return VelocityCommand(0.0, 0.0, self._down(altitude_m_now), rate + 0.0, now_s)

    def _down(self, altitude_m_now: float | None) -> float:
        """The altitude hold's down velocity (0 without a target or a reading)."""
        if self.altitude_m is None or altitude_m_now is None:
            return 0.0
        climb = self.altitude_gain_per_s * (self.altitude_m - altitude_m_now)
        return _clip(-climb, -self.max_vertical_m_s, self.max_vertical_m_s)
