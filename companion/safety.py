"""Safety supervisor: the last gate every command passes, built from pure, tested functions.

It returns the command actually allowed and the reasons it changed anything, so the mission
log says what was limited and why. When several rules fire, the most severe wins (hover beats
clamping), as in PX4's failsafe arbitration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from companion.types import Telemetry, VelocityCommand


@dataclass(frozen=True)
class SafetyLimits:
    max_forward_m_s: float
    max_lateral_m_s: float
    max_vertical_m_s: float
    max_yaw_rate_rad_s: float
    min_altitude_m: float
    max_altitude_m: float
    telemetry_timeout_s: float = 1.0
    allow_backwards: bool = False


@dataclass(frozen=True)
class SafetyDecision:
    command: VelocityCommand
    reasons: tuple[str, ...]

    @property
    def changed(self) -> bool:
        return bool(self.reasons)


def _clip(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


def clamp_to_limits(
    command: VelocityCommand, limits: SafetyLimits
) -> tuple[VelocityCommand, list[str]]:
    """Clip each axis to its limit; returns the clipped command and what was clipped."""
    reasons: list[str] = []
    min_forward = -limits.max_forward_m_s if limits.allow_backwards else 0.0
    values = {
        "forward_m_s": (command.forward_m_s, min_forward, limits.max_forward_m_s),
        "right_m_s": (command.right_m_s, -limits.max_lateral_m_s, limits.max_lateral_m_s),
        "down_m_s": (command.down_m_s, -limits.max_vertical_m_s, limits.max_vertical_m_s),
        "yaw_rate_rad_s": (
            command.yaw_rate_rad_s,
            -limits.max_yaw_rate_rad_s,
            limits.max_yaw_rate_rad_s,
        ),
    }
    clipped = {}
    for name, (value, low, high) in values.items():
        if value != value:  # NaN never flies
            clipped[name] = 0.0
            reasons.append(f"{name} was NaN")
            continue
        clipped[name] = _clip(value, low, high)
        if clipped[name] != value:
            reasons.append(f"{name} {value:+.2f} clipped to {clipped[name]:+.2f}")
    return replace(command, **clipped), reasons


def enforce_altitude_band(
    command: VelocityCommand, altitude_m: float, limits: SafetyLimits
) -> tuple[VelocityCommand, list[str]]:
    """Never climb above the ceiling nor descend below the floor of the band."""
    if altitude_m >= limits.max_altitude_m and command.down_m_s < 0.0:
        return replace(command, down_m_s=0.0), [f"at ceiling {limits.max_altitude_m} m"]
    if altitude_m <= limits.min_altitude_m and command.down_m_s > 0.0:
        return replace(command, down_m_s=0.0), [f"at floor {limits.min_altitude_m} m"]
    return command, []


class SafetySupervisor:
    """Filters each command against limits, altitude band and telemetry freshness."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self.interventions = 0

    def filter(
        self, command: VelocityCommand, telemetry: Telemetry, now_s: float
    ) -> SafetyDecision:
        if (
            telemetry.position_ned is None
            or now_s - telemetry.time_s > self.limits.telemetry_timeout_s
        ):
            self.interventions += 1
            return SafetyDecision(VelocityCommand.hover(now_s), ("telemetry stale: hover",))
        command, reasons = clamp_to_limits(command, self.limits)
        command, altitude_reasons = enforce_altitude_band(
            command, -telemetry.position_ned.down_m, self.limits
        )
        reasons += altitude_reasons
        if reasons:
            self.interventions += 1
        return SafetyDecision(command, tuple(reasons))
