"""The supervisor's pure `SupervisorConfig` from a mission profile: each trigger's policy from
its `safety:` section, the axis limits (capped at the autopilot's own), the fence and the
monitors' thresholds. One mapping, used by the mission runner, the tests and the benchmarks.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, get_args

from companion.safety.command_filter import SupervisorConfig
from companion.safety.config import FailsafeAction
from companion.safety.failsafe import Action, Clears, Trigger, TriggerPolicy
from companion.safety.geofence import Geofence, fastest_stoppable_m_s
from companion.safety.limits import SafetyLimits
from companion.safety.monitors import MonitorThresholds

if TYPE_CHECKING:
    from companion.profile import MissionProfile
    from companion.vehicle.base import AutopilotLimits

log = logging.getLogger(__name__)

#: A profile's action word -> the failsafe's action of the same name (every word has one).
ACTIONS: dict[str, Action] = {word: Action[word.upper()] for word in get_args(FailsafeAction)}


def safety_limits_from(
    profile: MissionProfile, autopilot: AutopilotLimits | None = None
) -> SafetyLimits:
    """The profile's axis limits, capped at the autopilot's own speed limits where it has
    stated them: it would clip a faster setpoint anyway, and the fence is sized for the speed
    actually flown. Each cap is logged with both values."""
    lim = profile.limits
    forward, lateral, vertical = lim.max_forward_m_s, lim.max_lateral_m_s, lim.max_vertical_m_s
    if autopilot is not None:
        source = ", ".join(autopilot.source) or "its parameters"
        horizontal, up, down = (
            autopilot.horizontal_speed_m_s,
            autopilot.up_speed_m_s,
            autopilot.down_speed_m_s,
        )
        forward = _capped("limits.max_forward_m_s", forward, "horizontal", horizontal, source)
        lateral = _capped("limits.max_lateral_m_s", lateral, "horizontal", horizontal, source)
        vertical = _capped("limits.max_vertical_m_s", vertical, "up", up, source)
        vertical = _capped("limits.max_vertical_m_s", vertical, "down", down, source)
    return SafetyLimits(
        max_forward_m_s=forward,
        max_lateral_m_s=lateral,
        max_vertical_m_s=vertical,
        max_yaw_rate_rad_s=lim.max_yaw_rate_rad_s,
        min_altitude_m=lim.min_altitude_m,
        max_altitude_m=lim.max_altitude_m,
    )


def _capped(field: str, value: float, what: str, limit: float | None, source: str) -> float:
    """`value`, or the autopilot's `limit` with a warning naming both when that is lower (an
    unknown, zero or non-finite limit caps nothing)."""
    if limit is None or not math.isfinite(limit) or limit <= 0 or value <= limit:
        return value
    log.warning(
        "%s %.2f m/s is above the autopilot's %s speed limit %.2f m/s (%s): capped at %.2f m/s",
        field, value, what, limit, source, limit,
    )  # fmt: skip
    return limit


def _policy(
    action: FailsafeAction, delay_s: float, clears: Clears = Clears.ON_CLEAR
) -> TriggerPolicy:
    return TriggerPolicy(ACTIONS[action], delay_s, clears)


def _warn_if_fence_too_small(profile: MissionProfile, limits: SafetyLimits, brake: float) -> None:
    """Validation checked the profile's speeds against its fence with its own brake_m_s2; a
    slower-braking autopilot can undo that: then the cut keeps the vehicle slower near the
    fence than the limits allow, and the operator should know why."""
    fence = profile.safety.geofence
    if fence.radius_m is None:
        return
    fastest = fastest_stoppable_m_s(
        fence.radius_m - fence.buffer_m,
        reaction_s=fence.stopping_time_s,
        latency_s=1.0 / profile.rates.setpoint_hz,
        brake_m_s2=brake,
    )
    speed = math.hypot(limits.max_forward_m_s, limits.max_lateral_m_s)
    if speed > fastest:
        log.warning(
            "braking at %.2f m/s2 the %.1f m fence stops at most %.2f m/s, under the %.2f m/s "
            "the limits allow: the fence cuts full-speed commands anywhere in it",
            brake, fence.radius_m, fastest, speed,
        )  # fmt: skip


def supervisor_config(
    profile: MissionProfile, *, uses_camera: bool, autopilot: AutopilotLimits | None = None
) -> SupervisorConfig:
    """The supervisor's pure configuration from the profile's `safety:` section; with the
    autopilot's own limits (read at connect) the axis limits are capped at its speeds and the
    fence brakes with the lower of the profile's and its acceleration."""
    s, mission = profile.safety, profile.mission
    end_action: FailsafeAction = "land" if mission.land_at_goal else "hold"
    never = Clears.NEVER
    policies = {
        Trigger.ARRIVED: _policy(end_action, s.goal_hover_s, never),
        Trigger.MISSION_TIMEOUT: _policy(
            s.mission_timeout.action or end_action, s.mission_timeout.delay_s, never
        ),
        Trigger.STOP: _policy(s.stop.action, s.stop.delay_s, never),
        Trigger.STOP_NOW: _policy("hold", 0.0, never),
        Trigger.MISSION_ERROR: _policy(s.error.action, s.error.delay_s, never),
        Trigger.LINK: _policy(s.link.action, s.link.delay_s),
        Trigger.POSITION: _policy(s.position.action, s.position.delay_s),
        Trigger.GEOFENCE: _policy(s.geofence.action, s.geofence.delay_s),
        Trigger.PLANNER_STALE: _policy(s.planner.action, s.planner.delay_s),
        Trigger.PLANNER_HUNG: _policy(s.planner.action, s.planner.delay_s),
        Trigger.PLANNER_ERROR: _policy(s.planner.action, s.planner.delay_s),
        Trigger.PLANNER_INVALID: _policy(s.planner.action, s.planner.delay_s),
        Trigger.TRACKING: _policy(s.tracking.action, s.tracking.delay_s),
        Trigger.BATTERY: _policy(s.battery.action, s.battery.delay_s, never),
        Trigger.PAUSE: _policy("hold", profile.operator.pause_timeout_s),
        Trigger.ABORT: _policy(s.stop.action, s.stop.delay_s, never),
        Trigger.OPERATOR_LAND: _policy("land", 0.0, never),
        Trigger.RC_TAKEOVER: _policy("hold", 0.0, never),
    }
    if s.estimator.enabled:
        policies[Trigger.ESTIMATOR] = _policy(s.estimator.action, s.estimator.delay_s)
    camera_required = uses_camera if s.camera.required is None else s.camera.required
    if camera_required:
        policies[Trigger.CAMERA_STALE] = _policy(s.camera.action, s.camera.delay_s)
        policies[Trigger.CAMERA_FROZEN] = _policy(s.camera.action, s.camera.delay_s)
    fence = s.geofence
    ceiling = fence.ceiling_m if fence.ceiling_m is not None else profile.limits.max_altitude_m + 1
    limits = safety_limits_from(profile, autopilot)
    brake = fence.brake_m_s2
    accel = autopilot.horizontal_accel_m_s2 if autopilot is not None else None
    if autopilot is not None and accel is not None and math.isfinite(accel) and 0 < accel < brake:
        log.warning(
            "safety.geofence.brake_m_s2 %.2f m/s2 is above the autopilot's acceleration limit "
            "%.2f m/s2 (%s): the fence brakes with %.2f",
            brake, accel, ", ".join(autopilot.source) or "its parameters", accel,
        )  # fmt: skip
        brake = accel
    _warn_if_fence_too_small(profile, limits, brake)
    return SupervisorConfig(
        limits=limits,
        fence=Geofence(
            radius_m=fence.radius_m,
            polygon_ne=tuple((p.north_m, p.east_m) for p in fence.polygon),
            floor_m=fence.floor_m,
            ceiling_m=ceiling,
        ),
        fence_stopping_time_s=fence.stopping_time_s,
        fence_buffer_m=fence.buffer_m,
        fence_brake_m_s2=brake,
        thresholds=MonitorThresholds(
            link_timeout_s=profile.vehicle.heartbeat_timeout_s,
            position_timeout_s=s.position.timeout_s,
            position_max_uncertainty_m=s.position.max_uncertainty_m,
            mission_timeout_s=mission.timeout_s,
            planner_stale_s=profile.rates.stale_command_s,
            planner_hang_s=s.planner.hang_after_s,
            camera_required=camera_required,
            camera_timeout_s=s.camera.timeout_s,
            camera_frozen_s=s.camera.frozen_after_s,
            tracking_error_m_s=s.tracking.max_error_m_s,
            tracking_after_s=s.tracking.after_s,
            battery_min_pct=s.battery.min_remaining_pct,
            battery_min_v=s.battery.min_voltage_v,
            check_estimator=s.estimator.enabled,
        ),
        policies=policies,
        rate_hz=profile.rates.setpoint_hz,
        landing_timeout_s=s.landing_timeout_s,
    )
