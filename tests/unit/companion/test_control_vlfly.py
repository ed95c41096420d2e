"""VLFly navigation: waypoint controller, topological route following, navigator wiring."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from companion.control.route import RouteFollower, TopologicalRoute, decide, load_route
from companion.control.takeoff_scan import TakeoffScan
from companion.control.vlfly_navigator import SCAN_CLIMB_MAX_S, VlflyNavigator, plan_interval_s
from companion.control.waypoint_controller import HeadingPidGains, WaypointController
from companion.types import Attitude, PositionNed, Telemetry

MAX_V, MAX_W, HZ = 0.3, 0.6, 10.0  # VLFly's deploy settings


@dataclass(frozen=True)
class Plan:
    """A hand-made prediction (same fields as PlannerOutput)."""

    distance: float
    waypoints: np.ndarray


def _plan(distance: float, x: float = 1.0, y: float = 0.0) -> Plan:
    wps = np.zeros((5, 4))
    wps[:, 0], wps[:, 1], wps[:, 2] = x, y, 1.0
    return Plan(distance, wps)


def _controller(**kw) -> WaypointController:
    return WaypointController(MAX_V, MAX_W, HZ, altitude_m=kw.pop("altitude_m", 1.5), **kw)


def _images(n: int, size: tuple[int, int] = (24, 32)) -> list[np.ndarray]:
    return [np.full((*size, 3), i * 20 % 256, dtype=np.uint8) for i in range(n)]


# --- controller -------------------------------------------------------------------------------


def test_straight_ahead_flies_forward_without_turning() -> None:
    cmd = _controller().command([1.0, 0.0], 1.5, now_s=2.0, dt_s=0.1)
    # Eq. 6 then v = dx / DT: a unit normalised step is v_max.
    assert cmd.forward_m_s == pytest.approx(MAX_V)
    assert cmd.yaw_rate_rad_s == 0.0 and cmd.right_m_s == 0.0 and cmd.down_m_s == 0.0
    assert cmd.time_s == 2.0
    assert _controller().command([0.5, 0.0], 1.5, 0.0).forward_m_s == pytest.approx(0.5 * MAX_V)


def test_left_waypoint_gives_negative_ned_yaw_rate_and_right_positive() -> None:
    left = _controller().command([1.0, 0.5], 1.5, 0.0, 0.1)
    right = _controller().command([1.0, -0.5], 1.5, 0.0, 0.1)
    assert left.yaw_rate_rad_s < 0 < right.yaw_rate_rad_s
    # Small angle, unsaturated: yaw rate = atan2(dy, dx) / DT with a small custom kp.
    ctl = _controller(gains=HeadingPidGains(kp_per_s=0.5))
    cmd = ctl.command([1.0, 0.2], 1.5, 0.0, 0.1)
    assert cmd.yaw_rate_rad_s == pytest.approx(-0.5 * math.atan2(0.2, 1.0))


def test_waypoint_behind_stops_forward_and_limits_hold() -> None:
    behind = _controller().command([-1.0, 0.1], 1.5, 0.0, 0.1)
    assert behind.forward_m_s == 0.0
    assert behind.yaw_rate_rad_s == pytest.approx(-MAX_W)  # turns left, the short way
    rng = np.random.default_rng(0)
    ctl = _controller(gains=HeadingPidGains(ki_per_s2=3.0, kd=0.5))
    for _ in range(200):
        cmd = ctl.command(rng.uniform(-20, 20, 2), rng.uniform(0, 3), 0.0, 0.1)
        assert 0.0 <= cmd.forward_m_s <= MAX_V
        assert abs(cmd.yaw_rate_rad_s) <= MAX_W
        assert abs(cmd.down_m_s) <= ctl.max_vertical_m_s


def test_slow_in_turns_scales_forward_speed_by_the_heading_errors_cosine() -> None:
    plain, slowed = _controller(), _controller(slow_in_turns=True)
    for y, cosine in ((0.0, 1.0), (1.0, math.cos(math.pi / 4)), (2.0, math.cos(math.atan(2)))):
        fast, slow = plain.command([1.0, y], 1.5, 0.0), slowed.command([1.0, y], 1.5, 0.0)
        assert fast.forward_m_s == pytest.approx(MAX_V)
        assert slow.forward_m_s == pytest.approx(MAX_V * cosine)
        assert slow.yaw_rate_rad_s == fast.yaw_rate_rad_s  # the turn itself is unchanged
    assert slowed.command([1e-3, 5.0], 1.5, 0.0).forward_m_s < 1e-3 * MAX_V  # nearly abeam
    assert slowed.command([-1.0, 0.1], 1.5, 0.0).forward_m_s == 0.0


def test_altitude_hold_direction_and_missing_altitude() -> None:
    ctl = _controller(altitude_m=2.0)
    assert ctl.command([1, 0], 1.0, 0.0).down_m_s < 0  # too low: climb (down negative)
    assert ctl.command([1, 0], 3.0, 0.0).down_m_s > 0  # too high: descend
    assert ctl.command([1, 0], None, 0.0).down_m_s == 0.0
    assert ctl.command([math.nan, 0], 1.0, 5.0).is_hover


def test_integral_term_accumulates_heading_error() -> None:
    ctl = _controller(gains=HeadingPidGains(kp_per_s=0.1, ki_per_s2=0.5))
    first = ctl.command([1.0, -0.1], 1.5, 0.0, 0.1).yaw_rate_rad_s
    for _ in range(5):
        later = ctl.command([1.0, -0.1], 1.5, 0.0, 0.1).yaw_rate_rad_s
    assert later > first > 0
    ctl.reset()
    assert ctl.command([1.0, -0.1], 1.5, 0.0, 0.1).yaw_rate_rad_s == pytest.approx(first)


# --- route ------------------------------------------------------------------------------------


def test_window_is_clipped_radius_around_closest() -> None:
    route = TopologicalRoute(_images(10), radius=2)
    assert list(route.window(0)) == [0, 1, 2]
    assert list(route.window(5)) == [3, 4, 5, 6, 7]
    assert list(route.window(9)) == [7, 8, 9]
    assert list(TopologicalRoute(_images(1)).window(0)) == [0]


def test_decide_stays_advances_and_arrives() -> None:
    w = range(3, 8)
    stay = decide(w, [9, 8, 6, 7, 9], close_threshold=5, goal_node=9)
    assert (stay.closest_node, stay.follow_node, stay.arrived) == (5, 5, False)
    adv = decide(w, [9, 8, 4, 7, 9], close_threshold=5, goal_node=9)
    assert (adv.best_node, adv.closest_node, adv.follow_node, adv.arrived) == (5, 6, 6, False)
    at_goal_far = decide(range(7, 10), [9, 8, 6], close_threshold=5, goal_node=9)
    assert (at_goal_far.closest_node, at_goal_far.arrived) == (9, False)
    at_goal = decide(range(7, 10), [9, 8, 2], close_threshold=5, goal_node=9)
    assert at_goal.arrived and at_goal.follow_node == 9


def test_follower_walks_the_route_and_follows_the_next_nodes_waypoints() -> None:
    follower = RouteFollower(TopologicalRoute(_images(4), radius=1, waypoint_index=4))
    # Tick 1: node 0 is close -> advance to 1 and fly node 1's waypoint (y marks the node).
    step, wp = follower.update([_plan(2, y=0.0), _plan(8, y=0.1)])
    assert follower.closest_node == 1 and wp[1] == pytest.approx(0.1)
    assert list(follower.candidates()) == [0, 1, 2]
    # Tick 2: the best is node 2 but not close -> it becomes the closest, no advance.
    step, wp = follower.update([_plan(9), _plan(7), _plan(6, y=0.2)])
    assert follower.closest_node == 2 and step.follow_node == 2 and wp[1] == pytest.approx(0.2)
    follower.update([_plan(9), _plan(3), _plan(7)])  # node 2 close -> 3 (the goal)
    assert follower.closest_node == 3 and not follower.arrived
    follower.update([_plan(9), _plan(1)])
    assert follower.arrived
    with pytest.raises(ValueError):
        follower.update([_plan(1)])  # wrong number of predictions for the window


def test_follower_arrives_when_the_planner_stops_at_the_goal_node() -> None:
    route = TopologicalRoute(_images(3), radius=1, goal_stop_waypoint=0.3, goal_stop_plans=2)
    follower = RouteFollower(route)
    follower.update([_plan(9, x=0.1), _plan(12, x=0.1)])  # stopped, but at node 0: no
    follower.update([_plan(3), _plan(9)])  # advance to node 1
    follower.update([_plan(9), _plan(3), _plan(12)])  # advance to 2, the goal
    assert follower.closest_node == 2 and follower.stopped_plans == 0
    # At the goal node the distance is far above goal_threshold (0.5): only the stop counts.
    step, _ = follower.update([_plan(19, x=0.1), _plan(14, x=0.2, y=0.1)])
    assert not step.arrived and follower.stopped_plans == 1
    step, _ = follower.update([_plan(19, x=0.1), _plan(16, x=1.0)])  # moving again: restart
    assert not step.arrived and follower.stopped_plans == 0
    follower.update([_plan(19), _plan(15, x=0.1)])
    step, _ = follower.update([_plan(9), _plan(17, x=0.0, y=0.2)])  # node 1 nearer: closest
    assert not step.arrived and follower.closest_node == 1 and follower.stopped_plans == 0
    follower.update([_plan(19), _plan(18), _plan(15, x=0.1)])  # back at the goal node
    step, _ = follower.update([_plan(19), _plan(17, x=0.0, y=0.2)])
    assert step.arrived and follower.arrived and step.goal_distance == 17
    assert follower.arrival_reason == "planner_stopped"
    # Off by default: the same plans never arrive.
    plain = RouteFollower(TopologicalRoute(_images(1)))
    for _ in range(5):
        plain.update([_plan(9, x=0.0)])
    assert not plain.arrived
    with pytest.raises(ValueError, match="goal_stop_plans"):
        TopologicalRoute(_images(2), goal_stop_plans=0)


def test_load_route_natural_order(tmp_path) -> None:
    for i in (10, 2, 0, 1):
        img = np.zeros((8, 8, 3), dtype=np.uint8)
        img[..., 0] = i * 10  # red only: checks the BGR -> RGB conversion too
        cv2.imwrite(str(tmp_path / f"{i}.jpg"), img[..., ::-1])
    (tmp_path / "notes.txt").write_text("ignored")
    route = load_route(tmp_path, radius=1)
    assert [round(int(im[0, 0, 0]) / 10) for im in route.images] == [0, 1, 2, 10]
    assert all(int(im[0, 0, 2]) < 5 for im in route.images)
    assert route.radius == 1
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError):
        load_route(tmp_path / "empty")


# --- navigator --------------------------------------------------------------------------------


class ScriptedPlanner:
    """Our own `PredictNodes` double: distances per node from a script, one row per tick."""

    def __init__(self, script: list[dict[int, float]]) -> None:
        self.script, self.calls = script, []

    def __call__(self, frame, nodes):
        self.calls.append(list(nodes))
        row = self.script[min(len(self.calls) - 1, len(self.script) - 1)]
        return [_plan(row.get(n, 20.0), x=1.0, y=0.3) for n in nodes]


def test_navigator_end_to_end_with_scripted_planner() -> None:
    route = TopologicalRoute(_images(3), radius=1)
    planner = ScriptedPlanner([{0: 8}, {0: 3}, {1: 2}, {2: 7}, {2: 1}])
    nav = VlflyNavigator(planner, route, _controller(altitude_m=1.5), PositionNed(5, 0, -1.5))
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.0))
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    assert nav.command(tel, 0.0, None).is_hover and planner.calls == []
    assert nav.command(tel, 0.0, np.zeros((4, 4), np.float32)).is_hover
    assert nav.dropped_frames == 1
    cmds = [nav.command(tel, 0.1 * i, frame) for i in range(1, 6)]
    assert planner.calls == [[0, 1], [0, 1], [0, 1, 2], [1, 2], [1, 2]]
    for cmd in cmds[:4]:
        assert cmd.forward_m_s == pytest.approx(MAX_V)
        assert cmd.yaw_rate_rad_s == pytest.approx(-MAX_W)  # waypoint to the left
        assert cmd.down_m_s < 0  # 1.0 m, holding 1.5 m: climb
    assert cmds[-1].is_hover and nav.arrived and nav.reached(PositionNed(0, 0, 0))
    assert nav.command(tel, 1.0, frame).is_hover and len(planner.calls) == 5
    assert nav.distance_to_goal_m(PositionNed(1, 0, 0)) == pytest.approx(4.0)
    nav.reset()
    assert not nav.arrived and nav.follower.closest_node == 0
    bare = VlflyNavigator(planner, route, _controller())
    assert math.isnan(bare.distance_to_goal_m(PositionNed(0, 0, 0)))


def test_goal_approach_caps_forward_speed_only_once_the_goal_node_is_closest() -> None:
    route = TopologicalRoute(_images(3), radius=1, close_threshold=5.0)
    # node 0 close -> advance to 1; node 1 close -> the goal node (2) is the closest
    script = [{0: 8}, {0: 3}, {1: 3}, {2: 7}]
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    capped = VlflyNavigator(ScriptedPlanner(script), route, _controller(), goal_approach_m_s=0.1)
    free = VlflyNavigator(ScriptedPlanner(script), route, _controller())
    for nav in (capped, free):
        speeds = [nav.command(tel, 0.1 * i, frame).forward_m_s for i in range(1, 5)]
        closest = nav.follower.closest_node
        assert closest == route.goal_node and not nav.arrived
        if nav is capped:
            assert speeds[:2] == pytest.approx([MAX_V, MAX_V]) and speeds[-1] == pytest.approx(0.1)
        else:
            assert speeds == pytest.approx([MAX_V] * 4)


def test_real_random_vint_wiring_and_batched_scoring_matches_planner() -> None:
    torch = pytest.importorskip("torch")
    from companion.control.vlfly_navigator import VintGoalScorer
    from models.planner.inference import PlannerOutput, VintPlanner
    from models.planner.vint import ViNT

    torch.manual_seed(0)
    model = ViNT().eval()
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, size=(3, 48, 64, 3), dtype=np.uint8)
    goals = [rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8) for _ in range(2)]
    route = TopologicalRoute(goals, radius=1, close_threshold=-1.0)  # never advances
    nav = VlflyNavigator(VintPlanner(model), route, _controller())
    scorer = VintGoalScorer(VintPlanner(model), goals)
    reference = VintPlanner(model)
    reference.set_goal(goals[1])
    for i, frame in enumerate(frames):
        cmd = nav.command(Telemetry(position_ned=PositionNed(0, 0, -1.5)), 0.1 * i, frame)
        assert 0.0 <= cmd.forward_m_s <= MAX_V and abs(cmd.yaw_rate_rad_s) <= MAX_W
        assert nav.last_waypoint is not None and nav.last_waypoint.shape == (4,)
        outputs = scorer(frame, [0, 1])
        assert len(outputs) == 2 and isinstance(outputs[1], PlannerOutput)
        assert outputs[1].waypoints.shape == (5, 4)
        # One obs encoding + batched goal fusion == the planner stepping with that one goal.
        ref = reference.step(frame)
        np.testing.assert_allclose(outputs[1].waypoints, ref.waypoints, rtol=1e-4, atol=1e-5)
        assert outputs[1].distance == pytest.approx(ref.distance, rel=1e-4, abs=1e-5)
    single = TopologicalRoute.single_goal(goals[0])
    assert len(single) == 1 and list(single.window(0)) == [0]


def test_mirror_average_is_left_right_symmetric_and_averages_both_views() -> None:
    torch = pytest.importorskip("torch")
    from companion.control.vlfly_navigator import VintGoalScorer
    from models.planner.inference import VintPlanner
    from models.planner.vint import ViNT

    torch.manual_seed(0)
    planner = VintPlanner(ViNT().eval())
    rng = np.random.default_rng(2)
    frames = rng.integers(0, 256, size=(3, 48, 64, 3), dtype=np.uint8)
    goals = [rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8) for _ in range(2)]
    mirror = [np.ascontiguousarray(image[:, ::-1]) for image in goals]
    averaged = VintGoalScorer(planner, goals, mirror_average=True)
    averaged_of_mirror = VintGoalScorer(planner, mirror, mirror_average=True)
    plain, plain_of_mirror = VintGoalScorer(planner, goals), VintGoalScorer(planner, mirror)
    for frame in frames:
        flipped = np.ascontiguousarray(frame[:, ::-1])
        out, out_m = averaged(frame, [0, 1]), averaged_of_mirror(flipped, [0, 1])
        ref, ref_m = plain(frame, [0, 1]), plain_of_mirror(flipped, [0, 1])
        for a, b, r, r_m in zip(out, out_m, ref, ref_m, strict=True):
            # The mirrored world gets the mirrored plan: y left and sin(heading) change sign.
            assert b.distance == pytest.approx(a.distance, rel=1e-4, abs=1e-5)
            np.testing.assert_allclose(b.waypoints * [1, -1, 1, -1], a.waypoints, atol=1e-4)
            # ... and that plan is the mean of the two single-view plans.
            assert a.distance == pytest.approx(0.5 * (r.distance + r_m.distance), abs=1e-4)
            mean_xy = 0.5 * (r.waypoints[:, :2] + r_m.waypoints[:, :2] * [1, -1])
            np.testing.assert_allclose(a.waypoints[:, :2], mean_xy, atol=1e-4)
            np.testing.assert_allclose(np.linalg.norm(a.waypoints[:, 2:], axis=1), 1.0, atol=1e-6)


@dataclass(frozen=True)
class CameraFrame:
    """The fields of companion.camera.Frame the navigator reads."""

    image_rgb: np.ndarray
    capture_time_s: float
    sequence: int


def test_plans_at_the_plan_rate_on_new_frames_only_and_steers_in_between() -> None:
    route = TopologicalRoute(_images(2), radius=1, close_threshold=-1.0)  # never advances
    planner = ScriptedPlanner([{0: 8}])
    nav = VlflyNavigator(planner, route, _controller(), plan_period_s=0.25, wall_clock=lambda: 0)
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))
    image = np.zeros((24, 32, 3), dtype=np.uint8)
    commands = []
    for tick in range(10):  # 10 Hz control, a new camera frame every other tick
        frame = CameraFrame(image, capture_time_s=0.0, sequence=1 + tick // 2)
        commands.append(nav.command(tel, 0.1 * tick, frame))
    # Plans at t = 0, 0.3 (0.2 is too soon), 0.6, 0.9 (0.8 is too soon): every 0.3 s here.
    assert len(planner.calls) == 4 and nav.plans == 4
    assert all(not c.is_hover for c in commands)  # the last waypoint is flown in between
    # The same frame twice is never planned on twice, whatever the period.
    eager = VlflyNavigator(ScriptedPlanner([{0: 8}]), route, _controller(), wall_clock=lambda: 0)
    for tick in range(3):
        eager.command(tel, 0.1 * tick, CameraFrame(image, 0.0, sequence=7))
    assert eager.plans == 1


@pytest.mark.parametrize(
    ("control_hz", "jitter_s", "ticks_per_plan"),
    [(20.0, 0.004, 5), (15.0, 0.0, 4), (16.0, 0.0, 4), (10.0, 0.004, 3)],
)
def test_plan_cadence_at_control_rates_with_tick_jitter(
    control_hz: float, jitter_s: float, ticks_per_plan: int
) -> None:
    """A real-time loop's ticks are a few ms off; 20 Hz must still plan every 0.25 s (5 ticks),
    not at 0.25 or 0.30 s by chance; lockstep 15 / 16 Hz keep every 4 ticks."""
    route = TopologicalRoute(_images(2), radius=1, close_threshold=-1.0)
    planner = ScriptedPlanner([{0: 8}])
    nav = VlflyNavigator(planner, route, _controller(), plan_period_s=0.25, wall_clock=lambda: 0)
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))
    image = np.zeros((24, 32, 3), dtype=np.uint8)
    planned_at = []
    for tick in range(60):
        late = jitter_s * ((-1) ** tick)  # alternately early and late
        before = nav.plans
        nav.command(tel, tick / control_hz + late, CameraFrame(image, 0.0, sequence=tick))
        if nav.plans > before:
            planned_at.append(tick)
    gaps = {b - a for a, b in itertools.pairwise(planned_at)}
    assert gaps == {ticks_per_plan}


def test_plan_interval_matches_the_navigators_cadence() -> None:
    assert plan_interval_s(0.25, 10.0) == pytest.approx(0.3)
    assert plan_interval_s(0.25, 20.0) == pytest.approx(0.25)
    assert plan_interval_s(0.25, 15.0) == pytest.approx(4 / 15)
    assert plan_interval_s(0.25, 16.0) == pytest.approx(0.25)
    assert plan_interval_s(0.25, 2.0) == pytest.approx(0.5)  # slower than the plan rate


def test_stale_frames_and_planner_faults_hover_and_are_counted() -> None:
    route = TopologicalRoute(_images(2), radius=1, close_threshold=-1.0)
    now = {"wall": 100.0}
    nav = VlflyNavigator(
        ScriptedPlanner([{0: 8}]),
        route,
        _controller(),
        max_frame_age_s=0.5,
        wall_clock=lambda: now["wall"],
    )
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))
    image = np.zeros((24, 32, 3), dtype=np.uint8)
    assert not nav.command(tel, 0.0, CameraFrame(image, 99.8, 1)).is_hover
    assert nav.command(tel, 0.1, CameraFrame(image, 99.0, 2)).is_hover  # 1 s old
    assert nav.stale_frames == 1

    def broken(frame, nodes):
        raise RuntimeError("CUDA error: device lost")

    faulty = VlflyNavigator(broken, route, _controller(), wall_clock=lambda: 0)
    assert faulty.command(tel, 0.0, image).is_hover
    assert faulty.command(tel, 0.1, image).is_hover
    assert faulty.planner_errors == 2 and faulty.plans == 0


def test_carry_waypoint_turns_it_with_the_commanded_yaw() -> None:
    from companion.types import VelocityCommand

    ctl = _controller()
    # A quarter turn to the left (NED yaw rate negative): the point on the left is now ahead,
    # and the predicted heading (straight ahead before) now points right.
    left_turn = VelocityCommand(0.0, 0.0, 0.0, -math.pi / 2, 0.0)
    carried = ctl.carry_waypoint([0.0, 2.0, 1.0, 0.0], left_turn, 1.0)
    np.testing.assert_allclose(carried, [2.0, 0.0, 0.0, -1.0], atol=1e-12)
    right_turn = VelocityCommand(MAX_V, 0.0, 0.0, 0.1, 0.0)  # 0.1 rad in 1 s, to the right
    carried = ctl.carry_waypoint([1.0, 0.0], right_turn, 1.0)
    np.testing.assert_allclose(carried, [math.cos(0.1), math.sin(0.1)])  # now a bit left
    # Translation is not carried (the vehicle would pass a waypoint one DT ahead).
    forward = VelocityCommand(MAX_V, 0.0, 0.0, 0.0, 0.0)
    assert ctl.carry_waypoint([1.0, 0.5], forward, 0.1).tolist() == [1.0, 0.5]
    assert ctl.carry_waypoint([1.0, 0.5], left_turn, 0.0).tolist() == [1.0, 0.5]


def test_carried_waypoint_lets_the_heading_error_decay_between_plans() -> None:
    route = TopologicalRoute(_images(2), radius=1, close_threshold=-1.0)  # never advances
    image = np.zeros((24, 32, 3), dtype=np.uint8)
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))
    ctl = _controller(gains=HeadingPidGains(kp_per_s=2.0))  # unsaturated: |w| < MAX_W

    def yaw_rates(carry: bool) -> list[float]:
        nav = VlflyNavigator(
            ScriptedPlanner([{0: 8}]), route, ctl, plan_period_s=1.0, carry_waypoint=carry
        )
        return [nav.command(tel, 0.1 * t, image).yaw_rate_rad_s for t in range(5)]

    held, carried = yaw_rates(False), yaw_rates(True)
    assert held == pytest.approx([held[0]] * 5) and held[0] < 0  # one plan, turning left
    assert carried[0] == pytest.approx(held[0])
    assert all(b > a for a, b in itertools.pairwise(carried))  # error decays
    assert all(r < 0 for r in carried)


def test_route_trace_records_each_plan_and_the_goal_nodes_distance() -> None:
    route = TopologicalRoute(_images(3), radius=1, goal_threshold=1.5, goal_stop_waypoint=None)
    planner = ScriptedPlanner([{0: 8}, {0: 3}, {1: 2}, {2: 2.5}, {2: 1}])
    nav = VlflyNavigator(planner, route, _controller(), PositionNed(5, 0, -1.5))
    tel = Telemetry(position_ned=PositionNed(1, 0, -1.5))
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    for i in range(5):
        nav.command(tel, 0.1 * i, frame)
    trace = nav.route_trace
    assert [row["closest_node"] for row in trace] == [0, 1, 2, 2, 2]
    # The goal node (2) is scored from the third plan on (window [0, 2]).
    assert [row["goal_distance"] for row in trace] == [None, None, 20.0, 2.5, 1.0]
    assert [row["arrived"] for row in trace] == [False] * 4 + [True]
    assert {row["true_goal_distance_m"] for row in trace} == {4.0}
    assert nav.planning_stats()["min_goal_distance"] == 1.0
    assert nav.planning_stats()["arrival"] == "goal_distance"
    nav.reset()
    assert nav.route_trace == []


# --- take-off scan ----------------------------------------------------------------------------


def _scan_until_done(scan: TakeoffScan, distance_at, hz: float = 4.0, max_s: float = 30.0):
    """Feed the scan the distance at the heading its own commands have turned it to."""
    heading, t, rate = 0.0, 0.0, 0.0
    while t < max_s:
        heading += rate / hz if t > 0 else 0.0
        rate = scan.update(distance_at(heading), t)
        if rate is None:
            return heading, t
        t += 1.0 / hz
    raise AssertionError("the scan never ended")


def test_takeoff_scan_turns_once_then_stops_facing_the_best_score() -> None:
    scan = TakeoffScan(yaw_rate_rad_s=1.0, tolerance=0.3)
    best = 2.0  # rad clockwise of the start heading: where the node looks closest

    def distance_at(heading: float) -> float:
        off = abs(math.remainder(heading - best, 2 * math.pi))
        return 3.0 + 8.0 * off

    heading, t = _scan_until_done(scan, distance_at)
    assert scan.done and scan.duration_s == pytest.approx(t)
    assert 2 * math.pi <= t < 2 * math.pi + best + 0.6  # one turn, then on to the best heading
    assert abs(math.remainder(heading - best, 2 * math.pi)) < 0.3
    assert scan.best_distance == pytest.approx(3.0, abs=8 * 0.13)
    assert scan.update(3.0, t + 1) is None  # over for good, until reset
    paused = TakeoffScan(yaw_rate_rad_s=1.0)
    paused.update(5.0, 0.0)
    paused.pause()  # hovered from 0 to 10 s: not a turn
    paused.update(5.0, 10.0)
    assert paused.turned_rad == 0.0 and paused.phase == "sweep" and paused.started_s == 0.0
    scan.reset()
    assert not scan.done and scan.update(5.0, 0.0) == 1.0


def test_takeoff_scan_gives_up_after_a_second_turn_and_survives_bad_scores() -> None:
    # The best score came once and never again (a node seen by chance): hand over anyway.
    scores = itertools.chain([1.0], itertools.repeat(9.0))
    _, t = _scan_until_done(TakeoffScan(1.0, tolerance=0.5), lambda h: next(scores))
    assert t == pytest.approx(4 * math.pi, abs=0.5)  # two turns, to a plan period each
    # No finite score at all (NaN from a broken model): one turn, then hand over.
    _, t = _scan_until_done(TakeoffScan(1.0), lambda h: math.nan)
    assert t == pytest.approx(2 * math.pi, abs=0.25)
    with pytest.raises(ValueError):
        TakeoffScan(0.0)


class TurningScorer:
    """`PredictNodes` double for a vehicle turning at ``rate`` from heading 0, planned at ``hz``:
    node 1 looks close (2) only around heading ``best``; after the scan every node scores 8."""

    def __init__(self, rate: float, hz: float, best: float) -> None:
        self.rate, self.hz, self.best = rate, hz, best
        self.calls: list[list[int]] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, frame, nodes):
        heading = self.rate * len(self.calls) / self.hz
        self.calls.append(list(nodes))
        near = abs(math.remainder(heading - self.best, 2 * math.pi)) < 0.2
        return [_plan(2.0 if (n == 1 and near and nodes == [1]) else 8.0) for n in nodes]


def test_navigator_scans_in_place_before_following_the_route() -> None:
    route = TopologicalRoute(_images(3), radius=1, close_threshold=-1.0)
    tick_hz, best = 8.0, 1.0  # the scan scores every new frame: here, every 8 Hz tick
    scorer = TurningScorer(MAX_W, tick_hz, best)
    scan = TakeoffScan(MAX_W)
    nav = VlflyNavigator(scorer, route, _controller(), plan_period_s=0.25, takeoff_scan=scan)
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.4))  # within 0.15 m of the route's 1.5
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    commands = [nav.command(tel, i / tick_hz, frame) for i in range(8 * 30)]  # 30 s
    assert scan.done and scan.duration_s is not None
    assert nav.planning_stats()["takeoff_scan_s"] == scan.duration_s
    # One full turn, then on to the best heading in the second: 2 pi + 1 rad at 0.6 rad/s (it
    # stops on entering the scorer's +-0.2 rad window, within a tick).
    assert scan.duration_s == pytest.approx((2 * math.pi + best) / MAX_W, abs=0.5)
    n_scan = scorer.calls.index([0, 1])
    assert scorer.calls[:n_scan] == [[1]] * n_scan  # only node 1 is scored while scanning
    turning = commands[: n_scan - 1]  # the last scoring tick already follows the route
    assert all(c.forward_m_s == 0 and c.yaw_rate_rad_s == pytest.approx(MAX_W) for c in turning)
    assert all(c.down_m_s < 0 for c in turning)  # altitude held while turning (1.4 -> 1.5 m)
    # Route following begins on the frame the scan ended on, from a fresh context at node 0,
    # then plans at its own rate (every 0.25 s: every other tick).
    assert commands[n_scan - 1].forward_m_s > 0 and nav.plans > 0
    assert scorer.resets == n_scan + 1 and nav.follower.closest_node == 0
    assert len(scorer.calls) - n_scan == pytest.approx((len(commands) - n_scan) / 2, abs=1)
    # Camera frames: one score per new frame, none for a frame seen before.
    framed = VlflyNavigator(
        TurningScorer(MAX_W, 4.0, best), route, _controller(), takeoff_scan=TakeoffScan(MAX_W)
    )
    for tick in range(6):
        framed.command(tel, tick / tick_hz, CameraFrame(frame, 0.0, sequence=1 + tick // 2))
    assert len(framed.predict.calls) == 3  # type: ignore[attr-defined]
    nav.reset()
    assert not scan.done


def test_the_scan_waits_for_the_routes_altitude_climbing_without_turning() -> None:
    route = TopologicalRoute(_images(3), radius=1, close_threshold=-1.0)
    scorer = TurningScorer(MAX_W, 8.0, 1.0)
    scan = TakeoffScan(MAX_W)
    nav = VlflyNavigator(scorer, route, _controller(), takeoff_scan=scan)
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    low = Telemetry(position_ned=PositionNed(0, 0, -0.8))  # a take-off that ended short
    climbing = [nav.command(low, i / 8.0, frame) for i in range(16)]  # 2 s
    assert scorer.calls == [] and scan.started_s is None  # nothing scored below the altitude
    assert all(c.yaw_rate_rad_s == 0 and c.forward_m_s == 0 and c.down_m_s < 0 for c in climbing)
    there = Telemetry(position_ned=PositionNed(0, 0, -1.45))
    assert nav.command(there, 2.0, frame).yaw_rate_rad_s == pytest.approx(MAX_W)
    assert scan.started_s == 2.0 and scorer.calls == [[1]]
    # A vehicle that never gets there scans anyway after SCAN_CLIMB_MAX_S.
    stuck_scan = TakeoffScan(MAX_W)
    stuck = VlflyNavigator(TurningScorer(MAX_W, 8.0, 1.0), route, _controller(),
                           takeoff_scan=stuck_scan)  # fmt: skip
    for i in range(int(SCAN_CLIMB_MAX_S * 8) + 2):
        stuck.command(low, i / 8.0, frame)
    assert stuck_scan.started_s == pytest.approx(SCAN_CLIMB_MAX_S)


def test_the_altitude_hold_flies_the_height_above_home() -> None:
    """PX4's local origin is where its estimator started, not the ground: holding -down_m flew
    the camera half a metre under the route's height on SIH."""
    route = TopologicalRoute(_images(3), radius=1, close_threshold=-1.0)
    nav = VlflyNavigator(TurningScorer(MAX_W, 8.0, 1.0), route, _controller(),
                         takeoff_scan=TakeoffScan(MAX_W))  # fmt: skip
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    # z = -1.5 is the route's height above the origin, but home sits 0.5 m above the origin.
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5), home_ned=PositionNed(0, 0, -0.5))
    command = nav.command(tel, 0.0, frame)
    assert command.down_m_s < 0 and command.yaw_rate_rad_s == 0  # climbs before it scans


