"""The VLFly method in the lockstep evaluation: route recording, one episode, vision only."""

import json
import math

import numpy as np
import pytest

from sitl.eval import runner
from sitl.eval.runner import EpisodeOptions, MethodSpec, run_episode
from sitl.eval.seeds import eval_seeds
from sitl.eval.vlfly_method import (
    VlflyGoalImagePolicy,
    VlflyPolicy,
    record_route,
    register,
)
from sitl.world import generate_layout

pytestmark = [
    pytest.mark.render,
    pytest.mark.filterwarnings("ignore:vlfly eval.*untrained:RuntimeWarning"),
]

SEED = eval_seeds("box", 1, 0)[0]


@pytest.fixture(scope="module")
def layout():
    return generate_layout("box", SEED)


def test_route_recording_ends_at_the_goal(layout):
    images, goal_distance = record_route(layout)
    assert len(images) >= 2
    assert goal_distance < 0.6
    assert all(img.dtype == np.uint8 and img.shape == (120, 160, 3) for img in images)
    # about one image per second of a flight at <= 1 m/s, plus start and goal
    assert len(images) <= math.ceil(layout.shortest_path_m / 0.5) + 3


def test_route_can_be_recorded_by_the_unicycle_expert():
    # furniture 99: the reference path leaves the start 99 deg off the start heading
    # (tests/test_datagen.py); the unicycle pilot turns in place first, so it flies longer and
    # its route holds more images, and it still ends at the goal.
    sharp = generate_layout("furniture", 99)
    holonomic, _ = record_route(sharp)
    unicycle, goal_distance = record_route(sharp, expert="unicycle")
    assert goal_distance < 0.6
    assert len(unicycle) > len(holonomic)
    assert not np.array_equal(unicycle[1], holonomic[1])
    with pytest.raises(ValueError, match="route expert must be one of"):
        record_route(sharp, expert="pilot")
    with pytest.raises(ValueError, match="route expert must be one of"):
        VlflyPolicy(checkpoint="", route_expert="pilot")


def test_register_adds_both_methods():
    register()
    assert runner.METHODS["vlfly"].factory is VlflyPolicy
    assert runner.METHODS["vlfly_goal"].factory is VlflyGoalImagePolicy
    assert runner.METHODS["vlfly"].needs_camera and runner.METHODS["vlfly_goal"].needs_camera


def test_policy_takes_the_mission_profiles_planner_defaults_and_overrides(layout):
    from companion.control.config import VintPlannerConfig

    profile = VintPlannerConfig(type="vint")
    assert VlflyPolicy(checkpoint="").planner.route_params() == profile.route_params()
    tuned = VlflyPolicy(checkpoint="", goal_stop_waypoint=0.4, carry_waypoint=True, radius=3)
    planner = tuned.planner
    assert planner.route_params()["goal_stop_waypoint"] == 0.4 and planner.radius == 3
    assert planner.carry_waypoint and not VlflyPolicy(checkpoint="").planner.carry_waypoint
    tuned.reset(layout)  # and the navigator it builds flies with them
    assert tuned.navigator is not None and tuned.navigator.carry_waypoint
    assert tuned.navigator.route.radius == 3 and tuned.navigator.route.goal_stop_waypoint == 0.4
    assert tuned.navigator.predict.mirror_average  # the profile's default reaches the scorer
    assert tuned.navigator.ensemble is None  # off by default
    plain = VlflyPolicy(checkpoint="", mirror_average=False, ensemble_plans=2)
    plain.reset(layout)
    assert plain.navigator is not None and not plain.navigator.predict.mirror_average
    assert plain.navigator.ensemble is not None and plain.navigator.ensemble.plans == 2
    with pytest.raises(ValueError, match="radius"):
        VlflyPolicy(checkpoint="", radius=-1)  # validated as in a profile
    with pytest.raises(ValueError, match="set by evaluation"):
        VlflyPolicy(checkpoint="", route="routes/box_3")


def _fly_vlfly(seed: int, max_episode_s: float) -> runner.EpisodeResult:
    """One lockstep `vlfly` episode on a box layout."""
    spec = MethodSpec(VlflyPolicy, needs_camera=True)
    return run_episode(spec, "box", seed, EpisodeOptions(max_episode_s), method_name="vlfly")


