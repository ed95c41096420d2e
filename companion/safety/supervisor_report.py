"""What the safety supervisor keeps and tells: its phases, its counters, its status as an
operator sees it, the mission report's failsafe block, and what a failsafe transition says to
the GCS."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from companion.safety.failsafe import Action, State, Transition, Trigger
from companion.vehicle.base import CompanionHealth, SafeMode

#: The autopilot modes the hand-over actions give the vehicle to.
SAFE_MODE = {
    Action.HOLD: SafeMode.HOLD,
    Action.RETURN: SafeMode.RETURN,
    Action.LAND: SafeMode.LAND,
}


class Phase(enum.StrEnum):
    PREFLIGHT = "preflight"  # connected, not armed: a trigger here means "do not take off"
    TAKEOFF = "takeoff"  # arming and climbing: the autopilot flies, no setpoints
    MISSION = "mission"  # setpoints flow: the navigator's, or hovers


@dataclass
class SupervisorCounters:
    ticks: int = 0
    limited_ticks: int = 0  # the navigator's command was clipped (limits, band)
    fence_cuts: int = 0  # ... or cut to hover by the predictive fence
    refused_commands: int = 0  # NaN, inf, time stamps in the future
    hover_ticks: int = 0
    internal_errors: int = 0  # the supervisor's own tick raised (it then holds)


@dataclass(frozen=True)
class SupervisorStatus:
    """The supervisor's state at one moment, read-only (`SafetySupervisor.status`): what an
    operator's command is decided on, and what its answer reports. A snapshot: it does not
    follow the supervisor afterwards."""

    state: State  # the failsafe's
    action: Action
    trigger: Trigger | None
    reason: str
    phase: Phase
    conditions: Mapping[Trigger, str]  # found at the last tick (posted and held ones included)
    posted: frozenset[Trigger]  # latched events: arrival, stop, abort, land, error
    held: frozenset[Trigger]  # held by an operator until released (a pause)
    handed_over: bool  # the failsafe is final: a hand-over, the pilot, or done
    over: bool  # the mission has reached its final state (`SafetySupervisor.final`)

    @property
    def is_over(self) -> bool:
        """Nothing an operator sends can change the mission any more (or it is being ended)."""
        return self.over or self.handed_over

    @property
    def is_ending(self) -> bool:
        """An arrival, stop, abort, land or error was posted: the mission is on its way out."""
        return bool(self.posted)


@dataclass
class SupervisorReport:
    """What the supervisor did, for the mission report."""

    final_state: str
    end: str  # how the mission ended, in words (landed, in hold, operator, ...)
    deciding_trigger: str | None
    timeline: list[dict[str, Any]] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    closest_fence_margin_m: float | None = None
    hand_over_mode: str | None = None


@dataclass(frozen=True)
class TransitionNotice:
    """What a failsafe transition tells: the line, the companion's health, the severity."""

    text: str
    health: CompanionHealth
    severity: str  # a MAV_SEVERITY name without prefix


def transition_notice(transition: Transition) -> TransitionNotice:
    """A fault acting is CRITICAL health; an operator's pause is under control (ACTIVE); the
    pilot's vehicle or a finished mission is STANDBY. A hand-over is a critical text."""
    trigger = "" if transition.trigger is None else f" [{transition.trigger}]"
    text = f"{transition.state} {transition.action.name}{trigger}: {transition.reason}"
    health = CompanionHealth.ACTIVE
    if transition.action >= Action.HOVER:
        health = CompanionHealth.CRITICAL
    if transition.state is State.PAUSED:
        health = CompanionHealth.ACTIVE  # an operator's choice, under control: not a fault
    if transition.state in (State.OPERATOR, State.DONE):
        health = CompanionHealth.STANDBY
    severity = "info" if transition.action <= Action.NONE else "warning"
    if transition.action.hands_over:
        severity = "critical"
    return TransitionNotice(text, health, severity)
