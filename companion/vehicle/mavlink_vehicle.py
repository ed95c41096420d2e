"""`Vehicle` over MAVLink (pymavlink), for PX4 and ArduCopter.

Shape: pymavlink sockets are blocking-style objects, so one dedicated reader thread calls
`recv_match` and hands every decoded message to the event loop with `call_soon_threadsafe`;
everything else (telemetry cache, command/ACK matching, takeover detection, heartbeats, the link
watchdog) runs on the loop, so no state is shared between threads except pymavlink's socket,
which tolerates one reader thread and one writer thread.

Per-autopilot facts live in `flavours.py`, wire encodings in `mavlink_codec.py`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, replace
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import ConfigError, LinkLostError, OperatorTookOver, VehicleRejected
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from companion.vehicle import mavlink_codec as codec
from companion.vehicle.base import CommandTimeout, ModeChange, Vehicle, VehicleCounters
from companion.vehicle.flavours import AUTOPILOT_NAMES, CommandLong, Flavour, flavour_for

ONBOARD_COMPONENT_ID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
_IN_AIR_STATES = {
    mavlink2.MAV_LANDED_STATE_IN_AIR,
    mavlink2.MAV_LANDED_STATE_TAKEOFF,
    mavlink2.MAV_LANDED_STATE_LANDING,
}
_NOT_AUTOPILOT_TYPES = {
    mavlink2.MAV_TYPE_GCS,
    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink2.MAV_TYPE_GIMBAL,
    mavlink2.MAV_TYPE_ADSB,
    mavlink2.MAV_TYPE_CAMERA,
}
_STATUS_TEXTS_KEPT = 20
_FLAVOUR_OF_AUTOPILOT = {
    mavlink2.MAV_AUTOPILOT_PX4: "px4",
    mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
}


class MavlinkVehicle(Vehicle):
    """A PX4 or ArduCopter vehicle reached through a pymavlink URL.

    url: `udpin:0.0.0.0:14540` (PX4 SITL offboard port), `udpout:host:port`, `udp:...`,
    `tcp:127.0.0.1:5760` (ArduCopter SITL), or a serial device `/dev/ttyACM0` (with `baud`).
    system_id: our MAVLink system id; None adopts the vehicle's once its heartbeat is heard
    (until then heartbeats go out as system 1).
    """

    def __init__(
        self,
        url: str,
        flavour: str = "px4",
        *,
        system_id: int | None = None,
        component_id: int = ONBOARD_COMPONENT_ID,
        baud: int = 57600,
        heartbeat_period_s: float = 1.0,
        link_timeout_s: float = 4.0,
        command_timeout_s: float = 1.0,
        command_attempts: int = 4,
        prestream_s: float = 1.0,
        takeoff_tolerance_m: float = 0.3,
        ardupilot_hold: str = "LOITER",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self.url = url
        self.flavour: Flavour = flavour_for(flavour, ardupilot_hold=ardupilot_hold)
        self._fixed_system_id = system_id
        self._component_id = component_id
        self._baud = baud
        self._heartbeat_period_s = heartbeat_period_s
        self._link_timeout_s = link_timeout_s
        self._command_timeout_s = command_timeout_s
        self._command_attempts = command_attempts
        self._prestream_s = prestream_s
        self._takeoff_tolerance_m = takeoff_tolerance_m
        self._clock = clock
        self._boot_s = clock()

        self._conn: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader: threading.Thread | None = None
        self._stop_reader = threading.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self._identified: asyncio.Future[None] | None = None

        self._target_system: int | None = None
        self._target_component: int | None = None
        self._have_landed_state = False
        self._last_custom_mode: int | None = None
        self._has_control = False  # companion requested and got OFFBOARD / GUIDED
        self._pending_modes: set[int] = set()  # modes the companion asked for, not yet seen
        self._last_setpoint_s = -math.inf
        self._stream_start_s = math.inf
        self._prestreamed = asyncio.Event()  # setpoints have flowed for prestream_s
        self._command_lock = asyncio.Lock()
        self._pending_ack: tuple[int, asyncio.Future[int]] | None = None
        self._ack_in_progress = False
        self._pending_param: tuple[str, asyncio.Future[float]] | None = None
        self._counts: dict[str, int] = asdict(VehicleCounters())

    # --- lifecycle -------------------------------------------------------------------------

    async def connect(self, timeout_s: float = 30) -> None:
        if self._conn is not None:
            raise RuntimeError("MavlinkVehicle is already connected; it is not reentrant")
        self._loop = asyncio.get_running_loop()
        self._identified = self._loop.create_future()
        # Opening TCP/serial blocks (pymavlink retries a refused TCP connect), so not on the loop.
        self._conn = await asyncio.to_thread(self._open)
        self._stop_reader.clear()
        self._reader = threading.Thread(target=self._read_forever, name="mavlink-reader")
        self._reader.daemon = True  # never keep the interpreter alive; close() joins it
        self._reader.start()
        self._tasks = [
            asyncio.create_task(self._heartbeat_forever(), name="mavlink-heartbeat"),
            asyncio.create_task(self._watch_link_forever(), name="mavlink-link-watchdog"),
        ]
        try:
            await asyncio.wait_for(asyncio.shield(self._identified), timeout_s)
        except TimeoutError:
            await self.close()
            raise LinkLostError(
                f"no {self.flavour.name} autopilot heartbeat on {self.url} within {timeout_s} s"
            ) from None
        except BaseException:
            await self.close()
            raise

    def _open(self) -> Any:
        conn = mavutil.mavlink_connection(
            self.url,
            baud=self._baud,
            source_system=self._fixed_system_id or 1,
            source_component=self._component_id,
            retries=1,
            # TCP: let pymavlink reconnect after EOF (else its reader spins on a dead socket).
            autoreconnect=self.url.startswith("tcp:"),
        )
        # MAVLink 2 from the first byte, without pymavlink's global MAVLINK20 environment switch:
        # a v2 parser (it also reads v1 frames) on this connection only.
        conn.mav = mavlink2.MAVLink(
            conn, srcSystem=self._fixed_system_id or 1, srcComponent=self._component_id
        )
        conn.mav.robust_parsing = True
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        conn.first_byte = False
        return conn

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        self._stop_reader.set()
        if self._reader is not None:
            await asyncio.to_thread(self._reader.join, 2.0)
            self._reader = None
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None
        self._fail_pending(LinkLostError("vehicle connection closed"))
        if self._hub.latest.autopilot_connected:
            self._hub.update(autopilot_connected=False)
        self._has_control = False

    @property
    def is_connected(self) -> bool:
        return self._conn is not None and self._hub.latest.autopilot_connected

    @property
    def counters(self) -> VehicleCounters:
        return VehicleCounters(**self._counts)

    @property
    def in_companion_mode(self) -> bool:
        t = self._hub.latest
        return t.autopilot_connected and self.flavour.is_companion_mode(t.custom_mode)

    @property
    def target(self) -> tuple[int, int] | None:
        """(system id, component id) of the autopilot, once heard."""
        if self._target_system is None or self._target_component is None:
            return None
        return self._target_system, self._target_component

    # --- reader thread -> loop -------------------------------------------------------------

    def _read_forever(self) -> None:
        conn, loop, clock = self._conn, self._loop, self._clock
        assert loop is not None
        while not self._stop_reader.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=0.1)
            except Exception:  # socket errors, a failed TCP reconnect: count, keep reading
                if self._stop_reader.is_set():
                    return
                loop.call_soon_threadsafe(self._count, "read_errors")
                time.sleep(0.1)
                continue
            if msg is not None:
                try:
                    loop.call_soon_threadsafe(self._on_message, msg, clock())
                except RuntimeError:  # loop closed under us
                    return

    def _count(self, name: str, n: int = 1) -> None:
        self._counts[name] += n

    def _on_message(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._counts["bad_packets"] += 1
            return
        if kind.startswith("UNKNOWN"):
            self._counts["unknown_messages"] += 1
            return
        self._counts["messages_received"] += 1
        try:
            if kind == "HEARTBEAT":
                self._on_heartbeat(msg, now_s)
                return
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
                return  # GCS, cameras, our own echo: not telemetry of our vehicle
            handler = _HANDLERS.get(kind)
            if handler is not None:
                handler(self, msg, now_s)
        except (AttributeError, TypeError, ValueError):  # a decodable but nonsensical message
            self._counts["bad_packets"] += 1

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.target is None:
            if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or msg.type in _NOT_AUTOPILOT_TYPES:
                return
            if msg.autopilot != self.flavour.autopilot:
                heard = AUTOPILOT_NAMES.get(msg.autopilot, f"MAV_AUTOPILOT {msg.autopilot}")
                other = _FLAVOUR_OF_AUTOPILOT.get(msg.autopilot, "neither: unsupported")
                self._resolve_identified(
                    ConfigError(
                        f"vehicle flavour is {self.flavour.name!r} but the autopilot on "
                        f"{self.url} is {heard}; set the vehicle flavour to {other!r} "
                        "(allowed: 'px4', 'ardupilot')"
                    )
                )
                return
            self._target_system, self._target_component = src
            if self._fixed_system_id is None:
                self._conn.mav.srcSystem = src[0]  # same system id as the vehicle
        elif src != self.target:
            return
        armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        custom_mode = int(msg.custom_mode)
        mode = self.flavour.mode_name(custom_mode)
        t = self._hub.latest
        in_air = t.in_air if self._have_landed_state else self._guess_in_air(armed, t)
        self._hub.publish(
            replace(
                t,
                time_s=now_s,
                armed=armed,
                mode=mode,
                custom_mode=custom_mode,
                in_air=in_air,
                autopilot_connected=True,
                last_heartbeat_s=now_s,
            )
        )
        previous = self._last_custom_mode
        self._last_custom_mode = custom_mode
        if previous is not None and previous != custom_mode:
            self._on_mode_changed(previous, custom_mode, now_s)
        self._resolve_identified(None)

    def _on_mode_changed(self, previous: int, custom_mode: int, now_s: float) -> None:
        by_companion = custom_mode in self._pending_modes
        self._pending_modes.discard(custom_mode)
        new_name = self.flavour.mode_name(custom_mode)
        if (
            self._has_control
            and not by_companion
            and not self.flavour.is_companion_mode(custom_mode)
        ):
            # Pilot, GCS or an autopilot failsafe moved the vehicle: the companion lets go and
            # stays let go (only an explicit start_velocity_control() takes control again).
            self._has_control = False
            self._flag_takeover(new_name)
        self._notify_mode_change(
            ModeChange(
                old_mode=self.flavour.mode_name(previous),
                new_mode=new_name,
                custom_mode=custom_mode,
                by_companion=by_companion,
                time_s=now_s,
            )
        )

    def _resolve_identified(self, error: Exception | None) -> None:
        fut = self._identified
        if fut is None or fut.done():
            return
        if error is None:
            fut.set_result(None)
        else:
            fut.set_exception(error)

    @staticmethod
    def _guess_in_air(armed: bool, t: Telemetry) -> bool:
        # Without EXTENDED_SYS_STATE: armed and clearly above the home altitude.
        return armed and t.position_ned is not None and t.position_ned.down_m < -0.3

    def _on_local_position(self, msg: Any, now_s: float) -> None:
        t = self._hub.latest
        position = PositionNed(float(msg.x), float(msg.y), float(msg.z))
        t = replace(
            t,
            time_s=now_s,
            position_ned=position,
            velocity_ned=VelocityNed(float(msg.vx), float(msg.vy), float(msg.vz)),
        )
        if not self._have_landed_state:
            t = replace(t, in_air=self._guess_in_air(t.armed, t))
        self._hub.publish(t)

    def _on_attitude(self, msg: Any, now_s: float) -> None:
        attitude = Attitude(float(msg.roll), float(msg.pitch), float(msg.yaw))
        self._hub.update(time_s=now_s, attitude=attitude)

    def _on_extended_sys_state(self, msg: Any, now_s: float) -> None:
        self._have_landed_state = True
        self._hub.update(time_s=now_s, in_air=msg.landed_state in _IN_AIR_STATES)

    def _on_statustext(self, msg: Any, now_s: float) -> None:
        texts = (*self._hub.latest.status_texts, str(msg.text))[-_STATUS_TEXTS_KEPT:]
        self._hub.update(time_s=now_s, status_texts=texts)

    def _on_command_ack(self, msg: Any, now_s: float) -> None:
        pending = self._pending_ack
        if pending is None or pending[0] != msg.command or pending[1].done():
            return
        if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            self._ack_in_progress = True
            return
        pending[1].set_result(int(msg.result))

    def _on_param_value(self, msg: Any, now_s: float) -> None:
        pending = self._pending_param
        if pending is not None and msg.param_id == pending[0] and not pending[1].done():
            pending[1].set_result(float(msg.param_value))

    # --- background tasks ------------------------------------------------------------------

    async def _heartbeat_forever(self) -> None:
        period = self._heartbeat_period_s
        next_s = self._loop.time() if self._loop else 0.0
        while True:
            self._send(
                self._conn.mav.heartbeat_send,
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
            self._counts["heartbeats_sent"] += 1
            next_s += period
            await asyncio.sleep(max(0.0, next_s - asyncio.get_running_loop().time()))

    async def _watch_link_forever(self) -> None:
        while True:
            await asyncio.sleep(min(0.2, self._link_timeout_s / 4))
            t = self._hub.latest
            if t.autopilot_connected and self._clock() - t.last_heartbeat_s > self._link_timeout_s:
                self._counts["link_losses"] += 1
                self._hub.update(autopilot_connected=False)  # fails wait_until() waiters
                self._fail_pending(LinkLostError(f"no heartbeat from {self.url}"))

    def _fail_pending(self, error: Exception) -> None:
        for pending in (self._pending_ack, self._pending_param):
            if pending is not None and not pending[1].done():
                pending[1].set_exception(error)
        self._hub.fail_waiters(error)

    def _send(self, method: Callable[..., None], *args: Any) -> None:
        try:
            method(*args)
        except OSError:
            pass  # a send on a dead link is the watchdog's business, not the caller's

    def _require_target(self) -> tuple[int, int]:
        target = self.target
        if target is None or self._conn is None:
            raise LinkLostError("not connected to the autopilot")
        return target

    # --- command protocol ------------------------------------------------------------------

    async def command(self, cmd: CommandLong, *, timeout_s: float | None = None) -> None:
        """Send COMMAND_LONG until its COMMAND_ACK; raise unless the result is ACCEPTED.

        Each resend increments the confirmation field (MAVLink command protocol). An
        IN_PROGRESS ack stops the resends and extends the wait.
        """
        system, component = self._require_target()
        timeout = self._command_timeout_s if timeout_s is None else timeout_s
        async with self._command_lock:
            future: asyncio.Future[int] = asyncio.get_running_loop().create_future()
            self._pending_ack = (cmd.command, future)
            self._ack_in_progress = False
            try:
                attempt = 0
                while attempt < self._command_attempts:
                    if not self._ack_in_progress:
                        self._send(
                            self._conn.mav.command_long_send,
                            system,
                            component,
                            cmd.command,
                            attempt,
                            *cmd.params,
                        )
                        self._counts["commands_sent"] += 1
                        attempt += 1
                    try:
                        result = await asyncio.wait_for(asyncio.shield(future), timeout)
                        break
                    except TimeoutError:
                        continue
                else:
                    self._counts["command_timeouts"] += 1
                    raise CommandTimeout(cmd.command, attempt)
            finally:
                self._pending_ack = None
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            self._counts["commands_rejected"] += 1
            raise VehicleRejected(cmd.command, result, _result_name(result))
        self._counts["commands_acked"] += 1

    async def set_param(self, name: str, value: float) -> float:
        """PARAM_SET a float parameter and wait for the PARAM_VALUE echo; returns the value."""
        system, component = self._require_target()
        async with self._command_lock:
            future: asyncio.Future[float] = asyncio.get_running_loop().create_future()
            self._pending_param = (name, future)
            try:
                for _ in range(self._command_attempts):
                    self._send(
                        self._conn.mav.param_set_send,
                        system,
                        component,
                        name.encode(),
                        float(value),
                        mavlink2.MAV_PARAM_TYPE_REAL32,
                    )
                    self._counts["commands_sent"] += 1
                    try:
                        echoed = await asyncio.wait_for(
                            asyncio.shield(future), self._command_timeout_s
                        )
                        break
                    except TimeoutError:
                        continue
                else:
                    self._counts["command_timeouts"] += 1
                    raise CommandTimeout(mavlink2.MAVLINK_MSG_ID_PARAM_SET, self._command_attempts)
            finally:
                self._pending_param = None
        if not math.isclose(echoed, value, rel_tol=1e-5, abs_tol=1e-6):
            self._counts["commands_rejected"] += 1
            raise VehicleRejected(
                mavlink2.MAVLINK_MSG_ID_PARAM_SET,
                mavlink2.MAV_RESULT_DENIED,
                f"{name} set to {value} but the autopilot kept {echoed}",
            )
        self._counts["commands_acked"] += 1
        return echoed

    async def set_mode(self, custom_mode: int, *, confirm_timeout_s: float = 5.0) -> None:
        """Request a flight mode and wait until the heartbeat shows it."""
        self._pending_modes = {custom_mode}
        cmd = self.flavour.set_mode_command(custom_mode)
        await self.command(cmd)
        try:
            await self.wait_until(lambda t: t.custom_mode == custom_mode, confirm_timeout_s)
        except TimeoutError:
            raise VehicleRejected(
                cmd.command,
                mavlink2.MAV_RESULT_ACCEPTED,
                f"accepted, but the vehicle never showed {self.flavour.mode_name(custom_mode)}",
            ) from None

    async def _wait_or_takeover(
        self, predicate: Callable[[Telemetry], bool], timeout_s: float
    ) -> Telemetry:
        wait = asyncio.ensure_future(self.wait_until(predicate, timeout_s))
        takeover = asyncio.ensure_future(self._operator_took_over.wait())
        try:
            await asyncio.wait({wait, takeover}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            takeover.cancel()
            if not wait.done():
                wait.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await wait
        if not wait.done():
            raise OperatorTookOver(self._takeover_mode or "UNKNOWN")
        return wait.result()

    # --- Vehicle commands ------------------------------------------------------------------

    async def _retry_while_not_ready(
        self, attempt: Callable[[], Awaitable[object]], deadline_s: float
    ) -> None:
        """Retry a command the autopilot refuses as FAILED / TEMPORARILY_REJECTED (not ready)."""
        while True:
            try:
                await attempt()
                return
            except CommandTimeout:
                raise
            except VehicleRejected as error:
                retryable = error.result in (
                    mavlink2.MAV_RESULT_FAILED,
                    mavlink2.MAV_RESULT_TEMPORARILY_REJECTED,
                )
                if not retryable or self._clock() >= deadline_s:
                    reason = "; ".join(self.telemetry.status_texts[-2:])
                    raise VehicleRejected(error.command, error.result, reason) from None
                await asyncio.sleep(0.5)

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        """Arm, retrying while the autopilot says it is not ready yet (EKF / GPS warm-up).

        ArduCopter is put in GUIDED first (its documented companion sequence); a refusal that
        outlasts `ready_timeout_s` raises `VehicleRejected` with the autopilot's last reason.
        """
        deadline = self._clock() + ready_timeout_s
        if self.flavour.name == "ardupilot":
            guided = self.flavour.companion_mode()
            await self._retry_while_not_ready(lambda: self.set_mode(guided), deadline)
            self._has_control = True
        cmd = self.flavour.arm_command(True)
        await self._retry_while_not_ready(lambda: self.command(cmd), deadline)
        try:
            await self.wait_until(lambda t: t.armed, 5.0)
        except TimeoutError:
            raise VehicleRejected(
                cmd.command, mavlink2.MAV_RESULT_ACCEPTED, "accepted, but never showed armed"
            ) from None

    async def takeoff(self, altitude_m: float) -> None:
        param, cmd = self.flavour.takeoff_commands(altitude_m)
        if param is not None:
            await self.set_param(*param)
        if self.flavour.name == "ardupilot":
            # ArduCopter takes off only in GUIDED, which is also the companion's mode.
            await self.set_mode(self.flavour.companion_mode())
            self._has_control = True
        else:
            # PX4 goes AUTO.TAKEOFF, then AUTO.LOITER by itself at the altitude.
            self._pending_modes = {codec.PX4_TAKEOFF.custom_mode, codec.PX4_LOITER.custom_mode}
        await self.command(cmd)
        target_down_m = -(altitude_m - self._takeoff_tolerance_m)
        await self._wait_or_takeover(
            lambda t: t.position_ned is not None and t.position_ned.down_m <= target_down_m,
            30.0 + altitude_m / 0.5,
        )

    async def start_velocity_control(self) -> None:
        self._clear_takeover()
        mode = self.flavour.companion_mode()
        if self.in_companion_mode:
            self._has_control = True
            return
        filler = None
        if self.flavour.needs_prestream:
            filler = asyncio.create_task(self._prestream_forever(), name="mavlink-prestream")
        try:
            if filler is not None:
                await self._prestreamed.wait()
            await self.set_mode(mode)
            self._has_control = True
        finally:
            if filler is not None:
                filler.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await filler

    async def _prestream_forever(self) -> None:
        """Hover setpoints at 20 Hz, only while nobody else (a SetpointStreamer) is streaming."""
        while True:
            if self._clock() - self._last_setpoint_s > 0.075:
                await self.hover()
            await asyncio.sleep(0.05)

    async def send_velocity(self, command: VelocityCommand) -> None:
        if self._operator_took_over.is_set():
            raise OperatorTookOver(self._takeover_mode or "UNKNOWN")
        system, component = self._require_target()
        roll = pitch = None
        attitude = self._hub.latest.attitude
        if self.flavour.tilt_compensate and attitude is not None:
            roll, pitch = attitude.roll_rad, attitude.pitch_rad
        f = codec.velocity_setpoint_fields(
            command, self.flavour.velocity_frame, roll_rad=roll, pitch_rad=pitch
        )
        now = self._clock()
        self._send(
            self._conn.mav.set_position_target_local_ned_send,
            int((now - self._boot_s) * 1000) & 0xFFFFFFFF,
            system,
            component,
            f.coordinate_frame,
            f.type_mask,
            0.0,
            0.0,
            0.0,
            f.vx_m_s,
            f.vy_m_s,
            f.vz_m_s,
            0.0,
            0.0,
            0.0,
            0.0,
            f.yaw_rate_rad_s,
        )
        self._counts["setpoints_sent"] += 1
        if now - self._last_setpoint_s > 0.5:
            self._stream_start_s = now  # a new continuous stream begins (PX4 pre-stream rule)
            self._prestreamed.clear()
        elif now - self._stream_start_s >= self._prestream_s:
            self._prestreamed.set()
        self._last_setpoint_s = now

    async def hover(self) -> None:
        await self.send_velocity(VelocityCommand.hover(self._clock()))

    async def land(self) -> None:
        self._has_control = False
        cmd = self.flavour.land_command()
        self._pending_modes = {
            codec.PX4_LAND.custom_mode
            if self.flavour.name == "px4"
            else codec.ARDUCOPTER_MODES["LAND"]
        }
        await self.command(cmd)
        await self.wait_until(lambda t: not t.in_air, 120.0)
        with contextlib.suppress(TimeoutError):
            await self.wait_until(lambda t: not t.armed, 10.0)  # if the autopilot disarms

    async def hand_back(self) -> None:
        had_control, self._has_control = self._has_control, False
        if self._operator_took_over.is_set() or not self.is_connected:
            return  # the operator owns the vehicle now; nothing to hand back
        t = self._hub.latest
        if (had_control or self.in_companion_mode) and t.armed:
            await self.set_mode(self.flavour.hold_mode())


def _result_name(result: int) -> str:
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else ""


_HANDLERS: dict[str, Callable[[MavlinkVehicle, Any, float], None]] = {
    "LOCAL_POSITION_NED": MavlinkVehicle._on_local_position,
    "ATTITUDE": MavlinkVehicle._on_attitude,
    "EXTENDED_SYS_STATE": MavlinkVehicle._on_extended_sys_state,
    "STATUSTEXT": MavlinkVehicle._on_statustext,
    "COMMAND_ACK": MavlinkVehicle._on_command_ack,
    "PARAM_VALUE": MavlinkVehicle._on_param_value,
}