def test_episode_runs_end_to_end_with_random_weights(monkeypatch):
    monkeypatch.setenv("VLFLY_VINT_CHECKPOINT", "")  # random weights
    result = _fly_vlfly(SEED, max_episode_s=5.0)
    assert result.method == "vlfly"
    assert len(result.trajectory_ned) >= 2
    assert np.all(np.isfinite(result.trajectory_ned))
    m = result.metrics()
    for value in (m.ne_m, m.spl, m.path_length_m):
        assert math.isfinite(value)
    assert result.crashed or result.timeout or result.stopped or result.final_distance_m <= 0.5


def _info(position_ned, yaw, t):
    return {
        "position_ned": np.asarray(position_ned, float),
        "yaw_rad": yaw,
        "goal_ned": np.array([7.0, -3.0, -1.2]),
        "distance_to_goal_m": 9.0,
        "sim_time_s": t,
        "collided": False,
        "collisions": 0,
    }


@pytest.mark.parametrize(
    ("policy_class", "takeoff_scan"),
    [(VlflyGoalImagePolicy, False), (VlflyPolicy, True), (VlflyGoalImagePolicy, True)],
    ids=["following", "scanning", "single-goal-skips-scan"],
)
def test_act_never_reads_the_pose_apart_from_altitude(
    layout, monkeypatch, policy_class, takeoff_scan
):
    monkeypatch.setenv("VLFLY_VINT_CHECKPOINT", "")  # random weights
    # never "close" to a node: random weights must not end the flight (hover) after one tick
    # (past the profile's validation, which wants thresholds > 0: model_copy does not validate)
    policy = policy_class()
    policy.planner = policy.planner.model_copy(
        update={
            "close_threshold": -math.inf,
            "goal_threshold": -math.inf,
            "goal_stop_waypoint": None,
            "takeoff_scan": takeoff_scan,  # the first ticks turn in place, or follow the route
        }
    )
    policy.reset(layout)
    # The scan needs a route: with only the goal image it is skipped.
    scans = takeoff_scan and not policy.single_goal
    assert (policy.navigator.takeoff_scan is not None) == scans
    frames = [{"image": img} for img in record_route(layout)[0][:4]]

    def fly(positions, yaws):
        policy.navigator.reset()
        return np.array(
            [
                policy.act(f, _info(p, y, 0.1 * k))
                for k, (f, p, y) in enumerate(zip(frames, positions, yaws, strict=True))
            ]
        )

    rng = np.random.default_rng(1)
    # Below the 1.2 m hold altitude: the altimeter must show in the down command. Within the
    # scan's 0.15 m altitude tolerance, so the scan turns from the first tick (further below, it
    # first climbs without turning: test_control_vlfly.py).
    down = -1.1
    true_pos = [np.array([0.0, 0.0, down])] * len(frames)
    fake_pos = [np.array([*rng.uniform(-5, 5, 2), down]) for _ in frames]
    a = fly(true_pos, [0.0] * len(frames))
    b = fly(fake_pos, list(rng.uniform(-3, 3, len(frames))))
    np.testing.assert_array_equal(a, b)
    assert np.any(a[:, [0, 3]] != 0)  # it flies (not a hover): the comparison means something
    assert np.all(a[:, 2] < 0)  # climbing back towards 1.2 m (down is negative)
    c = fly([np.array([0.0, 0.0, -1.6])] * len(frames), [0.0] * len(frames))
    assert np.all(c[:, 2] > 0)
    np.testing.assert_array_equal(a[:, [0, 1, 3]], c[:, [0, 1, 3]])


# A short box layout (3.7 m) that the committed checkpoint flies in `vlfly eval` (see the
# model card's per-episode results); the episode must succeed by the camera alone.
CLOSED_LOOP_SEED = 100003


def test_committed_checkpoint_loads_with_its_training_metadata():
    from models.planner.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint_with_meta, read_meta

    assert DEFAULT_CHECKPOINT.is_file()
    assert DEFAULT_CHECKPOINT.stat().st_size < 20 * 2**20  # small enough to commit
    model, meta = load_checkpoint_with_meta(DEFAULT_CHECKPOINT)
    assert read_meta(DEFAULT_CHECKPOINT) == meta  # the cheap meta-only read agrees
    assert model.config.obs_encoder == "efficientnet-lite0" and model.config.context_size == 5
    assert meta["frame_rate_hz"] == 4.0 and meta["waypoint_spacing_m"] == 0.25
    assert meta["step"] == meta["train_config"]["steps"]


