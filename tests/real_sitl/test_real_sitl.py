"""The companion (`vlfly fly`, its own process) against the real PX4 SIH and ArduCopter SITL.

Judged from observable MAVLink only: the report the companion writes and what a GCS on the
autopilot's other link sees (heartbeat modes, arming, position). Skips, naming VLFLY_REAL_SITL_DIR,
where the binaries are absent (see `tests/support/real_sitl.py`). The backends' own contract (fly to
a target, hover on stale commands, a GCS take-over, link loss) runs on the
same autopilots in `test_vehicle_conformance.py`; this file keeps what needs the whole app.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import yaml

from tests.support.emulator import MAV_MSG as M
from tests.support.emulator import MavPeer, UdpRelay, free_udp_port
from tests.support.fault_harness import companion, timeline, write_profile
from tests.support.real_sitl import arducopter, px4_sih

pytestmark = [pytest.mark.sitl, pytest.mark.real_sitl]

PX4_INSTANCE, APM_INSTANCE = 7, 7
PX4_API_PORT, PX4_GCS_PORT = 14540 + PX4_INSTANCE, 14550
APM_SERIAL0, APM_SERIAL1 = 5760 + 10 * APM_INSTANCE, 5762 + 10 * APM_INSTANCE
PX4_OFFBOARD, PX4_LOITER = 393216, 50593792
APM_BRAKE = 17
REAL_SAFETY = {"landing_timeout_s": 40, "geofence": {"radius_m": 10.0, "ceiling_m": 4.0}}


@dataclass
class Target:
    """What `write_profile` needs: the flavour and the companion's connection URL."""

    flavour: str
    url: str


def profile_for(tmp_path, target: Target, **kw):
    vehicle = {"ready_timeout_s": 90, "connect_timeout_s": 30, "heartbeat_timeout_s": 3.0}
    if target.flavour == "px4":
        vehicle["autopilot_system_id"] = PX4_INSTANCE + 1  # PX4 SITL instance N is system N+1
    vehicle.update(kw.pop("vehicle", {}))
    safety = {**REAL_SAFETY, **kw.pop("safety", {})}
    path = write_profile(tmp_path, target, vehicle=vehicle, safety=safety, **kw)
    if target.flavour == "px4":
        # PX4 ends AUTO.TAKEOFF within NAV_MC_ALT_RAD (0.8 m) of its target: on a 1 m take-off
        # that can be 0.2 m up, and a hold that low reads (rightly) as a take-over; 2 m it is.
        data = yaml.safe_load(path.read_text())
        data["limits"].update(takeoff_altitude_m=2.0, max_altitude_m=3.5)
        path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@contextlib.contextmanager
def px4_gcs() -> Iterator[MavPeer]:
    try:
        peer = MavPeer("udpin:127.0.0.1:14550", source_system=255, source_component=190,
                       heartbeat_as=M.MAV_TYPE_GCS)  # fmt: skip
    except OSError:
        pytest.skip("UDP 14550 (PX4 SITL's GCS port) is taken on this machine")
    with peer:
        yield peer


def modes_seen(peer: MavPeer, seconds: float) -> list[int]:
    seen, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        hb = peer.recv("HEARTBEAT", 0.5, cond=lambda m: m.get_srcComponent() == 1)
        if hb is not None:
            seen.append(hb.custom_mode)
    return seen


# --- PX4 SIH ---------------------------------------------------------------------------------


def test_px4_flies_to_a_goal_and_lands(tmp_path):
    with px4_sih(PX4_INSTANCE):
        target = Target("px4", f"udpin:127.0.0.1:{PX4_API_PORT}")
        with companion(tmp_path, profile_for(tmp_path, target, goal=(3.0, 0.0))) as comp:
            code = comp.wait(120)
        report = comp.report()
    assert code == 0 and report["outcome"] == "reached", comp.output
    assert report["arrival_distance_m"] <= 0.5
    assert report["failsafe"]["end"] == "landed"
    assert report["link"]["foreign_datagrams"] == 0 and report["setpoint_rate_hz"] > 18


