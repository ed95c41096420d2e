"""Navigators turn (telemetry, camera frame, time) into a body-frame velocity command."""

from __future__ import annotations

from typing import Any, Protocol

from companion.types import PositionNed, Telemetry, VelocityCommand


class Navigator(Protocol):
    """The seam where the VLFly waypoint planner plugs in beside the telemetry goal seeker."""

    def command(self, telemetry: Telemetry, now_s: float, frame: Any = None) -> VelocityCommand:
        """The command for this tick. May block (model inference): runs in a worker thread."""
        ...

    def reached(self, position: PositionNed) -> bool: ...

    def distance_to_goal_m(self, position: PositionNed) -> float: ...
