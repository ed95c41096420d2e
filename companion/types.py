"""Value types shared across the companion. Units and frames are in the field names.

Frames: NED is the autopilot's local frame (north, east, down). Body frame is
forward, right, down (FRD), the convention of MAVLink's BODY_NED / BODY_FRD frames.
Yaw is measured clockwise from north, in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class PositionNed:
    north_m: float
    east_m: float
    down_m: float

    def horizontal_distance_to(self, other: PositionNed) -> float:
        return math.hypot(other.north_m - self.north_m, other.east_m - self.east_m)


@dataclass(frozen=True)
class VelocityNed:
    north_m_s: float
    east_m_s: float
    down_m_s: float

    @property
    def horizontal_speed_m_s(self) -> float:
        return math.hypot(self.north_m_s, self.east_m_s)


@dataclass(frozen=True)
class Attitude:
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class VelocityCommand:
    """A body-frame velocity + yaw-rate setpoint, stamped with the monotonic time it was made."""

    forward_m_s: float
    right_m_s: float
    down_m_s: float
    yaw_rate_rad_s: float
    time_s: float

    @classmethod
    def hover(cls, time_s: float) -> VelocityCommand:
        return cls(0.0, 0.0, 0.0, 0.0, time_s)

    @property
    def is_hover(self) -> bool:
        return (
            self.forward_m_s == 0.0
            and self.right_m_s == 0.0
            and self.down_m_s == 0.0
            and self.yaw_rate_rad_s == 0.0
        )


@dataclass(frozen=True)
class Telemetry:
    """Latest-value snapshot of the vehicle, as decoded from its telemetry streams."""

    time_s: float = 0.0
    position_ned: PositionNed | None = None
    velocity_ned: VelocityNed | None = None
    attitude: Attitude | None = None
    armed: bool = False
    mode: str = "UNKNOWN"
    custom_mode: int = 0
    in_air: bool = False
    autopilot_connected: bool = False
    last_heartbeat_s: float = 0.0
    status_texts: tuple[str, ...] = field(default_factory=tuple)
