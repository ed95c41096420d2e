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
# The default checkpoint's row (issue 31): `vint_lite_sitl_multigoal.pt`, the same layouts.
DEFAULT_RECORD = RECORD.with_name("vint_lite_sitl_multigoal_eval_seed0.json")
SCENARIOS = ("box", "furniture", "barrier", "partition")
# docs/evaluation.md table rows (first cell, bold removed) -> (record, the record's method).
ROWS = {
    "apf (hybrid APF)": (RECORD, "apf"),
    "apf_plain (no escape; 2026-12-14)": (RECORD, "apf_plain"),
    "vlfly (route, the one-goal checkpoint vint_lite_sitl.pt, take-off scan + mirror "
    "averaging; 2026-12-15)": (RECORD, "vlfly"),
    "vlfly (route, the default checkpoint vint_lite_sitl_multigoal.pt, take-off scan + mirror "
    "averaging: the defaults; 2026-12-24)": (DEFAULT_RECORD, "vlfly"),
}
KEYS = [(record, method, s) for record, method in ROWS.values() for s in SCENARIOS]


@functools.cache
def summaries(record: Path = RECORD) -> dict[tuple[str, str], dict]:
    """A record by (method, scenario), read once for all tests (do not modify)."""
    return {(s["method"], s["scenario"]): s for s, _ in load_summaries(record)}


def test_records_cover_the_main_rows_on_200_evaluation_layouts():
    for record in (RECORD, DEFAULT_RECORD):
        wanted = {(m, s) for r, m in ROWS.values() if r == record for s in SCENARIOS}
        assert set(summaries(record)) == wanted, record.name
        for summary in summaries(record).values():
            seeds = [row["layout_seed"] for row in summary["per_episode"]]
            assert seeds == list(range(100000, 100200))


def test_the_default_row_flew_the_default_checkpoint():
    from models.planner.checkpoint import DEFAULT_CHECKPOINT

    for summary in summaries(DEFAULT_RECORD).values():
        assert summary["planner"] == {"checkpoint": str(DEFAULT_CHECKPOINT.relative_to(ROOT))}


@pytest.mark.parametrize("key", KEYS, ids=[f"{r.stem}-{m}-{s}" for r, m, s in KEYS])
def test_each_summary_is_the_aggregate_of_its_rows(key):
    record, method, scenario = key
    summary = summaries(record)[(method, scenario)]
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
    table = {}
    for line in (ROOT / "docs" / "evaluation.md").read_text().splitlines():
        cells = [
            c.strip().replace("**", "").replace("`", "") for c in line.strip().strip("|").split("|")
        ]
        if len(cells) == 5 and cells[0] in ROWS:
            table[cells[0]] = cells[1:]
    assert set(table) == set(ROWS)
    for row, cells in table.items():
        record, method = ROWS[row]
        assert cells == [_cell(summaries(record)[(method, s)]) for s in SCENARIOS], row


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


def test_docs_paired_counts_of_the_default_against_the_one_goal_file_are_the_records():
    """docs/evaluation.md: the default checkpoint against its parent, layout by layout."""
    text = " ".join((ROOT / "docs" / "evaluation.md").read_text().split())
    pairs = {
        c.scenario: c
        for c in compare_files(DEFAULT_RECORD, RECORD)
        # one method on both sides: each side is named by its file
        if (c.method_a, c.method_b) == (f"vlfly ({DEFAULT_RECORD.name})", f"vlfly ({RECORD.name})")
    }
    said = re.search(
        r"the default alone succeeds on (\d+) / (\d+) / (\d+) / (\d+) layouts and the one-goal "
        r"file alone on (\d+) / (\d+) / (\d+) / (\d+)",
        text,
    )
    assert said, "the sentence is gone from docs/evaluation.md"
    counts = [int(n) for n in said.groups()]
    assert counts[:4] == [pairs[s].a_only for s in SCENARIOS]
    assert counts[4:] == [pairs[s].b_only for s in SCENARIOS]
