"""The flight-stack evaluation's bookkeeping: profiles per stack, track length, the table."""

from __future__ import annotations

import math

import pytest
import yaml

from vlfly_tools.flight_stacks import _profile, _track_length_m, table


def test_the_profile_is_the_stacks_own_in_a_one_goal_room(tmp_path) -> None:
    path = _profile("ardupilot_sitl_vlfly.yaml", {"connection": "tcp:127.0.0.1:5830"}, tmp_path)
    data = yaml.safe_load(path.read_text())
    assert data["vehicle"]["type"] == "ardupilot"
    assert data["vehicle"]["connection"] == "tcp:127.0.0.1:5830"
    assert data["sitl"]["goals"] == 1 and data["planner"]["type"] == "vint"


def test_track_length_sums_the_ground_truth_track() -> None:
    summary = {"track_world": [(0.0, 0.0, 0.0, 0.0), (0.1, 3.0, 4.0, -1.0), (0.2, 3.0, 5.0, -1.0)]}
    assert _track_length_m(summary) == pytest.approx(6.0)
    assert _track_length_m({"track_world": []}) == 0.0


def test_the_table_is_per_stack_with_medians_that_skip_missing_values() -> None:
    rows = [
        {"stack": "a", "success": True, "spl": 0.9, "collisions": 0, "plan_rate_hz": 4.0,
         "pose_age_p95_ms": None},
        {"stack": "a", "success": False, "spl": 0.0, "collisions": 2, "plan_rate_hz": 3.0,
         "pose_age_p95_ms": None},
        {"stack": "b", "success": True, "spl": 0.8, "collisions": 0, "plan_rate_hz": math.nan,
         "pose_age_p95_ms": 40.0},
    ]  # fmt: skip
    out = table(rows)
    assert out["a"] == {"episodes": 2, "SR": 0.5, "SPL": 0.45, "collisions": 2,
                        "plan_rate_hz_median": 3.5, "pose_age_p95_ms_median": None}  # fmt: skip
    assert out["b"]["plan_rate_hz_median"] is None and out["b"]["pose_age_p95_ms_median"] == 40.0
