"""The demo's report plot: a top-down trajectory over the simulator's scene (`vlfly demo`).

The plot reads the simulator's scene description as plain JSON: obstacles as rotated
rectangles, start, goal, the flown path and, when known, the ground-truth path and collision
points from the simulator. Only the demo has a scene to draw, so the plot lives with it; a real
flight's plots come from its recording (`vlfly report`, `companion.recorder.plots`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _footprint(ob: dict[str, Any]) -> list[tuple[float, float]]:
    """Corners as (east, north) for plotting with east to the right and north up."""
    c, s = math.cos(ob["yaw_rad"]), math.sin(ob["yaw_rad"])
    corners = []
    for x, y in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
        lx, ly = x * ob["half_x_m"], y * ob["half_y_m"]
        corners.append((ob["east_m"] + s * lx + c * ly, ob["north_m"] + c * lx - s * ly))
    return corners


def _east_north(points: Sequence[Sequence[float]]) -> tuple[list[float], list[float]]:
    """(north, east) points as the (x, y) = (east, north) lists a top-down plot wants."""
    return [p[1] for p in points], [p[0] for p in points]


def plot_trajectory(
    path: Path,
    *,
    title: str,
    track_world_ne: Sequence[tuple[float, float]],
    goal_world_ne: tuple[float, float],
    start_world_ne: tuple[float, float],
    scene: dict[str, Any] | None = None,
    truth_world_ne: Sequence[tuple[float, float]] = (),
    collisions_world_ne: Sequence[tuple[float, float]] = (),
    success_radius_m: float = 0.5,
) -> None:
    """Top-down plot in world north/east metres (east right, north up)."""
    # Imported here: matplotlib costs about a second, paid only when a plot is drawn.
    import matplotlib

    matplotlib.use("Agg")  # headless: a file, no display needed
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    if scene is not None:
        hn, he = scene["room_half_north_m"], scene["room_half_east_m"]
        ax.add_patch(Rectangle((-he, -hn), 2 * he, 2 * hn, fill=False, lw=2, color="0.3"))
        for ob in scene["obstacles"]:
            ax.add_patch(Polygon(_footprint(ob), closed=True, color="0.55", alpha=0.8))
        panel = scene.get("goal_panel")
        if panel:
            ax.add_patch(Polygon(_footprint(panel), closed=True, color="tab:purple", alpha=0.8))
        for other in scene.get("other_goals", ()):  # the goals not flown to, in a multi-goal room
            ax.add_patch(Polygon(_footprint(other["panel"]), closed=True, color="tab:pink",
                                 alpha=0.6))  # fmt: skip
            n, e = other["panel"]["north_m"], other["panel"]["east_m"]
            ax.annotate(other["item"], (e, n), fontsize=7, ha="center", va="bottom")
        ref = scene.get("reference_path_ned") or []
        if ref:
            ax.plot(
                *_east_north(ref),
                ":",
                color="tab:gray",
                label="planned reference",
            )
    if truth_world_ne:
        ax.plot(
            *_east_north(truth_world_ne),
            color="tab:orange",
            lw=6,
            alpha=0.45,
            label="simulator ground truth",
        )
    if track_world_ne:
        ax.plot(
            *_east_north(track_world_ne),
            color="tab:blue",
            lw=1.5,
            label="flown (companion telemetry)",
        )
    if collisions_world_ne:
        ax.scatter(
            *_east_north(collisions_world_ne),
            marker="x",
            s=80,
            color="red",
            zorder=5,
            label="collision",
        )
    ax.scatter(
        [start_world_ne[1]],
        [start_world_ne[0]],
        marker="^",
        s=120,
        color="tab:green",
        zorder=6,
        label="start",
    )
    ax.add_patch(
        plt.Circle(
            (goal_world_ne[1], goal_world_ne[0]), success_radius_m, color="tab:red", alpha=0.25
        )
    )
    ax.scatter(
        [goal_world_ne[1]],
        [goal_world_ne[0]],
        marker="*",
        s=200,
        color="tab:red",
        zorder=6,
        label="goal",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
