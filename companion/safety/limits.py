"""Command limits: pure functions that return the command actually allowed and what changed.

Built like LeRobot's `ensure_safe_goal_position`: each rule is a small tested function; the
supervisor applies them in order and logs the reasons. A command that is not a number at all
(NaN, inf, a time stamp that is not finite or lies in the future) is not clipped into range:
it is refused, because "fly at the limit" is the wrong reading of "the planner is broken".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from companion.types import VelocityCommand

#: A command may be stamped this far ahead of the supervisor's clock (clock granularity).
FUTURE_TOLERANCE_S = 0.05


@dataclass(frozen=True)
class SafetyLimits:
    max_forward_m_s: float
    max_lateral_m_s: float
    max_vertical_m_s: float
    max_yaw_rate_rad_s: float
    min_altitude_m: float  # above home
    max_altitude_m: float  # above home
    allow_backwards: bool = False


def command_problem(command: VelocityCommand, now_s: float) -> str | None:
    """Why `command` cannot be flown at all (None: it can be clipped and flown)."""
    for name in ("forward_m_s", "right_m_s", "down_m_s", "yaw_rate_rad_s"):
        value = getattr(command, name)
        if not math.isfinite(value):
            return f"{name} is {value}"
    if not math.isfinite(command.time_s):
        return f"time stamp is {command.time_s}"
    if command.time_s > now_s + FUTURE_TOLERANCE_S:
        return f"time stamp {command.time_s - now_s:.3f} s in the future"
    return None


def _clip(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


def clamp_to_limits(
    command: VelocityCommand, limits: SafetyLimits
) -> tuple[VelocityCommand, list[str]]:
    """Clip each axis of a finite command to its limit; returns it and what was clipped."""
    reasons: list[str] = []
    min_forward = -limits.max_forward_m_s if limits.allow_backwards else 0.0
    bounds = {
        "forward_m_s": (min_forward, limits.max_forward_m_s),
        "right_m_s": (-limits.max_lateral_m_s, limits.max_lateral_m_s),
        "down_m_s": (-limits.max_vertical_m_s, limits.max_vertical_m_s),
        "yaw_rate_rad_s": (-limits.max_yaw_rate_rad_s, limits.max_yaw_rate_rad_s),
    }
    clipped = {}
    for name, (low, high) in bounds.items():
        value = getattr(command, name)
        clipped[name] = _clip(value, low, high)
        if clipped[name] != value:
            reasons.append(f"{name} {value:+.2f} clipped to {clipped[name]:+.2f}")
    return replace(command, **clipped), reasons


def enforce_altitude_band(
    command: VelocityCommand, altitude_m: float, limits: SafetyLimits, stopping_time_s: float
) -> tuple[VelocityCommand, list[str]]:
    """Never climb through the ceiling nor descend through the floor of the band (above home).

    Predictive: the vertical speed is cut so that `stopping_time_s` of it stays inside the
    band; outside the band only the way back in is allowed.
    """
    climb = -command.down_m_s
    horizon = max(stopping_time_s, 1e-3)
    max_climb = max(0.0, (limits.max_altitude_m - altitude_m) / horizon)
    max_descent = max(0.0, (altitude_m - limits.min_altitude_m) / horizon)
    if climb > max_climb:
        return replace(command, down_m_s=-max_climb), [
            f"climb {climb:.2f} m/s cut to {max_climb:.2f} below ceiling {limits.max_altitude_m} m"
        ]
    if -climb > max_descent:
        return replace(command, down_m_s=max_descent), [
            f"descent {-climb:.2f} m/s cut to {max_descent:.2f} above floor "
            f"{limits.min_altitude_m} m"
        ]
    return command, []
