"""The DJI Tello as a `Vehicle`: Tello SDK 2.0 text commands over UDP, asyncio-native.

Why the wire protocol and not djitellopy: djitellopy is synchronous, with blocking sockets read
by its own threads, and a command call blocks its caller for up to 7 s; inside the companion's
event loop that would stall the setpoint streamer and the supervisor, the two things that must
never wait. The protocol is small (`companion.vehicle.tello_protocol`), so this module speaks it
on asyncio datagram endpoints: one command socket (replies come back to the port we send from),
one state socket (8890), and `rc` streamed by the same SetpointStreamer as the MAVLink backends.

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
- replies carry no id: one answered command is in flight at a time (a lock), a reply that
  arrives with none waiting is dropped and counted, and only idempotent commands are retried.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Self

from companion.errors import (
    LinkLostError,
    NotReadyError,
    VehicleRejected,
)
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from companion.vehicle.base import (
    CompanionHealth,
    ModeChange,
    SafeMode,
    Vehicle,
)
from companion.vehicle.dead_reckoning import DeadReckoning
from companion.vehicle.tello_protocol import COMMAND_PORT, STATE_PORT, parse_state

if TYPE_CHECKING:
    from companion.vehicle.tello_config import TelloVehicleConfig


log = logging.getLogger(__name__)

MODES = {
    "GROUND": 0,
    "TAKEOFF": 1,
    "HOVER": 2,
    "SDK": 3,
    "LANDING": 4,
    "EMERGENCY": 5,
    "AUTO_LAND": 6,
}
COMPANION_MODE = "SDK"
RETRIED = {"command", "streamon", "streamoff", "stop"}  # safe to send twice
MIN_TAKEOFF_BATTERY_PCT = 10.0  # the drone answers `error` to `takeoff` below this
GROUND_TOF_CM = 10  # the time-of-flight sensor's reading on the ground (its minimum)
LANDED_AFTER_S = 0.5  # on the ground this long while we thought it flew: it landed itself


class TelloRejected(VehicleRejected):
    """The drone answered `error` (or something else than `ok`) to a command."""

    def __init__(self, command: str, reply: str) -> None:
        super().__init__(command, reply, message=f"Tello refused {command!r}: {reply!r}")
        self.text = command
        self.reply = reply


class TelloTimeout(VehicleRejected):
    """No reply to a command after every attempt."""

    def __init__(self, command: str, attempts: int, timeout_s: float) -> None:
        reason = f"no reply after {attempts} x {timeout_s:.1f} s"
        super().__init__(
            command,
            reason,
            message=f"no reply from the Tello to {command!r} after {attempts} x {timeout_s:.1f} s",
        )
        self.text = command
        self.attempts = attempts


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


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Any], None], on_error: Callable) -> None:
        self.on_datagram = on_datagram
        self.on_error = on_error

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.on_error(exc)


class TelloVehicle(Vehicle):
    """A Tello at `host` (192.168.10.1 on its own Wi-Fi). See the module docstring."""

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
        self._commands: asyncio.DatagramTransport | None = None
        self._state: asyncio.DatagramTransport | None = None
        self._lock = asyncio.Lock()
        self._reply: asyncio.Future[str] | None = None
        self._reply_is_read = False
        self._tasks: list[asyncio.Task[None]] = []
        self._landing: asyncio.Task[None] | None = None
        self._last_sent_s = -math.inf
        self._last_state_s = -math.inf
        self._state_seen = asyncio.Event()
        self._flying = False
        self._armed = False
        self._commanding = False  # from arm() on: a mode change nobody asked for is a take-over
        self._ground_since_s: float | None = None
        self._last_rc_up = 0  # the up/down stick we last sent
        self._mode = "GROUND"
        self._home: PositionNed | None = None
        self._last_yaw: tuple[float, float] | None = None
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
        self._commands, _ = await loop.create_datagram_endpoint(
            lambda: _Endpoint(self._on_reply, self._on_socket_error),
            local_addr=(self.bind_host, self.local_command_port),
        )
        self._state, _ = await loop.create_datagram_endpoint(
            lambda: _Endpoint(self._on_state, self._on_socket_error),
            local_addr=(self.bind_host, self.state_port),
        )
        self.state_port = self._state.get_extra_info("sockname")[1]
        deadline = self._clock() + timeout_s
        while True:  # `command` until answered: the drone may still be booting its Wi-Fi
            left = deadline - self._clock()
            if left <= 0:
                raise LinkLostError(
                    f"no answer from the Tello at {self.address[0]}:{self.address[1]} to "
                    f"'command' in {timeout_s:.0f} s (joined its Wi-Fi? is it powered on?)"
                )
            with contextlib.suppress(TimeoutError, VehicleRejected):
                await self._exchange("command", timeout_s=min(1.0, left), attempts=1)
                break
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._state_seen.wait(), max(0.1, deadline - self._clock()))
        if not self.is_connected:
            raise LinkLostError(
                f"the Tello answered but sent no state to UDP {self.state_port} "
                "(another program bound that port?)"
            )
        self._tasks = [
            asyncio.create_task(self._watch_link_forever(), name="tello-link"),
            asyncio.create_task(self._keepalive_forever(), name="tello-keepalive"),
        ]
        if self.stream_video:
            await self._exchange("streamon")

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
        for transport in (self._commands, self._state):
            if transport is not None:
                transport.close()
        self._commands = self._state = None
        if self._reply is not None and not self._reply.done():
            self._reply.set_exception(LinkLostError("vehicle closed"))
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

    def _on_reply(self, data: bytes, addr: Any) -> None:
        if addr is not None and addr[0] != self.address[0]:
            self._counts["foreign_datagrams"] += 1
            return
        text = data.decode("utf-8", "replace").strip()
        reply = self._reply
        # A control command is answered `ok` or `error`; anything else (a value) is the late
        # answer to an earlier read that timed out, not this command's.
        value_for_control = not self._reply_is_read and not (
            text == "ok" or text.startswith("error")
        )
        if reply is None or reply.done() or value_for_control:
            self._counts["late_replies"] += 1
            log.debug("tello reply with no command waiting for it: %r", text)
            return
        reply.set_result(text)

    def _on_state(self, data: bytes, addr: Any) -> None:
        now = self._clock()
        try:
            fields = parse_state(data)
            pitch, roll, yaw = (math.radians(float(fields[k])) for k in ("pitch", "roll", "yaw"))
            vgx, vgy, vgz = (float(fields[k]) / 10.0 for k in ("vgx", "vgy", "vgz"))
            height_m = float(fields["h"]) / 100.0
            tof_cm = float(fields["tof"])
            battery = float(fields["bat"])
        except (KeyError, ValueError):
            self._counts["bad_packets"] += 1
            self._counts["dropped_datagrams"] += 1
            return
        values = (pitch, roll, yaw, vgx, vgy, vgz, height_m, tof_cm, battery)
        if not all(math.isfinite(v) for v in values):
            self._counts["invalid_values"] += 1
            self._counts["dropped_datagrams"] += 1
            return
        self._counts["messages_received"] += 1
        self._last_state_s = now
        self._state_seen.set()
        self._watch_self_landing(height_m, tof_cm, vgz, now)
        self.estimator.update(vgx, vgy, now, moving=self._flying)
        north, east = self.estimator.position_ne
        yaw_rate = 0.0
        if self._last_yaw is not None and now > self._last_yaw[1]:
            step = math.remainder(yaw - self._last_yaw[0], math.tau)
            yaw_rate = step / (now - self._last_yaw[1])
        self._last_yaw = (yaw, now)
        self._hub.update(
            time_s=now,
            position_ned=PositionNed(north, east, -height_m),
            velocity_ned=VelocityNed(vgx, vgy, vgz),
            position_time_s=now,
            position_uncertainty_m=self.estimator.position_sigma_m,
            attitude=Attitude(roll, pitch, yaw, yaw_rate),
            attitude_time_s=now,
            armed=self._armed,
            in_air=self._flying,
            mode=self._mode,
            custom_mode=MODES[self._mode],
            autopilot_connected=True,
            last_heartbeat_s=now,
            estimator_ok=True,
            estimator_time_s=now,
            battery_remaining_pct=battery,
            battery_time_s=now,
        )

    def _watch_self_landing(
        self, height_m: float, tof_cm: float, down_m_s: float, now: float
    ) -> None:
        """The one take-over a Tello can show: it lands by itself (its 15 s auto-land, a low
        battery, another app's `land`). Seen as a descent our sticks never asked for, lasting
        `LANDED_AFTER_S`, or as sitting on the ground while we think it flies."""
        on_ground = height_m <= 0.0 and tof_cm <= GROUND_TOF_CM
        if self._mode in ("LANDING", "AUTO_LAND") and self._flying:
            # Down is what the state says, not the reply to `land` (which may be lost, or
            # an earlier command's): on the ground for LANDED_AFTER_S.
            if not on_ground:
                self._ground_since_s = None
            elif self._ground_since_s is None:
                self._ground_since_s = now
            elif now - self._ground_since_s >= LANDED_AFTER_S:
                self._ground_since_s = None
                self._flying = self._armed = False  # the hub update that follows says so
                if self._mode == "LANDING":
                    self._set_mode("GROUND")
            return
        if not self._flying or self._mode == "TAKEOFF":
            self._ground_since_s = None
            return
        sinking = self._mode == COMPANION_MODE and down_m_s >= 0.3 and self._last_rc_up >= 0
        if not (on_ground or sinking):
            self._ground_since_s = None
            return
        if self._ground_since_s is None:
            self._ground_since_s = now
            return
        if now - self._ground_since_s < LANDED_AFTER_S:
            return
        self._ground_since_s = None
        if on_ground:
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
                if self._reply is not None and not self._reply.done():
                    self._reply.set_exception(LinkLostError("Tello state stopped"))
            was_connected = connected

    async def _keepalive_forever(self) -> None:
        """Something every `keepalive_s`, or the drone lands itself 15 s after the last."""
        while True:
            await asyncio.sleep(0.5)
            quiet = self._clock() - self._last_sent_s >= self.keepalive_s
            if quiet and not self._lock.locked() and self.is_connected:
                # A short wait: a safety command (stop, land) queues behind it for the lock.
                with contextlib.suppress(VehicleRejected, LinkLostError, TimeoutError):
                    await self._exchange("battery?", timeout_s=1.0, attempts=1)

    # --- sending ---------------------------------------------------------------------------

    def _send_text(self, text: str) -> None:
        if self._commands is None:
            raise LinkLostError("not connected to the Tello")
        self._commands.sendto(text.encode("ascii"), self.address)
        self._last_sent_s = self._clock()

    async def _exchange(
        self, text: str, *, timeout_s: float | None = None, attempts: int | None = None
    ) -> str:
        """Send one answered command and return its reply (`ok`, a value); `error` raises
        TelloRejected, silence TelloTimeout. Only idempotent commands are sent twice."""
        timeout = self.reply_timeout_s if timeout_s is None else timeout_s
        tries = attempts or (self.attempts if text in RETRIED or text.endswith("?") else 1)
        loop = asyncio.get_running_loop()
        async with self._lock:
            self._reply_is_read = text.endswith("?")
            for _ in range(tries):
                self._reply = loop.create_future()
                self._send_text(text)
                self._counts["commands_sent"] += 1
                try:
                    reply = await asyncio.wait_for(asyncio.shield(self._reply), timeout)
                except TimeoutError:
                    continue
                finally:
                    pending, self._reply = self._reply, None
                    if pending is not None and not pending.done():
                        pending.cancel()
                if reply.startswith("error") or (not text.endswith("?") and reply != "ok"):
                    self._counts["commands_rejected"] += 1
                    raise TelloRejected(text, reply)
                self._counts["commands_acked"] += 1
                return reply
        self._counts["command_timeouts"] += 1
        raise TelloTimeout(text, tries, timeout)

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
            await self._exchange("takeoff", timeout_s=limit, attempts=1)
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
            await self._exchange(f"up {min(500, climb_cm)}", timeout_s=limit, attempts=1)
        elif climb_cm <= -20:
            await self._exchange(f"down {min(500, -climb_cm)}", timeout_s=limit, attempts=1)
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
        self._send_text("rc {} {} {} {}".format(*sticks))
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
                await self._exchange("stop")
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
                await self._exchange("land", timeout_s=self.takeoff_timeout_s, attempts=1)
                return
            except TelloRejected as error:
                log.warning("the Tello refused land (%s), attempt %d", error.reply, attempt)
                await asyncio.sleep(0.5)
            except (TelloTimeout, LinkLostError) as error:
                log.warning("no answer to land: %s (touchdown is read from the state)", error)
                return

    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        with contextlib.suppress(LinkLostError, OSError):
            self._send_text("stop" if mode is SafeMode.HOLD else "land")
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
        self._send_text("emergency")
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
