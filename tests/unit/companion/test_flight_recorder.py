"""The flight recorder (MCAP): round trip, size cap, a writer killed mid-write, replay, report.

A whole flight recorded by `vlfly demo` / `vlfly fly` is checked in test_sitl_demo.py (the
demo's recording) and test_fault_injection.py (a SIGKILLed companion's recording); here the
recorder and its readers on their own, with the committed ViNT checkpoint for the replay.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from companion.recorder import FlightRecorder
from companion.recorder.reader import RecordingError, decode_image, read_flight
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed

REPO = Path(__file__).resolve().parents[3]
POOL = REPO / "models" / "data" / "goal_pool_sitl"


def _image(seed: int, shape=(48, 64, 3)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


@dataclass
class _Frame:
    image_rgb: np.ndarray
    capture_time_s: float
    sequence: int


def test_every_kind_of_message_round_trips(tmp_path):
    path = tmp_path / "flight.mcap"
    telemetry = Telemetry(
        position_ned=PositionNed(1.0, -2.0, -1.5),
        velocity_ned=VelocityNed(0.3, 0.4, 0.0),
        position_time_s=12.5,
        attitude=Attitude(0.01, -0.02, 1.2),
        armed=True,
        mode="OFFBOARD",
    )
    command = VelocityCommand(0.8, -0.1, 0.0, 0.25, 12.5)
    planned = _image(1)
    with FlightRecorder(path, camera_hz=2.0) as recorder:
        recorder.profile("name: round-trip\n")
        recorder.metadata("planner", {"nodes": 3, "mirror_average": True})
        recorder.image("/goal/image", _image(0), "goal")
        recorder.telemetry(telemetry)
        recorder.command("navigator", command)
        recorder.command("sent", VelocityCommand.hover(12.55))
        recorder.planner_reset(12.4)
        waypoints = [np.arange(20, dtype=float).reshape(5, 4) / 7, np.zeros((5, 4))]
        recorder.planner_call(planned, [0, 1], [3.25, math.nan], waypoints, 0.012, 12.5)
        for k in range(10):  # 10 frames 0.1 s apart at 2 Hz: every 5th is kept
            recorder.camera_frame(_Frame(_image(k + 10), 0.0, k), now_s=0.1 * k)
        recorder.operator("pause", "mqtt:gcs", "accepted", "paused by mqtt:gcs")
        recorder.log("armed")
        recorder.result({"outcome": "reached", "final_distance_m": math.inf})
    assert recorder.stats.closed_cleanly and recorder.stats.write_errors == 0
    flight = read_flight(path)
    assert flight.complete and flight.error is None
    assert flight.profile_yaml() == "name: round-trip\n"
    assert flight.metadata["planner"] == {"nodes": "3", "mirror_average": "True"}
    (tel,) = flight.topic("/vehicle/telemetry")
    assert (tel["north_m"], tel["east_m"], tel["down_m"]) == (1.0, -2.0, -1.5)
    assert tel["speed_m_s"] == pytest.approx(0.5) and tel["yaw_rad"] == 1.2
    assert tel["battery_pct"] is None  # unknown stays unknown, not NaN (strict JSON)
    asked, sent = flight.topic("/command/navigator")[0], flight.topic("/command/sent")[0]
    assert asked["forward_m_s"] == 0.8 and asked["yaw_rate_rad_s"] == 0.25 and sent["hover"]
    reset, call = flight.planner_calls()
    assert reset["kind"] == "reset" and call["kind"] == "predict"
    assert np.array_equal(call["image"], planned)  # PNG: the planner's frame, bit for bit
    assert call["distances"] == [3.25, None]
    assert np.array_equal(np.array(call["waypoints"][0]), waypoints[0])  # float64, exact
    assert flight.count("/camera") == 2  # decimated to camera_hz
    assert np.abs(decode_image(flight.topic("/camera")[0]).astype(int) - _image(10)).mean() < 60
    assert flight.topic("/operator/command")[0]["outcome"] == "accepted"
    assert flight.topic("/log")[0]["message"] == "armed"
    assert flight.topic("/mission/result")[0]["report"]["final_distance_m"] is None
    # The log time orders everything: the goal image first, the result last.
    assert flight.times_s("/goal/image")[0] <= flight.times_s("/mission/result")[0]


def test_past_the_size_cap_images_stop_first_then_everything(tmp_path):
    path = tmp_path / "capped.mcap"
    with FlightRecorder(path, max_bytes=200_000, chunk_bytes=4096, flush_every_s=0.01) as rec:
        for k in range(60):  # ~5 kB of PNG each: images pass the cap, their calls do not
            rec.planner_call(_image(k, (32, 32, 3)), [0], [1.0], [np.zeros((5, 4))], 0.0)
            time.sleep(0.003)  # let the writer thread write and flush as it goes
        for k in range(20_000):  # then commands until 1.1 times the cap
            rec.command("sent", VelocityCommand(float(k), 0.0, 0.0, 0.0, float(k)))
            if k % 500 == 0:
                time.sleep(0.01)
    flight = read_flight(path)
    assert flight.complete and rec.stats.dropped_size_cap > 0
    assert 0 < flight.count("/planner/frame") < 60 == flight.count("/planner/call")
    assert 0 < flight.count("/command/sent") < 20_000
    assert path.stat().st_size < 1.1 * 200_000 + 20_000  # the cap, and the last chunk or so


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from companion.recorder import FlightRecorder
    from companion.types import VelocityCommand
    recorder = FlightRecorder(sys.argv[1], flush_every_s=0.2)
    image = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    k = 0
    while True:
        k += 1
        recorder.command("sent", VelocityCommand(0.01 * k, 0.0, 0.0, 0.0, time.time()))
        if k % 5 == 0:
            recorder.planner_call(image, [0], [1.0], [np.zeros((5, 4))], 0.0)
        if k == 20:
            print("writing", flush=True)
        time.sleep(0.01)
    """
)


