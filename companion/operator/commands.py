"""The operator's vocabulary, written once: the commands and the outcomes of an answer.

Every channel derives its own words from these: the MQTT schema's literals
(`companion.operator.schema`), `vlfly operator send`'s choices, and the MAVLink desk's table
of which MAVLink command means which operator command (`companion.operator.mavlink_desk`).
"""

from __future__ import annotations

import enum


class OperatorCommand(enum.StrEnum):
    PAUSE = "pause"  # hover in the companion's mode and keep control, until resumed
    RESUME = "resume"  # end an operator's pause: the navigator flies again
    ABORT = "abort"  # end the mission as a first SIGINT does (hover, then safety.stop.action)
    LAND = "land"  # hand to the autopilot's land now
    STATUS = "status"  # what the mission is doing


class Outcome(enum.StrEnum):
    ACCEPTED = "accepted"  # done (a pause: hovering; in take-off, once the climb ends)
    IN_PROGRESS = "in_progress"  # started; the mission ends when the autopilot has landed/held
    REJECTED = "rejected"  # refused, with the reason


#: The goal confirmation before take-off (MQTT only, answered by `goal_confirm`; refused in
#: flight): not a command to a flying mission, so not an `OperatorCommand`.
CONFIRM = "confirm"

#: What an operator may publish on P/command, in the schema's order.
MQTT_COMMANDS: tuple[str, ...] = (*(str(c) for c in OperatorCommand), CONFIRM)
#: What a reply's `outcome` may say.
OUTCOMES: tuple[str, ...] = tuple(str(o) for o in Outcome)
