"""Value types shared across the companion. Units and frames are in the field names.

Frames: NED is the autopilot's local frame (north, east, down). Body frame is
forward, right, down (FRD), the convention of MAVLink's BODY_NED / BODY_FRD frames.
Yaw is measured clockwise from north, in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def heading_frame_to_ned(
    forward_m_s: float, right_m_s: float, yaw_rad: float
) -> tuple[float, float]:
    """Rotate a horizontal heading-frame vector into north/east: what both autopilots do with
    the body frames the companion sends (PX4 BODY_NED, ArduCopter BODY_OFFSET_NED: yaw only)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * forward_m_s - s * right_m_s, s * forward_m_s + c * right_m_s


def ned_to_heading_frame(north_m_s: float, east_m_s: float, yaw_rad: float) -> tuple[float, float]:
    """The inverse of `heading_frame_to_ned`: a north/east vector as forward/right."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * north_m_s + s * east_m_s, -s * north_m_s + c * east_m_s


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
    yaw_rate_rad_s: float = 0.0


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
    """Latest-value snapshot of the vehicle, as decoded from its telemetry streams.

    Each value carries the time it arrived (`*_time_s`, the companion's monotonic clock):
    `time_s` is the newest message of any kind, so it says nothing about the position's age.
    `home_ned` is the autopilot's home in its local frame (HOME_POSITION), `estimator_ok` its
    own verdict on the position estimate (None until it says: PX4 ESTIMATOR_STATUS, ArduPilot
    EKF_STATUS_REPORT). Battery fields are None while unknown.
    """

    time_s: float = 0.0
    position_ned: PositionNed | None = None
    velocity_ned: VelocityNed | None = None
    position_time_s: float = -math.inf
    attitude: Attitude | None = None
    attitude_time_s: float = -math.inf
    armed: bool = False
    mode: str = "UNKNOWN"
    custom_mode: int = 0
    in_air: bool = False
    autopilot_connected: bool = False
    last_heartbeat_s: float = -math.inf
    home_ned: PositionNed | None = None
    estimator_ok: bool | None = None
    estimator_detail: str = ""
    estimator_time_s: float = -math.inf
    battery_remaining_pct: float | None = None
    battery_voltage_v: float | None = None
    battery_time_s: float = -math.inf
    status_texts: tuple[str, ...] = field(default_factory=tuple)
    rc_channels_us: tuple[int, ...] = ()  # RC_CHANNELS (0: channel unused); () until received
    rc_time_s: float = -math.inf
    # 1-sigma horizontal error of position_ned: 0 where the autopilot's estimator owns it, the
    # dead-reckoning filter's where only velocity is measured (Tello).
    position_uncertainty_m: float = 0.0

    @property
    def height_m(self) -> float | None:
        """Height above home (the take-off point) where home is known, else above the local
        frame's origin; None without a position.

        Altitude holds fly this, not ``-down_m``: PX4's local origin is where its estimator
        started, not the ground (on SIH it sat 0.14 m under to 0.49 m above the vehicle at rest),
        so a hold on ``-down_m`` flew the camera at 0.7 m instead of the route's 1.2 m.
        """
        if self.position_ned is None:
            return None
        ground = 0.0 if self.home_ned is None else self.home_ned.down_m
        return ground - self.position_ned.down_m
