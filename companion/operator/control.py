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

from companion.operator.commands import OperatorCommand, Outcome
from companion.safety.failsafe import State, Trigger
from companion.safety.supervisor import SafetySupervisor
from companion.safety.supervisor_report import Phase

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
    """Applies operator commands to one mission's supervisor; counts what it was asked."""

    def __init__(self, supervisor: SafetySupervisor) -> None:
        self.supervisor = supervisor
        self.recorder = supervisor.recorder  # every command and answer goes on the record
        self.counts: Counter[str] = Counter()  # "<command>:<outcome>", plus refusals by reason

    def handle(self, command: OperatorCommand, source: str) -> OperatorReply:
        """Decide and apply `command` from `source` (names the sender in logs and reasons).
        The reply's `status` is read after the supervisor has decided the command's transition
        (`SafetySupervisor.decide_now`): the state the command led to."""
        handler = {
            OperatorCommand.PAUSE: self._pause,
            OperatorCommand.RESUME: self._resume,
            OperatorCommand.ABORT: self._abort,
            OperatorCommand.LAND: self._land,
            OperatorCommand.STATUS: self._status,
        }[command]
        outcome, reason = handler(source)
        self.counts[f"{command}:{outcome}"] += 1
        level = logging.INFO if outcome is not Outcome.REJECTED else logging.WARNING
        log.log(level, "operator %s from %s: %s (%s)", command, source, outcome, reason)
        if command is not OperatorCommand.STATUS:
            self.supervisor.announce(f"operator {command} from {source}: {outcome} ({reason})")
            if self.recorder is not None:
                self.recorder.operator(str(command), source, str(outcome), reason)
        return OperatorReply(str(command), outcome, reason, self.status())

    def status(self) -> dict[str, Any]:
        sup = self.supervisor
        fs = sup.failsafe
        return {
            "state": str(fs.state),
            "action": fs.action.name,
            "trigger": None if fs.trigger is None else str(fs.trigger),
            "reason": fs.reason,
            "phase": str(sup.phase),
            "paused": sup.is_held(Trigger.PAUSE),
            "over": sup.is_over,
        }

    # --- the rules ------------------------------------------------------------------------

    def _over(self) -> str | None:
        """Why nothing can be changed any more, or None."""
        sup = self.supervisor
        fs = sup.failsafe
        if fs.state is State.OPERATOR:
            return f"a pilot has the vehicle ({fs.reason})"
        if sup.final.is_set() or fs.state is State.DONE:
            return "the mission is over"
        if fs.is_final:
            return f"handed to the autopilot ({fs.action.name.lower()}: {fs.reason})"
        return None

    def _pause(self, source: str) -> tuple[Outcome, str]:
        sup = self.supervisor
        if (why := self._over()) is not None:
            return Outcome.REJECTED, why
        if sup.is_ending:
            ending = ", ".join(sorted(str(t) for t in sup.conditions if sup.is_posted(t)))
            return Outcome.REJECTED, f"the mission is being ended ({ending or 'posted'})"
        if sup.phase is Phase.PREFLIGHT:
            return Outcome.REJECTED, "not airborne: nothing to pause (abort cancels the mission)"
        if sup.is_held(Trigger.PAUSE):
            return Outcome.ACCEPTED, "already paused"
        sup.hold_condition(Trigger.PAUSE, f"paused by {source}")
        if sup.phase is Phase.TAKEOFF:
            return Outcome.ACCEPTED, "paused: hovers once the take-off ends"
        return Outcome.ACCEPTED, "paused: hovering"

    def _resume(self, source: str) -> tuple[Outcome, str]:
        sup = self.supervisor
        if (why := self._over()) is not None:
            return Outcome.REJECTED, why
        if not sup.release_condition(Trigger.PAUSE):
            return Outcome.REJECTED, f"not paused (state {sup.failsafe.state})"
        others = {t: r for t, r in sup.conditions.items() if t is not Trigger.PAUSE}
        if others:
            held = "; ".join(f"{t}: {r}" for t, r in others.items())
            return Outcome.ACCEPTED, f"resumed; still held by {held}"
        return Outcome.ACCEPTED, "resumed"

    def _end(self, trigger: Trigger, source: str, verb: str) -> tuple[Outcome, str]:
        sup = self.supervisor
        if (why := self._over()) is not None:
            return Outcome.REJECTED, why
        if not sup.post_event(trigger, f"{verb} by {source}"):
            return Outcome.IN_PROGRESS, f"already {verb}ing"
        sup.release_condition(Trigger.PAUSE)  # the end's own hover replaces the pause
        return Outcome.IN_PROGRESS, f"{verb}ing"

    def _abort(self, source: str) -> tuple[Outcome, str]:
        return self._end(Trigger.ABORT, source, "abort")

    def _land(self, source: str) -> tuple[Outcome, str]:
        return self._end(Trigger.OPERATOR_LAND, source, "land")

    def _status(self, source: str) -> tuple[Outcome, str]:
        s = self.status()
        text = f"{s['state']} {s['action']} phase {s['phase']}"
        if s["trigger"]:
            text += f" [{s['trigger']}: {s['reason']}]"
        return Outcome.ACCEPTED, text
