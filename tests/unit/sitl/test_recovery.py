"""Recovery demonstrations (HG-DAgger): hand-over rules, replanning, what gets labelled."""

from __future__ import annotations

import itertools
import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from sitl import datagen
from sitl.env import NavigationEnv
from sitl.eval.baselines import (
    HULL_RADIUS_M,
    MAX_SPEED_M_S,
    ExpertPolicy,
    StraightLinePolicy,
    UnicycleExpertPolicy,
    clearance_m,
)
from sitl.recovery import HandOver, distance_to_path_m, fly_recovery_episode, replan_from
from sitl.world import CameraConfig, generate_layout, line_blocked, path_length_m

SMALL_CAMERA = CameraConfig(width=85, height=64)


def test_distance_to_path_on_known_points() -> None:
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    assert distance_to_path_m(path, np.array([1.0, 0.5])) == pytest.approx(0.5)
    assert distance_to_path_m(path, np.array([3.0, 1.0])) == pytest.approx(1.0)
    assert distance_to_path_m(path, np.array([-3.0, 4.0])) == pytest.approx(5.0)  # past the start
    assert distance_to_path_m(path[:1], np.array([3.0, 4.0])) == pytest.approx(5.0)


def test_clearance_counts_obstacles_and_room_walls() -> None:
    layout = generate_layout("partition", 3)
    wall = layout.obstacles[0]
    # The wall's centre is inside its footprint: zero clearance.
    assert clearance_m(layout, np.array([wall.north_m, wall.east_m])) == 0.0
    near_room_wall = np.array([layout.room_half_north_m - 0.3, 0.0])
    assert clearance_m(layout, near_room_wall) <= 0.3 + 1e-9


def test_replan_from_a_point_near_a_wall_reaches_the_goal_clear_of_everything() -> None:
    layout = generate_layout("partition", 3)
    wall = layout.obstacles[0]
    c, s = math.cos(wall.yaw_rad), math.sin(wall.yaw_rad)
    # 0.3 m off the wall's long face (closer than the usual planning clearance of 0.35 m).
    if wall.half_x_m >= wall.half_y_m:
        off = np.array([-s, c]) * (wall.half_y_m + 0.3)
    else:
        off = np.array([c, s]) * (wall.half_x_m + 0.3)
    start = np.array([wall.north_m, wall.east_m]) + off
    if clearance_m(layout, start) < 0.25:  # the other side of the wall is nearer something else
        start = np.array([wall.north_m, wall.east_m]) - off
    replanned = replan_from(layout, start)
    assert replanned is not None
    path = replanned.reference_path_ned
    assert path[0] == pytest.approx(tuple(start)) and path[-1] == pytest.approx(layout.goal_ne)
    obstacles = layout.all_obstacles()
    assert not any(line_blocked(obstacles, a, b) for a, b in itertools.pairwise(path))
    assert layout.reference_path_ned != path  # the original layout is untouched


@pytest.mark.render
@pytest.mark.parametrize("expert", [ExpertPolicy, UnicycleExpertPolicy])
def test_hand_over_when_the_learner_heads_into_a_wall_and_only_the_expert_is_labelled(
    expert: type[ExpertPolicy],
) -> None:
    env = NavigationEnv("partition", SMALL_CAMERA, control_hz=16.0, max_episode_s=60.0)
    try:
        rule = HandOver(random_fraction=(50.0, 51.0))  # no random hand-over: trouble only
        ok, frames, positions, yaws, why = fly_recovery_episode(
            env, 3, 4.0, StraightLinePolicy(), rule, expert=expert
        )
        assert env.world is not None
        layout = env.world.layout
    finally:
        env.close()
    # The straight line to the goal is blocked by a partition wall (by construction).
    assert ok and why["why"] in ("clearance", "deviation")
    assert len(frames) == len(positions) == len(yaws)
    first_sample = why["hand_over_frame"]
    assert first_sample <= rule.context  # at most `context` learner frames, kept as context
    assert len(frames) - first_sample >= 2
    # From the hand-over on the expert flies clear: every labelled position keeps the hull off.
    north_east = np.stack([positions[:, 0], -positions[:, 1]], axis=1)  # ViNT frame -> NED
    assert min(clearance_m(layout, p) for p in north_east[first_sample:]) > HULL_RADIUS_M
    assert math.dist(north_east[-1], layout.goal_ne) <= 0.5 + 0.1


