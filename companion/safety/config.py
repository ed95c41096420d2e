"""The `limits:` and `safety:` sections: the command limits and the failsafe supervisor's
triggers, each with its thresholds, `action` and `delay_s`.

Pydantic only; `companion.safety.from_profile` maps them into the supervisor's pure
`SupervisorConfig`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from companion.config_base import LANDING_MAX_S, StrictConfig, WaypointNed
from companion.safety.geofence import DEFAULT_BRAKE_M_S2


class LimitsConfig(StrictConfig):
    """Hard limits the safety supervisor enforces on every command."""

    max_forward_m_s: float = Field(default=1.0, gt=0, le=10)
    max_lateral_m_s: float = Field(default=0.5, ge=0, le=10)
    max_vertical_m_s: float = Field(default=0.5, ge=0, le=5)
    max_yaw_rate_rad_s: float = Field(default=0.6, gt=0, le=3.5)
    takeoff_altitude_m: float = Field(default=1.2, gt=0.2, le=50)
    min_altitude_m: float = Field(default=0.4, ge=0, le=50)
    max_altitude_m: float = Field(default=3.0, gt=0, le=120)

    @model_validator(mode="after")
    def _check_altitudes(self) -> LimitsConfig:
        if not self.min_altitude_m < self.takeoff_altitude_m <= self.max_altitude_m:
            raise ValueError(
                "need min_altitude_m < takeoff_altitude_m <= max_altitude_m, got "
                f"{self.min_altitude_m} / {self.takeoff_altitude_m} / {self.max_altitude_m}"
            )
        return self


FailsafeAction = Literal["warn", "hold", "return", "land"]


class _TriggerConfig(StrictConfig):
    """What a trigger does: hover `delay_s`, then `action` (warn: only tell the operator)."""

    action: FailsafeAction = "hold"
    delay_s: float = Field(default=2.0, ge=0, le=600)


class StopConfig(_TriggerConfig):
    """SIGINT / SIGTERM: hover `delay_s` (a second SIGINT meanwhile: hold at once), then act."""

    action: FailsafeAction = "land"


class MissionTimeoutConfig(StrictConfig):
    """`mission.timeout_s` passed; action None: land if `mission.land_at_goal`, else hold."""

    action: FailsafeAction | None = None
    delay_s: float = Field(default=1.0, ge=0, le=600)


class LinkConfig(_TriggerConfig):
    """No autopilot heartbeat for `vehicle.heartbeat_timeout_s`: hover, then send `action`
    (blind, if nothing comes back) and stop streaming so the autopilot's own failsafe acts."""


class PositionConfig(_TriggerConfig):
    """LOCAL_POSITION_NED older than `timeout_s` (or not finite), or a dead-reckoned position
    (Tello) whose 1-sigma uncertainty passed `max_uncertainty_m` (None: never)."""

    timeout_s: float = Field(default=0.5, gt=0, le=10)
    max_uncertainty_m: float | None = Field(default=2.0, gt=0)
    action: FailsafeAction = "land"
    delay_s: float = Field(default=1.0, ge=0, le=600)


class EstimatorConfig(_TriggerConfig):
    """The autopilot's own verdict (PX4 ESTIMATOR_STATUS, ArduPilot EKF_STATUS_REPORT)."""

    enabled: bool = True
    action: FailsafeAction = "land"
    delay_s: float = Field(default=1.0, ge=0, le=600)


class GeofenceConfig(_TriggerConfig):
    """A cylinder around home (`radius_m`), an optional polygon (north/east from home) and an
    altitude band above home. A command after which the vehicle could not stop `buffer_m`
    before it is cut to hover; outside it, `action` after `delay_s`. Stopping takes one
    setpoint period (the cut's latency) plus `stopping_time_s` (the autopilot's reaction
    before it brakes: its velocity loop's lag, link delays) at full speed, then v^2 / 2a
    braking at `brake_m_s2` (the autopilot's acceleration limit caps it when known). The
    profile is refused when its limits are faster than the cylinder can stop from home."""

    radius_m: float | None = Field(default=30.0, gt=0)
    polygon: list[WaypointNed] = Field(default_factory=list)
    floor_m: float | None = Field(default=None, ge=0)
    ceiling_m: float | None = Field(
        default=None, gt=0, description="None: limits.max_altitude_m + 1 m"
    )
    stopping_time_s: float = Field(
        default=1.0, gt=0, le=10, description="reaction before braking starts (not the stop)"
    )
    buffer_m: float = Field(default=0.3, ge=0, le=20)
    brake_m_s2: float = Field(
        default=DEFAULT_BRAKE_M_S2,
        gt=0,
        le=10,
        description="braking deceleration assumed; at or below the autopilot's (PX4 "
        "MPC_ACC_HOR 3, ArduCopter WPNAV_ACCEL 2.5 by default)",
    )

    @model_validator(mode="after")
    def _check_polygon(self) -> GeofenceConfig:
        if self.polygon and len(self.polygon) < 3:
            raise ValueError("geofence polygon needs at least 3 vertices")
        return self


class CameraSafetyConfig(_TriggerConfig):
    """Newest frame older than `timeout_s`, or the picture unchanged for `frozen_after_s` of
    motion. `required` None: checked when the planner reads the camera."""

    required: bool | None = None
    timeout_s: float = Field(default=1.0, gt=0, le=30)
    frozen_after_s: float = Field(default=1.0, gt=0, le=30)
    delay_s: float = Field(default=5.0, ge=0, le=600)


class PlannerSafetyConfig(_TriggerConfig):
    """No fresh navigator command for `rates.stale_command_s`, a navigator call running over
    `hang_after_s`, an exception, or a command that is not finite."""

    hang_after_s: float = Field(default=2.0, gt=0, le=60)
    delay_s: float = Field(default=3.0, ge=0, le=600)


class TrackingConfig(_TriggerConfig):
    """The measured velocity off the command by over `max_error_m_s` for `after_s`."""

    max_error_m_s: float = Field(default=0.7, gt=0, le=20)
    after_s: float = Field(default=1.5, gt=0, le=60)
    delay_s: float = Field(default=3.0, ge=0, le=600)


class BatteryConfig(_TriggerConfig):
    min_remaining_pct: float | None = Field(default=20.0, ge=0, le=100)
    min_voltage_v: float | None = Field(default=None, gt=0, le=100)
    action: FailsafeAction = "land"
    delay_s: float = Field(default=1.0, ge=0, le=600)


class ErrorConfig(_TriggerConfig):
    """An exception anywhere in the mission."""

    delay_s: float = Field(default=1.0, ge=0, le=600)


class SafetyConfig(StrictConfig):
    """The failsafe supervisor's triggers: each with its thresholds, `action` and `delay_s`."""

    stop: StopConfig = StopConfig()
    error: ErrorConfig = ErrorConfig()
    mission_timeout: MissionTimeoutConfig = MissionTimeoutConfig()
    link: LinkConfig = LinkConfig()
    position: PositionConfig = PositionConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    geofence: GeofenceConfig = GeofenceConfig()
    camera: CameraSafetyConfig = CameraSafetyConfig()
    planner: PlannerSafetyConfig = PlannerSafetyConfig()
    tracking: TrackingConfig = TrackingConfig()
    battery: BatteryConfig = BatteryConfig()
    goal_hover_s: float = Field(default=1.0, ge=0, le=60, description="hover at the goal first")
    landing_timeout_s: float = Field(default=120.0, gt=0, le=LANDING_MAX_S)
