"""What every section of a mission profile shares: the strict base, the finite-number check,
the upper bounds of the waits, and a local-NED point.

A leaf module (pydantic only), so each backend's config can live beside the backend and
`companion.profile` can compose them without an import cycle.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict


class StrictConfig(BaseModel):
    """Every model of the schema: unknown keys refused, and no float may be inf or nan
    (`.inf` in YAML would otherwise pass every `gt=0` bound: a timeout that never fires)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def non_finite_fields(model: BaseModel, prefix: str = "") -> list[str]:
    """The dotted names of the floats in `model` (and the models inside it) that are inf or
    nan: for the backend configs of `models/`, whose own bases allow them."""
    found = []
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, float) and not math.isfinite(value):
            found.append(f"{prefix}{name} ({value})")
        elif isinstance(value, BaseModel):
            found.extend(non_finite_fields(value, f"{prefix}{name}."))
    return found


#: Upper bounds for the values that mean "wait this long" (docs/profiles.md states them).
CONNECT_WAIT_MAX_S = 600.0  # connecting; position, estimator and arming checks (a GPS cold start)
MISSION_MAX_S = 3600.0  # longer than any multirotor's battery
PAUSE_MAX_S = 1800.0  # a pause hovers in the air: past any battery's hover endurance
LANDING_MAX_S = 600.0  # a return from afar and a descent from 120 m at 0.5 m/s both fit
CONFIRM_MAX_S = 600.0  # the operator's answer to a grounding question, on the ground
COMMAND_AGE_MAX_S = 60.0  # an MQTT command older than this is history, not a command


class WaypointNed(StrictConfig):
    """A point north and east of home, in metres (a mission waypoint, a fence vertex)."""

    north_m: float
    east_m: float
