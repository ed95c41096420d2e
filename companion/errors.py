"""The companion's few, meaningful error types.

The base `VlflyError`, `ConfigError` and `ModelUnavailable` live in `vlfly_common.errors`
(shared with `models/`, which imports nothing from `companion`) and are re-exported here."""

from __future__ import annotations

from typing import TYPE_CHECKING, Self

from vlfly_common.errors import ConfigError, ModelUnavailable, VlflyError

if TYPE_CHECKING:
    from companion.grounding import GroundingOutcome

__all__ = [
    "AmbiguousGoal",
    "CommandRejected",
    "CommandTimeout",
    "ConfigError",
    "LinkLostError",
    "ModelUnavailable",
    "NotReadyError",
    "OperatorTookOver",
    "RecordingError",
    "SafetyTrip",
    "VehicleRejected",
    "VlflyError",
]


class LinkLostError(VlflyError):
    """The autopilot (or camera) link is gone: no heartbeat / frame within the timeout."""


class VehicleRejected(VlflyError):
    """The vehicle did not do a command: `asked` is what was asked for, `reason` why it was
    refused (the vehicle's own words where it gave any).

    `command` and `result` are the MAVLink command (or message) id and MAV_RESULT when the
    refusal came over MAVLink (`VehicleRejected.mavlink`), None from backends without them
    (Tello, MAVSDK); `str(error)` is the message to show.
    """

    def __init__(
        self,
        asked: str,
        reason: str,
        *,
        message: str | None = None,
        command: int | None = None,
        result: int | None = None,
    ) -> None:
        self.asked = asked
        self.reason = reason
        self.command = command
        self.result = result
        super().__init__(message if message is not None else f"{asked} refused: {reason}")

    @classmethod
    def mavlink(cls, command: int, result: int, detail: str = "") -> Self:
        """A refusal in a COMMAND_ACK (or a PARAM_SET not taken) of MAVLink command `command`."""
        return cls(
            f"MAVLink command {command}",
            detail or f"MAV_RESULT {result}",
            message=f"command {command} rejected with MAV_RESULT {result}. {detail}".strip(),
            command=command,
            result=result,
        )


class CommandTimeout(VehicleRejected):
    """No acknowledgement for a MAVLink command after every retry.

    A subclass of VehicleRejected so that "the command did not happen" is one except clause;
    `result` is -1 because MAV_RESULT has no value for "no answer".
    """

    def __init__(self, command: int, attempts: int) -> None:
        reason = f"no acknowledgement after {attempts} attempts"
        super().__init__(
            f"MAVLink command {command}",
            reason,
            message=f"command {command} rejected with MAV_RESULT -1. {reason}",
            command=command,
            result=-1,
        )
        self.attempts = attempts


class NotReadyError(VlflyError):
    """The vehicle is connected but not ready to fly (no position, estimator not usable)."""


class OperatorTookOver(VlflyError):
    """A pilot or GCS changed the flight mode away from the companion's mode."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        super().__init__(f"operator took over: vehicle now in {mode}; companion stopped streaming")


class SafetyTrip(VlflyError):
    """The safety supervisor stopped the mission; carries the reason."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class AmbiguousGoal(VlflyError):
    """The grounding could not single out one goal; carries the outcome for the operator."""

    def __init__(self, outcome: GroundingOutcome, detail: str | None = None) -> None:
        self.outcome = outcome
        super().__init__(
            f"ambiguous goal for {outcome.instruction!r}: {outcome.ranking.reason}; "
            + (detail or "refusing to fly (set grounding.on_ambiguous: ask to choose)")
        )


class RecordingError(VlflyError):
    """Not a flight recording (or nothing in it could be read)."""


class CameraUnavailable(VlflyError):
    """The camera could not be opened (its port taken, its device missing)."""


class CommandRejected(VlflyError):
    """An operator payload that is not a command to act on; `kind` counts it, `text` says why."""

    def __init__(self, kind: str, text: str, id_: str | None = None, command: str | None = None):
        self.kind, self.text, self.id, self.command = kind, text, id_, command
        super().__init__(text)
