"""The simulated world: procedural layouts, their MuJoCo scene, the vehicle, collisions, camera.

Importing this package picks MuJoCo's offscreen GL backend (EGL, else OSMesa) before mujoco is
imported; import it before anything else imports mujoco.
"""

from sitl.world.layout import (
    GOAL_ITEMS,
    SCENARIOS,
    Layout,
    Obstacle,
    OccupancyGrid,
    Part,
    generate_layout,
    line_blocked,
    path_length_m,
    plan_expert_paths,
    plan_path,
)
from sitl.world.scene import CameraConfig, build_mjcf
from sitl.world.textures import goal_image_path, photo
from sitl.world.world import DEFAULT_CAMERA, StepResult, World, configure_offscreen_gl

__all__ = [
    "DEFAULT_CAMERA",
    "GOAL_ITEMS",
    "SCENARIOS",
    "CameraConfig",
    "Layout",
    "Obstacle",
    "OccupancyGrid",
    "Part",
    "StepResult",
    "World",
    "build_mjcf",
    "configure_offscreen_gl",
    "generate_layout",
    "goal_image_path",
    "line_blocked",
    "path_length_m",
    "photo",
    "plan_expert_paths",
    "plan_path",
]
