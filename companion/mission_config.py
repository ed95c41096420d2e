"""The `mission:` and `rates:` sections: where to fly, for how long, and how fast the
setpoint stream and the control loop tick (see `companion.mission`)."""

from __future__ import annotations

from pydantic import Field

from companion.config_base import MISSION_MAX_S, StrictConfig, WaypointNed


class RatesConfig(StrictConfig):
    setpoint_hz: float = Field(default=20.0, ge=2.5, le=100, description="PX4 needs > 2 Hz")
    control_hz: float = Field(default=10.0, gt=0, le=100)
    stale_command_s: float = Field(default=0.5, gt=0, le=5)


class MissionConfig(StrictConfig):
    """Where to fly. Until the VLFly planner lands, a goal position (local NED, metres)."""

    goal: WaypointNed | None = None
    waypoints: list[WaypointNed] = Field(default_factory=list)
    success_radius_m: float = Field(default=0.5, gt=0, le=10)
    timeout_s: float = Field(default=120.0, gt=0, le=MISSION_MAX_S)
    land_at_goal: bool = True
