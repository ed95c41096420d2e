"""Routes recorded by the simulator's privileged expert, as a user pre-records one by flying it.

The lockstep expert flies a layout and its camera frames are kept
(`sitl.eval.vlfly_method.record_route`, the evaluation protocol's recorder); the route is written
as ``0.jpg, 1.jpg, ...`` plus ``route.json`` (`companion.control.route.save_route`), which
`planner.route` in a mission profile and `load_route` read. In a multi-goal layout one route per
candidate goal is written, a folder each, with a goal view beside it: a route pool.

Used by `vlfly route record --scenario`, `vlfly demo` and the instruction evaluation
(`sitl.eval.instructions`); the simulator and mujoco are imported only when a route is recorded.
"""

from __future__ import annotations

from pathlib import Path

from companion.control.route import save_route


def record_in_sim(scenario: str, seed: int, out: str | Path, period_s: float = 1.0) -> Path:
    """One route through the ``scenario`` layout of ``seed``, written to ``out``."""
    from sitl.eval.vlfly_method import record_route
    from sitl.world import generate_layout

    images, goal_distance_m = record_route(generate_layout(scenario, seed), image_period_s=period_s)
    meta = {
        "source": f"sitl expert, {scenario} seed {seed}",
        "period_s": period_s,
        "final_distance_to_goal_m": round(goal_distance_m, 3),
    }
    return save_route(images, out, meta)


def route_folder_name(item: str) -> str:
    """A route pool's folder for an item: its name with underscores (the pool's label)."""
    return item.replace(" ", "_")


def record_pool_in_sim(
    scenario: str,
    seed: int,
    goals: int,
    out: str | Path,
    period_s: float = 1.0,
    camera: object | None = None,
) -> Path:
    """One route per candidate goal of a multi-goal layout: ``out/<item>/0.jpg, ...``, the pool
    `grounding.pool` with `pool_layout: routes` grounds an instruction over (the goal image
    of each is its route's last image)."""
    from sitl.eval.vlfly_method import record_route
    from sitl.world import DEFAULT_CAMERA, generate_layout

    layout = generate_layout(scenario, seed, goals)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for goal in layout.goals:
        images, goal_distance_m = record_route(
            layout.with_goal(goal.item), camera or DEFAULT_CAMERA, image_period_s=period_s
        )
        meta = {
            "source": f"sitl expert, {scenario} seed {seed}, goal {goal.item!r} of {goals}",
            "period_s": period_s,
            "item": goal.item,
            "final_distance_to_goal_m": round(goal_distance_m, 3),
        }
        folder = save_route(images, out / route_folder_name(goal.item), meta)
        save_goal_view(layout.with_goal(goal.item), folder / "goal.jpg")
    return out


def save_goal_view(layout: object, path: Path, width: int = 320, height: int = 240) -> None:
    """What a user's photo of the goal would be: the camera at the goal facing its panel, at
    twice the route's resolution (grounding ranks the route by it; ViNT never sees it)."""
    from PIL import Image

    from sitl.goal_views import render_layout_goal_view
    from sitl.world import CameraConfig

    image = render_layout_goal_view(layout, CameraConfig(width, height))
    Image.fromarray(image).save(path, quality=90)
