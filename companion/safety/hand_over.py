"""The supervisor's hand-over: giving the vehicle to the autopilot's hold, return or land.

One hand-over task at a time; a more severe action replaces a milder one, never the reverse.
Decided on the ground (before the climb), it disarms instead and never climbs. On a dead link
it sends the mode command blind and stops the setpoint stream with the last one; a mode refused
past `handover_timeout_s` also stops the stream, so the autopilot's own failsafe acts. Once
the vehicle shows the mode, `mode_reached` is set (the stream stops) and, for return and land,
the touchdown is awaited. The mission's end is the supervisor's: told through `finish`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from companion.errors import LinkLostError, OperatorTookOver, VehicleRejected
from companion.safety.command_filter import SupervisorConfig
from companion.safety.failsafe import Action, Trigger
from companion.safety.supervisor_report import SAFE_MODE, Phase
from companion.vehicle.base import SafeMode, Vehicle

log = logging.getLogger(__name__)

GROUND_STOP_QUIET_S = 1.0  # disarmed this long after a stop on the ground: no arm ACK is late


class HandOver:
    """The hand-over task and what it has reached; see the module docstring. `phase`,
    `was_in_air` and `link_lost` read the supervisor's state when the task needs it."""

    def __init__(
        self,
        vehicle: Vehicle,
        config: SupervisorConfig,
        clock: Callable[[], float],
        *,
        phase: Callable[[], Phase],
        was_in_air: Callable[[], bool],
        link_lost: Callable[[], bool],
        finish: Callable[[str], None],
        announce: Callable[[str], None],
    ) -> None:
        self.vehicle = vehicle
        self.config = config
        self.clock = clock
        self._phase = phase
        self._was_in_air = was_in_air
        self._link_lost = link_lost
        self._finish = finish
        self._announce = announce
        self.action = Action.NONE  # the most severe action handed over to so far
        self.trigger: Trigger | None = None  # ... and the trigger that decided it
        self.mode_reached = False  # the hand-over's mode is shown: stop streaming
        self.disarming = False  # the supervisor's own disarm of a stop on the ground
        self._task: asyncio.Task[None] | None = None

    @property
    def mode(self) -> SafeMode | None:
        """The autopilot mode handed over to (None before any hand-over)."""
        return SAFE_MODE[self.action] if self.action.hands_over else None

    def start(self, action: Action, reason: str, trigger: Trigger | None) -> None:
        if action <= self.action:
            return
        self.vehicle.latch_hand_over(reason)  # final: nothing may arm, climb or take control
        self.cancel()
        self.action = action
        self.trigger = trigger
        self.mode_reached = False
        self._task = asyncio.get_running_loop().create_task(
            self._run(action, reason), name=f"hand-over-{action.name.lower()}"
        )

    def cancel(self) -> None:
        if self._task is not None and not self._task.done():
            self._task.cancel()

    async def close(self) -> None:
        """Cancel the task still running, and wait for it."""
        task, self._task = self._task, None
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _run(self, action: Action, reason: str) -> None:
        mode = SAFE_MODE[action]
        vehicle = self.vehicle
        if not vehicle.telemetry.armed and self._phase() is Phase.PREFLIGHT:
            self._finish(f"not taken off ({reason})")
            return
        if self._phase() is not Phase.MISSION and not self._was_in_air():
            # Decided on the ground (arming, or before the climb began): disarm, never climb.
            try:
                stopped = await self._disarm_on_ground()
            except OperatorTookOver:
                return
            if stopped:
                self.mode_reached = True
                self._finish(f"not taken off ({reason}): disarmed")
                return
        deadline = self.clock() + self.config.handover_timeout_s
        while True:
            if not vehicle.is_connected or self._link_lost():
                for attempt in range(self.config.blind_attempts):
                    vehicle.send_safe_mode_blind(mode)
                    if attempt < self.config.blind_attempts - 1:
                        await asyncio.sleep(0.1)
                # Stop streaming with the last one (no await between): the autopilot's
                # failsafe acts, and no setpoint may follow the last mode command.
                self.mode_reached = True
                self._finish(f"link lost: {mode} sent {self.config.blind_attempts}x blind")
                return
            try:
                await vehicle.enter_safe_mode(mode)
                break
            except OperatorTookOver:
                return  # the next tick sees the takeover
            except (VehicleRejected, LinkLostError, TimeoutError) as error:
                if self.clock() >= deadline:
                    self.mode_reached = True  # stop streaming: the autopilot's failsafe acts
                    self._finish(f"{mode} refused ({error}); stopped streaming")
                    return
                log.warning("%s refused (%s); retrying", mode, error)
                await asyncio.sleep(0.5)
        self.mode_reached = True
        log.info("handed over: vehicle in %s", vehicle.telemetry.mode)
        self._announce(f"handed over: vehicle in {vehicle.telemetry.mode}")
        if mode is SafeMode.HOLD:
            self._finish(f"in {vehicle.telemetry.mode}")
            return
        try:
            if self._was_in_air() or vehicle.telemetry.in_air:
                await vehicle.wait_landed(self.config.landing_timeout_s)
            else:
                # Never airborne (the autopilot refused the disarm on the ground): its landed
                # state says nothing yet; only the disarm ends this landing.
                await vehicle.wait_until(lambda t: not t.armed, self.config.landing_timeout_s)
        except OperatorTookOver:
            return
        except (TimeoutError, LinkLostError) as error:
            self._finish(f"{mode}: not landed ({type(error).__name__})")
            return
        self._finish("landed")

    async def _disarm_on_ground(self) -> bool:
        """Disarm a vehicle that has not left the ground, and keep it so while an arm command
        may still be on its way (an arm's ACK can come after the stop). True once disarmed and
        quiet for GROUND_STOP_QUIET_S; False when it is in the air (the climb had begun, the
        autopilot refused): then the mode hand-over lands it."""
        vehicle = self.vehicle
        deadline = self.clock() + self.config.handover_timeout_s
        quiet_since: float | None = None
        self.disarming = True
        while self.clock() < deadline:
            t = vehicle.telemetry
            if t.in_air or self._was_in_air():
                return False
            if t.armed:
                quiet_since = None
                try:
                    await vehicle.disarm()
                except (VehicleRejected, LinkLostError, TimeoutError) as error:
                    log.warning("disarm on the ground refused (%s)", error)
                    if not vehicle.is_connected:
                        return False
                await asyncio.sleep(0.1)
                continue
            now = self.clock()
            quiet_since = now if quiet_since is None else quiet_since
            if now - quiet_since >= GROUND_STOP_QUIET_S:
                return True
            await asyncio.sleep(0.1)
        return not vehicle.telemetry.armed
