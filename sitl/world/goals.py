"""Multi-goal layouts: several candidate goal panels in one room, so grounding decides the goal.

`add_goals` takes a layout (its own goal stays the first) and places more panels, each showing a
different item of `GOAL_ITEMS`, facing the start, at the family's start-goal distances. They are
spread out so that each is its own direction from the start (`MIN_BEARING_SEPARATION_RAD`) and
its own place (`MIN_GOAL_SPACING_M`), none touches an obstacle or another panel, and every goal
keeps a collision-free path with all panels as obstacles (the reference paths and shortest
paths are planned again with them). A crowded room that leaves no such place gets a second
pass: nearer goals (from 2 m), at 0.7 times the spacing and separation. Deterministic: the
placement's generator is seeded from (seed, family, number of goals), apart from the
single-goal layout's, which is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from sitl.world.layout import (
    _FAMILY,
    GOAL_ITEMS,
    GOAL_PANEL_OFFSET_M,
    PANEL_HALF_WIDTH_M,
    PATH_MARGIN_M,
    SCENARIOS,
    VEHICLE_RADIUS_M,
    GoalSpot,
    Layout,
    Obstacle,
    plan_expert_paths,
)

MIN_BEARING_SEPARATION_RAD = math.radians(30.0)
MIN_GOAL_SPACING_M = 2.0
TRIES_PER_GOAL = 300
_SALT = 7919  # keeps this generator apart from the layout's own


def _panel(item: str, start: tuple[float, float], goal: tuple[float, float]) -> Obstacle:
    d = math.dist(start, goal)
    u = ((goal[0] - start[0]) / d, (goal[1] - start[1]) / d)
    return Obstacle(
        kind="goal_panel",
        name=f"goal_panel_{item.replace(' ', '_')}",
        north_m=float(goal[0] + u[0] * GOAL_PANEL_OFFSET_M),
        east_m=float(goal[1] + u[1] * GOAL_PANEL_OFFSET_M),
        half_x_m=0.04,
        half_y_m=PANEL_HALF_WIDTH_M,
        height_m=2.0,
        yaw_rad=float(math.atan2(u[1], u[0]) + math.pi),
    )


def _bearing_gap(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def _fits(layout: Layout, panel: Obstacle, goal: tuple[float, float], taken: list) -> bool:
    half_n, half_e = layout.room_half_north_m, layout.room_half_east_m
    corners = panel.footprint_ned()
    if not ((np.abs(corners[:, 0]) < half_n - 0.1).all() and
            (np.abs(corners[:, 1]) < half_e - 0.1).all()):  # fmt: skip
        return False
    others = [*layout.all_obstacles(), *(p for _, _, p in taken)]
    clearance = VEHICLE_RADIUS_M + PATH_MARGIN_M + 0.2
    for other in others:
        if other.contains(*corners.T, 0.3).any() or panel.contains(*other.footprint_ned().T).any():
            return False
        if other.contains(np.array(goal[0]), np.array(goal[1]), clearance):
            return False
    start = (layout.start_north_m, layout.start_east_m)
    return not panel.contains(np.array(start[0]), np.array(start[1]), 0.9)


def add_goals(layout: Layout, goals: int) -> Layout:
    """``layout`` with ``goals`` candidate goals in all (its own first); see the module doc."""
    if not 1 <= goals <= len(GOAL_ITEMS):
        raise ValueError(f"goals must be 1 to {len(GOAL_ITEMS)}, got {goals}")
    if goals == 1 or layout.other_goals:
        return layout
    family = SCENARIOS.index(layout.scenario)
    rng = np.random.default_rng(np.random.SeedSequence([layout.seed, family, _SALT, goals]))
    items = [item for item in sorted(GOAL_ITEMS) if item != layout.goal_item]
    rng.shuffle(items)
    (_, (dist_lo, dist_hi)) = _FAMILY[layout.scenario]
    taken: list[tuple[str, tuple[float, float], Obstacle]] = []
    # A crowded room may have no place at the family's distances: then nearer ones, less apart.
    for distances, spread in (((0.8 * dist_lo, dist_hi), 1.0), ((2.0, dist_hi), 0.7)):
        for item in items:  # an item that finds no place gives its turn to the next one
            if len(taken) == goals - 1:
                break
            if any(item == t for t, _, _ in taken):
                continue
            placed = _place(layout, item, taken, rng, distances, spread)
            if placed is not None:
                taken = placed
    if len(taken) < goals - 1:
        raise RuntimeError(
            f"could not place {goals} goals in {layout.scenario} layout {layout.seed}"
        )
    planned = _plan_all(layout, taken)
    assert planned is not None  # the last placement was accepted with these very paths
    own, *others = planned
    return replace(
        layout,
        reference_path_ned=own.reference_path_ned,
        shortest_path_m=own.shortest_path_m,
        other_goals=tuple(others),
    )


def _place(
    layout: Layout, item: str, taken: list, rng, distances: tuple[float, float], spread: float
):
    """``taken`` plus a place for ``item``'s panel, or None after `TRIES_PER_GOAL` tries;
    ``spread`` scales the minimum spacing and bearing separation."""
    half_n, half_e = layout.room_half_north_m, layout.room_half_east_m
    start = (layout.start_north_m, layout.start_east_m)
    bearing = lambda g: math.atan2(g[1] - start[1], g[0] - start[0])  # noqa: E731
    spots = [layout.goal_ne, *(g for _, g, _ in taken)]
    for _ in range(TRIES_PER_GOAL):
        goal = (float(rng.uniform(-half_n + 1.0, half_n - 1.0)),
                float(rng.uniform(-half_e + 1.0, half_e - 1.0)))  # fmt: skip
        if not distances[0] <= math.dist(start, goal) <= distances[1]:
            continue
        if any(math.dist(goal, s) < spread * MIN_GOAL_SPACING_M for s in spots) or any(
            _bearing_gap(bearing(goal), bearing(s)) < spread * MIN_BEARING_SEPARATION_RAD
            for s in spots
        ):
            continue
        panel = _panel(item, start, goal)
        if not _fits(layout, panel, goal, taken):
            continue
        candidate = [*taken, (item, goal, panel)]
        if _plan_all(layout, candidate) is not None:
            return candidate
    return None


def _plan_all(layout: Layout, taken: list) -> list[GoalSpot] | None:
    """Every goal's paths with all panels as obstacles; None when one has none."""
    obstacles = (*layout.all_obstacles(), *(panel for _, _, panel in taken))
    start = (layout.start_north_m, layout.start_east_m)
    spots = [(layout.goal_item, layout.goal_image, layout.goal_ne, layout.goal_panel)]
    spots += [(item, GOAL_ITEMS[item], goal, panel) for item, goal, panel in taken]
    planned = []
    for item, image, goal, panel in spots:
        paths = plan_expert_paths(layout.room_half_north_m, layout.room_half_east_m, obstacles,
                                  start, goal)  # fmt: skip
        if paths is None:
            return None
        shortest_m, reference = paths
        planned.append(
            GoalSpot(
                item,
                image,
                float(goal[0]),
                float(goal[1]),
                panel,
                tuple((float(n), float(e)) for n, e in reference),
                shortest_m,
            )
        )
    return planned