def test_the_scan_keeps_station_against_drift_with_the_autopilots_position() -> None:
    route = TopologicalRoute(_images(3), radius=1, close_threshold=-1.0)
    nav = VlflyNavigator(
        TurningScorer(MAX_W, 8.0, 1.0), route, _controller(), takeoff_scan=TakeoffScan(MAX_W)
    )
    frame = np.zeros((24, 32, 3), dtype=np.uint8)
    facing_east = Attitude(0.0, 0.0, math.pi / 2)

    def at(north: float, east: float) -> Telemetry:
        return Telemetry(position_ned=PositionNed(north, east, -1.5), attitude=facing_east)

    first = nav.command(at(0.0, 0.0), 0.0, frame)  # the scan begins here
    assert first.forward_m_s == 0 and first.right_m_s == 0
    drifted = nav.command(at(0.2, 0.0), 0.125, frame)  # 0.2 m north of it, facing east
    assert drifted.yaw_rate_rad_s == pytest.approx(MAX_W)
    # back south: for a vehicle facing east that is to its right
    assert drifted.forward_m_s == pytest.approx(0.0, abs=1e-9)
    assert drifted.right_m_s == pytest.approx(0.2)
    far = nav.command(at(0.0, -2.0), 0.25, frame)  # 2 m west: capped at 0.3 m/s, forward
    assert far.forward_m_s == pytest.approx(0.3) and far.right_m_s == pytest.approx(0.0, abs=1e-9)
    # Without heading (the lockstep evaluation's altimeter only), nothing is added.
    blind = VlflyNavigator(
        TurningScorer(MAX_W, 8.0, 1.0), route, _controller(), takeoff_scan=TakeoffScan(MAX_W)
    )
    altimeter = Telemetry(position_ned=PositionNed(0.0, 0.0, -1.5))
    blind.command(altimeter, 0.0, frame)
    moved = Telemetry(position_ned=PositionNed(0.3, 0.0, -1.5))  # drifted, but no heading
    assert blind.command(moved, 0.125, frame).right_m_s == 0


