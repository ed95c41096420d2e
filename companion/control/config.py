"""The `planner:` section: which navigator flies (the goal seeker, the VLFly ViNT planner, or
your own), chosen by its `type:` key (see `companion.builders.build_navigator`). Pydantic only:
loading a profile imports no torch."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from companion.config_base import StrictConfig


class GoalSeekerPlannerConfig(StrictConfig):
    """Fly to `mission.goal` / `mission.waypoints` from telemetry (no camera needed)."""

    type: Literal["goal_seeker"]


class VintPlannerConfig(StrictConfig):
    """The VLFly waypoint planner: ViNT following a recorded route, or one goal image.

    `route` is a folder of `0.jpg, 1.jpg, ...` as `vlfly route record` writes; `goal_image` a
    single image (single-goal-image mode). `close_threshold`, `radius` and `waypoint_index` are
    the deploy code's route parameters (distances in planner steps), and arrival needs the goal
    node under `goal_threshold`, or (`goal_stop_waypoint`) the planner stopped at the goal node
    for `goal_stop_plans` plans; `plan_hz` defaults to the rate the checkpoint was trained at; a
    camera frame older than `max_frame_age_s` makes the vehicle hover; `carry_waypoint` turns
    the last waypoint with the commanded yaw between plans (see `WaypointController`);
    `takeoff_scan` first turns in place once and starts facing where the route's first node
    looks closest (see `TakeoffScan`); `mirror_average` averages each plan with the plan for
    the left-right mirrored frame and route (see `VintGoalScorer`); `ensemble_plans` averages
    each waypoint with that many earlier plans' predictions for it (see `WaypointEnsemble`).
    """

    type: Literal["vint"]
    checkpoint: Path | None = None  # None = the committed SITL checkpoint (models/planner)
    route: Path | None = None
    goal_image: Path | None = None
    close_threshold: float = Field(default=5.0, gt=0, le=50)
    goal_threshold: float | None = Field(default=0.5, gt=0, le=50)  # None: close_threshold
    # Chosen on validation layouts 9000+ (box, furniture; see the model card); None: no stop test.
    goal_stop_waypoint: float | None = Field(default=0.3, gt=0, le=5)
    goal_stop_plans: int = Field(default=1, ge=1, le=20)
    carry_waypoint: bool = False
    # Forward speed cap once the goal node is the closest route node (the last metre or so);
    # None: no cap. A real autopilot brakes slower than the simulator: PX4 SIH took about 1 s
    # and 0.4 m to stop from 0.7 m/s, past the goal and into its panel (docs/simulator.md).
    goal_approach_m_s: float | None = Field(default=None, gt=0, le=10)
    # Forward speed x cos(heading error), not in the deploy code; validation 9000-9199,
    # furniture: 94.0 -> 93.5 %, so off.
    slow_in_turns: bool = False
    # Validation 9000+, box/furniture/partition: 94/90/72 -> 98/92/76. Routes only: skipped
    # with only a goal image (single-goal mode, where it measured worse: furniture 83 -> 60 %).
    takeoff_scan: bool = True
    # Each plan the mean of the frame's and its mirror image's (test-time augmentation);
    # validation 9000+, furniture / partition: 92 / 76 -> 95 / 90 %.
    mirror_average: bool = True
    # Earlier plans averaged into each chosen waypoint (`WaypointEnsemble`); 0: off.
    # Validation 9000-9199, furniture: 94.0 -> 94.5 % with 2, so off.
    ensemble_plans: int = Field(default=0, ge=0, le=4)
    radius: int = Field(default=2, ge=0, le=20)
    waypoint_index: int = Field(default=2, ge=0, le=4)
    plan_hz: float | None = Field(default=None, gt=0, le=30)
    max_frame_age_s: float = Field(default=0.5, gt=0, le=10)
    threads: int = Field(default=2, ge=1, le=64)
    # ONNX Runtime: the same three ViNT graphs, exported once per checkpoint into onnx_cache
    # (default ~/.cache/vlfly/onnx); outputs within 1e-3 of PyTorch (bench_planner.py: speed).
    backend: Literal["torch", "onnxruntime"] = "torch"
    onnx_cache: Path | None = None
    heading_kp_per_s: float | None = Field(default=None, gt=0)
    heading_ki_per_s2: float = Field(default=0.0, ge=0)
    heading_kd: float = Field(default=0.0, ge=0)

    def route_params(self) -> dict[str, float | int | None]:
        """The `TopologicalRoute` parameters (one place: the app and `vlfly eval` use it)."""
        return {
            "close_threshold": self.close_threshold,
            "goal_threshold": self.goal_threshold,
            "goal_stop_waypoint": self.goal_stop_waypoint,
            "goal_stop_plans": self.goal_stop_plans,
            "radius": self.radius,
            "waypoint_index": self.waypoint_index,
        }

    @model_validator(mode="after")
    def _one_goal_source(self) -> VintPlannerConfig:
        if self.route is not None and self.goal_image is not None:
            raise ValueError("give either route (a folder) or goal_image (one file), not both")
        return self


class PythonPlannerConfig(StrictConfig):
    """Your own navigator: `target` names a factory, "package.module:function", called as
    `function(profile, options)` and returning an object with the `Navigator` methods
    (`command`, `reached`, `distance_to_goal_m`). `uses_camera`: frames are passed to
    `command` and the camera is watched by the safety supervisor."""

    type: Literal["python"]
    target: str = Field(pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
    options: dict[str, Any] = Field(default_factory=dict)
    uses_camera: bool = False


PlannerConfig = Annotated[
    GoalSeekerPlannerConfig | VintPlannerConfig | PythonPlannerConfig, Field(discriminator="type")
]
