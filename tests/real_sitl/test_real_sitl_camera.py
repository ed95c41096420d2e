"""The camera on the real flight stacks: `vlfly sim --follow` renders the scene at a real PX4 SIH
or ArduCopter SITL's pose (`sitl/pose_follow.py`), and the companion flies that autopilot.

Judged on the simulator's ground truth (the track through the layout, collisions) and on what
the companion reports. Skips, naming VLFLY_REAL_SITL_DIR, where the binaries are absent.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from tests.support.fault_harness import companion, faulty_planner, write_profile
from tests.support.real_sitl import arducopter, px4_sih

pytestmark = [pytest.mark.sitl, pytest.mark.real_sitl, pytest.mark.render]

REPO = Path(__file__).resolve().parents[2]
PX4_INSTANCE, APM_INSTANCE = 7, 7
PX4_API = f"udpin:0.0.0.0:{14540 + PX4_INSTANCE}"
PX4_POSE = f"udpin:0.0.0.0:{19410 + PX4_INSTANCE}"  # PX4's SIH display link of instance N
APM_SERIAL0 = f"tcp:127.0.0.1:{5760 + 10 * APM_INSTANCE}"
APM_POSE = f"tcp:127.0.0.1:{5763 + 10 * APM_INSTANCE}"  # SERIAL2
INSTRUCTION = "fly where I can get my morning caffeine"


def _demo(tmp_path: Path, profile: str, vehicle: dict, follow: str, *extra: str) -> dict:
    """`vlfly demo --follow` with ``profile`` pointed at the real autopilot; its report."""
    data = yaml.safe_load((REPO / "mission_profiles" / profile).read_text())
    data["vehicle"].update(vehicle)
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "profile.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "demo"
    argv = [sys.executable, "-m", "vlfly_tools.cli", "demo", "--profile", str(path)]
    argv += ["--out", str(out), "--follow", follow, *extra]
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=420)
    report = out / "report.json"
    assert report.exists(), done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(report.read_text()) | {"_output": done.stdout[-3000:]}


def _pose_link_ok(report: dict) -> None:
    sim = report["simulator"]
    link, ages = sim["pose_link"], sim["pose_age_ms"]
    assert link["position_rate_hz"] >= 80 and link["attitude_rate_hz"] >= 80, link
    assert link["bad_messages"] == 0 and ages["frames"] > 100 and ages["p95"] is not None


def test_arducopter_flies_the_demo_mission_by_camera(tmp_path):
    """The sentence, grounding over the routes of the three-goal room, ViNT by camera, on the
    real ArduCopter (at 1x speed: the camera and the companion run in real time).

    A real-time flight by camera is a sample of a rate, not a certainty: on ten fresh layouts
    ArduCopter reached all ten and one touched an obstacle (docs/evaluation.md), and one CI run
    of this mission touched the goal panel while ArduCopter's LAND drifted 0.6 m. So a second
    flight, on a freshly booted ArduCopter, is flown when the first is not clean, and both are
    shown when neither is; a mission that reached its goal cleanly in neither fails.
    """
    tries = []
    for attempt in range(2):
        with arducopter(APM_INSTANCE, speedup=1):
            vehicle = {"connection": APM_SERIAL0, "ready_timeout_s": 120}
            report = _demo(tmp_path / f"try{attempt}", "ardupilot_sitl_vlfly.yaml", vehicle,
                           APM_POSE, "--instruction", INSTRUCTION)  # fmt: skip
        tries.append(report)
        if report["item"] == "coffee cup" and report["reached_goal"] and not report["collisions"]:
            break
    shown = "\n---\n".join(r["_output"] for r in tries)
    assert report["item"] == "coffee cup", shown
    assert report["reached_goal"] and report["collisions"] == 0, shown
    assert report["planner"]["type"] == "vint" and report["planner"]["plans"] > 10
    _pose_link_ok(report)


def test_px4_flies_the_reference_path_through_the_rendered_layout(tmp_path):
    """The pairing on PX4: the telemetry planner flies the layout's planned path in PX4's own
    frame; the simulator's ground truth must go around every obstacle to the goal, which it
    does only if the autopilot's frame is placed on the layout right."""
    with px4_sih(PX4_INSTANCE, settle_s=10.0):
        vehicle = {"connection": PX4_API, "autopilot_system_id": PX4_INSTANCE + 1}
        report = _demo(
            tmp_path, "px4_sitl_vlfly.yaml", vehicle, PX4_POSE, "--planner", "goal_seeker"
        )
    assert report["reached_goal"] and report["collisions"] == 0, report["_output"]
    _pose_link_ok(report)


@dataclass
class Follower:
    proc: subprocess.Popen
    sdp: Path


@contextlib.contextmanager
def follower(tmp_path: Path, url: str) -> Iterator[Follower]:
    """`vlfly sim --follow URL` streaming the camera to the companion, as a child process."""
    scene, sdp = tmp_path / "scene.json", tmp_path / "camera.sdp"
    argv = [sys.executable, "-m", "sitl.realtime", "--follow", url, "--scenario", "box",
            "--seed", "5", "--scene-json", str(scene), "--sdp", str(sdp),
            "--video-port", "5617"]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        while not scene.exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
            time.sleep(0.1)
        yield Follower(proc, sdp)
    finally:
        proc.send_signal(signal.SIGCONT)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()


@dataclass
class Target:
    flavour: str
    url: str


def test_px4_camera_stale_ends_in_px4s_hold(tmp_path):
    """The rendered camera stops mid-flight (the simulator process is stopped): the companion
    hovers, then hands the real PX4 to its own hold (AUTO.LOITER) and ends there."""
    with px4_sih(PX4_INSTANCE, settle_s=10.0), follower(tmp_path, PX4_POSE) as sim:
        planner = faulty_planner(None, 0.0, tmp_path / "unused", uses_camera=True)
        profile = write_profile(
            tmp_path,
            Target("px4", PX4_API.replace("0.0.0.0", "127.0.0.1")),
            planner=planner,
            goal=(6.0, 0.0),
            camera={"type": "rtp", "sdp": str(sim.sdp)},
            safety={"geofence": {"radius_m": 10.0, "ceiling_m": 4.0}, "landing_timeout_s": 40},
            vehicle={"autopilot_system_id": PX4_INSTANCE + 1, "ready_timeout_s": 90,
                     "connect_timeout_s": 30, "heartbeat_timeout_s": 3.0},
        )  # fmt: skip
        data = yaml.safe_load(profile.read_text())
        data["limits"].update(takeoff_altitude_m=2.0, max_altitude_m=3.5)
        profile.write_text(yaml.safe_dump(data, sort_keys=False))
        with companion(tmp_path, profile) as comp:
            comp.wait_for("navigating", 90)
            time.sleep(1.5)
            sim.proc.send_signal(signal.SIGSTOP)  # frames stop; the pose link goes quiet too
            code = comp.wait(60)
        report = comp.report()
    failsafe = report["failsafe"]
    triggers = [row["trigger"] for row in failsafe["timeline"]]
    assert "camera_stale" in triggers, (failsafe, comp.output)
    assert failsafe["hand_over_mode"] == "hold" and code != 0
    assert failsafe["timeline"][-1]["reason"] == "in AUTO.LOITER", failsafe
