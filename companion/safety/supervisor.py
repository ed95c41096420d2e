"""The safety supervisor: the last gate every command passes, on its own timer.

It ticks with the setpoint stream (it is the stream's `source`), so what it decides reaches the
wire in the same tick: each tick reads the telemetry, camera and navigator status, asks the
monitors what is wrong, asks the `Failsafe` what to do, and returns the setpoint to send (the
navigator's command through the limits and the fence, a hover, or nothing). Actions that give
the vehicle to the autopilot (hold, return, land) run as one hand-over task at a time; a more
severe one replaces a milder one. The runner never decides safety itself: it tells the
supervisor what happened (a command, an arrival, an exception, a signal) and waits until the
supervisor says the mission has reached a final state.

Its parts: `command_filter` (the config and the pure filter a command passes), `hand_over` (the
hand-over task), `supervisor_report` (phases, counters, the report, what a transition tells).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace
from types import TracebackType
from typing import Any, Self

from companion.events import MissionEvents
from companion.safety.command_filter import SupervisorConfig, fence_hover, filter_command
from companion.safety.failsafe import Action, Decision, Failsafe, State, Trigger
from companion.safety.hand_over import HandOver
from companion.safety.limits import command_problem
from companion.safety.monitors import (
    CameraStatus,
    FrozenPictureDetector,
    MonitorInputs,
    PlannerStatus,
    TrackingMonitor,
    evaluate,
    position_problem,
)
from companion.safety.supervisor_report import (
    Phase,
    SupervisorCounters,
    SupervisorReport,
    SupervisorStatus,
    transition_notice,
)
from companion.streamer import SetpointStreamer
from companion.types import PositionNed, VelocityCommand
from companion.vehicle.base import Vehicle

log = logging.getLogger(__name__)

DISARMED = "DISARMED"  # the take-over "mode" of a vehicle disarmed by someone else in flight


class SafetySupervisor:
    """Async context manager owning the setpoint stream; see the module docstring."""

    def __init__(
        self,
        vehicle: Vehicle,
        config: SupervisorConfig,
        *,
        camera: Any = None,
        clock: Callable[[], float] = time.monotonic,
        events: MissionEvents | None = None,
    ) -> None:
        self.vehicle = vehicle
        # Where transitions, hand-overs and the setpoints sent are told (always logged too).
        self.events = events or MissionEvents()
        self.config = config
        self.camera = camera
        self.clock = clock
        self.failsafe = Failsafe(dict(config.policies))
        self.phase = Phase.PREFLIGHT
        self.home: PositionNed | None = None
        self.planner = PlannerStatus()
        self.mission_started_s: float | None = None
        self.counters = SupervisorCounters()
        self.closest_fence_margin_m = math.inf
        self.fence_margin_m = math.inf  # at the last navigator command through the fence
        self.final = asyncio.Event()  # the mission reached a state nothing can change
        self.streamer = SetpointStreamer(
            vehicle, rate_hz=config.rate_hz, clock=clock, source=self._tick
        )
        self._frozen = FrozenPictureDetector()
        self._tracking = TrackingMonitor(config.thresholds.tracking_error_m_s)
        self._conditions: dict[Trigger, str] = {}
        self._events: dict[Trigger, str] = {}  # latched by the runner: arrival, stop, error
        self._held: dict[Trigger, str] = {}  # held by an operator until released (a pause)
        self._hand_over = HandOver(
            vehicle,
            config,
            clock,
            phase=lambda: self.phase,
            was_in_air=lambda: self._was_in_air,
            link_lost=lambda: Trigger.LINK in self._conditions,
            finish=self._finish,
            announce=self.events.announce,
        )
        self._last_sent: VelocityCommand | None = None
        self._end = ""
        self._was_armed = False
        self._was_in_air = False  # seen in the air since arming (not merely armed)
        self._stop_requests = 0
        self._navigating = False

    # --- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.streamer.__aenter__()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.streamer.__aexit__(exc_type, exc, tb)
        await self._hand_over.close()

    # --- what the runner tells the supervisor -------------------------------------------------

    def enter_phase(self, phase: Phase) -> None:
        log.info("phase: %s", phase)
        self.phase = phase
        if phase is Phase.TAKEOFF:
            self.mission_started_s = self.clock()

    def navigation_started(self) -> None:
        """The companion's mode is in (its pre-stream of hovers is over): the navigator's
        commands are expected from now on, and their age counts."""
        self._navigating = True
        self.planner = PlannerStatus(last_command_s=self.clock())

    @property
    def last_sent(self) -> VelocityCommand | None:
        """The last setpoint the supervisor let through (the navigator's, cut, or a hover)."""
        return self._last_sent

    @property
    def navigating(self) -> bool:
        return self._navigating

    def set_home(self, home: PositionNed) -> None:
        self.home = home

    def planner_started(self) -> None:
        self.planner = replace(self.planner, call_started_s=self.clock())

    def planner_returned(self, command: VelocityCommand) -> None:
        now = self.clock()
        problem = command_problem(command, now)
        if problem is not None:
            self.counters.refused_commands += 1
            self.planner = replace(self.planner, call_started_s=None, error=None, invalid=problem)
            return
        self.planner = PlannerStatus(last_command=command, last_command_s=now)

    def planner_failed(self, error: BaseException) -> None:
        self.planner = replace(self.planner, call_started_s=None, error=repr(error))

    def arrived(self, reason: str = "goal reached") -> None:
        self._events[Trigger.ARRIVED] = reason

    def report_error(self, error: BaseException) -> None:
        """An exception anywhere in the mission: the failsafe decides what follows."""
        log.error("mission error: %r", error)
        text = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
        self._events.setdefault(Trigger.MISSION_ERROR, text)
        self._latch_if_final(Trigger.MISSION_ERROR, text)

    def request_stop(self) -> int:
        """SIGINT / SIGTERM: the first asks for a controlled stop, a second (within the stop's
        hover) for hold at once; returns how many stops were asked."""
        self._stop_requests += 1
        if self._stop_requests == 1:
            self._events[Trigger.STOP] = "stop requested (signal)"
            self._latch_if_final(Trigger.STOP, self._events[Trigger.STOP])
        else:
            self._events[Trigger.STOP_NOW] = "second stop request: hold now"
            self._latch_if_final(Trigger.STOP_NOW, self._events[Trigger.STOP_NOW])
        self.decide_now()
        return self._stop_requests

    def post_event(self, trigger: Trigger, reason: str) -> SupervisorStatus | None:
        """An operator's command (abort, land): latched like a stop, decided at once (an extra
        tick, not the next one); the status after it, or None if already posted."""
        if trigger in self._events:
            return None
        self._events[trigger] = reason
        self._latch_if_final(trigger, reason)
        self.decide_now()
        return self.status()

    def hold_condition(self, trigger: Trigger, reason: str) -> SupervisorStatus:
        """A condition an operator holds (a pause) until `release_condition`; decided at once;
        the status after it."""
        self._held[trigger] = reason
        self.decide_now()
        return self.status()

    def release_condition(self, trigger: Trigger) -> SupervisorStatus:
        """Release a held condition (decided at once, if it was held); the status after it."""
        if self._held.pop(trigger, None) is not None:
            self.decide_now()
        return self.status()

    def status(self) -> SupervisorStatus:
        """The state now, read-only: what an operator's command is decided on and answered
        with (after `post_event`, `hold_condition`, `release_condition`: the state it led to)."""
        fs = self.failsafe
        return SupervisorStatus(
            state=fs.state,
            action=fs.action,
            trigger=fs.trigger,
            reason=fs.reason,
            phase=self.phase,
            conditions=dict(self._conditions),
            posted=frozenset(self._events),
            held=frozenset(self._held),
            handed_over=fs.is_final,
            over=self.final.is_set(),
        )

    def decide_now(self) -> None:
        """Decide what an operator's command or a stop request changes now, in the caller: one
        tick of its own (the same `_tick` as the stream's), whose setpoint the stream sends
        between two ticks without deciding again (`SetpointStreamer.send_now`). So the
        failsafe's state, and the operator's answer built from it, is the state after the
        command's transition. Only while the stream runs (before or after it nothing ticks,
        and the next tick decides)."""
        if self.streamer.running:
            self.streamer.send_now(self._tick(self.clock()))

    def _latch_if_final(self, trigger: Trigger, reason: str) -> None:
        """A posted event never clears: when its policy hands the vehicle over, the mission is
        ending from this moment, so the vehicle refuses arming, take-off and the companion's
        mode at once, before the tick that starts the hand-over (the runner may be between
        two of those steps right now)."""
        policy = self.config.policies.get(trigger)
        if policy is not None and policy.action.hands_over:
            self.vehicle.latch_hand_over(f"{trigger}: {reason}")

    @property
    def is_ending(self) -> bool:
        """An arrival, stop, abort, land or error was posted: the mission is on its way out."""
        return bool(self._events)

    @property
    def end(self) -> str:
        """How the mission ended, in words ("" until it has)."""
        return self._end

    @property
    def ended_in_known_state(self) -> bool:
        """Over, and landed or in the autopilot's hold (what an operator's abort asks for)."""
        return self.final.is_set() and (self._end == "landed" or self._end.startswith("in "))

    # --- the tick ------------------------------------------------------------------------------

    def _tick(self, now_s: float) -> VelocityCommand | None:
        self.counters.ticks += 1
        try:
            # Read once: every check of this tick, and the command filter, see the same sample.
            telemetry = self.vehicle.telemetry
            return self._decide_and_apply(now_s, telemetry)
        except Exception:  # a bug here must not leave the last command in force
            self.counters.internal_errors += 1
            log.exception("safety supervisor tick failed: holding")
            self._hand_over.start(Action.HOLD, "supervisor error", Trigger.MISSION_ERROR)
            return None if self._hand_over.mode_reached else VelocityCommand.hover(now_s)

    def _decide_and_apply(self, now_s: float, telemetry: Any) -> VelocityCommand | None:
        decision = self._decide(now_s, telemetry)
        if decision.transition is not None:
            self._announce(decision)
        if decision.state is State.OPERATOR:
            self._hand_over.cancel()
            self._finish("operator has the vehicle")
            return None
        if decision.state is State.DONE:
            return None
        if decision.action.hands_over:
            self._hand_over.start(decision.action, decision.reason, decision.trigger)
        if self.phase is not Phase.MISSION or self._hand_over.mode_reached:
            return None
        if decision.action is Action.NONE:
            command = self._filtered(now_s, telemetry)
        else:
            command = self._hover(now_s, telemetry)
        if command.is_hover:
            self.counters.hover_ticks += 1
        self._last_sent = command
        self.events.command_sent(command)
        return command

    def _taken_over(self, telemetry: Any) -> tuple[str | None, bool]:
        """Whether someone else has the vehicle (the one place a take-over is seen): the mode
        the vehicle reports a pilot took it into (None: nobody), and whether it was disarmed
        in flight, not by our own landing or ground stop (then the mode is DISARMED)."""
        if self._was_armed and not telemetry.armed and self.failsafe.state is not State.DONE:
            handed = self._hand_over.action
            ours = self._hand_over.disarming or (handed.hands_over and handed is not Action.HOLD)
            if not ours:
                return DISARMED, True
        if self.vehicle.operator_took_over.is_set():
            return self.vehicle.takeover_mode, False
        return None, False

    def _decide(self, now_s: float, telemetry: Any) -> Decision:
        takeover, disarmed = self._taken_over(telemetry)
        if disarmed:  # disarmed while flying, by someone else: nothing else counts
            return self.failsafe.update(now_s, {}, takeover=takeover)
        self._was_armed = self._was_armed or telemetry.armed
        self._was_in_air = self._was_in_air or (telemetry.armed and telemetry.in_air)
        camera = self._camera_status(now_s, telemetry)
        if self._navigating and not self._hand_over.mode_reached:
            tracking_s = self._tracking.update(now_s, self._last_sent, telemetry)
        else:
            self._tracking.reset()
            tracking_s = 0.0
        inputs = MonitorInputs(
            now_s=now_s,
            telemetry=telemetry,
            home=self.home or telemetry.home_ned,
            in_flight=self.phase is not Phase.PREFLIGHT,
            navigating=self._navigating
            and not self.failsafe.is_final
            and Trigger.ARRIVED not in self._events,
            mission_started_s=self.mission_started_s,
            planner=self.planner,
            camera=camera,
            tracking_error_s=tracking_s,
        )
        conditions = evaluate(inputs, self.config.thresholds, self.config.fence)
        if self.phase is Phase.PREFLIGHT:
            # On the ground only what forbids a take-off counts (a stop, an error, the link).
            conditions = {
                k: v
                for k, v in conditions.items()
                if k in (Trigger.LINK, Trigger.BATTERY, Trigger.GEOFENCE)
            }
        conditions.update(self._events)
        conditions.update(self._held)
        conditions = {k: v for k, v in conditions.items() if k in self.config.policies}
        self._conditions = conditions
        return self.failsafe.update(
            now_s, conditions, takeover=takeover, can_hover=self.phase is Phase.MISSION
        )

    def _camera_status(self, now_s: float, telemetry: Any) -> CameraStatus | None:
        if self.camera is None:
            return None
        frame = self.camera.peek()
        if frame is None:
            return CameraStatus(None, 0.0)
        frozen = self._frozen.update(now_s, frame.image_rgb, frame.sequence, telemetry)
        return CameraStatus(max(0.0, time.time() - frame.receive_time_s), frozen)

    def _hover(self, now_s: float, telemetry: Any) -> VelocityCommand:
        return fence_hover(now_s, telemetry, self.home or telemetry.home_ned, self.config)

    def _filtered(self, now_s: float, telemetry: Any) -> VelocityCommand:
        """The navigator's latest command through the limits, the band and the fence."""
        planner, th = self.planner, self.config.thresholds
        if planner.last_command is None or not now_s - (planner.last_command_s or -math.inf) <= (
            th.planner_stale_s
        ):
            return VelocityCommand.hover(now_s)
        problem = position_problem(
            telemetry, now_s, th.position_timeout_s, th.position_max_uncertainty_m
        )
        if problem is not None:
            return VelocityCommand.hover(now_s)
        home = self.home or telemetry.home_ned
        result = filter_command(planner.last_command, telemetry, home, self.config)
        self.counters.limited_ticks += result.limited
        self.counters.fence_cuts += result.fence_cut
        self.fence_margin_m = result.fence_margin_m
        self.closest_fence_margin_m = min(self.closest_fence_margin_m, result.fence_margin_m)
        return result.command

    # --- applying decisions --------------------------------------------------------------------

    def _announce(self, decision: Decision) -> None:
        transition = decision.transition
        assert transition is not None
        notice = transition_notice(transition)
        log.info("failsafe: %s", notice.text)
        self.events.transition(transition, f"failsafe: {notice.text}")
        self.vehicle.set_health(notice.health)
        self.vehicle.send_statustext(notice.severity, "VLFly " + notice.text)

    def _finish(self, end: str) -> None:
        if self.final.is_set():
            return
        self._end = end
        if self.failsafe.state is not State.OPERATOR:
            decision = self.failsafe.finish(self.clock(), end)
            if decision.transition is not None:
                self._announce(decision)
        log.info("mission over: %s", end)
        self.events.announce(f"mission over: {end}")
        self.final.set()

    # --- report ----------------------------------------------------------------------------

    @property
    def conditions(self) -> dict[Trigger, str]:
        """The conditions found at the last tick."""
        return dict(self._conditions)

    def report(self) -> SupervisorReport:
        decisive = self._hand_over.trigger
        margin = self.closest_fence_margin_m
        mode = self._hand_over.mode
        return SupervisorReport(
            final_state=str(self.failsafe.state),
            end=self._end,
            deciding_trigger=None if decisive is None else str(decisive),
            timeline=[t.as_dict() for t in self.failsafe.transitions],
            counters=vars(self.counters).copy(),
            closest_fence_margin_m=round(margin, 3) if math.isfinite(margin) else None,
            hand_over_mode=None if mode is None else str(mode),
        )
