"""Goal-switch demonstrations: toward a decoy panel, then the expert to the target."""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from models.planner.dataset import ViNTDataset
from sitl import datagen
from sitl.env import NavigationEnv
from sitl.goal_switch import Switch, fly_switch_episode, switch_pairs
from sitl.world import CameraConfig, generate_layout

SMALL_CAMERA = CameraConfig(width=85, height=64)


def test_switch_pairs_are_every_ordered_pair_of_distinct_goals() -> None:
    room = generate_layout("box", 6600, 3)
    pairs = switch_pairs(room)
    assert len(pairs) == 6 and len(set(pairs)) == 6
    assert all(t != d and 0 <= t < 3 and 0 <= d < 3 for t, d in pairs)


@pytest.mark.render
def test_the_expert_approaches_the_decoy_then_flies_to_the_target() -> None:
    room = generate_layout("box", 6601, 3)
    env = NavigationEnv("box", SMALL_CAMERA, control_hz=16.0, max_episode_s=60.0)
    rule = Switch()
    try:
        episode = fly_switch_episode(env, room, target=1, decoy=2, rate_hz=4.0, rule=rule)
    finally:
        env.close()
    assert episode.reached and episode.switch_frame == rule.context
    decoy, target = room.goals[2], room.goals[1]
    at_switch = episode.positions_ned[episode.switch_frame, :2]
    # switched near the decoy's goal point (checked on recorded frames: up to 0.25 m late)
    assert math.dist(at_switch, (decoy.north_m, decoy.east_m)) <= rule.distance_m[1] + 0.01
    assert episode.switch_distance_m >= rule.distance_m[0] - 0.3
    end = episode.positions_ned[-1, :2]
    assert math.dist(end, (target.north_m, target.east_m)) <= 0.6
    assert len(episode.frames) == len(episode.positions_ned) == len(episode.yaws_ned)


@pytest.mark.render
def test_datagen_switch_writes_one_labelled_demonstration_per_pair(tmp_path: Path) -> None:
    records = datagen.generate(
        tmp_path, ["box"], 1, seed=6600, camera=SMALL_CAMERA, goals=2, switch=True
    )
    names = {"box_6600_g0_from1", "box_6600_g1_from0"}
    meta = json.loads((tmp_path / "dataset.json").read_text())
    assert meta["goal_switch"] is True and set(meta["hand_overs"]) == names
    written = [r for r in records if r.path is not None]
    assert {r.path.name for r in written} == names
    room = generate_layout("box", 6600, 2)
    goals = {g.item: g for g in room.goals}
    for record in written:
        with open(record.path / "traj_data.pkl", "rb") as f:
            data = pickle.load(f)
        end_ne = (data["position"][-1, 0], -data["position"][-1, 1])  # ViNT frame -> NED
        goal = goals[record.goal_item]
        assert math.dist(end_ne, (goal.north_m, goal.east_m)) <= 0.6
        assert np.isfinite(data["yaw"]).all()
    # The approach frames are context only: every sample starts at the switch or after it.
    dataset = ViNTDataset(tmp_path)
    assert min(t for _, t in dataset.index) == 5


def test_datagen_switch_refuses_one_goal_rooms_and_learner_or_noise(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="several goals"):
        datagen.generate(tmp_path, ["box"], 1, switch=True)
    with pytest.raises(ValueError, match="neither --learner nor --noise"):
        datagen.generate(tmp_path, ["box"], 1, goals=3, switch=True, noise=1.0)
