"""The `sitl:` section: which simulated world `vlfly sim` and `vlfly demo` build. The
companion never imports `sitl`; it only names the world the simulator should build."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from companion.config_base import StrictConfig

#: The simulator's scenario families (``sitl.world.SCENARIOS``, which the companion does not
#: import; a test keeps the two equal). ``partition`` is a training family, flyable here too.
SimScenario = Literal["box", "furniture", "barrier", "partition"]


class SitlConfig(StrictConfig):
    """Which simulated world the SITL process builds (used by `vlfly sim` and `vlfly demo`)."""

    scenario: SimScenario = "box"
    seed: int = Field(default=3, ge=0)
    camera_width: int = Field(default=160, gt=0, le=1920)
    camera_height: int = Field(default=120, gt=0, le=1080)
    camera_fov_deg: float = Field(default=82.6, gt=10, lt=170)
    camera_fps: float = Field(default=15.0, gt=0, le=60)
    # Candidate goals in the room (1: the layout's own; more: `sitl.world.goals`): with an
    # instruction, `vlfly demo` records a route to each and grounds over them.
    goals: int = Field(default=1, ge=1, le=5)
