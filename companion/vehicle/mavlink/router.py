"""Routing each message from the autopilot's address to the part that reads it.

Commands addressed to the companion go to the inbound server; anything from another system or
component is dropped and counted; nothing counts before the autopilot's own heartbeat; ACKs go
to the command client (or, a GCS's, to the mode arbiter), parameter values to the command
client, and the rest to the telemetry decoder. Runs on the event loop's thread.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.types import PositionNed
from companion.vehicle.base import TelemetryHub
from companion.vehicle.mavlink.commands import CommandClient
from companion.vehicle.mavlink.connection import MavlinkConnection
from companion.vehicle.mavlink.decoder import TelemetryDecoder
from companion.vehicle.mavlink.identity import AutopilotIdentity
from companion.vehicle.mavlink.inbound import InboundServer
from companion.vehicle.mavlink.modes import ModeArbiter
from companion.vehicle.mavlink.transport import Address


class MessageRouter:
    """The connection's message handler for one `MavlinkVehicle`; counts into `counts`."""

    def __init__(
        self,
        *,
        companion_id: tuple[int, int],
        counts: dict[str, int],
        hub: TelemetryHub,
        link: MavlinkConnection,
        identity: AutopilotIdentity,
        inbound: InboundServer,
        commands: CommandClient,
        decoder: TelemetryDecoder,
        modes: ModeArbiter,
        home: Callable[[], PositionNed | None],
        send_heartbeat: Callable[[], None],
    ) -> None:
        self.companion_id = companion_id
        self._counts = counts
        self._hub = hub
        self._link = link
        self._identity = identity
        self._inbound = inbound
        self._commands = commands
        self._decoder = decoder
        self._modes = modes
        self._home = home
        self._send_heartbeat = send_heartbeat

    def on_message(self, msg: Any, now_s: float, address: Address | None) -> bool:
        """Route one message from the peer's address; False when it was dropped (and counted)."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if (msg.target_system, msg.target_component) == self.companion_id:
                return self._inbound.on_command(msg, kind == "COMMAND_INT", now_s)
        if not self._identity.is_from(msg):
            self._counts["foreign_messages"] += 1
            return False
        self._counts["messages_received"] += 1
        before = self._counts["invalid_values"]
        try:
            if kind == "HEARTBEAT":
                self._on_heartbeat(msg, now_s, address)
            elif not self._identity.ok:
                pass  # nothing counts before the autopilot's own heartbeat
            elif kind == "COMMAND_ACK":
                self._on_command_ack(msg)
            elif kind == "PARAM_VALUE":
                self._commands.on_param_value(msg)
            else:
                t = self._decoder.decode(self._hub.latest, msg, now_s, self._home())
                if t is not None:
                    self._hub.publish(t)
        except (AttributeError, TypeError, ValueError, OverflowError):
            self._counts["invalid_values"] += 1  # decodable but nonsensical
        return self._counts["invalid_values"] == before

    def _on_heartbeat(self, msg: Any, now_s: float, address: Address | None) -> None:
        first = self._identity.on_heartbeat(msg)
        if first is None:
            return  # not the flavour the profile names: the connect fails
        if first and self._link.is_open:
            self._link.pin(address)
            # Answer at once: PX4 makes the first UDP sender its partner for good.
            self._send_heartbeat()
        t = self._hub.latest
        new = self._decoder.heartbeat(t, msg, now_s, self._home())
        if t.armed and not new.armed:
            self._modes.flight_ended()  # disarmed: takeover watch ends with the flight
        self._hub.publish(new)
        self._modes.on_heartbeat_mode(new.custom_mode, now_s)
        self._identity.resolve(None)

    def _on_command_ack(self, msg: Any) -> None:
        if self._commands.addressed_to_us(msg):
            self._commands.on_ack(msg)
            return
        self._counts["foreign_messages"] += 1
        if self._modes.on_foreign_ack(msg, self._hub.latest.mode):
            self._commands.request_heartbeat()
