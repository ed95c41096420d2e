"""GCS commands for the companion, in standard MAVLink a GCS already knows how to send.

| operator command | MAVLink command (to the companion's component, 191 by default) |
|---|---|
| pause  | MAV_CMD_DO_PAUSE_CONTINUE param1 0, or MAV_CMD_OVERRIDE_GOTO param1 0 (DO_HOLD) |
| resume | MAV_CMD_DO_PAUSE_CONTINUE param1 1, or MAV_CMD_OVERRIDE_GOTO param1 1 (DO_CONTINUE) |
| abort  | MAV_CMD_NAV_RETURN_TO_LAUNCH: end the mission the profile's way (`safety.stop`) |
| land   | MAV_CMD_NAV_LAND: the autopilot's land, now |
| status | MAV_CMD_REQUEST_MESSAGE param1 0 (HEARTBEAT): a heartbeat and a status STATUSTEXT |

Answers: ACCEPTED; DENIED with a STATUSTEXT saying why; IN_PROGRESS for abort and land, then a
second ACK (ACCEPTED once landed or in hold, FAILED otherwise); UNSUPPORTED for anything else.
An accepted command's STATUSTEXT names the state it led to ("VLFly pause: paused: hovering
(state PAUSED)"): the supervisor has decided the transition before the ACK goes out.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from companion.operator.commands import OperatorCommand, Outcome
from companion.operator.control import OperatorControl
from companion.vehicle.mavlink.inbound import InboundCommand, InboundReply

log = logging.getLogger(__name__)

#: Each operator command as the MAVLink commands that mean it: (command id, param1), where a
#: param1 of None means any. Keyed by the vocabulary, and checked to cover it.
MAVLINK_COMMANDS: dict[OperatorCommand, tuple[tuple[int, float | None], ...]] = {
    OperatorCommand.PAUSE: (
        (mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0),
        (mavlink.MAV_CMD_OVERRIDE_GOTO, 0.0),  # MAV_GOTO_DO_HOLD
    ),
    OperatorCommand.RESUME: (
        (mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0),
        (mavlink.MAV_CMD_OVERRIDE_GOTO, 1.0),  # MAV_GOTO_DO_CONTINUE
    ),
    OperatorCommand.ABORT: ((mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, None),),
    OperatorCommand.LAND: ((mavlink.MAV_CMD_NAV_LAND, None),),
    OperatorCommand.STATUS: (
        (mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_HEARTBEAT)),
    ),
}
assert set(MAVLINK_COMMANDS) == set(OperatorCommand), "a command without its MAVLink form"
#: A reply's outcome as the ACK's MAV_RESULT.
MAV_RESULT: dict[Outcome, int] = {
    Outcome.ACCEPTED: mavlink.MAV_RESULT_ACCEPTED,
    Outcome.IN_PROGRESS: mavlink.MAV_RESULT_IN_PROGRESS,
    Outcome.REJECTED: mavlink.MAV_RESULT_DENIED,
}
assert set(MAV_RESULT) == set(Outcome), "an outcome without its MAV_RESULT"

_MEANING = {form: c for c, forms in MAVLINK_COMMANDS.items() for form in forms}
# Commands whose param1 chooses pause or continue: another param1 is malformed.
_PAUSE_COMMANDS = {
    cmd for c in (OperatorCommand.PAUSE, OperatorCommand.RESUME) for cmd, _ in MAVLINK_COMMANDS[c]
}


def operator_command_for(inbound: InboundCommand) -> OperatorCommand | str:
    """The operator command a MAVLink command means, or why it means none (a str)."""
    cmd, p = inbound.command, inbound.params
    meaning = _MEANING.get((cmd, None)) or _MEANING.get((cmd, p[0]))
    if meaning is not None:
        return meaning
    if cmd in _PAUSE_COMMANDS:
        return f"param1 must be 0 (pause) or 1 (continue), got {p[0]!r}"
    return "unsupported"


class MavlinkCommandDesk:
    """The vehicle's `CommandHandler` for one mission: maps, decides, answers."""

    def __init__(
        self,
        control: OperatorControl,
        mission_over: asyncio.Event,
        ended_well: Callable[[], bool],  # landed or in hold, once mission_over is set
        send_heartbeat: Callable[[], None],
    ) -> None:
        self.control = control
        self.mission_over = mission_over
        self.ended_well = ended_well
        self.send_heartbeat = send_heartbeat
        self.unsupported = 0
        self.malformed = 0

    def __call__(self, inbound: InboundCommand) -> InboundReply:
        meaning = operator_command_for(inbound)
        if meaning == "unsupported":
            self.unsupported += 1
            return InboundReply(mavlink.MAV_RESULT_UNSUPPORTED)
        if not isinstance(meaning, OperatorCommand):
            self.malformed += 1
            text = f"VLFly refused command {inbound.command}: {meaning}"
            return InboundReply(mavlink.MAV_RESULT_DENIED, text, "warning")
        source = f"GCS {inbound.source[0]}/{inbound.source[1]}"
        reply = self.control.handle(meaning, source)
        result = MAV_RESULT[reply.outcome]
        if meaning is OperatorCommand.STATUS:
            self.send_heartbeat()
            return InboundReply(result, f"VLFly {reply.reason}"[:200])
        if reply.outcome is Outcome.REJECTED:
            return InboundReply(result, f"VLFly refused {meaning}: {reply.reason}", "warning")
        final = self._final_result() if reply.outcome is Outcome.IN_PROGRESS else None
        text = f"VLFly {meaning}: {reply.reason} (state {reply.status['state']})"
        return InboundReply(result, text, final_result=final)

    async def _final_result(self) -> int:
        await self.mission_over.wait()
        return mavlink.MAV_RESULT_ACCEPTED if self.ended_well() else mavlink.MAV_RESULT_FAILED