def test_px4_sigint_hovers_then_lands(tmp_path):
    with px4_sih(PX4_INSTANCE), px4_gcs() as gcs:
        target = Target("px4", f"udpin:127.0.0.1:{PX4_API_PORT}")
        profile = profile_for(tmp_path, target, goal=(6.0, 0.0))
        with companion(tmp_path, profile) as comp:
            comp.wait_for("navigating", 60)
            time.sleep(1.0)
            comp.signal(signal.SIGINT)
            code = comp.wait(60)
        disarmed = gcs.wait_heartbeat(20, cond=lambda m: not m.base_mode & 128)
    report = comp.report()
    assert code == 130 and report["outcome"] == "stopped", comp.output
    steps = [(t["state"], t["action"]) for t in timeline(report)]
    assert steps[:2] == [("HOLD", "HOVER"), ("LANDING", "LAND")]
    assert report["failsafe"]["end"] == "landed" and disarmed is not None


def test_px4_link_loss_ends_in_px4s_own_failsafe(tmp_path):
    companion_port = free_udp_port()
    with px4_sih(PX4_INSTANCE), px4_gcs() as gcs:
        with UdpRelay(companion_port, autopilot_side_port=PX4_API_PORT) as relay:
            target = Target("px4", f"udpin:127.0.0.1:{companion_port}")
            profile = profile_for(tmp_path, target, goal=(6.0, 0.0))
            with companion(tmp_path, profile) as comp:
                comp.wait_for("navigating", 60)
                time.sleep(1.0)
                relay.cut()
                comp.wait(60)
                after = modes_seen(gcs, 3.0)
    report = comp.report()
    assert report["outcome"] == "link_lost", comp.output
    assert after and PX4_OFFBOARD not in after[-2:], after  # PX4 took it (Return / Hold)


def test_px4_navigator_steering_at_the_fence_stays_inside(tmp_path):
    radius = 3.0
    planner = {"type": "python", "target": "tests.support.fault_navigators:fence_pusher",
               "options": {"seed": 3, "turn_every_s": 3.0, "first_leg_s": 6.0}}  # fmt: skip
    with px4_sih(PX4_INSTANCE):
        target = Target("px4", f"udpin:127.0.0.1:{PX4_API_PORT}")
        profile = profile_for(
            tmp_path, target, planner=planner, mission={"timeout_s": 20},
            safety={"geofence": {"radius_m": radius, "ceiling_m": 4.0}},
        )  # fmt: skip
        with companion(tmp_path, profile) as comp:
            comp.wait(90)
    report = comp.report()
    assert report["outcome"] == "timeout", comp.output
    assert report["failsafe"]["closest_fence_margin_m"] > 0.0
    assert report["failsafe"]["counters"]["fence_cuts"] > 0


# --- ArduCopter SITL ---------------------------------------------------------------------------


def test_arducopter_with_stream_rates_zero_flies_to_a_goal_and_lands(tmp_path):
    with arducopter(APM_INSTANCE):
        target = Target("ardupilot", f"tcp:127.0.0.1:{APM_SERIAL0}")
        with companion(tmp_path, profile_for(tmp_path, target, goal=(3.0, 0.0))) as comp:
            code = comp.wait(150)
        report = comp.report()
    assert code == 0 and report["outcome"] == "reached", comp.output
    assert report["failsafe"]["end"] == "landed"


def test_px4_forwards_a_gcs_pause_and_resume_to_the_companion(tmp_path):
    """A GCS on PX4's GCS port pauses and resumes the companion on the offboard port: PX4
    forwards the commands to it and its answers back (MAV_x_FORWARD on the SITL links)."""
    with px4_sih(PX4_INSTANCE), px4_gcs() as gcs:
        target = Target("px4", f"udpin:127.0.0.1:{PX4_API_PORT}")
        profile = profile_for(tmp_path, target, goal=(8.0, 0.0))
        system = PX4_INSTANCE + 1
        with companion(tmp_path, profile) as comp:
            comp.wait_for("navigating", 60)
            time.sleep(1.0)
            pause = gcs.command_ack(M.MAV_CMD_DO_PAUSE_CONTINUE, 0, target=(system, 191))
            paused_at = gcs.recv("LOCAL_POSITION_NED", 2.0)
            time.sleep(2.0)
            still = gcs.recv("LOCAL_POSITION_NED", 2.0)
            resume = gcs.command_ack(M.MAV_CMD_DO_PAUSE_CONTINUE, 1, target=(system, 191))
            land = gcs.command_ack(M.MAV_CMD_NAV_LAND, target=(system, 191))
            code = comp.wait(60)
        report = comp.report()
    assert pause is not None and pause.result == M.MAV_RESULT_ACCEPTED, comp.output
    assert resume is not None and resume.result == M.MAV_RESULT_ACCEPTED
    assert land is not None and land.result == M.MAV_RESULT_IN_PROGRESS
    assert report["outcome"] == "landed_on_command" and code != 0, report["failsafe"]
    if paused_at is not None and still is not None:  # PX4 streams position to the GCS at 1 Hz+
        drift = ((still.x - paused_at.x) ** 2 + (still.y - paused_at.y) ** 2) ** 0.5
        assert drift < 0.6, drift  # hovering while paused