def test_a_writer_killed_mid_write_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "writing"
        time.sleep(1.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    killed_at = time.time()
    flight = read_flight(path)
    assert not flight.complete  # no footer: the writer never finished
    sent = flight.topic("/command/sent")
    assert len(sent) > 50
    # Everything up to the last flushed chunk, about flush_every_s before the kill, is there.
    assert killed_at - sent[-1]["t_s"] < 1.0
    assert [m["forward_m_s"] for m in sent] == pytest.approx(
        [0.01 * k for k in range(1, 1 + len(sent))]
    )
    calls = flight.planner_calls()
    assert calls and all(c["image"] is not None for c in calls)


def test_a_file_that_is_no_recording_is_refused_by_name(tmp_path):
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match=r"junk\.mcap"):
        read_flight(path)
    with pytest.raises(RecordingError, match="cannot read"):
        read_flight(tmp_path / "missing.mcap")


def _pool_images(size=(160, 120)) -> list[np.ndarray]:
    return [
        np.asarray(Image.open(p).convert("RGB").resize(size)) for p in sorted(POOL.glob("*.jpg"))
    ]


def test_replay_reproduces_the_recorded_waypoints_exactly_and_report_draws_them(tmp_path):
    """A VLFly navigator on the committed checkpoint, its planner tapped as `vlfly fly` taps it,
    fed real images (the take-off scan's resets included); then `vlfly replay` and `report`."""
    from companion.app import planner_record
    from companion.builders import vint_navigator
    from companion.control.config import VintPlannerConfig
    from companion.control.route import TopologicalRoute
    from companion.recorder.planner_tap import tap_navigator
    from companion.recorder.plots import write_report
    from companion.recorder.replay import replay
    from models.planner.checkpoint import load_checkpoint_with_meta

    config = VintPlannerConfig(type="vint", goal_image=POOL / "cat.jpg", mirror_average=True)
    images = _pool_images()
    route = TopologicalRoute(images[:3], **config.route_params())
    model, meta = load_checkpoint_with_meta(
        config.checkpoint or planner_record(config)["checkpoint"]
    )
    navigator = vint_navigator(config, route, model, meta, max_forward_m_s=1.0,
                               max_yaw_rate_rad_s=0.6, altitude_m=1.2, max_vertical_m_s=0.5,
                               threads=config.threads)  # fmt: skip
    path = tmp_path / "flight.mcap"
    telemetry = Telemetry(position_ned=PositionNed(0.0, 0.0, -1.2))
    with FlightRecorder(path) as recorder:
        assert tap_navigator(navigator, recorder, planner_record(config))
        for k in range(12):  # 4 Hz frames: the take-off scan, then route following
            frame = _Frame(np.roll(images[k % len(images)], 7 * k, axis=1), 0.0, k + 1)
            navigator.command(telemetry, 0.25 * k, frame)
    flight = read_flight(path)
    predictions = [c for c in flight.planner_calls() if c["kind"] == "predict"]
    assert len(predictions) >= 10 and any(c["kind"] == "reset" for c in flight.planner_calls())
    report = replay(path)
    assert report.checkpoint_matches and report.calls == len(predictions)
    assert report.exact and report.max_waypoint_diff == 0.0, report.per_call
    summary = write_report(path, tmp_path / "report")
    assert summary["contact_sheet_frames"] == min(12, len(predictions))
    for name in ("trajectory.png", "commands.png", "timeline.png", "contact_sheet.png"):
        assert (tmp_path / "report" / name).read_bytes().startswith(b"\x89PNG")


def test_replay_of_a_flight_without_a_planner_says_so(tmp_path):
    from companion.recorder.replay import replay

    path = tmp_path / "seeker.mcap"
    with FlightRecorder(path) as recorder:
        recorder.command("sent", VelocityCommand.hover(0.0))
    with pytest.raises(RecordingError, match="no planner was recorded"):
        replay(path)


def test_a_recording_call_that_fails_never_reaches_the_caller(tmp_path):
    """The supervisor's tick and the telemetry task call the recorder: a bad value is counted."""
    with FlightRecorder(tmp_path / "bad.mcap") as recorder:
        recorder.telemetry(object())  # no position_time_s, no mode: not telemetry
        recorder.command("sent", None)
        recorder.command("sent", VelocityCommand.hover(1.0))
    assert recorder.stats.write_errors == 2 and recorder.stats.closed_cleanly
    assert read_flight(tmp_path / "bad.mcap").count("/command/sent") == 1
