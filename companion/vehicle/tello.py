"""The DJI Tello as a `Vehicle`: Tello SDK 2.0 text commands over UDP, asyncio-native.

Why the wire protocol and not djitellopy: djitellopy is synchronous, with blocking sockets read
by its own threads, and a command call blocks its caller for up to 7 s; inside the companion's
event loop that would stall the setpoint streamer and the supervisor, the two things that must
never wait. The protocol is small (`companion.vehicle.tello_protocol`), so this backend speaks it
on asyncio datagram endpoints: one command socket (`tello_link`: replies come back to the port
we send from), one state socket (8890, read by `tello_state`), and `rc` (`tello_sticks`)
streamed by the same SetpointStreamer as the MAVLink backends. This module is the facade: the
`Vehicle` verbs and the backend's own modes.

What differs from an autopilot, and what this backend does about it:
- no position: velocities, height and yaw are dead-reckoned by `DeadReckoning` (a Kalman
  filter), whose growing uncertainty goes into `Telemetry.position_uncertainty_m` for the
  supervisor's fence and its uncertainty bound;
- no modes, no arming, no RTL: the backend keeps its own mode names (GROUND, TAKEOFF, HOVER,
  SDK, LANDING, EMERGENCY) so the supervisor's logic reads the same; RETURN is flown as LAND; the
  only take-over the drone can show is landing by itself (its 15 s no-command auto-land, a low
  battery), which the backend reports as `AUTO_LAND`;
- no heartbeat: the state datagrams (10 Hz) are the link; their absence is link loss;
- the drone lands by itself 15 s after the last command: a keep-alive (`battery?`) goes out
  whenever nothing else was sent for `keepalive_s`;
- replies carry no id: see `tello_link`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import TYPE_CHECKING, Any, Self

from companion.errors import LinkLostError, NotReadyError
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from companion.vehicle.base import (
    CompanionHealth,
    ModeChange,
    SafeMode,
    Vehicle,
    VehicleCapabilities,
)
from companion.vehicle.dead_reckoning import DeadReckoning
from companion.vehicle.tello_link import Endpoint, TelloCommandLink, TelloRejected, TelloTimeout
from companion.vehicle.tello_protocol import COMMAND_PORT, STATE_PORT
from companion.vehicle.tello_state import (
    Landing,
    SelfLandingWatch,
    TelloReading,
    YawRate,
    decode_state,
)
from companion.vehicle.tello_sticks import StickCalibration

if TYPE_CHECKING:
    from companion.vehicle.tello_config import TelloVehicleConfig

__all__ = ["StickCalibration", "TelloRejected", "TelloTimeout", "TelloVehicle"]

log = logging.getLogger(__name__)

# The backend's own mode names (custom_mode numbers only for the telemetry's sake).
MODES = {"GROUND": 0, "TAKEOFF": 1, "HOVER": 2, "SDK": 3, "LANDING": 4, "EMERGENCY": 5,
         "AUTO_LAND": 6}  # fmt: skip
COMPANION_MODE = "SDK"
MIN_TAKEOFF_BATTERY_PCT = 10.0  # the drone answers `error` to `takeoff` below this


class TelloVehicle(Vehicle):
    """A Tello at `host` (192.168.10.1 on its own Wi-Fi). See the module docstring."""

    capabilities = VehicleCapabilities(gcs_commands=False)  # no GCS talks to a Tello

    def __init__(
        self,
        host: str = "192.168.10.1",
        *,
        command_port: int = COMMAND_PORT,
        state_port: int = STATE_PORT,
        local_command_port: int = 0,
        bind_host: str = "0.0.0.0",
        calibration: StickCalibration | None = None,
        link_timeout_s: float = 1.0,
        reply_timeout_s: float = 7.0,
        attempts: int = 3,
        keepalive_s: float = 5.0,
        takeoff_timeout_s: float = 20.0,
        stream_video: bool = False,
        dead_reckoning: DeadReckoning | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self.address = (host, command_port)
        self.state_port = state_port
        self.local_command_port = local_command_port
        self.bind_host = bind_host
        self.calibration = calibration or StickCalibration()
        self.link_timeout_s = link_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.attempts = max(1, attempts)
        self.keepalive_s = keepalive_s
        self.takeoff_timeout_s = takeoff_timeout_s
        self.stream_video = stream_video
        self.estimator = dead_reckoning or DeadReckoning()
        self._clock = clock
        self._counts.update(late_replies=0, setpoints_dropped=0)
        self._link = TelloCommandLink(
            self.address,
            self._counts,
            reply_timeout_s=reply_timeout_s,
            attempts=self.attempts,
            clock=clock,
        )
        self._state: asyncio.DatagramTransport | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._landing: asyncio.Task[None] | None = None
        self._last_state_s = -math.inf
        self._state_seen = asyncio.Event()
        self._flying = False
        self._armed = False
        self._commanding = False  # from arm() on: a mode change nobody asked for is a take-over
        self._self_landing = SelfLandingWatch()
        self._last_rc_up = 0  # the up/down stick we last sent
        self._mode = "GROUND"
        self._home: PositionNed | None = None
        self._yaw_rate = YawRate()
        self._health = CompanionHealth.STANDBY
        self.status_log: list[tuple[str, str]] = []  # what would go to a GCS: (severity, text)

    # --- lifecycle -------------------------------------------------------------------------

    @classmethod
    def from_config(cls, config: TelloVehicleConfig, *, stream_video: bool = False) -> Self:
        """The vehicle a `vehicle: {type: tello}` section describes; `stream_video`: the
        profile's camera is the drone's own (`camera.type: tello`), so `streamon` is sent."""
        cal = config.calibration
        return cls(
            config.host,
            command_port=config.command_port,
            state_port=config.state_port,
            local_command_port=config.local_command_port,
            calibration=StickCalibration(
                rc_per_m_s=cal.rc_per_m_s,
                rc_per_m_s_vertical=cal.rc_per_m_s_vertical,
                rc_per_rad_s=cal.rc_per_rad_s,
                dead_band=cal.dead_band,
            ),
            link_timeout_s=config.heartbeat_timeout_s,
            reply_timeout_s=config.reply_timeout_s,
            attempts=config.attempts,
            keepalive_s=config.keepalive_s,
            takeoff_timeout_s=config.takeoff_timeout_s,
            stream_video=stream_video,
        )

    async def connect(self, timeout_s: float = 30) -> None:
        try:
            await self._connect(timeout_s)
        except BaseException:
            await self.close()  # `async with` runs no __aexit__ when __aenter__ raises
            raise

    async def _connect(self, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        await self._link.open(self.bind_host, self.local_command_port, self._on_socket_error)
        self._state, _ = await loop.create_datagram_endpoint(
            lambda: Endpoint(self._on_state, self._on_socket_error),
            local_addr=(self.bind_host, self.state_port),
        )
        self.state_port = self._state.get_extra_info("sockname")[1]
        deadline = self._clock() + timeout_s
        await self._link.enter_sdk_mode(deadline, timeout_s)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._state_seen.wait(), max(0.1, deadline - self._clock()))
        if not self.is_connected:
            raise LinkLostError(
                f"the Tello answered but sent no state to UDP {self.state_port} "
                "(another program bound that port?)"
            )
        self._tasks = [
            asyncio.create_task(self._watch_link_forever(), name="tello-link"),
            asyncio.create_task(
                self._link.keepalive_forever(lambda: self.keepalive_s, lambda: self.is_connected),
                name="tello-keepalive",
            ),
        ]
        if self.stream_video:
            await self._link.exchange("streamon")

    async def close(self) -> None:
        tasks, self._tasks = self._tasks, []
        if self._landing is not None:
            tasks.append(self._landing)
            self._landing = None
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self._state is not None:
            self._state.close()
        self._state = None
        self._link.close()  # fails a command still waiting for its reply
        self._hub.fail_waiters(LinkLostError("vehicle closed"))

    @property
    def is_connected(self) -> bool:
        return self._clock() - self._last_state_s <= self.link_timeout_s

    @property
    def extra_counters(self) -> dict[str, int]:
        """Tello-only bookkeeping: replies nobody waited for, setpoints not sent."""
        return {k: self._counts[k] for k in ("late_replies", "setpoints_dropped")}

    @property
    def in_companion_mode(self) -> bool:
        return self._mode == COMPANION_MODE

    @property
    def home(self) -> PositionNed | None:
        """The take-off point: the dead reckoning's origin."""
        return self._home

    # --- receiving -------------------------------------------------------------------------

    def _on_socket_error(self, exc: Exception) -> None:
        self._counts["read_errors"] += 1
        log.debug("tello socket error: %r", exc)

    def _on_state(self, data: bytes, addr: Any) -> None:
        now = self._clock()
        reading = decode_state(data)
        if isinstance(reading, str):  # the counter the drop goes to
            self._counts[reading] += 1
            self._counts["dropped_datagrams"] += 1
            return
        self._counts["messages_received"] += 1
        self._last_state_s = now
        self._state_seen.set()
        self._watch_self_landing(reading, now)
        self.estimator.update(reading.north_m_s, reading.east_m_s, now, moving=self._flying)
        north, east = self.estimator.position_ne
        yaw_rate = self._yaw_rate.update(reading.yaw_rad, now)
        self._hub.update(
            time_s=now,
            position_ned=PositionNed(north, east, -reading.height_m),
            velocity_ned=VelocityNed(reading.north_m_s, reading.east_m_s, reading.down_m_s),
            position_time_s=now,
            position_uncertainty_m=self.estimator.position_sigma_m,
            attitude=Attitude(reading.roll_rad, reading.pitch_rad, reading.yaw_rad, yaw_rate),
            attitude_time_s=now,
            armed=self._armed,
            in_air=self._flying,
            mode=self._mode,
            custom_mode=MODES[self._mode],
            autopilot_connected=True,
            last_heartbeat_s=now,
            estimator_ok=True,
            estimator_time_s=now,
            battery_remaining_pct=reading.battery_pct,
            battery_time_s=now,
        )

    def _watch_self_landing(self, reading: TelloReading, now: float) -> None:
        """Touchdown, and the drone landing by itself (`SelfLandingWatch`): a take-over
        from arming on, reported as AUTO_LAND."""
        seen = self._self_landing.update(
            reading,
            now,
            flying=self._flying,
            landing=self._mode in ("LANDING", "AUTO_LAND"),
            taking_off=self._mode == "TAKEOFF",
            in_companion_mode=self._mode == COMPANION_MODE,
            last_rc_up=self._last_rc_up,
        )
        if seen is Landing.TOUCHED_DOWN:
            self._flying = self._armed = False  # the hub update that follows says so
            if self._mode == "LANDING":
                self._set_mode("GROUND")
            return
        if seen is None:
            return
        if seen is Landing.LANDED_BY_ITSELF:
            self._flying = self._armed = False
        if self._commanding:
            log.warning("the Tello is landing by itself (auto-land, battery or another app)")
            self._flag_takeover("AUTO_LAND")
        self._set_mode("AUTO_LAND", by_companion=False)

    async def _watch_link_forever(self) -> None:
        was_connected = True
        while True:
            await asyncio.sleep(min(0.1, self.link_timeout_s / 4))
            connected = self.is_connected
            if was_connected and not connected:
                self._counts["link_losses"] += 1
                log.warning("no Tello state for %.1f s: link lost", self.link_timeout_s)
                self._hub.update(autopilot_connected=False)
                self._link.fail_pending(LinkLostError("Tello state stopped"))
            was_connected = connected

    def _set_mode(self, mode: str, *, by_companion: bool = True) -> None:
        old, self._mode = self._mode, mode
        if old == mode:
            return
        now = self._clock()
        self._hub.update(mode=mode, custom_mode=MODES[mode], armed=self._armed, in_air=self._flying)
        self._notify_mode_change(ModeChange(old, mode, MODES[mode], by_companion, now))

    # --- commands --------------------------------------------------------------------------

    async def wait_ready(self, timeout_s: float, *, max_age_s: float = 1.0) -> Telemetry:
        """State arriving with a battery reading: the Tello needs no estimator warm-up."""

        def ready(t: Telemetry) -> bool:
            return (
                t.battery_remaining_pct is not None
                and t.position_ned is not None
                and self._clock() - t.position_time_s <= max_age_s
            )

        try:
            return await self._hub.wait_until(ready, timeout_s)
        except TimeoutError:
            raise NotReadyError(
                f"no fresh Tello state with a battery in {timeout_s:.0f} s"
            ) from None

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        """The Tello has no arming: check what `takeoff` would refuse, and set the origin."""
        self._refuse_after_takeover("AUTO_LAND")
        self._refuse_after_hand_over("arming")
        battery = self._hub.latest.battery_remaining_pct
        if battery is not None and battery < MIN_TAKEOFF_BATTERY_PCT:
            raise TelloRejected("takeoff", f"battery {battery:.0f} % (needs 10 %)")
        self.estimator.reset()
        self._home = PositionNed(0.0, 0.0, 0.0)
        self._armed = self._commanding = True
        self._hub.update(armed=True, home_ned=self._home)

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """`takeoff` (the drone climbs to about 0.8 m and answers `ok`), then `up` to the
        altitude when it is higher; returns once the height is within 0.15 m of it."""
        self._refuse_after_takeover("AUTO_LAND")
        self._refuse_after_hand_over("take-off")
        self._set_mode("TAKEOFF")
        self._flying = True
        limit = timeout_s or self.takeoff_timeout_s
        try:
            await self._link.exchange("takeoff", timeout_s=limit, attempts=1)
        except TelloTimeout:
            if -(self._hub.latest.position_ned or PositionNed(0, 0, 0)).down_m < 0.5:
                self._flying = False
                self._set_mode("GROUND")
                raise
            log.warning("no `ok` to takeoff, but the drone is up: going on")
        except TelloRejected:
            self._flying = False
            self._set_mode("GROUND")
            raise
        if self._mode != "TAKEOFF":  # a failsafe began a landing meanwhile: that stands
            return
        self._refuse_after_hand_over("the climb to the take-off altitude")
        self._set_mode("HOVER")
        height = -(self._hub.latest.position_ned or PositionNed(0, 0, 0)).down_m
        climb_cm = round((altitude_m - height) * 100)
        if climb_cm >= 20:
            await self._link.exchange(f"up {min(500, climb_cm)}", timeout_s=limit, attempts=1)
        elif climb_cm <= -20:
            await self._link.exchange(f"down {min(500, -climb_cm)}", timeout_s=limit, attempts=1)
        target = min(altitude_m, height + 5.0) - 0.15
        await self._hub.wait_until(
            lambda t: t.position_ned is not None and -t.position_ned.down_m >= target, limit
        )

    async def start_velocity_control(self) -> None:
        self._refuse_after_takeover("AUTO_LAND")
        self._refuse_after_hand_over("the companion's mode")
        self._clear_takeover()
        self._set_mode(COMPANION_MODE)

    async def send_velocity(self, command: VelocityCommand) -> None:
        """`rc a b c d` through the calibration. Outside SDK mode (hovering on `stop`,
        landing) a moving command is dropped, as an autopilot ignores offboard setpoints
        outside OFFBOARD; zero sticks still go out."""
        self._refuse_after_takeover("AUTO_LAND")
        sticks = self.calibration.to_rc(command)
        if not self.in_companion_mode and any(sticks):
            self._counts["setpoints_dropped"] += 1
            return
        if self._mode in ("LANDING", "TAKEOFF"):
            self._counts["setpoints_dropped"] += 1  # sticks would cancel the manoeuvre
            return
        self.send_sticks(*sticks)

    def send_sticks(self, a: int, b: int, c: int, d: int) -> None:
        """`rc a b c d` as given (right, forward, up, clockwise; -100..100), for calibration:
        the flight path goes through `send_velocity`."""
        self._refuse_after_takeover("AUTO_LAND")
        sticks = tuple(max(-100, min(100, int(v))) for v in (a, b, c, d))
        self._link.send_text("rc {} {} {} {}".format(*sticks))
        self._last_rc_up = sticks[2]
        self._counts["setpoints_sent"] += 1

    async def hover(self) -> None:
        await self.send_velocity(VelocityCommand.hover(self._clock()))

    async def enter_safe_mode(self, mode: SafeMode) -> None:
        """HOLD: `stop` (the drone hovers where it is). LAND, and RETURN (no Tello can fly
        home without a position): `land`, returning once the landing has begun."""
        self._refuse_after_takeover("AUTO_LAND")
        if mode is SafeMode.HOLD:
            if self._mode != "LANDING":
                await self._link.exchange("stop")
                self._set_mode("HOVER")
            return
        if mode is SafeMode.RETURN:
            log.warning("the Tello has no return-to-launch: landing where it is")
        self._start_landing()

    def _start_landing(self) -> None:
        if self._landing is not None and not self._landing.done():
            return
        if not self._flying:
            return
        self._set_mode("LANDING")
        self._landing = asyncio.create_task(self._land_and_confirm(), name="tello-land")
        self._landing.add_done_callback(lambda task: task.cancelled() or task.exception())

    async def _land_and_confirm(self) -> None:
        """Send `land` (once more if refused); touchdown itself is read from the state."""
        for attempt in (1, 2):
            try:
                await self._link.exchange("land", timeout_s=self.takeoff_timeout_s, attempts=1)
                return
            except TelloRejected as error:
                log.warning("the Tello refused land (%s), attempt %d", error.reply, attempt)
                await asyncio.sleep(0.5)
            except (TelloTimeout, LinkLostError) as error:
                log.warning("no answer to land: %s (touchdown is read from the state)", error)
                return

    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        with contextlib.suppress(LinkLostError, OSError):
            self._link.send_text("stop" if mode is SafeMode.HOLD else "land")
            self._counts["commands_sent"] += 1
            if mode is not SafeMode.HOLD and self._flying:
                self._set_mode("LANDING")  # our descent: never read as landing by itself
            elif self._mode == COMPANION_MODE:
                self._set_mode("HOVER")

    async def wait_landed(self, timeout_s: float) -> None:
        try:
            await self._hub.wait_until(lambda t: not t.in_air, timeout_s)
        except TimeoutError:
            raise TimeoutError(f"still in the air after {timeout_s:.0f} s") from None

    async def land(self) -> None:
        await self.enter_safe_mode(SafeMode.LAND)
        await self.wait_landed(self.takeoff_timeout_s + 10.0)

    async def disarm(self, timeout_s: float = 5.0) -> None:
        """The Tello has no arming: on the ground, forget `arm`; in the air, refuse (only
        `land` or `emergency` stop its motors there)."""
        if self._flying:
            raise TelloRejected("disarm", "flying: land instead")
        self._armed = self._commanding = False
        self._hub.update(armed=False)

    async def emergency(self) -> None:
        """Stop the motors at once, wherever the drone is (it falls)."""
        self._link.send_text("emergency")
        self._counts["commands_sent"] += 1
        self._flying = self._armed = False
        self._set_mode("EMERGENCY")

    async def hand_back(self) -> None:
        """Hover on `stop`: with nothing more sent, the drone lands itself 15 s later."""
        if self._operator_took_over.is_set() or not self.is_connected or not self._flying:
            return
        if self._mode == COMPANION_MODE:
            await self.enter_safe_mode(SafeMode.HOLD)

    def send_statustext(self, severity: str, text: str) -> None:
        """No GCS listens to a Tello: the text is logged (and kept in `status_log`)."""
        self.status_log.append((severity, text))
        log.info("%s: %s", severity, text)  # the supervisor has announced it already

    def set_health(self, health: CompanionHealth) -> None:
        self._health = health

    def describe_counters(self) -> dict[str, int]:
        return {**asdict(self.counters), **self.extra_counters}