def test_arducopter_pilot_sticks_pause_and_a_gcs_land_reaches_the_companion(tmp_path):
    """The pilot's sticks as ArduCopter reports them (RC_CHANNELS, here overridden by the GCS
    as MAVProxy's `rc` does) pause the companion; a GCS's NAV_LAND for component 191 is routed
    to it by ArduPilot and lands it."""
    with arducopter(APM_INSTANCE):
        target = Target("ardupilot", f"tcp:127.0.0.1:{APM_SERIAL0}")
        profile = profile_for(tmp_path, target, goal=(8.0, 0.0))
        profile.write_text(profile.read_text() + "operator:\n  rc:\n    enabled: true\n")
        with companion(tmp_path, profile) as comp, MavPeer(
            f"tcp:127.0.0.1:{APM_SERIAL1}", source_system=255, source_component=190,
            heartbeat_as=M.MAV_TYPE_GCS,
        ) as gcs:  # fmt: skip
            comp.wait_for("navigating", 120)
            time.sleep(1.0)
            ignore = 0xFFFF
            for _ in range(10):  # the pitch stick pulled, 2 s (ArduPilot's RC_OVERRIDE_TIME 3 s)
                gcs.mav.rc_channels_override_send(1, 1, ignore, 1800, *[ignore] * 6)
                gcs.pump(0.2)
            comp.wait_for("RC sticks (ch2 1800 us", 5.0)
            for _ in range(5):
                gcs.mav.rc_channels_override_send(1, 1, *[0] * 8)  # released to the radio
                gcs.pump(0.2)
            land = gcs.command_ack(M.MAV_CMD_NAV_LAND, target=(1, 191))
            code = comp.wait(60)
        report = comp.report()
    assert land is not None and land.result == M.MAV_RESULT_IN_PROGRESS, comp.output
    assert report["outcome"] == "landed_on_command" and code != 0, report["failsafe"]
    states = [t["state"] for t in timeline(report)]
    assert states[0] == "PAUSED" and "LANDING" in states, states


# --- a hand-over is final in every phase (issue 30) --------------------------------------------

PX4_TAKEOFF = 33816576
PX4_RTL, PX4_LAND = 84148224, 100925440


def _first_armed(peer: MavPeer, timeout_s: float) -> float:
    hb = peer.recv(
        "HEARTBEAT", timeout_s, cond=lambda m: m.get_srcComponent() == 1 and m.base_mode & 128
    )
    assert hb is not None, "the autopilot never armed"
    return time.monotonic()


def _sigint_at_first_armed(comp, gcs: MavPeer, arm_timeout_s: float):
    """SIGINT the companion at the first heartbeat the GCS sees armed; then what the GCS saw
    (modes, heights, last armed flag) and the companion's exit code."""
    _first_armed(gcs, arm_timeout_s)
    comp.signal(signal.SIGINT)
    modes, heights, armed = _watch(gcs, 25.0)
    return modes, heights, armed, comp.wait(60)


