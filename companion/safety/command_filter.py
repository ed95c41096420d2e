"""The supervisor's pure command filter: its config, and a command through the axis limits,
the altitude band and the predictive fence.

Pure (no clock, no vehicle), so the lockstep fence trials and the benchmarks fly exactly what
the supervisor flies, and the tests are tables.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from companion.safety.failsafe import Trigger, TriggerPolicy
from companion.safety.geofence import Geofence, cut_to_fence
from companion.safety.limits import SafetyLimits, clamp_to_limits, enforce_altitude_band
from companion.safety.monitors import (
    MonitorThresholds,
    altitude_above_home_m,
    fence_inflation_m,
    position_problem,
    position_relative_to_home,
)
from companion.types import PositionNed, VelocityCommand

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SupervisorConfig:
    limits: SafetyLimits
    fence: Geofence
    fence_stopping_time_s: float  # the autopilot's reaction before it brakes (not the stop)
    fence_buffer_m: float
    fence_brake_m_s2: float  # what the cut assumes: the profile's, or the autopilot's if lower
    thresholds: MonitorThresholds
    policies: Mapping[Trigger, TriggerPolicy]
    rate_hz: float = 20.0
    handover_timeout_s: float = 10.0  # retrying a refused mode request, then stop streaming
    landing_timeout_s: float = 120.0  # waiting for touchdown after a land / return
    blind_attempts: int = 3  # mode commands sent without waiting when the downlink is dead


@dataclass(frozen=True)
class Filtered:
    command: VelocityCommand
    limited: bool  # clipped by the limits or the altitude band
    fence_cut: bool  # cut to hover before the fence
    fence_margin_m: float  # how far inside the fence the vehicle is (inf: no fence, no home)


def filter_command(
    command: VelocityCommand, telemetry: Any, home: PositionNed | None, config: SupervisorConfig
) -> Filtered:
    """A finite command (see `command_problem`) through the axis limits, the altitude band and
    the predictive fence, for a vehicle with a fresh position: pure, so that the lockstep fence
    trials fly exactly what the supervisor flies."""
    command, reasons = clamp_to_limits(command, config.limits)
    position = telemetry.position_ned
    stopping = config.fence_stopping_time_s
    altitude = altitude_above_home_m(position, home)
    command, band = enforce_altitude_band(command, altitude, config.limits, stopping)
    margin = math.inf
    cut: list[str] = []  # why the fence cut the command, if it did
    if config.fence.enabled and home is not None:
        rel = position_relative_to_home(position, home)
        # An uncertain (dead-reckoned) position: the fence is that much nearer horizontally,
        # and so is the point where commands towards it are cut (height is measured).
        inflation = fence_inflation_m(telemetry)
        margin = min(
            config.fence.horizontal_margin_m(rel.north_m, rel.east_m) - inflation,
            config.fence.vertical_margin_m(-rel.down_m),
        )
        yaw = telemetry.attitude.yaw_rad if telemetry.attitude is not None else 0.0
        # The measured speed too: a vehicle flying faster than its command brakes from that.
        velocity = telemetry.velocity_ned
        speed, vertical_speed = (
            (math.hypot(velocity.north_m_s, velocity.east_m_s), abs(velocity.down_m_s))
            if velocity is not None
            else (0.0, 0.0)
        )
        command, cut = cut_to_fence(
            command,
            config.fence,
            north_m=rel.north_m,
            east_m=rel.east_m,
            altitude_m=-rel.down_m,
            yaw_rad=yaw,
            stopping_time_s=stopping,
            buffer_m=config.fence_buffer_m,
            brake_m_s2=config.fence_brake_m_s2,
            latency_s=1.0 / config.rate_hz,  # the cut reaches the autopilot a setpoint later
            speed_m_s=speed if math.isfinite(speed) else 0.0,
            vertical_speed_m_s=vertical_speed if math.isfinite(vertical_speed) else 0.0,
            horizontal_uncertainty_m=inflation,
        )
        if cut:
            log.debug("fence: %s", "; ".join(cut))
    return Filtered(command, bool(reasons or band), bool(cut), margin)


def fence_hover(
    now_s: float, telemetry: Any, home: PositionNed | None, config: SupervisorConfig
) -> VelocityCommand:
    """Zero velocity, except at or past the fence: there, the fence's inward push too (zero
    velocity is no position hold; the real PX4 SIH drifted 0.5 m out in a 2 s hover)."""
    hover = VelocityCommand.hover(now_s)
    th = config.thresholds
    if (
        not config.fence.enabled
        or home is None
        or position_problem(telemetry, now_s, th.position_timeout_s, th.position_max_uncertainty_m)
    ):
        return hover
    pushed = filter_command(hover, telemetry, home, config).command
    return replace(hover, forward_m_s=pushed.forward_m_s, right_m_s=pushed.right_m_s)
