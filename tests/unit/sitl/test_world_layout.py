"""Procedural layouts: determinism, validity of many seeds, barriers, JSON round trip."""

import itertools
import json
import math

import numpy as np
import pytest

from sitl.world.layout import (
    GOAL_ITEMS,
    PATH_MARGIN_M,
    REFERENCE_CLEARANCES_M,
    REFERENCE_DETOUR,
    SCENARIOS,
    VEHICLE_RADIUS_M,
    Layout,
    Obstacle,
    OccupancyGrid,
    Part,
    generate_layout,
    line_blocked,
    path_length_m,
    plan_path,
    plan_reference_path,
)
from sitl.world.textures import goal_image_path

SEEDS = range(30)


def test_same_seed_same_layout_and_different_seeds_differ():
    for scenario in SCENARIOS:
        a, b = generate_layout(scenario, 7), generate_layout(scenario, 7)
        assert a == b
        assert a.to_dict() == b.to_dict()
        assert generate_layout(scenario, 8) != a


def test_unknown_scenario_is_rejected_with_the_choices():
    with pytest.raises(ValueError, match="box, furniture, barrier"):
        generate_layout("forest", 1)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_many_seeds_give_valid_layouts_with_a_clear_path(scenario):
    inflate = VEHICLE_RADIUS_M + PATH_MARGIN_M
    for seed in SEEDS:
        lay = generate_layout(scenario, seed)
        assert lay.scenario == scenario and lay.seed == seed
        assert 2.5 <= lay.straight_line_m <= 10.5
        assert lay.goal_item in GOAL_ITEMS and lay.goal_image == GOAL_ITEMS[lay.goal_item]
        # every obstacle and the goal panel lie inside the room
        for ob in lay.all_obstacles():
            corners = ob.footprint_ned()
            assert (np.abs(corners[:, 0]) <= lay.room_half_north_m).all(), ob
            assert (np.abs(corners[:, 1]) <= lay.room_half_east_m).all(), ob
            assert ob.height_m > 0
        # start and goal are clear by the vehicle radius plus margin
        for north, east in (lay.start_ned[:2], lay.goal_ne):
            for ob in lay.all_obstacles():
                assert not ob.contains(np.array(north), np.array(east), inflate), (seed, ob)
        # the reference path joins start to goal and every segment is clear on a fresh grid
        path = lay.reference_path_ned
        assert path[0] == pytest.approx(lay.start_ned[:2])
        assert path[-1] == pytest.approx(lay.goal_ne)
        grid = OccupancyGrid(
            lay.room_half_north_m, lay.room_half_east_m, lay.all_obstacles(), inflate
        )
        for a, b in itertools.pairwise(path):
            assert grid.segment_free(a, b), (scenario, seed, a, b)
        # the expert's path may keep more clearance, never at more than the allowed detour
        length = path_length_m(path)
        assert lay.shortest_path_m - 0.15 <= length <= REFERENCE_DETOUR * lay.shortest_path_m
        assert lay.shortest_path_m >= lay.straight_line_m - 1e-9


def test_furniture_is_cluttered_with_compound_shapes():
    kinds = set()
    for seed in range(10):
        lay = generate_layout("furniture", seed)
        assert len(lay.obstacles) >= 6
        kinds |= {ob.kind for ob in lay.obstacles}
        for ob in lay.obstacles:
            for part in ob.parts:  # parts stay inside the footprint the planner avoids
                assert abs(part.x_m) + part.half_x_m <= ob.half_x_m + 1e-9
                assert abs(part.y_m) + part.half_y_m <= ob.half_y_m + 1e-9
    assert {"table", "chair", "shelf"} <= kinds


def test_barrier_blocks_the_straight_line_and_forces_a_detour():
    for seed in SEEDS:
        lay = generate_layout("barrier", seed)
        walls = tuple(ob for ob in lay.obstacles if ob.kind == "wall")
        assert walls
        assert line_blocked(lay.obstacles, lay.start_ned[:2], lay.goal_ne)
        assert lay.shortest_path_m > lay.straight_line_m * 1.02


