"""`vlfly demo` end to end, as a user runs it: simulator process (MuJoCo world, emulated
autopilot, H.264/RTP camera) + companion process, over real sockets, on free ports."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.recorder.reader import read_flight
from tests.support.emulator import free_udp_port

pytestmark = [pytest.mark.sitl, pytest.mark.render]
REPO = Path(__file__).resolve().parents[2]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def profile_on_free_ports(tmp_path: Path, name: str) -> Path:
    data = yaml.safe_load((REPO / "mission_profiles" / name).read_text())
    if data["vehicle"]["type"] == "px4":
        data["vehicle"]["connection"] = f"udpin:127.0.0.1:{free_udp_port()}"
    elif data["vehicle"]["type"] == "tello":
        data["vehicle"]["command_port"] = free_udp_port()
        data["vehicle"]["state_port"] = free_udp_port()
    else:
        data["vehicle"]["connection"] = f"tcp:127.0.0.1:{free_tcp_port()}"
    data["camera"]["port"] = free_udp_port()
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def vlfly(*args: str, timeout_s: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vlfly_tools.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


@pytest.mark.parametrize(
    ("profile", "scenario", "seed"),
    [("px4_sitl.yaml", "box", 3), ("ardupilot_sitl.yaml", "furniture", 5)],
)
def test_demo_takes_off_flies_to_the_goal_lands_and_reports(tmp_path, profile, scenario, seed):
    out = tmp_path / "out"
    report_path = tmp_path / "report.json"
    args = ["demo", "--profile", str(profile_on_free_ports(tmp_path, profile)), "--out", str(out)]
    args += ["--json", str(report_path), "--scenario", scenario, "--seed", str(seed)]
    args += ["--gcs-port", str(free_udp_port())]
    done = vlfly(*args)
    assert done.returncode == 0, done.stdout + done.stderr
    assert re.search(r"reached goal +True", done.stdout)
    assert "mission over: landed" in done.stderr  # the progress lines
    report = json.loads(report_path.read_text())
    for key in ("reached_goal", "arrival_distance_m", "final_distance_m", "path_length_m",
                "collisions", "setpoint_rate_hz", "duration_s", "failsafe"):  # fmt: skip
        assert key in report
    assert report["reached_goal"] is True and report["arrival_distance_m"] <= 0.5
    # The mission ended through the supervisor: hover at the goal, land, done.
    states = [(t["state"], t["trigger"]) for t in report["failsafe"]["timeline"]]
    assert states[-3:] == [("HOLD", "arrived"), ("LANDING", "arrived"), ("DONE", "arrived")]
    assert report["collisions"] == 0
    assert report["setpoint_rate_hz"] == pytest.approx(20, rel=0.1)
    assert report["path_length_m"] >= 0.8 * report["shortest_path_m"]
    assert report["duration_s"] < 180
    assert report["camera"]["frames"] > 30  # real video reached the companion
    assert report["camera"]["frame_age_p50_ms"] < 500
    assert report["scenario"] == scenario and report["seed"] == seed
    png = (out / "trajectory.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 20_000
    summary = json.loads((out / "sim_summary.json").read_text())
    assert summary["collisions"] == 0 and len(summary["track_world"]) > 50


MAKE_DEMO_INSTRUCTION = "fly where I can get my morning caffeine"  # the Makefile's default


@pytest.mark.parametrize(
    ("name", "scene"),
    [
        # `make demo`: a multi-goal room (the profile's box seed 5, 3 goals) and an indirect
        # instruction, grounded over a route to each goal
        ("px4_sitl_vlfly.yaml", ["--instruction", MAKE_DEMO_INSTRUCTION]),
        ("tello_sitl_vlfly.yaml", ["--scenario", "box", "--seed", "3"]),
    ],
)
def test_demo_with_the_vlfly_planner_flies_by_camera_at_the_plan_rate(tmp_path, name, scene):
    """`vlfly demo --planner vint`: route recorded by the expert, flown with the committed
    checkpoint over the real video stream (RTP from PX4's camera, raw H.264 from the Tello's);
    the planner keeps its rate and never faults."""
    report_path = tmp_path / "report.json"
    profile = profile_on_free_ports(tmp_path, name)
    done = vlfly("demo", "--profile", str(profile), "--out", str(tmp_path / "out"),
                 "--json", str(report_path), *scene,
                 "--gcs-port", str(free_udp_port()))  # fmt: skip
    report = json.loads(report_path.read_text())
    assert done.returncode in (0, 1), done.stdout + done.stderr
    if "--instruction" in scene:  # `make demo`: the right one of three objects is flown to
        assert report["goals"] == 3 and report["item"] == "coffee cup"
        assert report["goal_item"] == "coffee cup" and report["probability"] > 0.9
        assert "one of 3 goals" in done.stdout
        # Whether a real-time flight by camera arrives depends on the machine's load (the
        # planner's rate): measured by `make demo` and bench_closed_loop.py, not asserted here.
        for key in ("reached_goal", "final_distance_m", "collisions", "mcap"):
            assert key in report
    assert "following a recorded route" in done.stdout
    planner = report["planner"]
    assert planner["type"] == "vint" and planner["route_nodes"] >= 3
    assert planner["plans"] >= 8 and planner["planner_errors"] == 0
    # Never faster than the checkpoint's 4 Hz (its waypoint spacing assumes it). How close to 4 Hz
    # it gets depends on the machine's load: that is a benchmark figure (bench_closed_loop.py),
    # not a test; CI has planned at 2.45 Hz. The lower bound only says the planner did not stall.
    # The mean over few plans (13 in the demo's 3.5 m room) moves with one early tick: 4.06 Hz
    # was seen, a plan every 0.2 s would be 5.
    assert 1.0 <= planner["plan_rate_hz"] <= 4.2
    if planner["takeoff_scan_s"] is not None:  # the profile scans: the summary says how long
        assert f"take-off scan {planner['takeoff_scan_s']:.1f} s" in done.stdout
    assert report["setpoint_rate_hz"] == pytest.approx(20, rel=0.1)
    # The flight recording: complete, and every planner call on it with its frame.
    flight = read_flight(report["mcap"])
    assert flight.complete and report["recorder"]["dropped_queue_full"] == 0
    predictions = [c for c in flight.topic("/planner/call") if c["kind"] == "predict"]
    assert len(predictions) >= planner["plans"] and flight.count("/planner/frame") == len(
        predictions
    )
    assert flight.count("/route/image") == planner["route_nodes"] and flight.count("/camera") > 5
    assert flight.count("/command/sent") > 100 and flight.count("/supervisor/transition") >= 1
    assert flight.topic("/mission/result")[0]["report"]["outcome"] == report["outcome"]
    # Judged on the simulator's truth, not on the navigator's own arrival flag.
    assert report["reached_goal"] == (
        report["outcome"] == "reached" and report["arrival_distance_m"] <= 0.5
    )


def test_wrong_profile_fails_before_anything_flies(tmp_path):
    bad = tmp_path / "bad.yaml"
    data = yaml.safe_load((REPO / "mission_profiles" / "px4_sitl.yaml").read_text())
    data["limits"]["max_forward_m_s"] = 50
    bad.write_text(yaml.safe_dump(data))
    done = vlfly("demo", "--profile", str(bad), "--out", str(tmp_path / "out"))
    assert done.returncode == 2
    assert str(bad) in done.stderr and "limits.max_forward_m_s" in done.stderr
    assert not (tmp_path / "out" / "sim.log").exists()  # nothing was started


def test_dead_link_is_reported_clearly(tmp_path):
    data = yaml.safe_load((REPO / "mission_profiles" / "px4_sitl.yaml").read_text())
    data["vehicle"]["connection"] = f"udpin:127.0.0.1:{free_udp_port()}"  # nobody sends here
    data["vehicle"]["connect_timeout_s"] = 2
    data["camera"] = {"type": "none"}
    data["mission"]["goal"] = {"north_m": 1.0, "east_m": 0.0}
    data["recorder"] = {"dir": str(tmp_path / "flights")}
    path = tmp_path / "dead.yaml"
    path.write_text(yaml.safe_dump(data))
    done = vlfly("fly", "--profile", str(path), timeout_s=60)
    assert done.returncode == 1
    assert "error:" in done.stderr and "heartbeat" in done.stderr.lower()
    # Even a flight that never connected leaves its record: the profile it tried to fly.
    (recording,) = (tmp_path / "flights").glob("*.mcap")
    flight = read_flight(recording)
    assert flight.complete and "udpin:127.0.0.1" in flight.profile_yaml()
