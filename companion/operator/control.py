"""What an operator may ask of a flying mission, whatever the channel (GCS, MQTT, RC sticks).

One place decides whether a pause, resume, abort, land or status request is accepted, so that a
GCS and an MQTT dashboard always get the same answer for the same state. The decision only
posts or holds a trigger on the `SafetySupervisor`, which decides what it changes at once (a
tick of its own, whose setpoint the stream sends between two ticks), so an operator's command
passes the same gate as every other reason to stop, and the answer's `status` is the state
after the command's transition (PAUSED for a pause), not the one before it.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from companion.events import MissionEvents
from companion.operator.commands import OperatorCommand, Outcome
from companion.safety.failsafe import State, Trigger
from companion.safety.supervisor import SafetySupervisor
from companion.safety.supervisor_report import Phase, SupervisorStatus

log = logging.getLogger(__name__)

__all__ = ["OperatorCommand", "OperatorControl", "OperatorReply", "Outcome"]


@dataclass(frozen=True)
class OperatorReply:
    command: str
    outcome: Outcome
    reason: str
    status: dict[str, Any] = field(default_factory=dict)

    @property
    def accepted(self) -> bool:
        return self.outcome is not Outcome.REJECTED


class OperatorControl:
    """Applies operator commands to one mission's supervisor; counts what it was asked.

    Each rule reads one `SupervisorStatus` (the state before the command) and, when it asks
    the supervisor for something, answers with the status the supervisor returns (the state
    after it)."""

    def __init__(self, supervisor: SafetySupervisor, events: MissionEvents) -> None:
        self.supervisor = supervisor
        self.events = events  # every command and answer is told and goes on the record
        self.counts: Counter[str] = Counter()  # "<command>:<outcome>", plus refusals by reason

    def handle(self, command: OperatorCommand, source: str) -> OperatorReply:
        """Decide and apply `command` from `source` (names the sender in logs and reasons).
        The reply's `status` is the state after the supervisor has decided the command's
        transition (`SafetySupervisor.decide_now`): the state the command led to."""
        handler = {
            OperatorCommand.PAUSE: self._pause,
            OperatorCommand.RESUME: self._resume,
            OperatorCommand.ABORT: self._abort,
            OperatorCommand.LAND: self._land,
            OperatorCommand.STATUS: self._status,
        }[command]
        outcome, reason, after = handler(self.supervisor.status(), source)
        self.counts[f"{command}:{outcome}"] += 1
        level = logging.INFO if outcome is not Outcome.REJECTED else logging.WARNING
        log.log(level, "operator %s from %s: %s (%s)", command, source, outcome, reason)
        if command is not OperatorCommand.STATUS:
            self.events.operator_command(str(command), source, str(outcome), reason)
        return OperatorReply(str(command), outcome, reason, status_fields(after))

    def status(self) -> dict[str, Any]:
        return status_fields(self.supervisor.status())

    # --- the rules: each gets the status before, returns the answer and the status after ---

    @staticmethod
    def _over(st: SupervisorStatus) -> str | None:
        """Why nothing can be changed any more, or None."""
        if st.state is State.OPERATOR:
            return f"a pilot has the vehicle ({st.reason})"
        if st.over or st.state is State.DONE:
            return "the mission is over"
        if st.handed_over:
            return f"handed to the autopilot ({st.action.name.lower()}: {st.reason})"
        return None

    def _pause(self, st: SupervisorStatus, source: str) -> _Answer:
        if (why := self._over(st)) is not None:
            return Outcome.REJECTED, why, st
        if st.is_ending:
            ending = ", ".join(sorted(str(t) for t in st.conditions if t in st.posted))
            return Outcome.REJECTED, f"the mission is being ended ({ending or 'posted'})", st
        if st.phase is Phase.PREFLIGHT:
            why = "not airborne: nothing to pause (abort cancels the mission)"
            return Outcome.REJECTED, why, st
        if Trigger.PAUSE in st.held:
            return Outcome.ACCEPTED, "already paused", st
        after = self.supervisor.hold_condition(Trigger.PAUSE, f"paused by {source}")
        if st.phase is Phase.TAKEOFF:
            return Outcome.ACCEPTED, "paused: hovers once the take-off ends", after
        return Outcome.ACCEPTED, "paused: hovering", after

    def _resume(self, st: SupervisorStatus, source: str) -> _Answer:
        if (why := self._over(st)) is not None:
            return Outcome.REJECTED, why, st
        if Trigger.PAUSE not in st.held:
            return Outcome.REJECTED, f"not paused (state {st.state})", st
        after = self.supervisor.release_condition(Trigger.PAUSE)
        others = {t: r for t, r in after.conditions.items() if t is not Trigger.PAUSE}
        if others:
            held = "; ".join(f"{t}: {r}" for t, r in others.items())
            return Outcome.ACCEPTED, f"resumed; still held by {held}", after
        return Outcome.ACCEPTED, "resumed", after

    def _end(self, st: SupervisorStatus, trigger: Trigger, source: str, verb: str) -> _Answer:
        if (why := self._over(st)) is not None:
            return Outcome.REJECTED, why, st
        if self.supervisor.post_event(trigger, f"{verb} by {source}") is None:
            return Outcome.IN_PROGRESS, f"already {verb}ing", st
        # The end's own hover replaces the pause.
        after = self.supervisor.release_condition(Trigger.PAUSE)
        return Outcome.IN_PROGRESS, f"{verb}ing", after

    def _abort(self, st: SupervisorStatus, source: str) -> _Answer:
        return self._end(st, Trigger.ABORT, source, "abort")

    def _land(self, st: SupervisorStatus, source: str) -> _Answer:
        return self._end(st, Trigger.OPERATOR_LAND, source, "land")

    def _status(self, st: SupervisorStatus, source: str) -> _Answer:
        s = status_fields(st)
        text = f"{s['state']} {s['action']} phase {s['phase']}"
        if s["trigger"]:
            text += f" [{s['trigger']}: {s['reason']}]"
        return Outcome.ACCEPTED, text, st


_Answer = tuple[Outcome, str, SupervisorStatus]


def status_fields(st: SupervisorStatus) -> dict[str, Any]:
    """A status as an operator's answer (and the MQTT telemetry) carries it."""
    return {
        "state": str(st.state),
        "action": st.action.name,
        "trigger": None if st.trigger is None else str(st.trigger),
        "reason": st.reason,
        "phase": str(st.phase),
        "paused": Trigger.PAUSE in st.held,
        "over": st.is_over,
    }