def test_partition_walls_span_to_the_room_wall_and_block_the_straight_line():
    for seed in SEEDS:
        lay = generate_layout("partition", seed)
        walls = [ob for ob in lay.obstacles if ob.kind == "wall"]
        assert 1 <= len(walls) <= 2
        assert line_blocked(lay.obstacles, lay.start_ned[:2], lay.goal_ne)
        # axis-aligned, and every piece touches a room wall (a partition, not a free barrier)
        for w in walls:
            assert math.sin(2 * w.yaw_rad) == pytest.approx(0.0, abs=1e-9)
            corners = np.abs(w.footprint_ned())
            assert (corners[:, 0] >= lay.room_half_north_m - 0.01).any() or (
                corners[:, 1] >= lay.room_half_east_m - 0.01
            ).any()


def test_reference_path_keeps_the_wider_clearance_where_it_costs_little():
    wall = Obstacle("wall", "w", 0.0, 0.0, 0.1, 3.0, 2.0)  # 6 m wall in a 10 m room
    start, goal = (-3.0, 0.0), (3.0, 0.0)
    shortest = path_length_m(plan_path(OccupancyGrid(5.0, 5.0, (wall,), 0.35), start, goal))
    path = plan_reference_path(5.0, 5.0, (wall,), start, goal, shortest)
    assert path is not None
    assert shortest < path_length_m(path) <= REFERENCE_DETOUR * shortest
    wide = OccupancyGrid(5.0, 5.0, (wall,), REFERENCE_CLEARANCES_M[0] - 0.05)
    assert all(wide.segment_free(a, b) for a, b in itertools.pairwise(path))
    # no wider path within the allowed detour: None (the caller keeps the shortest)
    assert plan_reference_path(5.0, 5.0, (wall,), start, goal, shortest / 1.5) is None


def test_box_layouts_are_mostly_open():
    # the easy family: in most seeds the straight line is free of obstacles
    open_count = sum(
        not line_blocked(generate_layout("box", s).obstacles, *_ends(generate_layout("box", s)))
        for s in SEEDS
    )
    assert open_count >= len(SEEDS) // 3


def _ends(lay: Layout):
    return lay.start_ned[:2], lay.goal_ne


def test_json_round_trip():
    for scenario in SCENARIOS:
        lay = generate_layout(scenario, 11)
        text = json.dumps(lay.to_dict())
        back = Layout.from_dict(json.loads(text))
        assert back == lay
        assert isinstance(back.obstacles[0], Obstacle)
        assert all(isinstance(p, Part) for ob in back.obstacles for p in ob.parts)


def test_planner_finds_no_path_through_a_closed_wall():
    wall = Obstacle("wall", "w", 0.0, 0.0, 0.1, 5.0, 2.0)  # spans the whole 10 m room
    grid = OccupancyGrid(5.0, 5.0, (wall,), 0.35)
    assert plan_path(grid, (-3.0, 0.0), (3.0, 0.0)) is None
    open_grid = OccupancyGrid(5.0, 5.0, (Obstacle("wall", "w", 0.0, 0.0, 0.1, 3.0, 2.0),), 0.35)
    path = plan_path(open_grid, (-3.0, 0.0), (3.0, 0.0))
    assert path is not None
    # around the end of a 6 m wall: at least the two legs to its end, less than a grid zigzag
    detour = 2 * math.hypot(3.0, 3.0 + 0.35)
    assert detour - 0.1 <= path_length_m(path) <= detour + 0.5


def test_goal_photos_are_written_as_png():
    import cv2

    for image in GOAL_ITEMS.values():
        path = goal_image_path(image)
        picture = cv2.imread(str(path))
        assert picture is not None and picture.ndim == 3 and picture.std() > 20
