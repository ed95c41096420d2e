"""Mission runner: get ready, take off, navigate, and let the safety supervisor end it.

The asyncio shell around pure parts. The runner sequences the flight (ready checks, arm,
take-off, the companion's mode, the navigation loop) and reports what happens to the
`SafetySupervisor`: each navigator command, exception or hung call, the arrival, a stop
request (signal), an exception anywhere. It never decides safety itself: every way out of the
mission (arrival, timeout, fault, signal, takeover, link loss) is the supervisor's hand-over, and
the runner only waits until the supervisor says the mission is in a final state. The navigator
runs in an abandonable worker thread, so a hung model cannot stall the supervisor's timer nor
keep the process from exiting.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

from companion.control import Navigator
from companion.control.worker import NavigatorWorker
from companion.errors import OperatorTookOver, SafetyTrip
from companion.events import EventFanOut, MissionEvents
from companion.operator.control import OperatorCommand, OperatorControl
from companion.operator.rc import StickWatcher
from companion.profile import MissionProfile
from companion.safety.failsafe import State, Trigger
from companion.safety.from_profile import supervisor_config
from companion.safety.monitors import position_problem
from companion.safety.supervisor import SafetySupervisor
from companion.safety.supervisor_report import Phase
from companion.vehicle.base import Vehicle

if TYPE_CHECKING:
    from companion.recorder import FlightRecorder

log = logging.getLogger(__name__)

STATUS_EVERY_S = 2.0  # the compact status line while navigating (terminal, journal, MQTT events)
_OUTCOME = {
    Trigger.ARRIVED: "reached",
    Trigger.MISSION_TIMEOUT: "timeout",
    Trigger.STOP: "stopped",
    Trigger.STOP_NOW: "stopped",
    Trigger.LINK: "link_lost",
    Trigger.MISSION_ERROR: "error",
    Trigger.ABORT: "aborted",
    Trigger.OPERATOR_LAND: "landed_on_command",
    Trigger.RC_TAKEOVER: "operator_took_over",
    Trigger.PAUSE: "paused_too_long",
}


@dataclass
class TrackPoint:
    time_s: float
    north_m: float
    east_m: float
    down_m: float


@dataclass
class MissionResult:
    outcome: str  # reached | timeout | stopped | operator_took_over | link_lost | error | ...
    reached_goal: bool
    arrival_distance_m: float  # where the navigator declared arrival (NaN: never)
    final_distance_m: float  # at the end (after landing)
    path_length_m: float
    setpoint_rate_hz: float
    setpoint_max_gap_s: float  # longest time between two setpoints (PX4 fails safe past 1 s)
    duration_s: float
    safety_interventions: int  # ticks the supervisor changed the navigator's command
    hover_ticks: int
    goal_ned: tuple[float, float]
    failsafe: dict[str, Any] = field(default_factory=dict)
    link: dict[str, int] = field(default_factory=dict)
    operator: dict[str, Any] = field(default_factory=dict)  # commands asked and answered
    error: str | None = None
    mcap: str | None = None  # the flight recording, when one was written
    recorder: dict[str, Any] = field(default_factory=dict)  # what the recorder wrote / dropped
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


class MissionRunner:
    """Flies one mission on an already-connected vehicle."""

    def __init__(
        self,
        profile: MissionProfile,
        vehicle: Vehicle,
        navigator: Navigator,
        frame_provider: Callable[[], object] | None = None,
        *,
        camera: Any = None,
        uses_camera: bool = False,
        events: MissionEvents | None = None,
        clock: Callable[[], float] = time.monotonic,
        recorder: FlightRecorder | None = None,
    ) -> None:
        """`events`: where progress lines, transitions and operator commands are told (by
        default: logged); `recorder`: the flight recorder for the telemetry, camera frames and
        the navigator's commands (the events reach it through `events`)."""
        self.profile = profile
        self.vehicle = vehicle
        self.navigator = navigator
        self.frame_provider = frame_provider or (lambda: None)
        self.clock = clock
        self.events = events or EventFanOut(lambda text: log.info("%s", text))
        self.progress = self.events.announce  # a progress line, for every listener
        self.recorder = recorder
        config = supervisor_config(
            profile, uses_camera=uses_camera, autopilot=vehicle.autopilot_limits
        )
        self.supervisor = SafetySupervisor(
            vehicle, config, camera=camera, clock=clock, events=self.events
        )
        self.operator = OperatorControl(self.supervisor, self.events)
        self.track: list[TrackPoint] = []
        self.arrival_distance_m = math.nan
        self._worker = NavigatorWorker()
        self._error: BaseException | None = None
        self._abandon = asyncio.Event()

    # --- what a signal handler calls ---------------------------------------------------------

    def request_stop(self) -> int:
        """SIGINT / SIGTERM: the supervisor stops the mission (see `SafetySupervisor`)."""
        count = self.supervisor.request_stop()
        self.progress("stop requested" if count == 1 else "second stop request: hold now")
        return count

    # --- the flight --------------------------------------------------------------------------

    async def _record_track(self) -> None:
        last = -math.inf
        async for tel in self.vehicle.subscribe(maxsize=64):
            if tel.position_ned is not None and tel.position_time_s != last:
                last = tel.position_time_s
                p = tel.position_ned
                self.track.append(TrackPoint(tel.position_time_s, p.north_m, p.east_m, p.down_m))
                if self.recorder is not None:
                    self.recorder.telemetry(tel)

    async def run(self) -> MissionResult:
        started = self.clock()
        tracker = asyncio.create_task(self._record_track(), name="track-recorder")
        background = [tracker]
        if self.profile.operator.rc.enabled:
            background.append(asyncio.create_task(self._watch_sticks(), name="rc-sticks"))
        sup = self.supervisor
        try:
            async with sup:
                fly = asyncio.create_task(self._fly(), name="mission-flight")
                final = asyncio.create_task(sup.final.wait(), name="mission-final")
                abandon = asyncio.create_task(self._abandon.wait(), name="mission-abandon")
                try:
                    await asyncio.wait({fly, final, abandon}, return_when=asyncio.FIRST_COMPLETED)
                    if not fly.done():
                        fly.cancel()  # the supervisor ended the mission: stop sequencing
                    with contextlib.suppress(asyncio.CancelledError):
                        await fly
                except (OperatorTookOver, SafetyTrip):
                    pass  # the supervisor's tick sees the take-over / runs its hand-over
                except Exception as error:  # anything at all: the supervisor decides
                    self._error = error
                    if self.vehicle.hand_over_reason is None:
                        sup.report_error(error)
                    else:  # a step cut short by the hand-over (an arm undone by our disarm)
                        log.info("after the hand-over: %r", error)
                limit = sup.config.handover_timeout_s + sup.config.landing_timeout_s + 30
                await asyncio.wait(
                    {final, abandon}, timeout=limit, return_when=asyncio.FIRST_COMPLETED
                )
                if not sup.final.is_set():
                    log.error("the mission did not reach a final state; leaving it as it is")
                final.cancel()
                abandon.cancel()
        finally:
            for task in background:
                task.cancel()
            for task in background:
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            self._worker.shutdown()
        return self._result(started)

    async def _watch_sticks(self) -> None:
        """operator.rc: the pilot's sticks pause the mission, or hand it to the pilot."""
        config = self.profile.operator.rc
        watcher = StickWatcher(config.channels, config.threshold_us)
        last, warned, since = -math.inf, False, None
        async for tel in self.vehicle.subscribe(maxsize=64):
            if not self.supervisor.navigating:
                continue
            if tel.rc_time_s == last:
                since = self.clock() if since is None else since
                if not warned and not math.isfinite(last) and self.clock() - since > 3.0:
                    warned = True
                    log.warning("operator.rc is on but the autopilot sends no RC_CHANNELS")
                continue
            last = tel.rc_time_s
            moved = watcher.update(tel.rc_channels_us)
            if moved is None:
                continue
            if config.action == "pause":
                self.operator.handle(OperatorCommand.PAUSE, f"RC sticks ({moved})")
                continue
            after = self.supervisor.post_event(Trigger.RC_TAKEOVER, f"pilot's sticks: {moved}")
            if after is not None:  # None: posted before
                self.progress(f"pilot's sticks moved ({moved}): handing over")

    def abandon(self) -> None:
        """Stop waiting for the supervisor (a third interrupt): the vehicle keeps the mode it
        is in; with PX4 in OFFBOARD its own setpoint-loss failsafe then acts."""
        self._abandon.set()

    def _ending(self) -> bool:
        """The supervisor has decided (or begun) the end of the mission: no further step."""
        sup = self.supervisor
        return (
            sup.failsafe.is_final or self.vehicle.hand_over_reason is not None or sup.final.is_set()
        )

    async def _fly(self) -> None:
        """Each step starts only while nothing has ended the mission: a stop, an abort or a
        failsafe decided between two steps (arm, take-off, the companion's mode) ends the
        sequence there, and the vehicle refuses the later steps by itself (its hand-over
        latch) should one already be under way."""
        sup, vehicle, profile = self.supervisor, self.vehicle, self.profile
        ready = profile.vehicle.ready_timeout_s
        await vehicle.wait_ready(ready)
        self.progress("ready: position and estimator ok")
        if self._ending() or sup.failsafe.state is not State.NOMINAL:
            return
        sup.enter_phase(Phase.TAKEOFF)
        await vehicle.arm(ready_timeout_s=ready)
        home = vehicle.home
        if home is not None:
            sup.set_home(home)
        self.progress("armed")
        if self._ending():
            return
        await vehicle.takeoff(profile.limits.takeoff_altitude_m)
        if self._ending():
            return
        self.progress(f"airborne at {profile.limits.takeoff_altitude_m} m")
        sup.enter_phase(Phase.MISSION)  # the supervisor's hovers are the pre-stream
        await vehicle.start_velocity_control()
        if self._ending():
            return
        sup.navigation_started()
        self.progress(f"in {vehicle.telemetry.mode}: navigating")
        await self._navigate()

    def status_line(self, telemetry: Any, elapsed_s: float) -> str:
        """One compact line: where, how fast, how far to go, the route, the supervisor."""
        parts = [f"t+{elapsed_s:.0f} s"]
        position, velocity = telemetry.position_ned, telemetry.velocity_ned
        if position is not None:
            home = self.vehicle.home
            height = (home.down_m if home is not None else 0.0) - position.down_m
            parts.append(f"N {position.north_m:+.1f} E {position.east_m:+.1f} alt {height:.1f} m")
            distance = self.navigator.distance_to_goal_m(position)
            if math.isfinite(distance):
                parts.append(f"goal {distance:.1f} m")
        if velocity is not None:
            parts.append(f"{velocity.horizontal_speed_m_s:.1f} m/s")
        progress = self.navigator.info().progress_text
        if progress is not None:
            parts.append(progress)
        parts.append(self.supervisor.failsafe.state.name)
        return " | ".join(parts)

    async def _navigate(self) -> None:
        sup = self.supervisor
        period = 1.0 / self.profile.rates.control_hz
        deadline = started = self.clock()
        next_status = started + STATUS_EVERY_S
        while not sup.failsafe.is_final:
            telemetry = self.vehicle.telemetry
            home = self.vehicle.home
            if home is not None and telemetry.home_ned != home:
                # The navigator holds its height above home (`Telemetry.height_m`): the
                # vehicle's home (where it armed), not HOME_POSITION, whose z PX4 moves in flight.
                telemetry = replace(telemetry, home_ned=home)
            now = self.clock()
            if now >= next_status:
                next_status += STATUS_EVERY_S
                self.progress(self.status_line(telemetry, now - started))
            position = telemetry.position_ned
            fresh = position_problem(telemetry, now, sup.config.thresholds.position_timeout_s)
            if fresh is None and self.navigator.reached(position):
                self.arrival_distance_m = self.navigator.distance_to_goal_m(position)
                sup.arrived(f"goal reached ({self.arrival_distance_m:.2f} m)")
                self.progress(f"arrived ({self.arrival_distance_m:.2f} m from the goal)")
                return
            frame = self.frame_provider()
            if self.recorder is not None and frame is not None:
                self.recorder.camera_frame(frame, now)
            sup.planner_started()
            try:
                command = await self._worker.submit(self.navigator.command, telemetry, now, frame)
            except Exception as error:
                log.warning("navigator raised %r", error)
                sup.planner_failed(error)
            else:
                sup.planner_returned(command)
                if self.recorder is not None:
                    self.recorder.command("navigator", command)
            deadline += period
            await asyncio.sleep(max(0.0, deadline - self.clock()))

    # --- the report --------------------------------------------------------------------------

    def _result(self, started: float) -> MissionResult:
        telemetry = self.vehicle.telemetry
        position = telemetry.position_ned
        distance = self.navigator.distance_to_goal_m(position) if position else math.nan
        goal = self.navigator.info().goal or (math.nan, math.nan)
        stats = self.supervisor.streamer.stats
        report = self.supervisor.report()
        outcome = self._outcome(report.final_state, report.deciding_trigger)
        counters = self.supervisor.counters
        return MissionResult(
            outcome=outcome,
            reached_goal=outcome == "reached",
            arrival_distance_m=self.arrival_distance_m,
            final_distance_m=distance,
            path_length_m=path_length_m(self.track),
            setpoint_rate_hz=stats.achieved_rate_hz,
            setpoint_max_gap_s=stats.interval_max_s,
            duration_s=self.clock() - started,
            safety_interventions=counters.limited_ticks + counters.fence_cuts,
            hover_ticks=counters.hover_ticks,
            goal_ned=(float(goal[0]), float(goal[1])),
            failsafe=asdict(report),
            link=asdict(self.vehicle.counters),
            operator=dict(self.operator.counts),
            error=None if self._error is None else repr(self._error),
            track=list(self.track),
        )

    @staticmethod
    def _outcome(final_state: str, trigger: str | None) -> str:
        if final_state == State.OPERATOR:
            return "operator_took_over"
        if trigger is None:
            return "unfinished" if final_state != State.DONE else "not_flown"
        return _OUTCOME.get(Trigger(trigger), "failsafe")
