"""The grounding step in front of a flight (`vlfly fly`, `vlfly demo`): which goal the
instruction means, chosen by the operator or refused when it is ambiguous, and, over a route
pool, the route the planner then flies.

`companion.grounding` ranks the goals; this module decides what a mission does with the ranking.
It sits outside the command line so that the onboard `vlfly fly` and the simulator's `vlfly demo`
ground by the same rules. Nothing here arms or moves: a refusal raises `AmbiguousGoal` before the
vehicle is opened.
"""

from __future__ import annotations

import asyncio
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from companion.errors import AmbiguousGoal, ConfigError

if TYPE_CHECKING:
    from companion.grounding import GroundingOutcome
    from companion.grounding_config import GroundingConfig
    from companion.operator.config import MqttConfig
    from companion.profile import MissionProfile


def ground_for_flight(profile: MissionProfile, instruction: str | None) -> GroundingOutcome | None:
    """Ground the mission's instruction (CLI flag or profile) before anything flies; None when
    there is no instruction. Raises `AmbiguousGoal` when it cannot single out a goal."""
    from companion.grounding import Grounder, format_outcome
    from companion.grounding_config import GroundingConfig

    config = profile.grounding or GroundingConfig()
    instruction = instruction or config.instruction
    if not instruction:
        return None
    outcome = Grounder(config).ground(instruction)
    mqtt = profile.operator.mqtt
    ask = outcome.ambiguous or config.confirm_always
    if ask and config.on_ambiguous == "ask" and mqtt is not None and not sys.stdin.isatty():
        outcome = _confirm_over_mqtt(mqtt, outcome, config)
    else:
        outcome = resolve_ambiguity(outcome, config.on_ambiguous, config.top_k,
                                    always=config.confirm_always)  # fmt: skip
    print(format_outcome(outcome, config.top_k), flush=True)
    return outcome


def _confirm_over_mqtt(
    mqtt: MqttConfig, outcome: GroundingOutcome, config: GroundingConfig
) -> GroundingOutcome:
    """The operator picks the goal on P/goal / P/command before anything arms (no terminal)."""
    from companion.operator.goal_confirm import chosen_outcome, confirm_over_mqtt

    print(f"waiting up to {config.confirm_timeout_s:g} s for the operator to confirm the goal "
          f"over MQTT ({mqtt.topic_prefix}/goal)", file=sys.stderr, flush=True)  # fmt: skip
    choice = asyncio.run(confirm_over_mqtt(mqtt, outcome, config.top_k, config.confirm_timeout_s))
    if choice is None:
        raise AmbiguousGoal(outcome, "the operator refused or did not answer over MQTT")
    return chosen_outcome(outcome, choice)


def resolve_ambiguity(
    outcome: GroundingOutcome, on_ambiguous: str, top_k: int, *, always: bool = False
) -> GroundingOutcome:
    """Ask the operator to pick a goal (only on a terminal), or refuse. Returns the outcome
    with the chosen entry first, or raises AmbiguousGoal. `always`: ask even when clear."""
    from companion.grounding import format_outcome

    if not outcome.ambiguous and not always:
        return outcome
    if on_ambiguous != "ask" or not sys.stdin.isatty():
        raise AmbiguousGoal(outcome)
    print(format_outcome(outcome, top_k))
    answer = input(f"ambiguous goal: pick 1-{top_k} or press Enter to abort: ").strip()
    if not answer.isdigit() or not 1 <= int(answer) <= min(top_k, len(outcome.ranking.entries)):
        raise AmbiguousGoal(outcome)
    entries = list(outcome.ranking.entries)
    chosen = entries.pop(int(answer) - 1)
    ranking = replace(outcome.ranking, entries=[chosen, *entries], ambiguous=False,
                      reason=f"operator chose {chosen.path.name}")  # fmt: skip
    return replace(outcome, ranking=ranking)


def with_route_pool(profile: MissionProfile, pool: Path) -> MissionProfile:
    """The profile grounding over the routes in ``pool`` (`pool_layout: routes`)."""
    from companion.grounding_config import GroundingConfig

    grounding = (profile.grounding or GroundingConfig()).model_copy(
        update={"pool": pool, "pool_layout": "routes"}
    )
    return profile.model_copy(update={"grounding": grounding})


def with_grounded_route(
    profile: MissionProfile, grounding: GroundingOutcome | None
) -> MissionProfile:
    """Over a route pool, the planner flies the route the grounding chose; otherwise the
    profile is returned unchanged (the same object)."""
    from companion.control.config import VintPlannerConfig

    best = grounding.ranking.best if grounding is not None else None
    if best is None or best.route is None:
        return profile
    if not isinstance(profile.planner, VintPlannerConfig):
        raise ConfigError(
            "grounding.pool_layout: routes chose a route, but planner.type is not 'vint'"
        )
    planner = profile.planner.model_copy(update={"route": best.path.parent, "goal_image": None})
    return profile.model_copy(update={"planner": planner})
