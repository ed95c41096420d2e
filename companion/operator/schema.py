"""The MQTT operator link's payloads: commands in (validated), replies and telemetry out.

Topics, under the profile's `operator.mqtt.topic_prefix` (P):

| topic | direction | retained | payload |
|---|---|---|---|
| P/status | out | yes | {"online": bool, "time": unix s} (the broker's last will says offline) |
| P/telemetry | out | no | `telemetry_snapshot` at `telemetry_hz` |
| P/event | out | no | {"time", "text"}: every progress line and failsafe transition |
| P/goal | out | yes | the grounded goal: {"item", "probability", "image"} |
| P/command | in | no | `CommandMessage` |
| P/command/reply | out | no | `CommandReply`, one for every payload received, valid or not |
"""

from __future__ import annotations

import json
from collections import OrderedDict
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from companion.errors import CommandRejected as CommandRejected  # re-exported: its old home
from companion.operator.commands import MQTT_COMMANDS, OUTCOMES, Outcome

if TYPE_CHECKING:
    CommandName = str
    OutcomeName = str
else:  # the literals pydantic validates, derived from the vocabulary (`operator.commands`)
    CommandName = Literal[MQTT_COMMANDS]
    OutcomeName = Literal[OUTCOMES]

MAX_PAYLOAD_BYTES = 4096


class CommandMessage(BaseModel):
    """What an operator publishes on P/command."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")
    command: CommandName
    timestamp: float = Field(description="unix time the operator sent it (stale ones refused)")
    choice: int | None = Field(default=None, description="confirm: the candidate, 1-based; 0 no")


class CommandReply(BaseModel):
    id: str | None  # None: the payload had no readable id
    command: str | None
    outcome: OutcomeName
    reason: str
    status: dict[str, Any] = Field(default_factory=dict)
    time: float

    @classmethod
    def refusal(cls, rejected: CommandRejected, now_unix_s: float) -> CommandReply:
        return cls(
            id=rejected.id,
            command=rejected.command,
            outcome=str(Outcome.REJECTED),
            reason=rejected.text,
            time=now_unix_s,
        )


class CommandValidator:
    """Schema, size, age and duplicate checks; remembers the last `memory` ids."""

    def __init__(self, max_age_s: float, memory: int = 4096) -> None:
        self.max_age_s = max_age_s
        self.memory = memory
        self._seen: OrderedDict[str, None] = OrderedDict()

    def parse(self, payload: bytes, now_unix_s: float) -> CommandMessage:
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise CommandRejected("too_large", f"payload over {MAX_PAYLOAD_BYTES} bytes")
        try:
            data = json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
            raise CommandRejected("malformed", f"not JSON: {type(error).__name__}") from None
        id_ = data.get("id") if isinstance(data, dict) else None
        id_ = id_ if isinstance(id_, str) and len(id_) <= 64 else None
        command = data.get("command") if isinstance(data, dict) else None
        command = command if isinstance(command, str) and len(command) <= 32 else None
        try:
            message = CommandMessage.model_validate(data)
        except ValidationError as error:
            first = error.errors()[0]
            field = ".".join(str(p) for p in first["loc"]) or "(payload)"
            kind = "unknown_command" if field == "command" and command else "invalid"
            raise CommandRejected(kind, f"{field}: {first['msg']}", id_, command) from None
        age = now_unix_s - message.timestamp
        if not abs(age) <= self.max_age_s:  # also refuses NaN
            raise CommandRejected(
                "stale", f"timestamp {age:+.1f} s from now (max {self.max_age_s} s)", id_, command
            )
        if message.id in self._seen:
            raise CommandRejected("duplicate", f"id {message.id!r} seen before", id_, command)
        self._seen[message.id] = None
        while len(self._seen) > self.memory:
            self._seen.popitem(last=False)
        return message
