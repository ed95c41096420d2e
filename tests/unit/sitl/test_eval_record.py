"""The committed evaluation record (per-layout outcomes of the table in docs/evaluation.md).

The record is what `vlfly eval --json` wrote for the table's main rows, trajectories left
out: it lets a new run be compared layout by layout (`vlfly eval compare new.json RECORD`)
without flying the baselines again, and it keeps the page's numbers tied to a measurement.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
from pathlib import Path

import pytest

from sitl.eval.__main__ import main as eval_main
from sitl.eval.metrics import EpisodeMetrics, aggregate
from sitl.eval.paired import compare_files, load_summaries
from sitl.eval.record import compact_summary

ROOT = Path(__file__).resolve().parents[3]
RECORD = ROOT / "models" / "planner" / "checkpoints" / "vint_lite_sitl_eval_seed0.json"
SCENARIOS = ("box", "furniture", "barrier", "partition")
# docs/evaluation.md table rows (first cell, bold removed) -> the record's method.
ROWS = {
    "apf (hybrid APF)": "apf",
    "apf_plain (no escape; 2026-12-14)": "apf_plain",
    "vlfly (route, committed checkpoint, take-off scan + mirror averaging: the defaults; "
    "2026-12-15)": "vlfly",
}


@functools.cache
def summaries() -> dict[tuple[str, str], dict]:
    """The record by (method, scenario), read once for all tests (do not modify)."""
    return {(s["method"], s["scenario"]): s for s, _ in load_summaries(RECORD)}


def test_record_covers_the_main_rows_on_200_evaluation_layouts():
    record = summaries()
    assert set(record) == {(m, s) for m in ROWS.values() for s in SCENARIOS}
    for summary in record.values():
        seeds = [row["layout_seed"] for row in summary["per_episode"]]
        assert seeds == list(range(100000, 100200))


@pytest.mark.parametrize("key", [(m, s) for m in ROWS.values() for s in SCENARIOS])
def test_each_summary_is_the_aggregate_of_its_rows(key):
    summary = summaries()[key]
    fields = [f.name for f in dataclasses.fields(EpisodeMetrics)]
    rows = [EpisodeMetrics(**{f: row[f] for f in fields}) for row in summary["per_episode"]]
    again = aggregate(rows)
    for name in ("SR", "OS", "crashes", "timeouts", "collisions"):
        assert again[name] == summary[name], name
    for name in ("SPL", "NE"):  # rows are rounded to 3 decimals in the record
        assert again[name] == pytest.approx(summary[name], abs=2e-3), name


def _cell(summary: dict) -> str:
    sr = "100%" if summary["SR"] == 100 else f"{summary['SR']:.1f}%"
    return f"{sr} / {summary['SPL']:.2f} / {summary['NE']:.2f}"


def test_readme_table_rows_are_the_records_figures():
    record = summaries()
    table = {}
    for line in (ROOT / "docs" / "evaluation.md").read_text().splitlines():
        cells = [c.strip().replace("**", "") for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0] in ROWS:
            table[ROWS[cells[0]]] = cells[1:]
    assert set(table) == set(ROWS.values())
    for method, cells in table.items():
        assert cells == [_cell(record[(method, s)]) for s in SCENARIOS], method


def test_readme_paired_counts_against_our_apf_are_the_records():
    """docs/evaluation.md: the layout-by-layout sentence (VLFly alone vs the APF alone)."""
    text = " ".join((ROOT / "docs" / "evaluation.md").read_text().split())
    pairs = {
        c.scenario: c
        for c in compare_files(RECORD, RECORD)
        if (c.method_a, c.method_b) == ("vlfly", "apf")
    }
    furniture, barrier, partition = pairs["furniture"], pairs["barrier"], pairs["partition"]
    said = re.search(
        r"on `furniture` the APF alone succeeds on (\d+) layouts and VLFly alone on (\d+)", text
    )
    assert said and (int(said[1]), int(said[2])) == (furniture.b_only, furniture.a_only)
    said = re.search(r"on `barrier` VLFly alone on (\d+) and the APF alone on (\d+)", text)
    assert said and (int(said[1]), int(said[2])) == (barrier.a_only, barrier.b_only)
    said = re.search(r"on `partition` VLFly alone on (\d+), the APF alone on (\d+)", text)
    assert said and (int(said[1]), int(said[2])) == (partition.a_only, partition.b_only)


def flown(method: str, successes: list[bool]) -> dict:
    """A summary as `vlfly eval --json` writes it: failed rows carry their trajectory."""
    rows = [
        {"layout_seed": 100000 + i, "success": ok, "ne_m": 0.123456, "crashed": not ok}
        | ({} if ok else {"trajectory_ne": [[0.0, 0.0], [1.0, 2.0]]})
        for i, ok in enumerate(successes)
    ]
    return {"scenario": "furniture", "method": method, "wall_s": 12.5, "per_episode": rows}


def test_record_command_drops_trajectories_and_keeps_the_comparison(tmp_path, capsys):
    a, b = flown("apf", [True, True, False]), flown("vlfly", [True, False, True])
    (tmp_path / "a.json").write_text(json.dumps([a]))
    (tmp_path / "b.json").write_text(json.dumps(b))
    out = tmp_path / "record.json"
    files = [str(tmp_path / "a.json"), str(tmp_path / "b.json")]
    assert eval_main(["record", "--out", str(out), *files]) == 0
    assert "2 summaries" in capsys.readouterr().out
    record = json.loads(out.read_text())
    assert [s["method"] for s in record] == ["apf", "vlfly"]
    rows = record[0]["per_episode"]
    assert all("trajectory_ne" not in r for r in rows) and "wall_s" not in record[0]
    assert rows[2] == {"layout_seed": 100002, "success": False, "ne_m": 0.123, "crashed": True}
    before = compare_files(tmp_path / "a.json", tmp_path / "b.json")
    after = [c for c in compare_files(out, out) if (c.method_a, c.method_b) == ("apf", "vlfly")]
    assert after == before
    assert compact_summary(record[1]) == record[1]  # compacting a record changes nothing


def test_record_command_refuses_a_file_that_is_not_an_eval_json(tmp_path, capsys):
    (tmp_path / "bad.json").write_text(json.dumps({"scenario": "box"}))
    out = tmp_path / "record.json"
    assert eval_main(["record", "--out", str(out), str(tmp_path / "bad.json")]) == 2
    assert "bad.json" in capsys.readouterr().err and not out.exists()