def test_closed_loop_episode_with_the_committed_checkpoint_reaches_the_goal(monkeypatch):
    monkeypatch.delenv("VLFLY_VINT_CHECKPOINT", raising=False)
    result = _fly_vlfly(CLOSED_LOOP_SEED, max_episode_s=30.0)
    m = result.metrics()
    assert not result.crashed and result.collisions == 0
    assert m.success and result.final_distance_m <= 0.5, result
    assert m.spl > 0.6


@pytest.mark.render
def test_the_default_is_a_multi_goal_fine_tune_of_the_one_goal_file_and_flies_a_room(
    monkeypatch,
):
    """The default `vint_lite_sitl_multigoal.pt` (issue 31): the one-goal file fine-tuned on
    multi-goal rooms; it loads, names its parent, and flies by camera to one of three goals of
    a validation room (the first goal of box 9000: reached by both files)."""
    from models.planner.checkpoint import (
        DEFAULT_CHECKPOINT,
        ONE_GOAL_CHECKPOINT,
        load_checkpoint_with_meta,
    )
    from sitl.world import generate_layout

    assert DEFAULT_CHECKPOINT.name == "vint_lite_sitl_multigoal.pt"
    assert ONE_GOAL_CHECKPOINT.stat().st_size < 20 * 2**20
    model, meta = load_checkpoint_with_meta(DEFAULT_CHECKPOINT)
    assert model.config.obs_encoder == "efficientnet-lite0"
    assert meta["init"]["file"] == "models/planner/checkpoints/" + ONE_GOAL_CHECKPOINT.name
    assert any("mg_" in folder for folder in meta["data"])  # the multi-goal data
    parent, _ = load_checkpoint_with_meta(ONE_GOAL_CHECKPOINT)  # the parent still loads
    assert parent.config == model.config
    room = generate_layout("box", 9000, 3)
    monkeypatch.delenv("VLFLY_VINT_CHECKPOINT", raising=False)  # the default file
    spec = MethodSpec(VlflyPolicy, needs_camera=True)
    result = run_episode(spec, "box", 9000, EpisodeOptions(40.0), layout=room)
    assert not result.crashed and result.final_distance_m <= 0.5, result


def test_cli_planner_overrides_reach_the_vlfly_method_and_bad_ones_fail_early(
    tmp_path, monkeypatch, capsys
):
    from sitl.eval.__main__ import main

    monkeypatch.setenv("VLFLY_VINT_CHECKPOINT", "")  # random weights: only the wiring counts
    out = tmp_path / "out.json"
    common = ["--scenario", "box", "--episodes", "1", "--max-episode-s", "1"]
    argv = [*common, "--method", "vlfly", "--method", "straight", "--json", str(out)]
    assert main([*argv, "--planner", "takeoff_scan=false", "--planner", "radius=3"]) == 0
    vlfly, straight = json.loads(out.read_text())
    assert vlfly["method"] == "vlfly" and vlfly["planner"] == {"takeoff_scan": False, "radius": 3}
    assert "planner" not in straight  # the baselines take no planner settings
    # The profile's `checkpoint` field picks the file flown (and is recorded in the JSON).
    from models.planner.checkpoint import DEFAULT_CHECKPOINT
    from sitl.eval.__main__ import _with_planner, parse_planner_overrides

    chosen = parse_planner_overrides([f"checkpoint={DEFAULT_CHECKPOINT}"])
    assert _with_planner("vlfly", chosen).factory().checkpoint == str(DEFAULT_CHECKPOINT)
    for bad, why in (("radius=-1", "radius"), ("no_such_field=1", "no_such_field"),
                     ("takeoff_scan", "expected FIELD=VALUE"),
                     (f"checkpoint={tmp_path / 'gone.pt'}", "no such file")):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            main([*common, "--method", "vlfly", "--planner", bad])
        assert exc.value.code == 2 and why in capsys.readouterr().err
