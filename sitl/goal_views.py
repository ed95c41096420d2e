"""Rendered SITL goal views for the grounding pool: what the drone's camera sees at each goal.

For every goal item the simulator can show, the first `box` layout (by seed) whose goal panel
shows that item is loaded and the vehicle is placed at the goal, at flight altitude, facing the
panel: the same view a pre-recorded route ends with (its last image is the route's goal image,
as in the paper's deploy code). The images go beside the photographs so a retriever is measured
on what the companion's camera really delivers.

    python -m sitl.goal_views [--out models/data/goal_pool_sitl] [--width 320 --height 240]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from sitl.world import GOAL_ITEMS, CameraConfig, World, generate_layout

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "models" / "data" / "goal_pool_sitl"


def seed_showing(item: str, scenario: str = "box", max_seed: int = 500) -> int:
    for seed in range(max_seed):
        if generate_layout(scenario, seed).goal_item == item:
            return seed
    raise ValueError(f"no {scenario} layout below seed {max_seed} shows {item!r}")


def render_goal_view(
    item: str, camera: CameraConfig, scenario: str = "box", altitude_m: float = 1.2
) -> np.ndarray:
    """The forward camera at the goal, facing the goal panel."""
    return render_layout_goal_view(
        generate_layout(scenario, seed_showing(item, scenario)), camera, altitude_m
    )


def render_layout_goal_view(layout, camera: CameraConfig, altitude_m: float = 1.2) -> np.ndarray:
    """The forward camera at ``layout``'s goal, facing its panel (any layout, multi-goal too)."""
    with World(layout.scenario, layout.seed, camera=camera, layout=layout) as world:
        lay = world.layout
        panel = lay.goal_panel
        yaw = math.atan2(panel.east_m - lay.goal_east_m, panel.north_m - lay.goal_north_m)
        world.place((lay.goal_north_m, lay.goal_east_m, -altitude_m), yaw)
        return world.render()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    args = parser.parse_args(argv)
    from PIL import Image

    args.out.mkdir(parents=True, exist_ok=True)
    camera = CameraConfig(args.width, args.height)
    for item in sorted(GOAL_ITEMS):
        path = args.out / (item.replace(" ", "_") + ".jpg")
        Image.fromarray(render_goal_view(item, camera)).save(path, quality=85, optimize=True)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
