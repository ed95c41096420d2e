"""`vlfly route record`: routes from a flown video log and from the simulator's expert."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest

from companion.control.route import load_route, save_route
from vlfly_tools.cli import main as cli_main
from vlfly_tools.route_record import frames_every, record_from_video


def _frame(value: int) -> np.ndarray:
    return np.full((48, 64, 3), value, dtype=np.uint8)


def test_frames_every_keeps_one_per_period_and_the_last() -> None:
    stream = [(0.1 * i, _frame(i)) for i in range(26)]  # 2.5 s at 10 fps
    kept = frames_every(iter(stream), 1.0)
    assert [int(f[0, 0, 0]) for f in kept] == [0, 10, 20, 25]
    assert [int(f[0, 0, 0]) for f in frames_every(iter(stream[:21]), 1.0)] == [0, 10, 20]
    assert frames_every(iter([]), 1.0) == []
    with pytest.raises(ValueError, match="positive"):
        frames_every(iter(stream), 0)


def _write_video(path: Path, frames: int, fps: int = 10) -> None:
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(frames):
            image = np.zeros((48, 64, 3), dtype=np.uint8)
            image[:, : 2 + 2 * i] = 255  # a bar that grows: frames are distinguishable
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def test_record_from_a_flown_video_log(tmp_path: Path) -> None:
    video = tmp_path / "flight.mp4"
    _write_video(video, frames=25)  # 2.5 s
    out = record_from_video(video, tmp_path / "route", period_s=1.0)
    route = load_route(out)
    assert len(route) == 4  # t = 0, 1, 2 s and the last frame
    widths = [int((img[24, :, 0] > 128).sum()) for img in route.images]
    assert widths == sorted(widths) and widths[0] < widths[-1]
    meta = json.loads((out / "route.json").read_text())
    assert meta["nodes"] == 4 and meta["period_s"] == 1.0


def test_save_route_never_overwrites_a_route(tmp_path: Path) -> None:
    save_route([_frame(1), _frame(2)], tmp_path / "r")
    with pytest.raises(FileExistsError, match="already holds route images"):
        save_route([_frame(3)], tmp_path / "r")
    with pytest.raises(ValueError, match="not RGB uint8"):
        save_route([np.zeros((4, 4), np.float32)], tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_cli_errors_are_clear(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["route", "record", "--video", str(tmp_path / "nope.mp4"),
                     "--out", str(tmp_path / "r")]) == 2  # fmt: skip
    assert "nope.mp4 not found" in capsys.readouterr().err
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 10)
    assert cli_main(["route", "record", "--video", str(junk), "--out", str(tmp_path / "r")]) == 2
    assert "junk.mp4" in capsys.readouterr().err
    assert cli_main(["route"]) == 2


@pytest.mark.render
def test_record_in_the_simulator_ends_at_the_goal(tmp_path: Path) -> None:
    assert cli_main(["route", "record", "--scenario", "box", "--seed", "3",
                     "--out", str(tmp_path / "r")]) == 0  # fmt: skip
    meta = json.loads((tmp_path / "r" / "route.json").read_text())
    assert meta["final_distance_to_goal_m"] < 0.6
    assert len(load_route(tmp_path / "r")) == meta["nodes"] >= 3
