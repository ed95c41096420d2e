"""What a mission tells, through one sink: progress lines, failsafe transitions, operators'
commands and the setpoints sent.

The supervisor, the operator control and the runner each call `MissionEvents` once per event;
`EventFanOut` hands each on: every line to the listeners in the order they joined (the CLI's
progress line, the flight recording's /log, then the MQTT operators' P/event once that link
is up), and the records (transitions, operator commands, setpoints sent) to the flight
recorder, when there is one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from companion.safety.failsafe import Transition
from companion.types import VelocityCommand

if TYPE_CHECKING:
    from companion.recorder import FlightRecorder


class MissionEvents:
    """The sink's interface; this base tells nobody (a supervisor tested on its own)."""

    def announce(self, text: str) -> None:
        """A progress line (also logged by whoever calls it, where it says so)."""

    def transition(self, transition: Transition, text: str) -> None:
        """A failsafe transition, announced as `text`."""

    def operator_command(self, command: str, source: str, outcome: str, reason: str) -> None:
        """An operator's command (not a status request) and how it was answered."""

    def command_sent(self, command: VelocityCommand) -> None:
        """A setpoint the supervisor let through to the stream."""


class EventFanOut(MissionEvents):
    """One flight's `MissionEvents`: lines to `listeners` (`listen` adds one), records to
    `recorder` (whose /log is then the second listener)."""

    def __init__(
        self, progress: Callable[[str], None], *, recorder: FlightRecorder | None = None
    ) -> None:
        self.recorder = recorder
        self.listeners: list[Callable[[str], None]] = [progress]
        if recorder is not None:
            self.listeners.append(recorder.log)

    def listen(self, listener: Callable[[str], None]) -> None:
        self.listeners.append(listener)

    def announce(self, text: str) -> None:
        for listener in self.listeners:
            listener(text)

    def transition(self, transition: Transition, text: str) -> None:
        self.announce(text)
        if self.recorder is not None:
            self.recorder.transition(transition)

    def operator_command(self, command: str, source: str, outcome: str, reason: str) -> None:
        self.announce(f"operator {command} from {source}: {outcome} ({reason})")
        if self.recorder is not None:
            self.recorder.operator(command, source, outcome, reason)

    def command_sent(self, command: VelocityCommand) -> None:
        if self.recorder is not None:
            self.recorder.command("sent", command)
