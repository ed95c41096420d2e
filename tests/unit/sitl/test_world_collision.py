"""World kinematics and collisions through MuJoCo's collision pipeline (no camera needed)."""

import math

import numpy as np
import pytest

from sitl.world import SCENARIOS, World
from sitl.world.scene import DRONE_RADIUS_M

DT = 1.0 / 15.0


def _face_panel(world: World, distance_m: float) -> float:
    """Put the vehicle hovering at 1.2 m, distance_m in front of the goal panel, facing it."""
    panel = world.layout.goal_panel
    facing = panel.yaw_rad + math.pi  # the panel's local x points at the vehicle
    north = panel.north_m - distance_m * math.cos(facing)
    east = panel.east_m - distance_m * math.sin(facing)
    world.vehicle.reset((north, east, -1.2), facing)
    return facing


def _signed_distance_along(world: World, facing: float) -> float:
    """How far the vehicle is in front of the panel's centre plane (positive: in front)."""
    panel = world.layout.goal_panel
    pos = world.state.position_ned
    return -(
        (pos[0] - panel.north_m) * math.cos(facing) + (pos[1] - panel.east_m) * math.sin(facing)
    )


def test_flying_into_the_goal_panel_is_detected_counted_and_stopped():
    with World("box", 4, camera=None) as world:
        facing = _face_panel(world, 1.5)
        world.set_velocity_target_body(1.5, 0.0, 0.0, 0.0)
        events = []
        for _ in range(60):  # 4 s: far more than the 1.5 m to the board
            result = world.step(DT)
            events.append(result.new_collision)
            # never inside the board: the hull stays in front of its face
            assert _signed_distance_along(world, facing) > world.layout.goal_panel.half_x_m
        assert sum(events) == 1  # pushing on against the same board is one event
        assert result.collided and result.collisions == 1 and world.collisions == 1
        gap = _signed_distance_along(world, facing) - world.layout.goal_panel.half_x_m
        assert gap == pytest.approx(DRONE_RADIUS_M, abs=0.03)
        assert np.allclose(world.state.velocity_ned, 0.0)

        # back off, then hit it again: a second event
        world.set_velocity_target_body(-1.0, 0.0, 0.0, 0.0)
        for _ in range(15):
            assert not world.step(DT).collided
        world.set_velocity_target_body(1.0, 0.0, 0.0, 0.0)
        for _ in range(30):
            world.step(DT)
        assert world.collisions == 2


def test_walls_stop_the_vehicle_too():
    with World("box", 2, camera=None) as world:
        world.reset(start_altitude_m=1.2)
        world.set_velocity_target_ned(0.0, 2.0, 0.0, 0.0)  # due east, until the room's wall
        for _ in range(150):
            world.step(DT)
            if world.collisions:
                break
        assert world.collisions >= 1
        assert world.state.position_ned[1] < world.layout.room_half_east_m - DRONE_RADIUS_M + 0.02


def test_hovering_in_free_space_never_collides():
    for scenario in SCENARIOS:
        with World(scenario, 5, camera=None) as world:
            world.reset(start_altitude_m=1.2)
            start = world.state.position_ned.copy()
            for _ in range(75):  # 5 s
                result = world.step(DT)
                assert not result.collided
            assert result.collisions == 0
            assert np.allclose(world.state.position_ned, start, atol=1e-6)
            assert result.time_s == pytest.approx(5.0)


def _fly_reference_path(world: World, speed_m_s: float = 1.0, max_s: float = 40.0) -> bool:
    """Carrot-following along the layout's planned path with privileged position."""
    path = np.array(world.layout.reference_path_ned)
    goal = path[-1]
    target = 1
    for _ in range(round(max_s / DT)):
        pos = world.state.position_ned[:2]
        while target < len(path) - 1 and np.linalg.norm(path[target] - pos) < 0.3:
            target += 1
        to_target = path[target] - pos
        dist = float(np.linalg.norm(to_target))
        if np.linalg.norm(goal - pos) < 0.3:
            return True
        v = to_target / max(dist, 1e-9) * min(speed_m_s, dist * 2.0)
        climb = -(1.2 + world.state.position_ned[2]) * 2.0
        world.set_velocity_target_ned(float(v[0]), float(v[1]), -climb, 0.0)
        world.step(DT)
    return False


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_planned_path_is_flyable_without_collision(scenario):
    for seed in range(3):
        with World(scenario, seed, camera=None) as world:
            world.reset(start_altitude_m=1.2)
            assert _fly_reference_path(world), (scenario, seed)
            assert world.collisions == 0, (scenario, seed)


def test_barrier_straight_flight_hits_the_barrier():
    with World("barrier", 0, camera=None) as world:
        lay = world.layout
        world.reset(start_altitude_m=1.2)
        bearing = math.atan2(
            lay.goal_east_m - lay.start_east_m, lay.goal_north_m - lay.start_north_m
        )
        world.set_velocity_target_ned(math.cos(bearing), math.sin(bearing), 0.0, 0.0)
        for _ in range(round(15 / DT)):
            world.step(DT)
        assert world.collisions >= 1
        remaining = math.hypot(
            lay.goal_north_m - world.state.position_ned[0],
            lay.goal_east_m - world.state.position_ned[1],
        )
        assert remaining > 0.5  # it did not pass through to the goal


def test_reset_with_a_new_seed_rebuilds_the_layout_and_zeroes_the_count():
    with World("furniture", 1, camera=None) as world:
        _face_panel(world, 0.6)
        world.set_velocity_target_body(1.0, 0.0, 0.0, 0.0)
        for _ in range(30):
            world.step(DT)
        assert world.collisions == 1
        first = world.layout
        world.reset(2)
        assert world.layout.seed == 2 and world.layout != first and world.collisions == 0
        assert world.state.position_ned == pytest.approx(world.layout.start_ned)
        assert world.state.yaw_rad == pytest.approx(world.layout.start_yaw_rad)
        assert world.state.on_ground
