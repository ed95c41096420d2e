"""Paired comparison (McNemar's exact test) of two evaluation summaries, with known answers."""

from __future__ import annotations

import json

import pytest

from sitl.eval.__main__ import main as eval_main
from sitl.eval.paired import compare_files, paired_comparison, paired_comparisons


def summary(method: str, successes: list[bool], scenario: str = "furniture", first: int = 100000):
    rows = [{"layout_seed": first + i, "success": s} for i, s in enumerate(successes)]
    return {"scenario": scenario, "method": method, "episodes": len(rows), "per_episode": rows}


def two_methods() -> tuple[dict, dict]:
    """20 layouts: both succeed on 6, only A on 8, only B on 4, neither on 2."""
    a = [True] * 6 + [True] * 8 + [False] * 4 + [False] * 2
    b = [True] * 6 + [False] * 8 + [True] * 4 + [False] * 2
    return summary("apf", a), summary("vlfly", b)


def test_counts_and_exact_two_sided_p_value():
    c = paired_comparison(*two_methods())
    assert (c.layouts, c.both, c.a_only, c.b_only, c.neither) == (20, 6, 8, 4, 2)
    # 12 fair coins, 4 or fewer heads (or tails): 2 * (1 + 12 + 66 + 220 + 495) / 2**12
    assert c.p_value == pytest.approx(2 * 794 / 4096)
    assert "apf alone succeeded on 8, vlfly alone on 4" in c.describe()


def test_lopsided_split_is_significant_and_ties_are_not():
    a = summary("a", [True] * 10)
    b = summary("b", [False] * 10)
    assert paired_comparison(a, b).p_value == pytest.approx(2 / 2**10)
    same = paired_comparison(a, summary("c", [True] * 10))
    assert same.p_value == 1.0 and same.a_only == same.b_only == 0


def test_refuses_different_layouts_or_scenarios():
    a = summary("a", [True, False])
    with pytest.raises(ValueError, match="not flown on the same layouts"):
        paired_comparison(a, summary("b", [True, False], first=9000))
    with pytest.raises(ValueError, match="different scenarios"):
        paired_comparison(a, summary("b", [True, False], scenario="box"))
    with pytest.raises(ValueError, match="per-episode"):
        paired_comparison(a, {"scenario": "furniture", "method": "x", "per_episode": [{}]})


def test_pairs_only_methods_on_the_same_scenario_and_layouts():
    a, b = two_methods()
    other = summary("apf", [True] * 20, scenario="box")
    pairs = paired_comparisons([a, other, b])
    assert [(p.method_a, p.method_b, p.scenario) for p in pairs] == [("apf", "vlfly", "furniture")]


def test_compare_command_reads_eval_json_files(tmp_path, capsys):
    a, b = two_methods()
    (tmp_path / "a.json").write_text(json.dumps([a, summary("apf", [True] * 3, "box")]))
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert eval_main(["compare", str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("furniture: apf vs vlfly on the same 20 layouts")
    (result,) = compare_files(tmp_path / "a.json", tmp_path / "b.json")
    assert (result.a_only, result.b_only) == (8, 4)


def test_compare_command_names_a_bad_file(tmp_path, capsys):
    (tmp_path / "a.json").write_text(json.dumps(summary("a", [True])))
    (tmp_path / "broken.json").write_text("{not json")
    assert eval_main(["compare", str(tmp_path / "a.json"), str(tmp_path / "broken.json")]) == 2
    assert "broken.json" in capsys.readouterr().err
    (tmp_path / "box.json").write_text(json.dumps(summary("b", [True], scenario="box")))
    assert eval_main(["compare", str(tmp_path / "a.json"), str(tmp_path / "box.json")]) == 2
    assert "share no scenario" in capsys.readouterr().err
    rows = {"scenario": "furniture", "method": "b", "per_episode": [{"layout_seed": 1}]}
    (tmp_path / "rows.json").write_text(json.dumps(rows))
    assert eval_main(["compare", str(tmp_path / "a.json"), str(tmp_path / "rows.json")]) == 2
    err = capsys.readouterr().err
    assert "rows.json" in err and "layout_seed/success" in err


def _instruction_record(reached: list[list[bool]], outcomes: list[str]) -> dict:
    items = ["cat", "rocket"]
    layouts = [
        {"scenario": "box", "seed": 100000 + i, "items": items,
         "flights": [{"item": it, "reached": r} for it, r in zip(items, row, strict=True)]}
        for i, row in enumerate(reached)
    ]  # fmt: skip
    rows = [
        {"scenario": "box", "seed": 100000 + i, "encoder": "embedding", "kind": "direct",
         "outcome": o}
        for i, o in enumerate(outcomes)
    ]  # fmt: skip
    return {"layouts": layouts, "rows": rows, "summary": {}}


def test_instruction_records_compare_routes_and_episodes_layout_by_layout(tmp_path):
    """Two `vlfly eval --instructions` records: the route flights pair flight by flight, the
    episodes of one encoder and kind seed by seed, and nothing pairs across the two."""
    old = _instruction_record([[True, False], [True, True]], ["failed", "success"])
    new = _instruction_record([[True, True], [False, True]], ["success", "refused"])
    (tmp_path / "old.json").write_text(json.dumps(old))
    (tmp_path / "new.json").write_text(json.dumps(new))
    results = {r.method_a: r for r in compare_files(tmp_path / "new.json", tmp_path / "old.json")}
    # one method on both sides: each named by its file
    assert set(results) == {"routes (new.json)", "embedding/direct (new.json)"}
    routes, episodes = results["routes (new.json)"], results["embedding/direct (new.json)"]
    assert routes.method_b == "routes (old.json)"
    assert (routes.layouts, routes.both, routes.a_only, routes.b_only) == (4, 2, 1, 1)
    assert (episodes.layouts, episodes.a_only, episodes.b_only) == (2, 1, 1)
