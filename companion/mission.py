"""Mission runner: take off, navigate under the safety supervisor, land, and report.

The asyncio shell around pure parts: the navigator (possibly blocking model inference, run in a
dedicated worker thread), the safety supervisor and the setpoint streamer (own timer). It never
takes control back from an operator: a GCS mode change ends the mission with the vehicle left
in the operator's mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any

from companion.control import Navigator
from companion.errors import LinkLostError, OperatorTookOver
from companion.profile import MissionProfile
from companion.safety import SafetyLimits, SafetySupervisor
from companion.streamer import SetpointStreamer
from companion.types import VelocityCommand
from companion.vehicle.base import Vehicle

log = logging.getLogger(__name__)


@dataclass
class TrackPoint:
    time_s: float
    north_m: float
    east_m: float
    down_m: float


@dataclass
class MissionResult:
    outcome: str  # reached | timeout | operator_took_over | link_lost
    reached_goal: bool
    final_distance_m: float
    path_length_m: float
    setpoint_rate_hz: float
    duration_s: float
    safety_interventions: int
    stale_setpoint_ticks: int
    goal_ned: tuple[float, float]
    track: list[TrackPoint] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The report fields without the track."""
        data = asdict(self)
        data.pop("track")
        return data


def path_length_m(track: list[TrackPoint]) -> float:
    """Horizontal length of a recorded track."""
    return sum(
        math.hypot(b.north_m - a.north_m, b.east_m - a.east_m) for a, b in itertools.pairwise(track)
    )


def safety_limits_from(profile: MissionProfile) -> SafetyLimits:
    lim = profile.limits
    return SafetyLimits(
        max_forward_m_s=lim.max_forward_m_s,
        max_lateral_m_s=lim.max_lateral_m_s,
        max_vertical_m_s=lim.max_vertical_m_s,
        max_yaw_rate_rad_s=lim.max_yaw_rate_rad_s,
        min_altitude_m=lim.min_altitude_m,
        max_altitude_m=lim.max_altitude_m,
    )


class MissionRunner:
    """Flies one mission on an already-connected vehicle."""

    def __init__(
        self,
        profile: MissionProfile,
        vehicle: Vehicle,
        navigator: Navigator,
        frame_provider: Callable[[], object] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.profile = profile
        self.vehicle = vehicle
        self.navigator = navigator
        self.frame_provider = frame_provider or (lambda: None)
        self.clock = clock
        self.supervisor = SafetySupervisor(safety_limits_from(profile))
        self.track: list[TrackPoint] = []
        # One worker thread for the navigator: model inference never blocks the event loop.
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navigator")

    async def _record_track(self) -> None:
        async for tel in self.vehicle.subscribe(maxsize=64):
            if tel.position_ned is not None:
                p = tel.position_ned
                self.track.append(TrackPoint(tel.time_s, p.north_m, p.east_m, p.down_m))

    async def run(self) -> MissionResult:
        started = self.clock()
        recorder = asyncio.create_task(self._record_track(), name="track-recorder")
        outcome = "timeout"
        streamer: SetpointStreamer | None = None
        try:
            await self.vehicle.arm()
            await self.vehicle.takeoff(self.profile.limits.takeoff_altitude_m)
            rates = self.profile.rates
            async with SetpointStreamer(
                self.vehicle, rate_hz=rates.setpoint_hz, stale_after_s=rates.stale_command_s
            ) as streamer:
                await self.vehicle.start_velocity_control()
                outcome = await self._navigate(streamer, started)
                if outcome == "reached":
                    await self._hover(streamer, seconds=1.0)
            if outcome in ("reached", "timeout") and self.profile.mission.land_at_goal:
                await self.vehicle.land()
            elif outcome in ("reached", "timeout"):
                await self.vehicle.hand_back()
        except OperatorTookOver as error:
            log.warning("%s", error)
            outcome = "operator_took_over"
        except LinkLostError as error:
            log.error("link lost: %s", error)
            outcome = "link_lost"
        finally:
            recorder.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await recorder
            self._worker.shutdown(wait=False, cancel_futures=True)
        return self._result(outcome, started, streamer)

    async def _navigate(self, streamer: SetpointStreamer, started: float) -> str:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.profile.rates.control_hz
        deadline = self.clock()
        while True:
            if self.vehicle.operator_took_over.is_set():
                raise OperatorTookOver(self.vehicle.telemetry.mode)
            if not self.vehicle.is_connected:
                raise LinkLostError("autopilot heartbeat lost during the mission")
            now = self.clock()
            if now - started > self.profile.mission.timeout_s:
                log.warning("mission timed out after %.0f s", now - started)
                return "timeout"
            telemetry = self.vehicle.telemetry
            if telemetry.position_ned is not None and self.navigator.reached(
                telemetry.position_ned
            ):
                return "reached"
            frame = self.frame_provider()
            command = await loop.run_in_executor(
                self._worker, self.navigator.command, telemetry, now, frame
            )
            decision = self.supervisor.filter(command, telemetry, self.clock())
            if decision.changed:
                log.debug("safety: %s", "; ".join(decision.reasons))
            streamer.set(decision.command)
            deadline += period
            await asyncio.sleep(max(0.0, deadline - self.clock()))

    async def _hover(self, streamer: SetpointStreamer, seconds: float) -> None:
        end = self.clock() + seconds
        while self.clock() < end:
            streamer.set(VelocityCommand.hover(self.clock()))
            await asyncio.sleep(0.05)

    def _result(
        self, outcome: str, started: float, streamer: SetpointStreamer | None
    ) -> MissionResult:
        telemetry = self.vehicle.telemetry
        position = telemetry.position_ned
        distance = self.navigator.distance_to_goal_m(position) if position else float("nan")
        goal = getattr(self.navigator, "goal", (float("nan"), float("nan")))
        stats = streamer.stats if streamer is not None else None
        return MissionResult(
            outcome=outcome,
            reached_goal=outcome == "reached",
            final_distance_m=distance,
            path_length_m=path_length_m(self.track),
            setpoint_rate_hz=stats.achieved_rate_hz if stats else 0.0,
            duration_s=self.clock() - started,
            safety_interventions=self.supervisor.interventions,
            stale_setpoint_ticks=stats.stale_ticks if stats else 0,
            goal_ned=(float(goal[0]), float(goal[1])),
            track=list(self.track),
        )
