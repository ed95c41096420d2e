"""From a velocity command to the Tello's `rc` sticks, through a measured calibration."""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.types import VelocityCommand


@dataclass(frozen=True)
class StickCalibration:
    """How `rc` stick values (-100..100) relate to velocity: the drone moves at `rc / gain`
    for sticks beyond the dead band and not at all inside it (`vlfly tello calibrate`
    measures these on the drone or the emulator)."""

    rc_per_m_s: float = 100.0  # left/right and forward/back
    rc_per_m_s_vertical: float = 100.0
    rc_per_rad_s: float = 100.0 / math.radians(100.0)  # 100 deg/s at full stick
    dead_band: int = 5
    max_rc: int = 100

    def stick(self, value: float, gain: float) -> int:
        x = value * gain
        if not math.isfinite(x) or abs(x) < 0.5:
            return 0
        if abs(x) <= self.dead_band:  # the smallest stick that moves at all
            x = math.copysign(self.dead_band + 1, x)
        return round(max(-self.max_rc, min(self.max_rc, x)))

    def to_rc(self, command: VelocityCommand) -> tuple[int, int, int, int]:
        """(a, b, c, d) = (right, forward, up, clockwise yaw), as `rc a b c d` takes them."""
        return (
            self.stick(command.right_m_s, self.rc_per_m_s),
            self.stick(command.forward_m_s, self.rc_per_m_s),
            self.stick(-command.down_m_s, self.rc_per_m_s_vertical),
            self.stick(command.yaw_rate_rad_s, self.rc_per_rad_s),
        )
