"""The paper's metrics on hand-made trajectories with known answers."""

import itertools

import numpy as np
import pytest

from sitl.datagen import generate
from sitl.eval.metrics import aggregate, episode_metrics, horizontal_path_length_m
from sitl.eval.seeds import (
    EVAL_SEED_START,
    TRAIN_SEED_END,
    VALIDATION_SEED_START,
    eval_seeds,
    train_seeds,
    validation_seeds,
)

GOAL = (5.0, 0.0)


def line(a, b, n=51):
    t = np.linspace(0, 1, n)[:, None]
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a))


def test_straight_success_has_spl_one():
    m = episode_metrics(line((0, 0), (4.6, 0)), GOAL, shortest_path_m=5.0)
    assert m.success and m.oracle_success
    assert m.ne_m == pytest.approx(0.4)
    assert m.path_length_m == pytest.approx(4.6)
    assert m.spl == pytest.approx(1.0)  # shortest / max(shortest, 4.6)


def test_overshoot_is_oracle_success_but_not_success():
    traj = np.vstack([line((0, 0), (5.0, 0.3)), line((5.0, 0.3), (7.0, 0.0))[1:]])
    m = episode_metrics(traj, GOAL, shortest_path_m=5.0)
    assert m.oracle_success and not m.success
    assert m.ne_m == pytest.approx(2.0)
    assert m.spl == 0.0


def test_detour_twice_the_shortest_has_spl_half():
    # 0,0 -> 0,2.5 -> 5,2.5 -> 5,0 : 2.5 + 5 + 2.5 = 10 = twice the shortest path of 5
    pts = [(0, 0), (0, 2.5), (5, 2.5), (5, 0)]
    traj = np.vstack([line(a, b)[:-1] for a, b in itertools.pairwise(pts)] + [[pts[-1]]])
    assert horizontal_path_length_m(traj) == pytest.approx(10.0)
    m = episode_metrics(traj, GOAL, shortest_path_m=5.0)
    assert m.success and m.spl == pytest.approx(0.5)


def test_crash_inside_the_radius_is_not_success():
    m = episode_metrics(line((0, 0), (4.8, 0)), GOAL, 5.0, collisions=1, crashed=True)
    assert not m.success and m.oracle_success and m.spl == 0.0


def test_vertical_motion_does_not_count():
    traj = np.array([[0, 0, -1.2], [0, 0, -2.0], [4.7, 0, -1.2]])
    assert episode_metrics(traj, GOAL, 5.0).path_length_m == pytest.approx(4.7)


def test_aggregate_counts():
    eps = [
        episode_metrics(line((0, 0), (4.6, 0)), GOAL, 5.0),  # success, SPL 1
        episode_metrics(line((0, 0), (3.0, 0)), GOAL, 5.0, timeout=True),  # NE 2
        episode_metrics(line((0, 0), (1.0, 0)), GOAL, 5.0, collisions=2, crashed=True),  # NE 4
        episode_metrics(line((0, 0), (5.0, 0.4)), GOAL, 5.0, collisions=1),  # success w/ bump
    ]
    agg = aggregate(eps)
    assert agg["episodes"] == 4
    assert agg["SR"] == pytest.approx(50.0) and agg["OS"] == pytest.approx(50.0)
    assert agg["NE"] == pytest.approx((0.4 + 2.0 + 4.0 + 0.4) / 4)
    assert agg["SPL"] == pytest.approx((1.0 + 5.0 / np.hypot(5.0, 0.4)) / 4)
    assert agg["collisions"] == 3 and agg["episodes_with_collision"] == 2
    assert agg["crashes"] == 1 and agg["timeouts"] == 1
    with pytest.raises(ValueError):
        aggregate([])


def test_bad_trajectory_is_refused():
    with pytest.raises(ValueError):
        episode_metrics(np.zeros((0, 2)), GOAL, 5.0)


def test_seed_ranges_are_disjoint_and_barrier_is_held_out():
    ev = eval_seeds("box", 5, base_seed=3)
    assert ev == [EVAL_SEED_START + 3 + i for i in range(5)]
    tr = train_seeds("furniture", 100)
    assert max(tr) < TRAIN_SEED_END <= EVAL_SEED_START
    with pytest.raises(ValueError, match="held out"):
        train_seeds("barrier", 1)
    with pytest.raises(ValueError):
        train_seeds("box", 10, base_seed=TRAIN_SEED_END - 5)


def test_data_runs_never_reach_the_validation_layouts(tmp_path):
    """The layouts that choose a checkpoint (9000-9999) must never have been flown for data."""
    last = train_seeds("box", 5, base_seed=VALIDATION_SEED_START - 5)[-1]
    assert last == VALIDATION_SEED_START - 1
    with pytest.raises(ValueError, match="validation layouts"):
        train_seeds("box", 10, base_seed=VALIDATION_SEED_START - 5)
    with pytest.raises(ValueError, match="validation layouts"):
        generate(tmp_path, ["barrier"], episodes=2, seed=VALIDATION_SEED_START, allow_held_out=True)
    assert set(validation_seeds("box", 1000)).isdisjoint(range(VALIDATION_SEED_START))
    with pytest.raises(ValueError):
        eval_seeds("moon", 1)