class _TurnThenExpert:
    """A learner that first turns in place for ``turn_s`` (like the take-off scan), then flies
    the expert's path."""

    needs_camera = False

    def __init__(self, turn_s: float) -> None:
        self.turn_s = turn_s
        self.expert = ExpertPolicy()

    def reset(self, layout) -> None:
        self.expert.reset(layout)

    def act(self, observation, info) -> np.ndarray:
        if float(info["sim_time_s"]) < self.turn_s:
            return np.array([0.0, 0.0, 0.0, 0.8], dtype=np.float32)
        return self.expert.act(observation, info)


@pytest.mark.render
def test_the_random_hand_over_is_timed_from_the_learners_departure_not_its_scan() -> None:
    env = NavigationEnv("box", SMALL_CAMERA, control_hz=16.0, max_episode_s=60.0)
    try:
        rule = HandOver(random_fraction=(0.2, 0.2))
        ok, _, _, _, why = fly_recovery_episode(env, 0, 4.0, _TurnThenExpert(5.0), rule)
        assert env.world is not None
        layout = env.world.layout
    finally:
        env.close()
    path_s = path_length_m([tuple(p) for p in layout.reference_path_ned]) / MAX_SPEED_M_S
    assert ok and why["why"] == "random"
    assert why["departed_s"] >= 5.0  # still at the start while it turned
    # One recorded frame (0.25 s) of slack; timed from the start it would come at 0.2 * path_s.
    assert (
        why["departed_s"] + 0.2 * path_s
        <= why["hand_over_s"]
        <= why["departed_s"] + 0.2 * path_s + 0.3
    )
    assert why["hand_over_s"] > 5.0 + 0.2 * path_s


@pytest.mark.render
def test_a_learner_that_needs_no_help_yields_no_demonstration() -> None:
    env = NavigationEnv("box", SMALL_CAMERA, control_hz=16.0, max_episode_s=60.0)
    try:
        rule = HandOver(random_fraction=(50.0, 51.0))
        ok, frames, _, _, why = fly_recovery_episode(env, 0, 4.0, ExpertPolicy(), rule)
    finally:
        env.close()
    assert not ok and frames == [] and why["why"] == "never"


@pytest.mark.render
def test_datagen_with_the_committed_checkpoint_as_learner(tmp_path: Path) -> None:
    from models.planner.checkpoint import DEFAULT_CHECKPOINT
    from models.planner.dataset import ViNTDataset

    records = datagen.generate(
        tmp_path, ["partition"], 2, seed=7, learner_checkpoint=str(DEFAULT_CHECKPOINT)
    )
    meta = json.loads((tmp_path / "dataset.json").read_text())
    assert meta["learner_checkpoint"] == str(DEFAULT_CHECKPOINT)
    assert set(meta["hand_overs"]) == {"partition_7", "partition_8"}
    written = [r for r in records if r.path is not None]
    assert written, meta["hand_overs"]
    # Every sample is an expert frame: the first is the hand-over (frame `context`) or later.
    data = ViNTDataset(tmp_path)
    assert len(data) > 0 and min(t for _, t in data.index) == 5


@pytest.mark.render
def test_multi_goal_recovery_round_labels_the_experts_flight_to_each_goal(
    tmp_path: Path,
) -> None:
    """`--goals 3 --learner`: the committed checkpoint flies the room to each goal in turn (its
    route recorded to that goal), the expert takes over; every kept trajectory ends at its own
    goal and the hand-overs are keyed by room and goal."""
    from models.planner.checkpoint import DEFAULT_CHECKPOINT

    records = datagen.generate(
        tmp_path, ["box"], 1, seed=6400, learner_checkpoint=str(DEFAULT_CHECKPOINT), goals=3
    )
    meta = json.loads((tmp_path / "dataset.json").read_text())
    assert set(meta["hand_overs"]) == {"box_6400_g0", "box_6400_g1", "box_6400_g2"}
    room = generate_layout("box", 6400, 3)
    assert [r.goal_item for r in records] == [g.item for g in room.goals]
    goals = {g.item: g for g in room.goals}
    written = [r for r in records if r.path is not None]
    assert written, meta["hand_overs"]
    for record in written:
        with open(record.path / "traj_data.pkl", "rb") as f:
            data = pickle.load(f)
        end = (data["position"][-1, 0], -data["position"][-1, 1])
        goal = goals[record.goal_item]
        assert math.dist(end, (goal.north_m, goal.east_m)) <= 0.6


def test_datagen_refuses_noise_with_a_learner(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--noise and --learner"):
        datagen.generate(tmp_path, ["box"], 1, noise=1.0, learner_checkpoint="x.pt")


def test_datagen_names_a_learner_checkpoint_it_cannot_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.pt"
    argv = ["--out", str(tmp_path / "out"), "--scenario", "box", "--episodes", "1"]
    assert datagen.main([*argv, "--learner", str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "not found" in err and "Traceback" not in err
