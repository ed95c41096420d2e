"""The JSON-lines results file: appended per unit, read back by --resume, refused for another
run, a cut-short last line dropped; and the plain progress lines."""

from __future__ import annotations

import io
import json

import pytest

from sitl.eval.results_log import Progress, ResultsLog, ResumeError, lines_path

RUN = {"command": "eval", "scenarios": ["box"], "episodes": 4, "seed": 0}


def test_each_unit_is_on_disk_as_soon_as_it_is_appended(tmp_path):
    path = lines_path(tmp_path / "out.json")
    assert path == tmp_path / "out.jsonl"
    with ResultsLog(path, RUN, resume=False) as log:
        log.append(("box", "expert", 100001), {"success": True})
        # Not closed yet: another reader already sees the header and the unit.
        lines = path.read_text().splitlines()
        assert json.loads(lines[0]) == {"format": "vlfly-results/1", "run": RUN}
        unit = {"key": ["box", "expert", 100001], "value": {"success": True}}
        assert json.loads(lines[1]) == unit


def test_resume_reads_back_every_unit_and_appends_after_them(tmp_path):
    path = tmp_path / "out.jsonl"
    with ResultsLog(path, RUN, resume=False) as log:
        log.append(("box", 1), {"n": 1})
        log.append(("box", 2), {"n": 2})
    with ResultsLog(path, RUN, resume=True) as log:
        assert log.done == {("box", 1): {"n": 1}, ("box", 2): {"n": 2}}
        log.append(("box", 3), {"n": 3})
    with ResultsLog(path, RUN, resume=True) as log:
        assert sorted(log.done) == [("box", 1), ("box", 2), ("box", 3)]


def test_a_line_cut_short_by_a_kill_is_dropped_counted_and_flown_again(tmp_path):
    path = tmp_path / "out.jsonl"
    with ResultsLog(path, RUN, resume=False) as log:
        log.append(("box", 1), {"n": 1})
    with path.open("a") as f:
        f.write('{"key": ["box", 2], "val')  # the process died mid-write
    with ResultsLog(path, RUN, resume=True) as log:
        assert log.done == {("box", 1): {"n": 1}} and log.dropped_lines == 1
        log.append(("box", 2), {"n": 2})
    with ResultsLog(path, RUN, resume=True) as log:
        assert log.done == {("box", 1): {"n": 1}, ("box", 2): {"n": 2}}
        assert log.dropped_lines == 1  # the torn line stays, on a line of its own


def test_resume_of_another_run_is_refused_naming_the_field(tmp_path):
    path = tmp_path / "out.jsonl"
    with ResultsLog(path, RUN, resume=False) as log:
        log.append(("box", 1), {"n": 1})
    with pytest.raises(ResumeError, match="episodes was 4, now 8"):
        ResultsLog(path, {**RUN, "episodes": 8}, resume=True)


def test_finished_results_are_never_overwritten_without_resume(tmp_path):
    path = tmp_path / "out.jsonl"
    with ResultsLog(path, RUN, resume=False) as log:
        log.append(("box", 1), {"n": 1})
    with pytest.raises(ResumeError, match=r"1 finished results.*--resume"):
        ResultsLog(path, RUN, resume=False)
    assert "box" in path.read_text()


def test_a_file_that_is_not_a_results_file_is_refused(tmp_path):
    path = tmp_path / "out.jsonl"
    path.write_text('{"something": "else"}\n')
    with pytest.raises(ResumeError, match="not a vlfly results file"):
        ResultsLog(path, RUN, resume=True)


def test_plain_progress_lines_say_done_success_and_time_left():
    stream = io.StringIO()
    progress = Progress(4, "vlfly eval", done=1, stream=stream, every_s=0.0)
    progress.update(True)
    progress.update(False)
    progress.update(True)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("vlfly eval: 2/4 done, success 100% of 1 flown here")
    assert lines[-1].startswith("vlfly eval: 4/4 done, success 67% of 3 flown here")
    assert all("min left" in line for line in lines)


def test_plain_progress_lines_are_throttled_but_the_last_always_comes():
    stream = io.StringIO()
    progress = Progress(50, "run", stream=stream, every_s=3600.0)
    for _ in range(50):
        progress.update(True)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and lines[-1].startswith("run: 50/50 done")
