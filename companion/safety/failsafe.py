"""The failsafe state machine: what the companion does, given what is wrong, and since when.

Pure: no clock, no I/O, no asyncio. The supervisor task calls `Failsafe.update` on its own timer
with the conditions its monitors found; tests step the clock and the conditions and assert the
action, as PX4's failsafe tests do (PX4-Autopilot `commander/failsafe/framework.h`). The rules:

- Actions are ordered (`Action`); of all active triggers the most severe wins, recomputed at
  every update.
- A trigger first hovers for its `delay_s`, then takes its own action. The delay is a charge
  that runs up while the condition holds and runs down (at `recovery_rate`, slower) while it
  does not, so a flapping condition escalates instead of restarting its delay each time.
- Where the companion cannot hover by setpoints (before or during take-off, while landing) a
  trigger acts at once.
- An action that hands the vehicle to the autopilot (hold, return, land) is final: the machine
  never goes back to NOMINAL by itself; only a more severe action may follow it.
- A flight mode nobody in the companion asked for (pilot, GCS, an autopilot failsafe) wins
  over everything: OPERATOR, in which the companion sends nothing, until `resume`.
- An operator's pause (`Trigger.PAUSE`) hovers in the companion's mode, keeping control, for as
  long as it is held: PAUSED. It waits where hovering is impossible (take-off) and, like any
  trigger, ends in its policy's hand-over after its delay (a pause nobody ends).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field


class Action(enum.IntEnum):
    """What the companion does, least to most severe (PX4's order: hold < RTL < land)."""

    NONE = 0  # the navigator flies
    WARN = 1  # tell the operator, keep flying
    HOVER = 2  # stream zero velocity in the companion's mode
    HOLD = 3  # the autopilot's hold (PX4 AUTO.LOITER, ArduCopter LOITER / BRAKE)
    RETURN = 4  # the autopilot's return to launch
    LAND = 5  # the autopilot's land

    @property
    def hands_over(self) -> bool:
        """True for actions that give the vehicle to one of the autopilot's own modes."""
        return self >= Action.HOLD


class State(enum.StrEnum):
    NOMINAL = "NOMINAL"  # the navigator's commands fly (through the limits and the fence)
    HOLD = "HOLD"  # hovering on a trigger, or handed to the autopilot's hold
    RETURN = "RETURN"
    LANDING = "LANDING"
    PAUSED = "PAUSED"  # an operator's pause: hovering in the companion's mode, until resumed
    OPERATOR = "OPERATOR"  # a pilot or GCS has the vehicle; the companion sends nothing
    DONE = "DONE"  # the mission ended in a known state


_STATE_OF_ACTION = {
    Action.NONE: State.NOMINAL,
    Action.WARN: State.NOMINAL,
    Action.HOVER: State.HOLD,
    Action.HOLD: State.HOLD,
    Action.RETURN: State.RETURN,
    Action.LAND: State.LANDING,
}


class Trigger(enum.StrEnum):
    """Every reason the supervisor may take over from the navigator."""

    ARRIVED = "arrived"  # the navigator reached the goal: hover, then land or hold
    MISSION_TIMEOUT = "mission_timeout"
    STOP = "stop"  # first SIGINT / SIGTERM: controlled stop
    STOP_NOW = "stop_now"  # second SIGINT within the grace period: hold at once
    MISSION_ERROR = "mission_error"  # an exception anywhere in the mission
    LINK = "link"  # no autopilot heartbeat
    POSITION = "position"  # local position stale or not finite
    ESTIMATOR = "estimator"  # the autopilot says its position estimate is not usable
    GEOFENCE = "geofence"
    CAMERA_STALE = "camera_stale"
    CAMERA_FROZEN = "camera_frozen"  # fresh timestamps, unchanging picture, moving vehicle
    PLANNER_STALE = "planner_stale"  # no new command for too long
    PLANNER_HUNG = "planner_hung"  # a navigator call that never returns
    PLANNER_ERROR = "planner_error"  # the navigator raised
    PLANNER_INVALID = "planner_invalid"  # NaN / inf / a time stamp from the future
    TRACKING = "tracking"  # the vehicle does not follow the commanded velocity
    BATTERY = "battery"
    PAUSE = "pause"  # an operator's pause (GCS, MQTT, RC sticks): hover until resumed
    ABORT = "abort"  # an operator's abort: ends the mission as a first SIGINT does
    OPERATOR_LAND = "operator_land"  # an operator's "land now"
    RC_TAKEOVER = "rc_takeover"  # the pilot moved the sticks (profile: take-over): hold at once


class Clears(enum.StrEnum):
    ON_CLEAR = "on_clear"  # back to NOMINAL once the condition is gone (before escalating)
    NEVER = "never"  # latched for the rest of the mission


@dataclass(frozen=True)
class TriggerPolicy:
    """What one trigger does: `action` after hovering `delay_s`, and whether it clears."""

    action: Action
    delay_s: float = 0.0
    clears: Clears = Clears.ON_CLEAR

    def __post_init__(self) -> None:
        if not self.delay_s >= 0.0:  # also refuses NaN
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s}")
        if self.action is Action.HOVER:
            # Hovering is the stage before an action, not an end: a vehicle hovering on a
            # condition that never clears would keep PX4's own offboard failsafe from acting.
            raise ValueError("a trigger's action is warn, hold, return or land (it hovers first)")


