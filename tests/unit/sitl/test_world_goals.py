"""Multi-goal layouts (`sitl.world.goals`): what grounding decides between must be real goals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.world.goals import MIN_GOAL_SPACING_M, add_goals
from sitl.world.layout import (
    GOAL_ITEMS,
    PATH_MARGIN_M,
    VEHICLE_RADIUS_M,
    Layout,
    OccupancyGrid,
    generate_layout,
)


@pytest.mark.parametrize("scenario", ["box", "furniture", "barrier"])
def test_goals_are_distinct_apart_reachable_and_clear_of_everything(scenario):
    for seed in (100000, 100001, 9000):
        layout = generate_layout(scenario, seed, goals=3)
        single = generate_layout(scenario, seed)
        goals = layout.goals
        assert len(goals) == 3 and len({g.item for g in goals}) == 3
        assert all(GOAL_ITEMS[g.item] == g.image for g in goals)
        # The layout's own goal, room, obstacles and start are the single-goal layout's.
        assert (layout.goal_item, layout.goal_ne, layout.obstacles, layout.start_ned) == (
            single.goal_item, single.goal_ne, single.obstacles, single.start_ned,
        )  # fmt: skip
        start = (layout.start_north_m, layout.start_east_m)
        for a, b in itertools_pairs(goals):
            assert (
                math.dist((a.north_m, a.east_m), (b.north_m, b.east_m)) >= 0.7 * MIN_GOAL_SPACING_M
            )
        grid = OccupancyGrid(layout.room_half_north_m, layout.room_half_east_m,
                             layout.all_obstacles(), VEHICLE_RADIUS_M + PATH_MARGIN_M)  # fmt: skip
        for goal in goals:
            assert goal.shortest_path_m >= math.dist(start, (goal.north_m, goal.east_m)) - 0.2
            # Every point of its reference path is free with every panel in the room.
            assert not any(grid.blocked[grid.cell(n, e)] for n, e in goal.reference_path_ned[1:-1])


def itertools_pairs(items):
    return [(a, b) for i, a in enumerate(items) for b in items[i + 1 :]]


def test_with_goal_flies_another_goal_and_round_trips():
    layout = generate_layout("box", 5, goals=3)
    assert generate_layout("box", 5, goals=3) == layout  # deterministic
    other = layout.goals[2]
    flown = layout.with_goal(other.item)
    assert (flown.goal_item, flown.goal_ne, flown.goal_panel) == (
        other.item, (other.north_m, other.east_m), other.panel,
    )  # fmt: skip
    assert {g.item for g in flown.goals} == {g.item for g in layout.goals}
    assert sorted(o.name for o in flown.all_obstacles()) == sorted(
        o.name for o in layout.all_obstacles()
    )  # every panel stays an obstacle, whichever is the goal
    assert Layout.from_dict(layout.to_dict()) == layout
    with pytest.raises(ValueError, match="no 'horse' goal"):
        layout.with_goal("horse")
    with pytest.raises(ValueError, match="goals must be 1 to 5"):
        add_goals(layout, 6)


def test_the_scene_has_a_photo_panel_per_goal():
    from sitl.world.scene import build_mjcf

    layout = generate_layout("box", 5, goals=3)
    xml = build_mjcf(layout, None)
    assert xml.count("_board") == 3 and 'name="goal_2"' in xml
    assert build_mjcf(generate_layout("box", 5), None).count("_board") == 1
    assert np.isfinite([g.shortest_path_m for g in layout.goals]).all()
