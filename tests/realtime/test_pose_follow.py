"""`vlfly sim --follow`: the simulator rendering at an external autopilot's pose, here our
emulated PX4 as that autopilot (on every machine; the real PX4 SIH and ArduCopter SITL fly the
same pairing in `tests/real_sitl/`). Three processes over real sockets: the autopilot, the
pose-following simulator on the autopilot's GCS link, and `vlfly fly` on its API link.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support.emulator import EmulatorProcess, free_udp_port
from tests.support.fault_harness import companion, write_profile

pytestmark = [pytest.mark.sitl, pytest.mark.render]

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Target:
    flavour: str
    url: str


def _wait_for(path: Path, proc: subprocess.Popen, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return json.loads(path.read_text())
        assert proc.poll() is None, proc.communicate()[0]
        time.sleep(0.1)
    raise AssertionError(f"{path.name} never appeared")


def test_the_follower_renders_the_emulated_px4s_flight_and_sees_it_cross_a_panel(tmp_path):
    api, pose, video = free_udp_port(), free_udp_port(), free_udp_port()
    # The autopilot boots facing 0.7 rad; the layout starts facing its own start yaw: the
    # follower must turn the autopilot's frame onto the layout (scene: local_frame_yaw_rad).
    autopilot_args = ["--vehicle", "px4", "--ready-delay", "0.3", "--yaw", "0.7"]
    autopilot_args += ["--link", f"udp:0:127.0.0.1:{api}@onboard"]
    autopilot_args += ["--link", f"udp:0:127.0.0.1:{pose}@normal"]
    scene_path, summary_path = tmp_path / "scene.json", tmp_path / "summary.json"
    follower_args = [
        sys.executable, "-m", "sitl.realtime", "--follow", f"udpin:127.0.0.1:{pose}",
        "--scenario", "box", "--seed", "3", "--pose-rate", "50", "--camera-fps", "10",
        "--video-port", str(video), "--scene-json", str(scene_path),
        "--summary-json", str(summary_path),
    ]  # fmt: skip
    with EmulatorProcess(autopilot_args):
        follower = subprocess.Popen(
            follower_args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        try:
            scene = _wait_for(scene_path, follower, 60)
            layout = scene["layout"]
            assert scene["local_frame_yaw_rad"] == pytest.approx(
                math.remainder(layout["start_yaw_rad"] - 0.7, 2 * math.pi), abs=0.02
            )
            # Fly (by telemetry) to 1 m beyond the goal, straight through its panel.
            gn, ge = scene["goal_local_ne"]
            d = math.hypot(gn, ge)
            target = (gn * (d + 1.0) / d, ge * (d + 1.0) / d)
            profile = write_profile(
                tmp_path, Target("px4", f"udpin:127.0.0.1:{api}"), goal=target,
                safety={"geofence": {"radius_m": 15.0, "ceiling_m": 4.0}},
            )  # fmt: skip
            with companion(tmp_path, profile) as comp:
                assert comp.wait(90) == 0, comp.output
            report = comp.report()
        finally:
            follower.send_signal(2)
            out, _ = follower.communicate(timeout=20)
    assert report["outcome"] == "reached", out
    summary = json.loads(summary_path.read_text())
    assert summary["vehicle"] == "external" and summary["collisions"] >= 1, out
    # The ground truth ends where the autopilot flew, turned onto the layout.
    c, s = math.cos(scene["local_frame_yaw_rad"]), math.sin(scene["local_frame_yaw_rad"])
    home = scene["home_world_ned"]
    world_target = (
        home[0] + c * target[0] - s * target[1],
        home[1] + s * target[0] + c * target[1],
    )
    _, north, east, _ = summary["track_world"][-1]
    assert math.dist((north, east), world_target) < 0.6
    # The panel crossed is the goal's: the first contact lies between the goal and the target.
    first = summary["collision_points_world_ne"][0]
    goal = (layout["goal_north_m"], layout["goal_east_m"])
    assert math.dist(first, goal) < 1.2
    link, ages = summary["pose_link"], summary["pose_age_ms"]
    assert link["positions"] > 500 and link["bad_messages"] == 0
    assert (
        ages["frames"] > 100 and ages["p95"] is not None and summary["video"]["frames_sent"] > 100
    )
