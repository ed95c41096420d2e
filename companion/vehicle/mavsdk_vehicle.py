"""PX4 through MAVSDK (the `mavsdk` 4.x native binding) as a `Vehicle`.

For integrators whose stack is built on MAVSDK: the same contract as the pymavlink backend, on
MAVSDK's own connection, telemetry and offboard plugins. MAVSDK's calls block (they wait for the
autopilot's acknowledgement), so each runs in a worker thread (`asyncio.to_thread`); telemetry
arrives on MAVSDK's threads through callbacks and is handed to the event loop with
`call_soon_threadsafe` into the same `TelemetryHub` every backend uses.

Two MAVSDK behaviours the supervisor's contract has to be defended against:
- Offboard resends the last setpoint by itself (about 20 Hz). PX4's own setpoint-loss failsafe
  then never fires if the companion's event loop hangs, and the vehicle keeps the last velocity.
  A watchdog thread, outside the event loop, sets a hover setpoint once `send_velocity` has been
  silent for `stale_setpoint_s`, and after `hand_back_after_s` ends offboard (PX4 goes to Hold),
  which is what PX4 itself does when setpoints stop arriving.
- MAVSDK reports no heartbeat and no local home: the link is `System.is_connected()` (MAVSDK's
  own 3 s heartbeat timeout) and telemetry arriving within `link_timeout_s`, polled at 10 Hz;
  home is the local position at arming.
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
    VehicleRejected,
    VlflyError,
)
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from companion.vehicle.base import (
    AutopilotLimits,
    CompanionHealth,
    ModeChange,
    SafeMode,
    Vehicle,
)
from companion.vehicle.flavours import (
    PX4_DEFAULT_ALT_RAD_M,
    PX4_LIMIT_PARAMS,
    TAKEOFF_END_MARGIN_M,
)

if TYPE_CHECKING:
    from companion.vehicle.mavsdk_config import MavsdkVehicleConfig


log = logging.getLogger(__name__)

#: MAVSDK's flight modes by the names the pymavlink backend reports for PX4.
PX4_MODE_NAMES = {
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "OFFBOARD": "OFFBOARD",
    "FOLLOW_ME": "AUTO.FOLLOW_TARGET",
    "MANUAL": "MANUAL",
    "ALTCTL": "ALTCTL",
    "POSCTL": "POSCTL",
    "ACRO": "ACRO",
    "STABILIZED": "STABILIZED",
    "RATTITUDE": "RATTITUDE",
}
SAFE_MODES = {SafeMode.HOLD: "AUTO.LOITER", SafeMode.RETURN: "AUTO.RTL", SafeMode.LAND: "AUTO.LAND"}


class MavsdkRejected(VehicleRejected):
    """MAVSDK said no (an ActionResult / OffboardResult other than SUCCESS)."""

    def __init__(self, what: str, error: Exception) -> None:
        super().__init__(what, str(error), message=f"MAVSDK {what} failed: {error}")


def _import_mavsdk() -> Any:
    try:
        import mavsdk
    except ImportError as error:  # pragma: no cover - the extra is installed in CI
        raise VlflyError(
            "vehicle type 'mavsdk' needs the mavsdk package: pip install 'vlfly-companion[mavsdk]'"
        ) from error
    return mavsdk


class MavsdkVehicle(Vehicle):
    """A PX4 autopilot at MAVSDK connection `url` (udpin://0.0.0.0:14540 for PX4 SITL)."""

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
        self._sdk: Any = None
        self._system: Any = None
        self._plugins: dict[str, Any] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._pending_modes: set[str] = set()  # modes we asked for (not a take-over)
        self._commanding = False
        self._has_control = False
        self._home: PositionNed | None = None
        self._health = CompanionHealth.STANDBY
        self._last_setpoint_s = -math.inf
        self._watchdog_stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self.watchdog_hovers = 0  # hover setpoints the watchdog set (a stalled event loop)
        self.takeoff_alt_rad_m = PX4_DEFAULT_ALT_RAD_M  # PX4 NAV_MC_ALT_RAD, read at connect
        self.autopilot_params: dict[str, float] = {}
        self.watchdog_hand_backs = 0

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
        mavsdk = _import_mavsdk()
        self._loop = asyncio.get_running_loop()
        config = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.COMPANION_COMPUTER
        )
        self._sdk = mavsdk.Mavsdk(config)
        result = self._sdk.add_any_connection(self.url)
        if result != mavsdk.ConnectionResult.SUCCESS:
            raise LinkLostError(f"MAVSDK cannot open {self.url!r}: {result}")
        system = await asyncio.to_thread(self._sdk.first_autopilot, timeout_s)
        if system is None:
            raise LinkLostError(
                f"no autopilot heard on {self.url} within {timeout_s:.0f} s (MAVSDK); is PX4 "
                "sending to this port?"
            )
        self._system = system
        self._open_plugins()
        await asyncio.to_thread(self._set_rates)
        self._subscribe()
        await self._read_autopilot_params()
        now = self._clock()
        self._hub.update(autopilot_connected=True, last_heartbeat_s=now, time_s=now)
        self._tasks = [asyncio.create_task(self._watch_link_forever(), name="mavsdk-link")]
        self._watchdog = threading.Thread(target=self._watchdog_main, name="mavsdk-watchdog")
        self._watchdog.daemon = True
        self._watchdog.start()

    async def _read_autopilot_params(self) -> None:
        """NAV_MC_ALT_RAD (where PX4 ends a take-off itself) and PX4's speed and acceleration
        limits, through MAVSDK's param plugin; what cannot be read stays at its default."""
        param = self._plugins["param"]
        names = ["NAV_MC_ALT_RAD", *PX4_LIMIT_PARAMS]
        values: dict[str, float] = {}
        for name in names:
            try:
                values[name] = float(await asyncio.to_thread(param.get_param_float, name))
            except Exception as error:  # ParamError: not answered or no such parameter
                log.warning("MAVSDK could not read %s (%s): using the default", name, error)
        self.autopilot_params = values
        rad = values.get("NAV_MC_ALT_RAD")
        if rad is not None and math.isfinite(rad) and 0 < rad < 10:
            self.takeoff_alt_rad_m = rad
        self.autopilot_limits = AutopilotLimits.from_params(values, PX4_LIMIT_PARAMS)

    def _open_plugins(self) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.server_utility import ServerUtility
        from mavsdk.plugins.telemetry import Telemetry as MavsdkTelemetry

        system = self._system
        self._plugins = {
            "telemetry": MavsdkTelemetry(system),
            "action": Action(system),
            "offboard": Offboard(system),
            "param": Param(system),
            "server_utility": ServerUtility(system),
        }

    async def close(self) -> None:
        self._watchdog_stop.set()
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self._watchdog is not None:
            await asyncio.to_thread(self._watchdog.join, 2.0)
            self._watchdog = None
        plugins, self._plugins = self._plugins, {}
        for plugin in plugins.values():
            with contextlib.suppress(Exception):
                plugin.destroy()
        if self._sdk is not None:
            sdk, self._sdk = self._sdk, None
            await asyncio.to_thread(sdk.destroy)
        self._system = None
        self._hub.fail_waiters(LinkLostError("vehicle closed"))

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
        if "_euler" in changes or "_yaw_rate" in changes:
            old = latest.attitude or Attitude(0.0, 0.0, 0.0, 0.0)
            roll, pitch, yaw = changes.pop("_euler", (old.roll_rad, old.pitch_rad, old.yaw_rad))
            rate = changes.pop("_yaw_rate", old.yaw_rate_rad_s)
            changes["attitude"] = Attitude(roll, pitch, yaw, rate)
        if "_status_text" in changes:
            changes["status_texts"] = (*latest.status_texts[-19:], changes.pop("_status_text"))
        if changes.get("armed") is False and latest.armed:
            self._commanding = False  # disarmed: mode changes on the ground are no take-over
        mode = changes.get("mode")
        if mode is not None and mode != self._hub.latest.mode:
            self._on_mode(self._hub.latest.mode, mode, now)
        self._counts["messages_received"] += 1
        self._hub.update(time_s=now, **changes)

    def _set_rates(self) -> None:
        """Blocking (each waits for the autopilot's answer): called in a worker thread."""
        tel = self._plugins["telemetry"]
        with contextlib.suppress(Exception):  # the autopilot may refuse a rate: keep its own
            tel.set_rate_position_velocity_ned(self.telemetry_hz)
            tel.set_rate_attitude_euler(self.telemetry_hz)

    def _subscribe(self) -> None:
        tel = self._plugins["telemetry"]

        def position(pv: Any, _: Any) -> None:
            p, v = pv.position, pv.velocity
            values = (p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s)
            if not all(math.isfinite(x) for x in values):
                self._counts["invalid_values"] += 1
                return
            self._post(
                position_ned=PositionNed(p.north_m, p.east_m, p.down_m),
                velocity_ned=VelocityNed(v.north_m_s, v.east_m_s, v.down_m_s),
                position_time_s=self._clock(),
            )

        def attitude(e: Any, _: Any) -> None:
            rad = math.radians
            self._post(_euler=(rad(e.roll_deg), rad(e.pitch_deg), rad(e.yaw_deg)),
                       attitude_time_s=self._clock())  # fmt: skip

        def angular(a: Any, _: Any) -> None:
            self._post(_yaw_rate=a.yaw_rad_s)

        def flight_mode(mode: Any, _: Any) -> None:
            self._post(mode=PX4_MODE_NAMES.get(mode.name, mode.name))

        def health(h: Any, _: Any) -> None:
            ok = bool(h.is_local_position_ok)
            self._post(estimator_ok=ok, estimator_detail="" if ok else "local position not ok",
                       estimator_time_s=self._clock())  # fmt: skip

        def battery(b: Any, _: Any) -> None:
            pct = b.remaining_percent
            self._post(
                battery_remaining_pct=pct if math.isfinite(pct) and pct >= 0 else None,
                battery_voltage_v=b.voltage_v if math.isfinite(b.voltage_v) else None,
                battery_time_s=self._clock(),
            )

        tel.subscribe_position_velocity_ned(position)
        tel.subscribe_attitude_euler(attitude)
        tel.subscribe_attitude_angular_velocity_body(angular)
        tel.subscribe_flight_mode(flight_mode)
        tel.subscribe_armed(lambda armed, _: self._post(armed=bool(armed)))
        tel.subscribe_in_air(lambda in_air, _: self._post(in_air=bool(in_air)))
        tel.subscribe_health(health)
        tel.subscribe_battery(battery)
        tel.subscribe_status_text(lambda st, _: self._post(_status_text=str(st.text)))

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

    def _watchdog_main(self) -> None:
        """Outside the event loop: MAVSDK would go on resending a stale setpoint."""
        hovered = False
        while not self._watchdog_stop.wait(0.1):
            if not self._has_control:
                hovered = False
                continue
            quiet = self._clock() - self._last_setpoint_s
            offboard = self._plugins.get("offboard")
            if offboard is None:
                continue
            try:
                if quiet >= self.hand_back_after_s:
                    log.error("no setpoint for %.1f s: ending offboard (PX4 holds)", quiet)
                    self._has_control = False
                    self.watchdog_hand_backs += 1
                    offboard.stop()
                    # The companion is no longer flying the mission: as after a take-over,
                    # nothing it sends moves the vehicle again (told on the loop's thread).
                    loop = self._loop
                    if loop is not None:
                        loop.call_soon_threadsafe(self._flag_takeover, "AUTO.LOITER (watchdog)")
                elif quiet >= self.stale_setpoint_s and not hovered:
                    self._set_velocity(VelocityCommand.hover(self._clock()))
                    self.watchdog_hovers += 1
                    hovered = True
                elif quiet < self.stale_setpoint_s:
                    hovered = False
            except Exception as error:  # the watchdog itself must never die
                log.warning("watchdog: %r", error)

    # --- commands --------------------------------------------------------------------------

    async def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """One blocking MAVSDK call in a thread; its failure as MavsdkRejected."""
        self._counts["commands_sent"] += 1
        try:
            result = await asyncio.to_thread(fn, *args)
        except VlflyError:
            raise
        except Exception as error:  # ActionError, OffboardError: MAVSDK's result codes
            self._counts["commands_rejected"] += 1
            raise MavsdkRejected(what, error) from None
        self._counts["commands_acked"] += 1
        return result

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
                await self._call("arm", action.arm)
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
        await self._call("set_takeoff_altitude", action.set_takeoff_altitude, altitude_m)
        self._refuse_after_hand_over("take-off")
        self._pending_modes.add("AUTO.TAKEOFF")
        try:
            await self._call("takeoff", action.takeoff)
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
            await self._call("offboard start", self._plugins["offboard"].start)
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
        return {SafeMode.HOLD: action.hold, SafeMode.RETURN: action.return_to_launch,
                SafeMode.LAND: action.land}[mode]  # fmt: skip

    async def enter_safe_mode(self, mode: SafeMode) -> None:
        self._refuse_after_takeover()
        name = SAFE_MODES[mode]
        self._has_control = False
        if self._hub.latest.mode == name:
            return
        self._pending_modes.add(name)
        try:
            await self._call(f"{mode.value}", self._safe_mode_call(mode))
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
        await self._call("disarm", self._plugins["action"].disarm)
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
