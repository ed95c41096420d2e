"""Navigators turn (telemetry, camera frame, time) into a body-frame velocity command."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from companion.types import PositionNed, Telemetry, VelocityCommand

if TYPE_CHECKING:
    import numpy as np

    from companion.control.route import PredictNodes, TopologicalRoute


@dataclass(frozen=True)
class NavigatorInfo:
    """What a navigator tells about itself besides its commands, for the status line, the
    report, the operator's telemetry and the flight recorder. Every field is optional: None
    where the navigator has no such thing (the goal seeker has no route, ViNT no goal)."""

    progress_text: str | None = None  # where along its route it believes it is
    goal: tuple[float, float] | None = None  # (north_m, east_m) in local NED
    route: TopologicalRoute | None = None  # the route images it follows
    last_waypoint: np.ndarray | None = None  # the planner's latest waypoint
    predict: PredictNodes | None = None  # the planner it calls (the recorder taps it)


class Navigator(Protocol):
    """The seam where the VLFly waypoint planner plugs in beside the telemetry goal seeker."""

    def command(self, telemetry: Telemetry, now_s: float, frame: Any = None) -> VelocityCommand:
        """The command for this tick. May block (model inference): runs in a worker thread."""
        ...

    def reached(self, position: PositionNed) -> bool: ...

    def distance_to_goal_m(self, position: PositionNed) -> float: ...

    def info(self) -> NavigatorInfo:
        """What it tells about itself now (cheap: read on the event loop's thread)."""
        ...