def _watch(peer: MavPeer, seconds: float) -> tuple[list[int], list[float], bool]:
    """Heartbeat modes, heights (LOCAL_POSITION_NED, up positive) and the last armed flag."""
    modes, heights, armed = [], [], True
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = peer.recv(["HEARTBEAT", "LOCAL_POSITION_NED"], 0.5,
                        cond=lambda m: m.get_srcComponent() == 1)  # fmt: skip
        if msg is None:
            continue
        if msg.get_type() == "HEARTBEAT":
            modes.append(msg.custom_mode)
            armed = bool(msg.base_mode & 128)
            if not armed and len(modes) > 3:
                break
        else:
            heights.append(-msg.z)
    return modes, heights, armed


def test_px4_sigint_at_the_first_armed_heartbeat_never_climbs(tmp_path):
    with px4_sih(PX4_INSTANCE), px4_gcs() as gcs:
        target = Target("px4", f"udpin:127.0.0.1:{PX4_API_PORT}")
        with companion(tmp_path, profile_for(tmp_path, target, goal=(3.0, 0.0))) as comp:
            ground = gcs.recv("LOCAL_POSITION_NED", 30.0, cond=lambda m: m.get_srcComponent() == 1)
            modes, heights, armed, code = _sigint_at_first_armed(comp, gcs, 90.0)
        report = comp.report()
    assert code == 130 and report["outcome"] == "stopped", comp.output
    assert PX4_OFFBOARD not in modes, modes
    rise = max(heights) - (-ground.z if ground is not None else 0.0)
    assert rise < 1.0, (rise, report["failsafe"])
    assert not armed, (modes, report["failsafe"])


def test_px4_abort_with_return_during_the_climb_ends_in_rtl_never_offboard(tmp_path):
    with px4_sih(PX4_INSTANCE), px4_gcs() as gcs:
        target = Target("px4", f"udpin:127.0.0.1:{PX4_API_PORT}")
        profile = profile_for(
            tmp_path, target, goal=(3.0, 0.0), safety={"stop": {"action": "return"}}
        )
        with companion(tmp_path, profile) as comp:
            ground = gcs.recv("LOCAL_POSITION_NED", 30.0, cond=lambda m: m.get_srcComponent() == 1)
            assert ground is not None
            climbing = gcs.recv(
                "HEARTBEAT", 90.0,
                cond=lambda m: m.get_srcComponent() == 1 and m.custom_mode == PX4_TAKEOFF,
            )  # fmt: skip
            assert climbing is not None, comp.output
            up = gcs.recv(  # in the air, in the climb: 0.8 m of the 2 m take-off
                "LOCAL_POSITION_NED", 20.0,
                cond=lambda m: m.get_srcComponent() == 1 and ground.z - m.z > 0.8,
            )  # fmt: skip
            assert up is not None, comp.output
            abort = gcs.command_ack(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, target=(PX4_INSTANCE + 1, 191))
            modes, _, _ = _watch(gcs, 45.0)
            code = comp.wait(60)
        report = comp.report()
    assert abort is not None and abort.result in (
        M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS,
    ), comp.output  # fmt: skip
    assert report["outcome"] == "aborted" and code != 0, report["failsafe"]
    assert PX4_OFFBOARD not in modes, modes
    assert PX4_RTL in modes, modes
    assert report["failsafe"]["final_state"] != "OPERATOR", report["failsafe"]
    assert report["failsafe"]["end"] == "landed", report["failsafe"]


def test_arducopter_sigint_at_the_first_armed_heartbeat_never_climbs(tmp_path):
    with arducopter(APM_INSTANCE):
        target = Target("ardupilot", f"tcp:127.0.0.1:{APM_SERIAL0}")
        with companion(tmp_path, profile_for(tmp_path, target, goal=(3.0, 0.0))) as comp, MavPeer(
            f"tcp:127.0.0.1:{APM_SERIAL1}", source_system=255, source_component=190,
            heartbeat_as=M.MAV_TYPE_GCS,
        ) as gcs:  # fmt: skip
            # SERIAL1 streams nothing until asked (stream rates 0): the position at 10 Hz.
            gcs.command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 100_000)
            modes, heights, armed, code = _sigint_at_first_armed(comp, gcs, 120.0)
        report = comp.report()
    assert code == 130 and report["outcome"] == "stopped", comp.output
    assert heights and max(heights) - min(heights) < 1.0, (heights[:3], report["failsafe"])
    assert not armed, (modes, report["failsafe"])
