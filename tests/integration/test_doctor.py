"""`vlfly doctor` as a user runs it: against the simulator (emulated PX4 and its rendered
camera, separate processes over real sockets), then with each thing wrong that it must name."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.doctor import Doctor
from tests.support.emulator import free_udp_port

REPO = Path(__file__).resolve().parents[2]
GOAL_IMAGE = REPO / "models" / "data" / "goal_pool" / "camera.jpg"


def _profile(tmp_path: Path, name: str, **changes) -> Path:
    data = yaml.safe_load((REPO / "mission_profiles" / "px4_sitl.yaml").read_text())
    data.pop("grounding")  # its models load in the test below, not in every doctor run here
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        data.setdefault(section, {})[key] = value
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _doctor(profile: Path, tmp_path: Path) -> tuple[int, str, dict]:
    report = tmp_path / f"{profile.stem}.json"
    done = subprocess.run(
        [sys.executable, "-m", "companion.cli", "doctor", str(profile), "--listen", "2",
         "--log-dir", str(tmp_path / "out"), "--json", str(report)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    checks = {c["name"]: c for c in json.loads(report.read_text())["checks"]}
    return done.returncode, done.stdout, checks


@pytest.mark.loose_timing  # rates measured against limits far below what the simulator sends
@pytest.mark.sitl
def test_doctor_passes_on_the_simulator_and_names_each_fault(tmp_path):
    port, video_port = free_udp_port(), free_udp_port()
    link = {"vehicle__connection": f"udpin:127.0.0.1:{port}", "vehicle__connect_timeout_s": 10}
    sim = subprocess.Popen(
        [sys.executable, "-m", "sitl.realtime", "--vehicle", "px4", "--link",
         f"udp:0:127.0.0.1:{port}@onboard", "--video-port", str(video_port), "--duration", "90"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert sim.stdout.readline().startswith("READY"), "the simulator did not start"
        good = _profile(tmp_path, "good", camera__port=video_port, **link)
        code, out, checks = _doctor(good, tmp_path)
        assert code == 0 and "ready to fly" in out, out
        assert [c["status"] for c in checks.values()] == [
            "pass", "pass", "pass", "pass", "skip", "skip", "pass"
        ], out  # fmt: skip
        assert "PX4 system 1 answered" in checks["link"]["detail"]
        assert "160x120" in checks["camera"]["detail"]

        # The wrong system id and a camera port nobody sends to, in one run.
        link["vehicle__connect_timeout_s"] = 3
        wrong = _profile(
            tmp_path, "wrong", camera__port=free_udp_port(), vehicle__autopilot_system_id=5, **link
        )
        code, out, checks = _doctor(wrong, tmp_path)
        assert code == 1 and "not ready: link, camera failed" in out, out
        assert "heard system 1 instead" in checks["link"]["detail"], out
        assert checks["link"]["fix"].startswith("set vehicle.autopilot_system_id: 1"), out
        assert checks["camera"]["status"] == "fail" and "no frame" in checks["camera"]["detail"]
        assert "FAIL  camera" in out and "fix: send H.264/RTP to UDP" in out
    finally:
        sim.kill()
        sim.wait()

    # The link absent: nothing listens, nothing talks.
    code, out, checks = _doctor(good, tmp_path)
    assert code == 1, out
    assert checks["link"]["status"] == "fail" and "no heartbeat" in checks["link"]["detail"]
    assert "start the autopilot" in checks["link"]["fix"]
    assert checks["telemetry"]["status"] == "skip"


def test_doctor_reports_a_broken_profile_by_its_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    data = yaml.safe_load((REPO / "mission_profiles" / "px4_sitl.yaml").read_text())
    data["limits"]["max_forward_m_s"] = "fast"
    bad.write_text(yaml.safe_dump(data))
    code, out, checks = _doctor(bad, tmp_path)
    assert code == 1 and list(checks) == ["profile"], out
    assert "limits.max_forward_m_s" in checks["profile"]["detail"], out


def test_doctor_loads_the_committed_planner_and_times_a_plan(tmp_path):
    """The real ViNT checkpoint and a real goal image (not random weights)."""
    profile = _profile(
        tmp_path,
        "vint",
        planner__type="vint",
        planner__goal_image=str(GOAL_IMAGE),
    )
    doctor = Doctor(profile, log_dir=tmp_path)
    assert doctor.check_profile()
    doctor.check_planner()
    (planner,) = [r for r in doctor.results if r.name == "planner"]
    # Its verdict depends on this machine's speed; what it measured does not.
    assert "ViNT loaded" in planner.detail and "route 1 nodes" in planner.detail, planner
    assert "takes p50" in planner.detail and "plan period" in planner.detail, planner

    missing = _profile(tmp_path, "missing", planner__type="vint",
                       planner__goal_image=str(GOAL_IMAGE),
                       planner__checkpoint=str(tmp_path / "nope.pt"))  # fmt: skip
    doctor = Doctor(missing, log_dir=tmp_path)
    assert doctor.check_profile()
    doctor.check_planner()
    assert doctor.results[-1].status == "fail"
    assert "planner.checkpoint" in doctor.results[-1].detail