@dataclass(frozen=True)
class Transition:
    """One change of the machine's state or action, with what caused it."""

    time_s: float
    state: State
    action: Action
    trigger: Trigger | None
    reason: str

    def as_dict(self) -> dict[str, object]:
        return {
            "time_s": round(self.time_s, 4),
            "state": str(self.state),
            "action": self.action.name,
            "trigger": None if self.trigger is None else str(self.trigger),
            "reason": self.reason,
        }


@dataclass(frozen=True)
class Decision:
    """The machine's answer for one update."""

    state: State
    action: Action
    trigger: Trigger | None  # the trigger whose action won (None when nominal or operator)
    reason: str
    transition: Transition | None = None  # set when this update changed state or action


@dataclass
class _Charge:
    seconds: float = 0.0
    active: bool = False
    latched: bool = False
    reason: str = ""


@dataclass
class Failsafe:
    """The state machine. `policies` says what each trigger does; unknown triggers are refused.

    `recovery_rate`: how fast a trigger's delay charge runs down while its condition is gone,
    relative to how fast it runs up while present (PX4 recovers slower than it runs down).
    """

    policies: Mapping[Trigger, TriggerPolicy]
    recovery_rate: float = 0.25
    state: State = State.NOMINAL
    action: Action = Action.NONE
    trigger: Trigger | None = None
    reason: str = ""
    transitions: list[Transition] = field(default_factory=list)
    _charges: dict[Trigger, _Charge] = field(default_factory=dict)
    _last_s: float | None = None
    _handed_over: Action = Action.NONE  # the autopilot action already chosen (final)
    _warned: set[Trigger] = field(default_factory=set)

    def update(
        self,
        now_s: float,
        conditions: Mapping[Trigger, str],
        *,
        takeover: str | None = None,
        can_hover: bool = True,
    ) -> Decision:
        """One step: `conditions` maps each trigger whose condition holds now to a reason.

        `takeover` names the mode someone else put the vehicle in (None: nobody did).
        `can_hover` is False where the companion cannot hover by setpoints (take-off, landing,
        on the ground): there a trigger acts at once instead of hovering first.
        """
        unknown = set(conditions) - set(self.policies)
        if unknown:
            raise KeyError(f"no policy for trigger(s) {sorted(map(str, unknown))}")
        dt = 0.0 if self._last_s is None else max(0.0, now_s - self._last_s)
        self._last_s = now_s
        if self.state is State.DONE:
            return self._decide(now_s, State.DONE, Action.NONE, None, self.reason)
        if self.state is State.OPERATOR:
            return self._decide(now_s, State.OPERATOR, Action.NONE, None, self.reason)
        if takeover is not None:
            reason = f"operator took over: vehicle in {takeover}"
            return self._decide(now_s, State.OPERATOR, Action.NONE, None, reason)
        self._charge(dt, conditions)
        action, trigger, reason = self._most_severe(can_hover)
        state = _STATE_OF_ACTION[action]
        if trigger is Trigger.PAUSE and action is Action.HOVER:
            state = State.PAUSED
        if self._handed_over is not Action.NONE and action < self._handed_over:
            # Handed to the autopilot: final; keep what was chosen and why.
            action, trigger, reason = self._handed_over, self.trigger, self.reason
            state = _STATE_OF_ACTION[action]
        if action.hands_over:
            self._handed_over = action
        transition_reason = reason
        warn = self._new_warnings(conditions)
        if warn is not None and action <= Action.WARN:
            action, trigger, transition_reason = Action.WARN, warn, conditions[warn]
        return self._decide(now_s, state, action, trigger, transition_reason)

    def finish(self, now_s: float, reason: str) -> Decision:
        """The mission ended in a known state (landed, in hold, handed back): DONE."""
        self._last_s = now_s
        return self._decide(now_s, State.DONE, Action.NONE, self.trigger, reason)

    def resume(self, now_s: float, reason: str = "operator resumed") -> Decision:
        """An explicit operator decision to let the companion fly again (from OPERATOR or a
        hover): latched triggers and the autopilot hand-over are forgotten."""
        if self.state is State.DONE:
            raise RuntimeError("the mission is over; it cannot be resumed")
        self._charges.clear()
        self._handed_over = Action.NONE
        self._warned.clear()
        self._last_s = now_s
        return self._decide(now_s, State.NOMINAL, Action.NONE, None, reason)

    @property
    def is_final(self) -> bool:
        """True once nothing the navigator does can matter any more."""
        return self.state in (State.OPERATOR, State.DONE) or self._handed_over.hands_over

    def charge_s(self, trigger: Trigger) -> float:
        """How much of `trigger`'s delay has run (for reports and tests)."""
        charge = self._charges.get(trigger)
        return 0.0 if charge is None else charge.seconds

    # --- internals ---------------------------------------------------------------------------

    def _charge(self, dt: float, conditions: Mapping[Trigger, str]) -> None:
        for trigger, policy in self.policies.items():
            charge = self._charges.setdefault(trigger, _Charge())
            active = trigger in conditions
            if charge.active:
                charge.seconds += dt  # it held over the whole interval
            else:
                charge.seconds = max(0.0, charge.seconds - dt * self.recovery_rate)
            if active:
                charge.reason = conditions[trigger]
                if policy.clears is Clears.NEVER:
                    charge.latched = True
            charge.active = active or charge.latched
        # A second interrupt supersedes the first: its hold, not the first's land.
        stop_now = self._charges.get(Trigger.STOP_NOW)
        stop = self._charges.get(Trigger.STOP)
        if stop_now is not None and stop_now.active and stop is not None:
            stop.active = stop.latched = False
            stop.seconds = 0.0

    def _most_severe(self, can_hover: bool) -> tuple[Action, Trigger | None, str]:
        """The action now, the trigger that decides it and its reason. Among triggers at the
        same action (several hovering), the one that will end in the most severe wins."""
        best: tuple[Action, Action, Trigger | None, str] = (Action.NONE, Action.NONE, None, "")
        for trigger, charge in self._charges.items():
            if not charge.active:
                continue
            policy = self.policies[trigger]
            if trigger is Trigger.PAUSE and not can_hover:
                continue  # a pause waits for the companion to be able to hover (take-off)
            action = policy.action
            if action.hands_over and can_hover and charge.seconds < policy.delay_s:
                action = Action.HOVER
            if action <= Action.WARN:
                continue  # warnings do not take over; they are announced once
            if (action, policy.action) > best[:2]:
                best = (action, policy.action, trigger, charge.reason)
        return best[0], best[2], best[3]

    def _new_warnings(self, conditions: Mapping[Trigger, str]) -> Trigger | None:
        """The first warn-only trigger that just became active (announced once per episode)."""
        fresh = None
        for trigger, policy in self.policies.items():
            if policy.action is not Action.WARN:
                continue
            if trigger in conditions:
                if trigger not in self._warned and fresh is None:
                    fresh = trigger
                self._warned.add(trigger)
            else:
                self._warned.discard(trigger)
        return fresh

    def _decide(
        self, now_s: float, state: State, action: Action, trigger: Trigger | None, reason: str
    ) -> Decision:
        transition = None
        warning = action is Action.WARN
        if warning or (state, action, trigger) != (self.state, self.action, self.trigger):
            transition = Transition(now_s, state, action, trigger, reason)
            self.transitions.append(transition)
        if warning:  # announced; the navigator flies on
            action, trigger, reason = Action.NONE, None, ""
        self.state, self.action, self.trigger, self.reason = state, action, trigger, reason
        return Decision(state, action, trigger, reason, transition)
