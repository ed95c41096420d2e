"""A route pool: one recorded route per candidate goal, grounded by a sentence, the chosen one
flown (`vlfly fly --instruction` with `pool_layout: routes`); and the instruction evaluation's
bookkeeping (`sitl.eval.instructions`), whose flights are measured, not tested, here."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from companion.control.route import load_route, save_route
from companion.flight_grounding import with_grounded_route
from companion.grounding import Grounder
from companion.grounding_config import GroundingConfig
from companion.profile import MissionProfile, load_profile
from models.retrieval import GoalPool
from sitl.eval.instructions import outcome_of, pick_instructions, summarise

REPO = Path(__file__).resolve().parents[3]
VIEWS = REPO / "models" / "data" / "goal_pool_sitl"


def _pool(tmp_path: Path, items=("cat", "rocket", "coffee_cup")) -> Path:
    """Routes whose nodes are noise and whose goal views are the rendered SITL goal views."""
    rng = np.random.default_rng(0)
    for item in items:
        nodes = [rng.integers(0, 256, (120, 160, 3), dtype=np.uint8) for _ in range(3)]
        folder = save_route(nodes, tmp_path / "routes" / item, {"item": item})
        shutil.copy(VIEWS / f"{item}.jpg", folder / "goal.jpg")
    return tmp_path / "routes"


def test_a_route_is_ranked_by_its_goal_view_and_flown_by_its_nodes(tmp_path):
    pool_dir = _pool(tmp_path)
    pool = GoalPool.from_folder(pool_dir, "routes")
    assert sorted((e.label, e.path.name) for e in pool) == [
        ("cat", "goal.jpg"), ("coffee cup", "goal.jpg"), ("rocket", "goal.jpg"),
    ]  # fmt: skip
    assert len(load_route(pool_dir / "cat")) == 3  # goal.jpg is no node; route.json no image
    # Without a goal view the route's last node is its goal image, as in the deploy code.
    (pool_dir / "rocket" / "goal.jpg").unlink()
    rocket = next(e for e in GoalPool.from_folder(pool_dir, "routes") if e.route == "rocket")
    assert rocket.path.name == "2.jpg"


def test_fly_instruction_over_a_route_pool_flies_the_chosen_route_or_refuses(tmp_path):
    grounder = Grounder(GroundingConfig(pool=_pool(tmp_path), pool_layout="routes"))
    profile = load_profile(REPO / "mission_profiles" / "px4_sitl_vlfly.yaml")
    outcome = grounder.ground("go to the pet that chases mice")
    assert not outcome.ambiguous and outcome.ranking.best.route == "cat"
    flown = with_grounded_route(profile, outcome)
    assert flown.planner.route == tmp_path / "routes" / "cat" and flown.planner.goal_image is None
    assert profile.planner.route is None  # the loaded profile is left as it was
    # No astronaut among the routes: the best route shows something else, and it is refused.
    assert grounder.ground("fly to the person in the space suit").ambiguous
    image_pool = Grounder(GroundingConfig(pool=VIEWS)).ground("fly to the cat")
    assert with_grounded_route(profile, image_pool) is profile  # an image pool: nothing changes


def test_a_goal_seeker_profile_cannot_fly_a_grounded_route(tmp_path):
    from companion.errors import ConfigError

    grounder = Grounder(GroundingConfig(pool=_pool(tmp_path), pool_layout="routes"))
    profile = load_profile(REPO / "mission_profiles" / "px4_sitl.yaml")
    assert isinstance(profile, MissionProfile) and profile.planner.type == "goal_seeker"
    with pytest.raises(ConfigError, match="not 'vint'"):
        with_grounded_route(profile, grounder.ground("fly to the cat"))


class _Grounding:
    def __init__(self, label: str | None, p: float = 0.99) -> None:
        self.ambiguous = label is None
        best = type("Best", (), {"label": label, "p": p})()
        self.ranking = type("Ranking", (), {"best": best})()


def test_outcomes_count_a_wrong_goal_only_when_it_was_reached():
    flights = {
        "cat": {"reached": True, "shortest_path_m": 4.0, "path_length_m": 5.0},
        "rocket": {"reached": False, "shortest_path_m": 3.0, "path_length_m": 9.0},
        "coffee cup": {"reached": True, "shortest_path_m": 3.0, "path_length_m": 3.0},
    }
    rows = [
        outcome_of(_Grounding("cat"), "cat", flights),  # right, reached
        outcome_of(_Grounding("coffee cup"), "cat", flights),  # another goal, reached
        outcome_of(_Grounding("rocket"), "cat", flights),  # another goal, not reached
        outcome_of(_Grounding("rocket"), "rocket", flights),  # right, its flight failed
        outcome_of(_Grounding(None, 0.6), "cat", flights),  # refused
    ]
    assert [r["outcome"] for r in rows] == ["success", "wrong_goal", "lost", "failed", "refused"]
    assert rows[0]["spl"] == pytest.approx(0.8) and rows[1]["spl"] == 0.0
    summary = summarise(rows)
    assert (summary["success_pct"], summary["wrong_goal_pct"], summary["refused_pct"]) == (
        20.0, 20.0, 20.0,
    )  # fmt: skip
    assert summary["spl"] == pytest.approx(0.16)


def test_each_episode_draws_its_target_and_one_instruction_per_kind_deterministically():
    from models.instruction import load_grounding_set

    examples = load_grounding_set(REPO / "models" / "data" / "grounding_heldout.yaml")
    items = ["cat", "rocket", "coffee cup"]
    target, chosen = pick_instructions(items, 100007, examples)
    assert (target, chosen) == pick_instructions(items, 100007, examples)
    assert target in items and set(chosen) == {"direct", "indirect"}
    by_text = {e.instruction: e for e in examples}
    assert {by_text[t].kind for t in chosen.values()} == {"direct", "indirect"}
    assert {by_text[t].item for t in chosen.values()} == {target}
    targets = {pick_instructions(items, s, examples)[0] for s in range(100000, 100030)}
    assert targets == set(items)  # every goal is a target somewhere


@pytest.mark.render
def test_one_instruction_episode_is_flown_end_to_end_and_recorded(tmp_path):
    """`vlfly eval --instructions` on one validation room with two goals, self-stopping: the
    routes are recorded, each flown by camera with the committed planner, the instruction
    grounded over the pool; the record names the room, its flights and each row's outcome."""
    import json

    from sitl.eval.instructions import main
    from sitl.eval.seeds import VALIDATION_SEED_START

    out = tmp_path / "one.json"
    argv = ["--instructions", "direct", "--instructions", "indirect", "--scenario", "box",
            "--episodes", "1", "--goals", "2", "--validation", "--self-stop",
            "--workdir", str(tmp_path / "pools"), "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    record = json.loads(out.read_text())
    assert record["self_stop"] and record["validation"] and record["goals"] == 2
    (layout,) = record["layouts"]
    assert layout["seed"] == VALIDATION_SEED_START and len(layout["items"]) == 2
    assert [f["item"] for f in layout["flights"]] == layout["items"]
    for flight in layout["flights"]:
        assert flight["path_length_m"] > 0.5  # it flew
        assert flight["reached"] == (flight["final_distance_m"] <= 0.5 and not flight["crashed"])
    assert [r["kind"] for r in record["rows"]] == ["direct", "indirect"]
    outcomes = {"success", "wrong_goal", "refused", "failed", "lost"}
    assert {r["outcome"] for r in record["rows"]} <= outcomes
    assert record["summary"]["box/embedding/direct"]["episodes"] == 1
    # ...and grounded again from the record without flying (another encoder)
    again = tmp_path / "again.json"
    assert main(["--instructions", "direct", "--flights", str(out), "--encoder", "none",
                 "--json", str(again)]) == 0  # fmt: skip
    assert json.loads(again.read_text())["rows"][0]["encoder"] == "none"


def test_a_pool_flown_on_another_node_arrives_as_data_and_is_written_where_it_is_grounded(
    tmp_path,
):
    """On a cluster the route pool is recorded on a worker node: it travels back in the
    layout's result (`pool_archive`) and is unpacked where the driver grounds over it."""
    from sitl.eval.instructions import _archive, _unpack_pool

    remote = tmp_path / "node" / "box_7"
    (remote / "coffee_cup").mkdir(parents=True)
    (remote / "coffee_cup" / "goal.jpg").write_bytes(b"\xff\xd8jpeg")
    (remote / "pool.json").write_text('{"routes": 1}')
    layout = {"pool": str(tmp_path / "driver" / "box_7"), "pool_archive": _archive(remote)}
    _unpack_pool(layout)
    assert "pool_archive" not in layout  # the record keeps no bytes
    here = Path(layout["pool"])
    assert (here / "coffee_cup" / "goal.jpg").read_bytes() == b"\xff\xd8jpeg"
    assert (here / "pool.json").read_text() == '{"routes": 1}'
