"""`Vehicle` over MAVLink (pymavlink's wire codec), for PX4 and ArduCopter: the facade.

It wires the parts and sequences the `Vehicle` verbs: `connection` (transport,
encoder, the reader thread), `identity` (whom to listen to), `decoder` (messages -> Telemetry,
pure), `commands` (COMMAND_LONG / ACK with retries, parameters), `modes` (take-over, the
take-off's end), `inbound` (a GCS's commands to the companion), `setpoints`, `statustext`,
and `router` (which part reads which message).

Only the autopilot the profile names (system id, component 1 by default) is listened to;
anything from another system, component or UDP address is dropped and counted, and on `udpin:`
the companion sends only to the address the autopilot's heartbeat came from. With a signing
key, MAVLink 2 signing is on both ways and unsigned, wrongly signed, replayed and MAVLink 1
packets are dropped and counted. Per-autopilot facts live in `flavours.py`, wire encodings in
`mavlink_codec.py`.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from contextlib import nullcontext
from typing import TYPE_CHECKING, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import LinkLostError, NotReadyError, VehicleRejected
from companion.types import PositionNed, Telemetry, VelocityCommand
from companion.vehicle import mavlink_codec as codec
from companion.vehicle.base import (
    CompanionHealth,
    SafeMode,
    Vehicle,
    VehicleCapabilities,
)
from companion.vehicle.flavours import (
    PX4_DEFAULT_ALT_RAD_M,
    CommandLong,
    Flavour,
    flavour_for,
)
from companion.vehicle.mavlink.commands import PARAM_READ_TIMEOUT_S, CommandClient
from companion.vehicle.mavlink.connection import MavlinkConnection
from companion.vehicle.mavlink.decoder import TelemetryDecoder, missing_for_flight
from companion.vehicle.mavlink.identity import AutopilotIdentity
from companion.vehicle.mavlink.inbound import CommandHandler, InboundServer
from companion.vehicle.mavlink.modes import ModeArbiter
from companion.vehicle.mavlink.router import MessageRouter
from companion.vehicle.mavlink.setpoints import SetpointSender
from companion.vehicle.mavlink.statustext import StatusTextChunker
from companion.vehicle.mavlink.transport import Address

if TYPE_CHECKING:
    from companion.vehicle.mavlink.config import MavlinkVehicleConfig


ONBOARD_COMPONENT_ID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191


class MavlinkVehicle(Vehicle):
    """A PX4 or ArduCopter vehicle reached through a pymavlink-style URL.

    url: `udpin:0.0.0.0:14540` (PX4 SITL offboard port), `udpout:host:port`, `udp:...`,
    `tcp:127.0.0.1:5760` (ArduCopter SITL), or a serial device `/dev/ttyACM0` (with `baud`).
    autopilot_system_id / autopilot_component_id: whom to listen to (MAVLink ids of the
    flight controller). companion_system_id: our own id (None: the autopilot's, as MAVLink
    recommends for an onboard computer); companion_component_id: ours (191).
    signing_key: 32 bytes turn MAVLink 2 signing on.
    """

    capabilities = VehicleCapabilities(gcs_commands=True)  # `on_command`, `send_heartbeat`

    def __init__(
        self,
        url: str,
        flavour: str = "px4",
        *,
        autopilot_system_id: int = 1,
        autopilot_component_id: int = 1,
        companion_system_id: int | None = None,
        companion_component_id: int = ONBOARD_COMPONENT_ID,
        baud: int = 57600,
        heartbeat_period_s: float = 1.0,
        link_timeout_s: float = 4.0,
        command_timeout_s: float = 1.0,
        command_attempts: int = 4,
        prestream_s: float = 1.0,
        takeoff_tolerance_m: float = 0.3,
        ardupilot_hold: str = "BRAKE",
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        request_telemetry: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self.url = url
        self.flavour: Flavour = flavour_for(flavour, ardupilot_hold=ardupilot_hold)
        self.autopilot_id = (autopilot_system_id, autopilot_component_id)
        self.companion_id = (companion_system_id or autopilot_system_id, companion_component_id)
        self._heartbeat_period_s = heartbeat_period_s
        self._link_timeout_s = link_timeout_s
        self._takeoff_tolerance_m = takeoff_tolerance_m
        self._request_telemetry = request_telemetry
        self._clock = clock

        self._link = MavlinkConnection(
            url,
            companion_id=self.companion_id,
            counts=self._counts,
            baud=baud,
            signing_key=signing_key,
            signing_link_id=signing_link_id,
            clock=clock,
        )
        self._commands = CommandClient(
            self._link,
            self._counts,
            target=self._require_target,
            autopilot_id=self.autopilot_id,
            timeout_s=command_timeout_s,
            attempts=command_attempts,
            clock=clock,
            status_texts=lambda: self.telemetry.status_texts,
        )
        self._modes = ModeArbiter(
            self.flavour,
            self._commands,
            wait_until=self.wait_until,
            took_over=self._operator_took_over,
            flag_takeover=self._flag_takeover,
            takeover_mode=lambda: self._takeover_mode,
            refuse=self._refuse_after_takeover,
            notify=self._notify_mode_change,
            hand_over_reason=lambda: self._hand_over_reason,
            clock=clock,
        )
        self._decoder = TelemetryDecoder(self.flavour)
        self._setpoints = SetpointSender(
            self._link,
            self._counts,
            velocity_frame=self.flavour.velocity_frame,
            prestream_s=prestream_s,
            clock=clock,
            boot_s=clock(),
        )
        self._statustext = StatusTextChunker()
        self._inbound = InboundServer(self._link.send, self.send_statustext, self._counts)

        self._identity = AutopilotIdentity(self.flavour, self.autopilot_id, url)
        self._router = MessageRouter(
            companion_id=self.companion_id,
            counts=self._counts,
            hub=self._hub,
            link=self._link,
            identity=self._identity,
            inbound=self._inbound,
            commands=self._commands,
            decoder=self._decoder,
            modes=self._modes,
            home=lambda: self.home,
            send_heartbeat=self._send_heartbeat,
        )
        self._tasks: list[asyncio.Task[None]] = []
        self._ground_position: PositionNed | None = None  # where the vehicle was armed
        self._health = CompanionHealth.STANDBY
        self.autopilot_params: dict[str, float] = {}  # what was read at connect
        self.takeoff_alt_rad_m = PX4_DEFAULT_ALT_RAD_M  # PX4 NAV_MC_ALT_RAD, read at connect
        self.telemetry_requests: dict[str, str] = {}  # message -> what the autopilot answered

    # --- lifecycle -------------------------------------------------------------------------

    @classmethod
    def from_config(cls, config: MavlinkVehicleConfig, *, stream_video: bool = False) -> Self:
        """The vehicle a `vehicle: {type: px4 | ardupilot}` section describes (its video, if
        any, is a separate camera: `stream_video` is the Tello's and is not used here)."""
        from companion.vehicle.signing import load_signing_key

        signing = config.signing
        return cls(
            config.connection,
            flavour=config.type,
            autopilot_system_id=config.autopilot_system_id,
            autopilot_component_id=config.autopilot_component_id,
            companion_system_id=config.companion_system_id,
            companion_component_id=config.companion_component_id,
            baud=config.baud,
            link_timeout_s=config.heartbeat_timeout_s,
            ardupilot_hold=config.ardupilot_hold,
            signing_key=None if signing is None else load_signing_key(signing.key_file),
            signing_link_id=0 if signing is None else signing.link_id,
        )

    async def connect(self, timeout_s: float = 30) -> None:
        if self._link.is_open:
            raise RuntimeError("MavlinkVehicle is already connected; it is not reentrant")
        identified = self._identity.start()
        await self._link.open(self._router.on_message)
        self._tasks = [
            asyncio.create_task(
                self._link.heartbeat_forever(self._heartbeat_period_s, lambda: self._health),
                name="mavlink-heartbeat",
            ),
            asyncio.create_task(self._watch_link_forever(), name="mavlink-link-watchdog"),
        ]
        try:
            await asyncio.wait_for(asyncio.shield(identified), timeout_s)
            if self._request_telemetry:
                await self.request_telemetry()
                await self.read_autopilot_params()
        except TimeoutError:
            await self.close()
            raise LinkLostError(
                self._identity.not_heard_message(timeout_s, self._counts["signature_rejected"])
            ) from None
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        tasks = (*self._tasks, *self._inbound.follow_ups)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        await self._link.close()
        self._fail_pending(LinkLostError("vehicle connection closed"))
        if self._hub.latest.autopilot_connected:
            self._hub.update(autopilot_connected=False)
        self._modes.flight_ended()

    @property
    def is_connected(self) -> bool:
        return self._link.is_open and self._hub.latest.autopilot_connected

    @property
    def in_companion_mode(self) -> bool:
        t = self._hub.latest
        return t.autopilot_connected and self.flavour.is_companion_mode(t.custom_mode)

    @property
    def target(self) -> tuple[int, int] | None:
        """(system id, component id) of the autopilot, once heard."""
        return self.autopilot_id if self._identity.ok else None

    @property
    def peer_address(self) -> Address | None:
        """The UDP address the companion sends to (None before the autopilot is heard)."""
        return self._link.peer

    @property
    def home(self) -> PositionNed | None:
        """Home in the local frame: where the vehicle armed (which is where both autopilots set
        their home), else before arming the autopilot's HOME_POSITION. Not HOME_POSITION in
        flight: PX4 moves its z then (seen on SIH: it swung by a metre during one take-off)."""
        return self._ground_position or self._hub.latest.home_ned

    # --- the link --------------------------------------------------------------------------

    def _send_heartbeat(self) -> None:
        self._link.send_heartbeat(self._health)

    async def _watch_link_forever(self) -> None:
        while True:
            await asyncio.sleep(min(0.2, self._link_timeout_s / 4))
            t = self._hub.latest
            if t.autopilot_connected and self._clock() - t.last_heartbeat_s > self._link_timeout_s:
                self._counts["link_losses"] += 1
                self._hub.update(autopilot_connected=False)  # fails wait_until() waiters
                self._fail_pending(LinkLostError(f"no heartbeat from {self.url}"))

    def _fail_pending(self, error: Exception) -> None:
        self._commands.fail_pending(error)
        self._hub.fail_waiters(error)

    def _require_target(self) -> tuple[int, int]:
        target = self.target
        if target is None or not self._link.is_open:
            raise LinkLostError("not connected to the autopilot")
        return target

    # --- commands and parameters (see commands.py) -------------------------------------------

    async def command(
        self, cmd: CommandLong, *, timeout_s: float | None = None, attempts: int | None = None
    ) -> None:
        """COMMAND_LONG until its COMMAND_ACK; VehicleRejected unless ACCEPTED."""
        await self._commands.command(cmd, timeout_s=timeout_s, attempts=attempts)

    async def set_param(self, name: str, value: float) -> float:
        """PARAM_SET a float parameter and wait for the PARAM_VALUE echo; returns the value."""
        return await self._commands.set_param(name, value)

    async def read_params(
        self, names: list[str], timeout_s: float = PARAM_READ_TIMEOUT_S
    ) -> dict[str, float]:
        """PARAM_REQUEST_READ each name; the values heard, by name."""
        return await self._commands.read_params(names, timeout_s)

    async def request_telemetry(self) -> dict[str, str]:
        """Ask for every stream the companion reads (answers kept in `telemetry_requests`)."""
        return await self._commands.request_telemetry(self.flavour, self.telemetry_requests)

    async def read_autopilot_params(self) -> dict[str, float]:
        """Read, once at connect, `autopilot_limits` (the supervisor caps its axis limits and
        sizes the fence with them) and PX4's NAV_MC_ALT_RAD; unanswered: the profile applies."""
        values, self.autopilot_limits, rad = await self._commands.read_autopilot_params(
            self.flavour
        )
        self.autopilot_params.update(values)
        if rad is not None:
            self.takeoff_alt_rad_m = rad
        return values

    async def wait_ready(self, timeout_s: float, *, max_age_s: float = 1.0) -> Telemetry:
        """Wait until the streams the companion flies on arrive (position, attitude) and the
        autopilot's estimator, if it reports one, says its position is usable. Raises
        NotReadyError naming what is missing, before anything arms."""

        def missing(t: Telemetry) -> list[str]:
            now = self._clock()
            return missing_for_flight(t, now, max_age_s, self._decoder.position_steady(now))

        try:
            return await self.wait_until(lambda t: not missing(t), timeout_s)
        except TimeoutError:
            pass
        answers = ", ".join(f"{k}: {v}" for k, v in self.telemetry_requests.items()) or "none"
        raise NotReadyError(
            f"the {self.flavour.name} autopilot on {self.url} is not ready to fly after "
            f"{timeout_s:.0f} s: no {' and no '.join(missing(self._hub.latest))} "
            f"(stream requests: {answers})"
        )

    async def set_mode(self, custom_mode: int, *, confirm_timeout_s: float = 5.0) -> None:
        """Request a flight mode and wait until the heartbeat shows it."""
        self._refuse_after_takeover()
        await self._modes.request(
            self.flavour.set_mode_command(custom_mode),
            custom_mode,
            confirm_timeout_s=confirm_timeout_s,
        )

    # --- Vehicle commands ------------------------------------------------------------------

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        """Arm, retrying while the autopilot says it is not ready yet (EKF / GPS warm-up).

        From here to disarm, any mode change the companion did not ask for is a takeover.
        ArduCopter is put in GUIDED first (its documented companion sequence); a refusal that
        outlasts `ready_timeout_s` raises `VehicleRejected` with the autopilot's last reason.
        """
        self._refuse_after_hand_over("arming")
        deadline = self._clock() + ready_timeout_s
        t = self._hub.latest
        self._ground_position = t.position_ned
        self._modes.commanding = True
        if self.flavour.name == "ardupilot":
            guided = self.flavour.companion_mode()
            await self._commands.retry_while_not_ready(lambda: self.set_mode(guided), deadline)
            self._modes.has_control = True
        cmd = self.flavour.arm_command(True)
        await self._commands.retry_while_not_ready(lambda: self.command(cmd), deadline)
        self._commands.request_heartbeat()  # armed shows now, not at the next 1 Hz heartbeat
        try:
            await self._modes.wait(lambda t: t.armed, 5.0)
        except TimeoutError:
            raise VehicleRejected.mavlink(
                cmd.command, mavlink2.MAV_RESULT_ACCEPTED, "accepted, but never showed armed"
            ) from None
        self._ground_position = self._hub.latest.position_ned or self._ground_position

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """Climb to `altitude_m` above home (not above the EKF origin).

        Done when the vehicle is within the take-off tolerance of the altitude in the
        take-off's own modes (ArduCopter GUIDED; PX4 AUTO.TAKEOFF, or AUTO.LOITER after PX4's own
        end: `modes.TakeoffEnd`). Any other mode is a take-over (OperatorTookOver), and a
        supervisor's hand-over during the climb ends the take-off with SafetyTrip: "high
        enough" never counts in the companion's own RTL or LAND.
        """
        self._refuse_after_hand_over("take-off")
        param, cmd = self.flavour.takeoff_commands(altitude_m)
        if param is not None:
            await self.set_param(*param)
        px4 = self.flavour.name == "px4"
        takeoff_mode = codec.PX4_TAKEOFF.custom_mode
        if not px4:
            # ArduCopter takes off only in GUIDED, which is also the companion's mode.
            self._refuse_after_hand_over("take-off")
            await self.set_mode(self.flavour.companion_mode())
            self._modes.has_control = True
        home = self.home
        home_down = home.down_m if home is not None else 0.0
        tolerance_m, alt_rad_m = self._takeoff_tolerance_m, self.takeoff_alt_rad_m
        done = self._modes.takeoff_end(px4, altitude_m, home_down, tolerance_m, alt_rad_m)
        limit_s = timeout_s if timeout_s is not None else 30.0 + altitude_m / 0.5
        if px4:
            self._modes.pending.add(takeoff_mode)
        try:
            self._refuse_after_hand_over("take-off")
            await self.command(cmd)
            await self._modes.wait(done, limit_s)
        except TimeoutError:
            t = self._hub.latest
            up = "?" if t.position_ned is None else f"{home_down - t.position_ned.down_m:.2f}"
            raise TimeoutError(
                f"take-off to {altitude_m} m not done in {limit_s:.0f} s (at {up} m, {t.mode})"
            ) from None
        finally:
            self._modes.pending.discard(takeoff_mode)

    async def start_velocity_control(self) -> None:
        """Enter OFFBOARD / GUIDED. Never after a take-over (the pilot's vehicle now) nor after
        the supervisor's hand-over (its decision is final)."""
        self._refuse_after_hand_over("the companion's mode")
        mode = self.flavour.companion_mode()
        if self.in_companion_mode:
            self._modes.has_control = True
            return
        prestream = self.flavour.needs_prestream
        async with self._setpoints.prestreaming(self.hover) if prestream else nullcontext():
            self._refuse_after_hand_over("the companion's mode")  # decided during the pre-stream
            await self.set_mode(mode)
            self._modes.has_control = True

    async def send_velocity(self, command: VelocityCommand) -> None:
        self._refuse_after_takeover()
        self._setpoints.send(self._require_target(), command)

    async def hover(self) -> None:
        await self.send_velocity(VelocityCommand.hover(self._clock()))

    async def enter_safe_mode(self, mode: SafeMode) -> None:
        self._refuse_after_takeover()
        await self._modes.enter_safe_mode(mode, self._hub.latest)

    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        self._modes.send_safe_mode_blind(mode, link_open=self._link.is_open)

    async def wait_landed(self, timeout_s: float) -> None:
        try:
            await self._modes.wait(lambda t: not t.in_air, timeout_s)
        except TimeoutError:
            raise TimeoutError(f"still in the air after {timeout_s:.0f} s") from None
        self._commands.request_heartbeat()
        with contextlib.suppress(TimeoutError):
            await self._modes.wait(lambda t: not t.armed, 10.0)  # if it disarms itself

    async def land(self) -> None:
        await self.enter_safe_mode(SafeMode.LAND)
        await self.wait_landed(120.0)

    async def disarm(self, timeout_s: float = 5.0) -> None:
        """Disarm on the ground (never forced: both autopilots refuse it in the air, which is
        what a stop decided before the climb wants); returns once the heartbeat shows it."""
        if not self._hub.latest.armed:
            return
        await self.command(self.flavour.arm_command(False))
        self._commands.request_heartbeat()
        try:
            await self.wait_until(lambda t: not t.armed, timeout_s)
        except TimeoutError:
            raise VehicleRejected.mavlink(
                mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                mavlink2.MAV_RESULT_ACCEPTED,
                "disarm accepted, but the vehicle still shows armed",
            ) from None

    async def hand_back(self) -> None:
        had_control, self._modes.has_control = self._modes.has_control, False
        if self._operator_took_over.is_set() or not self.is_connected:
            return  # the operator owns the vehicle now; nothing to hand back
        t = self._hub.latest
        if (had_control or self.in_companion_mode) and t.armed:
            await self.enter_safe_mode(SafeMode.HOLD)

    # --- what the companion says about itself, and commands addressed to it -----------------

    def send_statustext(self, severity: str, text: str) -> None:
        """STATUSTEXT, in 50-character chunks sharing one id when longer (MAVLink 2)."""
        for fields in self._statustext.frames(severity, text):
            self._link.send("statustext_send", *fields)

    def set_health(self, health: CompanionHealth) -> None:
        self._health = health

    def send_heartbeat(self) -> None:
        """One HEARTBEAT now (a GCS asked for it), besides the 1 Hz ones."""
        self._send_heartbeat()

    def on_command(self, handler: CommandHandler | None, allowed_systems: frozenset[int]) -> None:
        """Answer COMMAND_LONG / COMMAND_INT addressed to the companion's component from
        `allowed_systems` with `handler` (None: TEMPORARILY_REJECTED, no mission running)."""
        self._inbound.serve(handler, allowed_systems)
