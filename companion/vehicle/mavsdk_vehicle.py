"""PX4 through MAVSDK (the `mavsdk` 4.x native binding) as a `Vehicle`.

For integrators whose stack is built on MAVSDK: the same contract as the pymavlink backend, on
MAVSDK's own connection, telemetry and offboard plugins. MAVSDK's calls block (they wait for the
autopilot's acknowledgement), so each runs in a worker thread (`asyncio.to_thread`); telemetry
arrives on MAVSDK's threads through callbacks and is handed to the event loop with
`call_soon_threadsafe` into the same `TelemetryHub` every backend uses.

Two MAVSDK behaviours the supervisor's contract has to be defended against:
- Offboard resends the last setpoint by itself (about 20 Hz). PX4's own setpoint-loss failsafe
  then never fires if the companion's event loop hangs, and the vehicle keeps the last velocity:
  `mavsdk_watchdog` hovers, then ends offboard, from outside the event loop.
- MAVSDK reports no heartbeat and no local home: the link is `System.is_connected()` (MAVSDK's
  own 3 s heartbeat timeout) and telemetry arriving within `link_timeout_s`, polled at 10 Hz;
  home is the local position at arming.

MAVSDK itself (server, plugins, calls in a thread) is in `mavsdk_session`, the telemetry callbacks
in `mavsdk_telemetry`, the watchdog in `mavsdk_watchdog`; this module is the `Vehicle` facade.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Self

from companion.errors import (
    LinkLostError,
    NotReadyError,
    OperatorTookOver,
    SafetyTrip,
)
from companion.types import PositionNed, Telemetry, VelocityCommand
from companion.vehicle.base import (
    AutopilotLimits,
    CompanionHealth,
    ModeChange,
    SafeMode,
    Vehicle,
    VehicleCapabilities,
)
from companion.vehicle.flavours import (
    PX4_DEFAULT_ALT_RAD_M,
    PX4_LIMIT_PARAMS,
    TAKEOFF_END_MARGIN_M,
)
from companion.vehicle.mavsdk_session import MavsdkRejected, MavsdkSession
from companion.vehicle.mavsdk_telemetry import merge, set_rates, subscribe
from companion.vehicle.mavsdk_watchdog import SetpointWatchdog

if TYPE_CHECKING:
    from companion.vehicle.mavsdk_config import MavsdkVehicleConfig


log = logging.getLogger(__name__)

SAFE_MODES = {SafeMode.HOLD: "AUTO.LOITER", SafeMode.RETURN: "AUTO.RTL", SafeMode.LAND: "AUTO.LAND"}


class MavsdkVehicle(Vehicle):
    """A PX4 autopilot at MAVSDK connection `url` (udpin://0.0.0.0:14540 for PX4 SITL)."""

    # MAVSDK serves no commands addressed to the companion: the operator's link is MQTT.
    capabilities = VehicleCapabilities(gcs_commands=False)

    def __init__(
        self,
        url: str = "udpin://0.0.0.0:14540",
        *,
        link_timeout_s: float = 3.0,
        stale_setpoint_s: float = 0.5,
        hand_back_after_s: float = 1.0,
        telemetry_hz: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self.url = url
        self.link_timeout_s = link_timeout_s
        self.stale_setpoint_s = stale_setpoint_s
        self.hand_back_after_s = hand_back_after_s
        self.telemetry_hz = telemetry_hz
        self._clock = clock
        self._session = MavsdkSession(url, self._counts)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._pending_modes: set[str] = set()  # modes we asked for (not a take-over)
        self._commanding = False
        self._has_control = False
        self._home: PositionNed | None = None
        self._health = CompanionHealth.STANDBY
        self._last_setpoint_s = -math.inf
        self._watchdog = SetpointWatchdog(
            clock=clock,
            stale_setpoint_s=stale_setpoint_s,
            hand_back_after_s=hand_back_after_s,
            has_control=lambda: self._has_control,
            release=self._release_control,
            last_setpoint_s=lambda: self._last_setpoint_s,
            offboard=lambda: self._plugins.get("offboard"),
            hover=lambda: self._set_velocity(VelocityCommand.hover(self._clock())),
            handed_back=self._watchdog_handed_back,
        )
        self.takeoff_alt_rad_m = PX4_DEFAULT_ALT_RAD_M  # PX4 NAV_MC_ALT_RAD, read at connect
        self.autopilot_params: dict[str, float] = {}

    # --- lifecycle -------------------------------------------------------------------------

    @classmethod
    def from_config(cls, config: MavsdkVehicleConfig, *, stream_video: bool = False) -> Self:
        """The vehicle a `vehicle: {type: mavsdk}` section describes (`stream_video` is the
        Tello's and is not used here)."""
        return cls(config.connection, link_timeout_s=config.heartbeat_timeout_s)

    async def connect(self, timeout_s: float = 30) -> None:
        try:
            await self._connect(timeout_s)
        except BaseException:
            await self.close()  # `async with` runs no __aexit__ when __aenter__ raises
            raise

    async def _connect(self, timeout_s: float) -> None:
        self._loop = asyncio.get_running_loop()
        await self._session.open(timeout_s)
        await asyncio.to_thread(set_rates, self._plugins["telemetry"], self.telemetry_hz)
        subscribe(self._plugins["telemetry"], self._post, self._clock, self._counts)
        await self._read_autopilot_params()
        now = self._clock()
        self._hub.update(autopilot_connected=True, last_heartbeat_s=now, time_s=now)
        self._tasks = [asyncio.create_task(self._watch_link_forever(), name="mavsdk-link")]
        self._watchdog.start()

    async def _read_autopilot_params(self) -> None:
        """NAV_MC_ALT_RAD (where PX4 ends a take-off itself) and PX4's speed and acceleration
        limits, through MAVSDK's param plugin; what cannot be read stays at its default."""
        values = await self._session.read_float_params(["NAV_MC_ALT_RAD", *PX4_LIMIT_PARAMS])
        self.autopilot_params = values
        rad = values.get("NAV_MC_ALT_RAD")
        if rad is not None and math.isfinite(rad) and 0 < rad < 10:
            self.takeoff_alt_rad_m = rad
        self.autopilot_limits = AutopilotLimits.from_params(values, PX4_LIMIT_PARAMS)

    async def close(self) -> None:
        self._watchdog.stop()
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await self._watchdog.join(2.0)
        await self._session.close()
        self._hub.fail_waiters(LinkLostError("vehicle closed"))

    @property
    def _plugins(self) -> dict[str, Any]:
        """MAVSDK's plugins by name (empty before connect and after close)."""
        return self._session.plugins

    @property
    def _system(self) -> Any:
        return self._session.system

    @property
    def is_connected(self) -> bool:
        t = self._hub.latest
        return t.autopilot_connected and self._clock() - t.last_heartbeat_s <= self.link_timeout_s

    @property
    def in_companion_mode(self) -> bool:
        return self._hub.latest.mode == "OFFBOARD"

    @property
    def home(self) -> PositionNed | None:
        return self._home

    @property
    def watchdog_hovers(self) -> int:
        """Hover setpoints the watchdog set (a stalled event loop)."""
        return self._watchdog.hovers

    @property
    def watchdog_hand_backs(self) -> int:
        """Times the watchdog ended offboard (no setpoint for `hand_back_after_s`)."""
        return self._watchdog.hand_backs

    # --- telemetry (MAVSDK's threads -> the event loop) ------------------------------------

    def _post(self, **changes: Any) -> None:
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop closed during shutdown
            loop.call_soon_threadsafe(self._apply, changes)

    def _apply(self, changes: dict[str, Any]) -> None:
        """On the loop thread: readings that build on the latest snapshot are combined here,
        never on MAVSDK's threads (where a newer queued update could be rolled back)."""
        now = self._clock()
        latest = self._hub.latest
        changes = merge(latest, changes)
        if changes.get("armed") is False and latest.armed:
            self._commanding = False  # disarmed: mode changes on the ground are no take-over
        mode = changes.get("mode")
        if mode is not None and mode != self._hub.latest.mode:
            self._on_mode(self._hub.latest.mode, mode, now)
        self._counts["messages_received"] += 1
        self._hub.update(time_s=now, **changes)

    def _on_mode(self, old: str, new: str, now: float) -> None:
        ours = new in self._pending_modes
        self._pending_modes.discard(new)
        # PX4 ends AUTO.TAKEOFF in AUTO.LOITER by itself: part of the take-off we asked for.
        natural = old == "AUTO.TAKEOFF" and new == "AUTO.LOITER"
        by_companion = ours or natural
        if self._commanding and not by_companion and not self._operator_took_over.is_set():
            log.warning("mode changed %s -> %s by someone else: operator took over", old, new)
            self._has_control = False
            self._flag_takeover(new)
        self._notify_mode_change(ModeChange(old, new, 0, by_companion, now))

    async def _watch_link_forever(self) -> None:
        was = True
        while True:
            await asyncio.sleep(0.1)
            system = self._system
            # MAVSDK's own verdict comes after its fixed 3 s heartbeat timeout; telemetry
            # (position at `telemetry_hz`) that stops for `link_timeout_s` says it sooner.
            fresh = self._clock() - self._hub.latest.time_s <= self.link_timeout_s
            connected = system is not None and system.is_connected() and fresh
            if connected:
                self._hub.update(autopilot_connected=True, last_heartbeat_s=self._clock())
            elif was:
                self._counts["link_losses"] += 1
                log.warning("MAVSDK lost the autopilot")
                self._hub.update(autopilot_connected=False)
            was = connected

    def _release_control(self) -> None:
        self._has_control = False

    def _watchdog_handed_back(self) -> None:
        """On the watchdog's thread: the companion is no longer flying the mission; as after a
        take-over, nothing it sends moves the vehicle again (told on the loop's thread)."""
        loop = self._loop
        if loop is not None:
            loop.call_soon_threadsafe(self._flag_takeover, "AUTO.LOITER (watchdog)")

    # --- commands --------------------------------------------------------------------------

    async def wait_ready(self, timeout_s: float, *, max_age_s: float = 1.0) -> Telemetry:
        def ready(t: Telemetry) -> bool:
            return (
                t.position_ned is not None
                and self._clock() - t.position_time_s <= max_age_s
                and t.attitude is not None
                and t.estimator_ok is True
            )

        try:
            return await self._hub.wait_until(ready, timeout_s)
        except TimeoutError:
            t = self._hub.latest
            raise NotReadyError(
                f"not ready after {timeout_s:.0f} s: position "
                f"{'ok' if t.position_ned else 'missing'}, estimator {t.estimator_ok}"
            ) from None

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        self._refuse_after_hand_over("arming")
        action = self._plugins["action"]
        deadline = self._clock() + ready_timeout_s
        self._commanding = True
        while True:  # PX4 refuses while its preflight checks are still settling
            try:
                await self._session.call("arm", action.arm)
                break
            except MavsdkRejected:
                if self._clock() >= deadline:
                    raise
                await asyncio.sleep(0.5)
        await self._hub.wait_until(lambda t: t.armed, 5.0)
        self._home = self._hub.latest.position_ned
        self._hub.update(home_ned=self._home)

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """AUTO.TAKEOFF, then PX4's own AUTO.LOITER within NAV_MC_ALT_RAD (read at connect) of
        the altitude, where it climbs the rest. Out of AUTO.TAKEOFF lower than that, or into
        any other mode, is a take-over; the supervisor's hand-over ends it with SafetyTrip."""
        self._refuse_after_hand_over("take-off")
        action = self._plugins["action"]
        await self._session.call("set_takeoff_altitude", action.set_takeoff_altitude, altitude_m)
        self._refuse_after_hand_over("take-off")
        self._pending_modes.add("AUTO.TAKEOFF")
        try:
            await self._session.call("takeoff", action.takeoff)
        except BaseException:
            self._pending_modes.discard("AUTO.TAKEOFF")
            raise
        home_down = self._home.down_m if self._home is not None else 0.0
        limit = timeout_s if timeout_s is not None else 30.0 + altitude_m / 0.5
        end_height = altitude_m - self.takeoff_alt_rad_m - TAKEOFF_END_MARGIN_M

        def height(t: Telemetry) -> float:
            return home_down - t.position_ned.down_m if t.position_ned is not None else 0.0

        def checked(predicate: Callable[[Telemetry], bool]) -> Callable[[Telemetry], bool]:
            def check(t: Telemetry) -> bool:
                self._refuse_after_takeover()
                if self.hand_over_reason is not None:
                    raise SafetyTrip(f"take-off ended: {self.hand_over_reason}")
                return predicate(t)

            return check

        try:
            # Begun: AUTO.TAKEOFF seen, or already past PX4's own end (a short take-off can end
            # between two of MAVSDK's flight-mode updates).
            begun_height = max(end_height, 0.3)
            await self._hub.wait_until(
                checked(lambda t: t.mode == "AUTO.TAKEOFF" or height(t) >= begun_height), 10.0
            )
            await self._hub.wait_until(checked(lambda t: t.mode != "AUTO.TAKEOFF"), limit)
            t = self._hub.latest
            if t.mode != "AUTO.LOITER" or height(t) < end_height:
                # Not PX4's own end of the take-off: a pilot's or GCS's mode, taken during it.
                self._has_control = False
                self._flag_takeover(t.mode)
                raise OperatorTookOver(t.mode)

            def settled(t: Telemetry) -> bool:
                if t.mode != "AUTO.LOITER":
                    self._has_control = False
                    self._flag_takeover(t.mode)
                    raise OperatorTookOver(t.mode)
                return height(t) >= altitude_m - 0.15

            with contextlib.suppress(TimeoutError):
                await self._hub.wait_until(checked(settled), 5.0)
        except TimeoutError:
            up = height(self._hub.latest)
            raise TimeoutError(
                f"take-off to {altitude_m} m not done in {limit:.0f} s (at {up:.2f} m)"
            ) from None

    async def start_velocity_control(self) -> None:
        self._refuse_after_hand_over("the companion's mode")
        self._clear_takeover()
        if self.in_companion_mode:
            self._has_control = True
            return
        # MAVSDK refuses `start` without a setpoint (and resends it itself, so PX4's
        # one-second pre-stream is met while start() waits for the mode).
        self._set_velocity(VelocityCommand.hover(self._clock()))
        await asyncio.sleep(1.0)
        self._refuse_after_hand_over("the companion's mode")  # decided during the pre-stream
        self._pending_modes.add("OFFBOARD")
        try:
            await self._session.call("offboard start", self._plugins["offboard"].start)
        except BaseException:
            self._pending_modes.discard("OFFBOARD")
            raise
        self._last_setpoint_s = self._clock()  # the watchdog counts from here
        self._has_control = True
        await self._hub.wait_until(lambda t: t.mode == "OFFBOARD", 5.0)

    def _set_velocity(self, command: VelocityCommand) -> None:
        from mavsdk.plugins.offboard import VelocityBodyYawspeed

        self._plugins["offboard"].set_velocity_body(
            VelocityBodyYawspeed(
                command.forward_m_s,
                command.right_m_s,
                command.down_m_s,
                math.degrees(command.yaw_rate_rad_s),
            )
        )

    async def send_velocity(self, command: VelocityCommand) -> None:
        self._refuse_after_takeover()
        if self._system is None:
            raise LinkLostError("not connected")
        self._set_velocity(command)
        self._last_setpoint_s = self._clock()
        self._counts["setpoints_sent"] += 1

    async def hover(self) -> None:
        await self.send_velocity(VelocityCommand.hover(self._clock()))

    def _safe_mode_call(self, mode: SafeMode) -> Callable[[], Any]:
        action = self._plugins["action"]
        calls: dict[SafeMode, Callable[[], Any]] = {SafeMode.HOLD: action.hold,
            SafeMode.RETURN: action.return_to_launch, SafeMode.LAND: action.land}  # fmt: skip
        return calls[mode]

    async def enter_safe_mode(self, mode: SafeMode) -> None:
        self._refuse_after_takeover()
        name = SAFE_MODES[mode]
        self._has_control = False
        if self._hub.latest.mode == name:
            return
        self._pending_modes.add(name)
        try:
            await self._session.call(f"{mode.value}", self._safe_mode_call(mode))
        except BaseException:
            self._pending_modes.discard(name)
            raise
        await self._hub.wait_until(lambda t: t.mode == name or not t.armed, 5.0)

    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        if not self._plugins:
            return
        self._pending_modes.add(SAFE_MODES[mode])
        self._has_control = False
        self._counts["commands_sent"] += 1
        threading.Thread(target=self._try, args=(self._safe_mode_call(mode),), daemon=True).start()

    @staticmethod
    def _try(fn: Callable[[], Any]) -> None:
        with contextlib.suppress(Exception):
            fn()

    async def wait_landed(self, timeout_s: float) -> None:
        def landed(t: Telemetry) -> bool:
            self._refuse_after_takeover()
            return not t.in_air

        try:
            await self._hub.wait_until(landed, timeout_s)
        except TimeoutError:
            raise TimeoutError(f"still in the air after {timeout_s:.0f} s") from None
        with contextlib.suppress(TimeoutError):
            await self._hub.wait_until(lambda t: not t.armed, 10.0)

    async def land(self) -> None:
        await self.enter_safe_mode(SafeMode.LAND)
        await self.wait_landed(120.0)

    async def disarm(self, timeout_s: float = 5.0) -> None:
        """Disarm on the ground (PX4 refuses it in the air); returns once disarmed."""
        self._refuse_after_takeover()
        if not self._hub.latest.armed:
            return
        await self._session.call("disarm", self._plugins["action"].disarm)
        await self._hub.wait_until(lambda t: not t.armed, timeout_s)

    async def hand_back(self) -> None:
        had, self._has_control = self._has_control, False
        if self._operator_took_over.is_set() or not self.is_connected:
            return
        if (had or self.in_companion_mode) and self._hub.latest.armed:
            await self.enter_safe_mode(SafeMode.HOLD)

    def send_statustext(self, severity: str, text: str) -> None:
        if "server_utility" not in self._plugins:
            return
        from mavsdk.plugins.server_utility import StatusTextType

        level = getattr(StatusTextType, severity.upper(), StatusTextType.INFO)
        threading.Thread(
            target=self._try,
            args=(lambda: self._plugins["server_utility"].send_status_text(level, text[:50]),),
            daemon=True,
        ).start()

    def set_health(self, health: CompanionHealth) -> None:
        """Kept only: MAVSDK sends the companion's heartbeat itself, with no state to set."""
        self._health = health