def test_single_goal_mode_skips_the_takeoff_scan() -> None:
    """A route of only the goal image has no near node to face: follow it from the first tick."""
    route = TopologicalRoute(_images(1), radius=1, close_threshold=-1.0)
    scorer = TurningScorer(MAX_W, 8.0, 1.0)
    nav = VlflyNavigator(scorer, route, _controller(), takeoff_scan=TakeoffScan(MAX_W))
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))
    command = nav.command(tel, 0.0, np.zeros((24, 32, 3), dtype=np.uint8))
    assert nav.takeoff_scan is None and nav.planning_stats()["takeoff_scan_s"] is None
    assert scorer.calls == [[0]] and nav.plans == 1 and command.yaw_rate_rad_s != MAX_W


class AlternatingPlanner:
    """Plans whose waypoints alternate left and right of straight ahead, plan by plan."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, frame, nodes):
        self.calls += 1
        side = 1.0 if self.calls % 2 else -1.0
        wps = np.array([[k + 1.0, side * (k + 1.0), 1.0, 0.0] for k in range(5)])
        return [Plan(20.0, wps) for _ in nodes]


def test_ensemble_averages_each_plan_with_the_earlier_ones() -> None:
    """Alternating plans: flown alone, every command turns hard; ensembled, the second plan's
    waypoint is averaged with the first's prediction for the same moment and turns far less."""
    from companion.control.waypoint_ensemble import WaypointEnsemble

    route = TopologicalRoute(_images(2), radius=1, waypoint_index=1)
    image = np.zeros((24, 32, 3), dtype=np.uint8)
    tel = Telemetry(position_ned=PositionNed(0, 0, -1.5))

    def yaw_rates(ensemble: WaypointEnsemble | None) -> list[float]:
        ctl = _controller(gains=HeadingPidGains(kp_per_s=0.2))  # unsaturated
        nav = VlflyNavigator(
            AlternatingPlanner(), route, ctl, plan_period_s=1 / HZ, ensemble=ensemble
        )
        return [nav.command(tel, t / HZ, image).yaw_rate_rad_s for t in range(2)]

    alone = yaw_rates(None)
    ensembled = yaw_rates(WaypointEnsemble(1, scale_m=MAX_V / HZ, period_s=1 / HZ))
    assert alone[0] == pytest.approx(ensembled[0]) and alone[0] < 0  # first plan: left
    assert alone[1] > 0 and abs(ensembled[1]) < 0.5 * abs(alone[1])
