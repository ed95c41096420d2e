"""Baselines and the lockstep runner on a few evaluation layouts (no camera: fast)."""

import json
import math

import numpy as np
import pytest

from sitl.eval.__main__ import main
from sitl.eval.baselines import (
    MAX_SPEED_M_S,
    MAX_YAW_RATE_RAD_S,
    HybridApfPolicy,
    PlainApfPolicy,
    UnicycleExpertPolicy,
)
from sitl.eval.runner import (
    failure_reason,
    format_table,
    plot_trajectories,
    run_episode,
    run_eval,
)
from sitl.eval.seeds import eval_seeds
from sitl.world import SCENARIOS, generate_layout

REQUIRED = {"scenario", "method", "episodes", "NE", "OS", "SR", "SPL", "collisions", "timeouts"}


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_expert_reaches_the_goal_without_collision(scenario):
    for seed in eval_seeds(scenario, 3):
        r = run_episode("expert", scenario, seed)
        m = r.metrics()
        assert m.success, (scenario, seed, m)
        assert r.collisions == 0 and not r.crashed and not r.timeout
        assert m.spl > 0.9


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_unicycle_expert_reaches_the_goal_flying_forward_and_yaw_only(scenario):
    for seed in eval_seeds(scenario, 3):
        r = run_episode("expert_unicycle", scenario, seed)
        assert r.metrics().success and r.collisions == 0, (scenario, seed)
    lay = generate_layout(scenario, eval_seeds(scenario, 1)[0])
    pol = UnicycleExpertPolicy()
    pol.reset(lay)
    leg = np.array(lay.reference_path_ned[1]) - np.array(lay.reference_path_ned[0])
    away = math.atan2(leg[1], leg[0]) + math.pi  # facing away from the path's first leg
    info = {"position_ned": np.array([*lay.start_ned[:2], -1.2]), "yaw_rad": away}
    forward, right, _, yaw_rate = pol.act({}, info)
    assert forward == 0.0 and right == 0.0 and abs(yaw_rate) == MAX_YAW_RATE_RAD_S  # turns first
    info["yaw_rad"] = away - math.pi  # facing along it: full speed, still no sideways
    forward, right, _, yaw_rate = pol.act({}, info)
    assert forward > 0.9 * MAX_SPEED_M_S and right == 0.0


def test_straight_line_fails_on_barrier():
    for seed in eval_seeds("barrier", 3):
        r = run_episode("straight", "barrier", seed)
        assert not r.metrics().success and (r.crashed or r.timeout)


def test_apf_runs_within_limits_and_reaches_open_goals():
    lay = generate_layout("box", eval_seeds("box", 1)[0])
    pol = HybridApfPolicy()
    pol.reset(lay)
    info = {"position_ned": np.array([*lay.start_ned[:2], -1.0]), "yaw_rad": lay.start_yaw_rad}
    a = pol.act({}, info)
    assert np.hypot(a[0], a[1]) <= MAX_SPEED_M_S + 1e-6 and abs(a[3]) <= MAX_YAW_RATE_RAD_S
    assert a[2] < 0  # below 1.2 m: climbs
    s = run_eval("apf", "box", 4)
    assert s["SR"] >= 50.0 and s["crashes"] == 0


def test_plain_apf_is_the_same_field_without_the_escape():
    """The escape is what gets our APF out of a barrier's local minimum (seed 100000)."""
    seed = eval_seeds("barrier", 1)[0]
    hybrid, plain = run_episode("apf", "barrier", seed), run_episode("apf_plain", "barrier", seed)
    assert hybrid.metrics().success
    assert plain.timeout and not plain.metrics().success and not plain.crashed
    assert PlainApfPolicy(eta=0.2).eta == 0.2 and PlainApfPolicy(escape_s=3.0).escape_s == 0.0
    # Before the first stall both fly the same field.
    np.testing.assert_allclose(hybrid.trajectory_ned[:30], plain.trajectory_ned[:30])


def test_parallel_run_matches_serial_and_json_keys(tmp_path):
    serial = run_eval("apf", "furniture", 3, seed=7, workers=1)
    parallel = run_eval("apf", "furniture", 3, seed=7, workers=2)
    assert serial == parallel
    assert REQUIRED <= set(serial)
    assert [row["layout_seed"] for row in serial["per_episode"]] == eval_seeds("furniture", 3, 7)
    table = format_table([serial])
    assert table.splitlines()[2].startswith("| apf | furniture | 3 |")


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="unknown method"):
        run_episode("teleport", "box", 100000)


def test_cli_writes_json_and_plots(tmp_path, capsys):
    out = tmp_path / "out.json"
    rc = main(
        [
            "--scenario",
            "barrier",
            "--episodes",
            "2",
            "--method",
            "expert",
            "--method",
            "straight",
            "--json",
            str(out),
            "--plots",
            str(tmp_path / "plots"),
            "--n-plots",
            "1",
        ]
    )
    assert rc == 0
    data = json.loads(out.read_text())
    assert [d["method"] for d in data] == ["expert", "straight"]
    assert all(REQUIRED <= set(d) for d in data)
    assert data[0]["SR"] == 100.0 and data[1]["SR"] == 0.0
    pngs = list((tmp_path / "plots").glob("*.png"))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:4] == b"\x89PNG"
    # Successes beyond --n-plots drop their trajectory; every failure keeps it, and is plotted.
    expert_rows, straight_rows = data[0]["per_episode"], data[1]["per_episode"]
    assert ["trajectory_ne" in r for r in expert_rows] == [True, False]
    assert all(len(r["trajectory_ne"]) > 2 for r in straight_rows)
    seeds = [r["layout_seed"] for r in straight_rows]
    why = [failure_reason(r) for r in straight_rows]
    assert all(w in ("crash", "timeout") for w in why)
    failures = sorted(p.name for p in (tmp_path / "plots" / "failures").glob("*.png"))
    expected = [f"barrier_{s}_straight_{w}.png" for s, w in zip(seeds, why, strict=True)]
    assert failures == sorted(expected)
    printed = capsys.readouterr().out
    assert "| expert | barrier | 2 |" in printed
    assert "expert vs straight on the same 2 layouts: expert alone succeeded on 2" in printed


def test_plot_trajectories_writes_a_png(tmp_path):
    lay = generate_layout("furniture", 100001)
    r = run_episode("expert", "furniture", 100001)
    p = plot_trajectories(lay, {"expert": r.trajectory_ned}, tmp_path / "f.png")
    assert p.stat().st_size > 1000
